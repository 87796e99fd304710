"""Scene keys of heat and concentration (pipeline/scene_heat.py): parsing, the solver objects, errors."""
import tomllib

import pytest

from pipeline.errors import SceneError
from pipeline.scene import parse_scene
from pipeline.scene_heat import heat_settings, solver_materials, take_heat_keys
from solver import Collider, Material
from solver.surface.surface_law import FieldDependence

SCENE = """
[scene]
name = "warm"

[[material]]
name = "water"
heat_capacity = 4181.0
conductivity = 0.6
surface_tension = { value = 0.072, temperature_coefficient = 1.5e-4, reference_temperature = 293.15 }

[[material]]
name = "soap"
diffusivity = 1e-9
surface_tension = { value = 0.072, szyszkowski_b = 0.2, szyszkowski_a = 1e-3 }

[[emitter]]
box = [0.1, 0.1, 0.1, 0.2, 0.2, 0.2]
material = "water"
temperature = 330.0

[heat]
ambient_temperature = 293.15
surface_transfer = 10.0
wall_transfer = 50.0
wall_temperature = 280.0
source = { water = 1000.0 }
collider = { glass = { temperature = 330.0, transfer = 500.0 } }

[[heat_source]]
name = "hotplate"
box = [0.0, 0.0, 0.0, 0.1, 0.1, 0.01]
temperature = 360.0

[[heat_source]]
box = [0.2, 0.2, 0.2, 0.3, 0.3, 0.3]
power = 25.0
"""


def _take(text):
    return take_heat_keys(tomllib.loads(text), "warm.toml")


def test_heat_keys_become_solver_materials_and_settings():
    data, heat = _take(SCENE)
    scene = parse_scene(data, file="warm.toml", base_dir=".")     # the rest is a plain scene
    assert [m.name for m in scene.material] == ["water", "soap"]
    assert scene.material[0].surface_tension == 0.072 and scene.emitter[0].temperature == 330.0
    mats = solver_materials(heat, tuple(Material(name=m.name, surface_tension=m.surface_tension)
                                        for m in scene.material))
    assert (mats[0].heat_capacity, mats[0].conductivity, mats[0].diffusivity) == (4181.0, 0.6, 0.0)
    assert mats[0].surface_tension_law == FieldDependence(temperature_coefficient=1.5e-4, reference_temperature=293.15)
    assert mats[1].diffusivity == 1e-9 and mats[1].heat_capacity == 0.0
    assert mats[1].surface_tension_law == FieldDependence(szyszkowski_b=0.2, szyszkowski_a=1e-3)
    sdf = [[[1.0, 1.0], [1.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]]
    cols = (Collider(sdf=sdf, origin=(0.0, 0.0, 0.0), spacing=1.0, name="bowl"),
            Collider(sdf=sdf, origin=(0.0, 0.0, 0.0), spacing=1.0, name="glass"))
    st = heat_settings(heat, mats, cols)
    assert (st.ambient_temperature, st.surface_transfer, st.wall_temperature, st.wall_transfer) == (293.15, 10.0,
                                                                                                  280.0, 50.0)
    assert st.source == (1000.0, 0.0)
    assert st.collider_temperature == (293.15, 330.0) and st.collider_transfer == (0.0, 500.0)
    a, b = st.regions
    assert (a.name, a.lo, a.hi, a.temperature, a.power) == ("hotplate", (0.0, 0.0, 0.0), (0.1, 0.1, 0.01), 360.0, None)
    assert (b.name, b.power, b.temperature) == ("heat_source[1]", 25.0, None)


def test_a_scene_without_heat_keys_is_unchanged():
    text = '[[material]]\nname = "water"\nsurface_tension = { value = 0.07, rate = 0.0 }\n'
    data, heat = _take(text)
    assert data == tomllib.loads(text) and heat.empty
    assert heat_settings(heat, (Material(),), ()) is None


@pytest.mark.parametrize("text, match", [
    ('[[material]]\nheat_capacity = -4181.0\n', r"warm.toml: material\[0\].heat_capacity = -4181.0 must be > 0"),
    ('[[material]]\nheat_capacity = 0\n', r"heat_capacity = 0.0 must be > 0 .*leave the key out"),
    ('[[material]]\nconductivity = 0.6\n', r"material\[0\].conductivity needs material\[0\].heat_capacity"),
    ('[[material]]\nsurface_tension = { value = 0.07, temperature_coeff = 1e-4 }\n',
     r"unknown key 'material\[0\].surface_tension.temperature_coeff'"),
    ('[[material]]\nsurface_tension = { value = 0.07, szyszkowski_b = 0.2, szyszkowski_a = 0 }\n',
     r"szyszkowski_a"),
    ('[heat]\nambient_temperature = -10.0\n', r"heat.ambient_temperature = -10.0 K is below absolute zero"),
    ('[heat]\nambiant_temperature = 300.0\n', r"unknown key 'heat.ambiant_temperature'"),
    ('[heat]\ncollider = { glass = { temperature = 300.0 } }\n', r"heat.collider.glass needs both"),
    ('[heat]\nsource = { oil = 5.0 }\n', r"heat.source.oil: no \[\[material\]\] named 'oil'"),
    ('[[material]]\nsurface_tension = { value = 0.07, reference_temperature = -3 }\n',
     r"reference_temperature = -3.0 K is below absolute zero"),
    ('[[heat_source]]\nbox = [0, 0, 0, 1, 1, 1]\n', r"heat_source\[0\] needs exactly one of power \[W\] and temperature"),
    ('[[heat_source]]\nbox = [0, 0, 0, 1, 1, 1]\ntemperature = -4.0\n', r"heat_source\[0\].temperature = -4.0 K"),
    ('[[heat_source]]\nbox = [0, 0, 0, 1, 1]\npower = 1.0\n', r"heat_source\[0\].box must be 6 numbers"),
])
def test_bad_heat_keys_name_file_key_and_fix(text, match):
    with pytest.raises(SceneError, match=match):
        _take(text)


def test_a_heat_collider_entry_must_name_a_collider():
    data, heat = _take('[heat]\ncollider = { glas = { temperature = 300.0, transfer = 5.0 } }\n')
    with pytest.raises(SceneError, match=r"heat.collider.glas: no collider named 'glas'"):
        heat_settings(heat, (Material(),), ())


def test_evaporation_keys_reach_the_heat_settings():
    _, heat = _take('[heat]\nconcentration_transfer = 2.0\nevaporation_band = 0.004\nlatent_heat = 8.5e5\n')
    st = heat_settings(heat, (Material(),), ())
    assert (st.concentration_transfer, st.evaporation_band, st.latent_heat) == (2.0, 0.004, 8.5e5)
    with pytest.raises(SceneError, match=r"heat.evaporation_band = -1.0 must be >= 0"):
        _take('[heat]\nevaporation_band = -1.0\n')
