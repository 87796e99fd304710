"""Heat sources placed as scene objects (issue 12): ``[[heat_source]]`` with ``obj`` (an OBJ mesh
volume) or ``usd`` + ``prim``, USD prims tagged ``marangoni:heatSource``; collider temperatures as
collider keys and USD attributes; heat keys on USD materials. Real OBJ and USD files are written,
read back through the scene loader, and the regions are checked physically with the heat stage."""
import numpy as np
import pytest
import trimesh
from conftest import lattice
from pxr import Gf, Usd, UsdGeom, UsdPhysics

from pipeline.errors import SceneError
from pipeline.scene import load_scene
from pipeline.scene_heat import COLLIDER_TRANSFER, heat_settings, mesh_region, toml_keys
from pipeline.simulate import materials
from solver import Collider, GridSpec, Model, Particles
from solver.heat.heat_stage import HeatStage

pytestmark = pytest.mark.usefixtures("one_thread")

C = np.array([0.05, 0.05, 0.05])      # centre of the heater sphere [m]
R = 0.02                              # its radius [m]

SCENE = """
[scene]
name = "heated"
frames = "1001-1002"

[domain]
lo = [0, 0, 0]
hi = [0.1, 0.1, 0.1]
dx = 0.01

[[material]]
name = "water"
heat_capacity = 4181.0
conductivity = {kappa}

[[emitter]]
box = [0.01, 0.01, 0.01, 0.09, 0.09, 0.09]
temperature = 300.0
{extra}
"""


def _sphere_obj(folder, name="heater.obj", centre=C, radius=R):
    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    m.apply_translation(centre)
    path = folder / name
    path.write_text(trimesh.exchange.obj.export_obj(m))
    return path


def _scene(folder, extra, kappa=0.6):
    path = folder / "heated.toml"
    path.write_text(SCENE.format(extra=extra, kappa=kappa))
    return load_scene(str(path))


def _blob(dx=0.01):
    """A still block of water filling 0.01..0.09 m at 8 particles per cell, 300 K."""
    x = lattice((0.01,) * 3, (0.09,) * 3, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 3)
    p.set_field("temperature", np.full(p.n, 300.0))
    return p


def _heat(scene, p, t1, steps, colliders=()):
    """Advance only the heat stage of ``scene`` over [0, t1] in ``steps`` backward-Euler steps."""
    mats = materials(scene)
    model = Model(GridSpec((0.0, 0.0, 0.0), 0.01, (11, 11, 11)), materials=mats, gravity=(0.0, 0.0, 0.0),
                  walls=None, colliders=colliders, heat=heat_settings(scene.heat, mats, colliders, scene.source))
    stage = HeatStage()
    stage.begin(model, p, 0.0, t1)
    dt = t1 / steps
    for k in range(steps):
        q, _, ctx = stage.before(model, p, dt, k * dt, None, "implicit")
        p = stage.after(model, q, ctx, None)
    return model, p


def _energy(p, cp=4181.0):
    return float((cp * p.mass * p.field("temperature")).sum())


def test_an_obj_heat_source_of_power_p_adds_p_t_to_an_insulated_blob(tmp_path):
    _sphere_obj(tmp_path)
    scene = _scene(tmp_path, '[[heat_source]]\nname = "ball"\nobj = "heater.obj"\nup_axis = "Z"\npower = 40.0\n')
    (src,) = scene.heat.meshes
    assert src.obj == str(tmp_path / "heater.obj") and len(src.sha256) == 64 and src.power == 40.0
    p = _blob()
    E0 = _energy(p)
    model, p = _heat(scene, p, 2.0, 4)
    gain = _energy(p) - E0
    (reg,) = model.heat.regions
    inside = reg.inside(p.x)
    r = np.linalg.norm(p.x - C, axis=1)
    print(f"OBJ power source: gain {gain:.9e} J, P t = {40.0 * 2.0:.9e} J; {inside.sum()} particles inside; "
          f"inside mean {p.field('temperature')[inside].mean():.4f} K, far outside "
          f"{p.field('temperature')[r > 2 * R].mean():.6f} K")
    assert abs(gain - 80.0) < 1e-10 * E0
    # the region is the sphere: every particle a voxel clear of the surface is classified by it
    vox = reg.spacing
    assert inside[r < R - vox].all() and not inside[r > R + vox].any()
    assert abs(inside.sum() - 4 / 3 * np.pi * R ** 3 / 0.005 ** 3) < 0.1 * inside.sum()
    T = p.field("temperature")
    assert T[inside].mean() > T[r > 2 * R].mean() + 1e-3


def test_a_temperature_source_heats_only_the_liquid_inside_its_mesh(tmp_path):
    """Held at T_s by H (T_s − T): each particle inside the mesh takes the backward-Euler value
    (T + a T_s) / (1 + a) exactly; the others keep 300 K."""
    _sphere_obj(tmp_path, "hot.obj")
    # a conductivity so small that nothing spreads in the step: only the source acts
    scene = _scene(tmp_path, '[[heat_source]]\nobj = "hot.obj"\nup_axis = "Z"\ntemperature = 360.0\n', kappa=1e-9)
    p = _blob()
    model, p = _heat(scene, p, 0.5, 1)
    (reg,) = model.heat.regions
    inside = reg.inside(p.x)
    T = p.field("temperature")
    print(f"temperature source: inside {T[inside].min():.4f}..{T[inside].max():.4f} K ({inside.sum()} particles), "
          f"outside max |T - 300| {np.abs(T[~inside] - 300.0).max():.3e} K")
    assert inside.sum() > 100
    a = 0.5 * 1.0e7 / (1000.0 * 4181.0)      # dt H V / (m c_p): one backward-Euler step of the exchange
    assert np.allclose(T[inside], (300.0 + a * 360.0) / (1.0 + a), rtol=0, atol=1e-9)
    assert np.abs(T[~inside] - 300.0).max() < 1e-3


def _usd_heater(path, tag_attrs, collider_attrs=None, mpu=0.01, plate=((0, 0, 0), (10, 10, 0.5))):
    """A stage in centimetres, Z up: a sphere mesh at C (the heater, tagged with ``tag_attrs``) and,
    when ``collider_attrs``, a collider cube with those attributes; an emitter block."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.Xform.Define(stage, "/World")
    m = trimesh.creation.icosphere(subdivisions=3, radius=R / mpu)
    heater = UsdGeom.Mesh.Define(stage, "/World/heater")
    heater.CreatePointsAttr([Gf.Vec3f(*v) for v in m.vertices])
    heater.CreateFaceVertexCountsAttr([3] * len(m.faces))
    heater.CreateFaceVertexIndicesAttr([int(i) for i in m.faces.ravel()])
    heater.AddTranslateOp().Set(Gf.Vec3d(*(C / mpu)))
    for name, (typ, v) in tag_attrs.items():
        heater.GetPrim().CreateAttribute("marangoni:" + name, typ).Set(v)
    if collider_attrs is not None:
        b = trimesh.creation.box(bounds=plate)
        cube = UsdGeom.Mesh.Define(stage, "/World/plate")
        cube.CreatePointsAttr([Gf.Vec3f(*v) for v in b.vertices])
        cube.CreateFaceVertexCountsAttr([3] * len(b.faces))
        cube.CreateFaceVertexIndicesAttr([int(i) for i in b.faces.ravel()])
        UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
        for name, (typ, v) in collider_attrs.items():
            cube.GetPrim().CreateAttribute("marangoni:" + name, typ).Set(v)
    stage.GetRootLayer().Save()
    return path


def test_a_usd_prim_tagged_heat_source_is_read_with_its_power_and_heats_by_it(tmp_path):
    from pxr import Sdf
    _usd_heater(tmp_path / "shot.usda", {"heatSource": (Sdf.ValueTypeNames.Bool, True),
                                         "power": (Sdf.ValueTypeNames.Float, 12.5)},
                {"temperature": (Sdf.ValueTypeNames.Float, 350.0), "heatTransfer": (Sdf.ValueTypeNames.Float, 800.0)})
    scene = _scene(tmp_path, '[[usd]]\npath = "shot.usda"\n')
    (src,) = scene.heat.meshes
    assert (src.name, src.prim, src.power, src.temperature) == ("/World/heater", "/World/heater", 12.5, None)
    assert scene.heat.colliders == (("/World/plate", 350.0, 800.0),)
    p = _blob()
    E0 = _energy(p)
    plate = Collider(sdf=np.ones((2, 2, 2)), origin=(0.0, 0.0, 0.0), spacing=1.0, name="/World/plate")
    model, p = _heat(scene, p, 1.0, 2, colliders=(plate,))
    assert model.heat.collider_temperature == (350.0,) and model.heat.collider_transfer == (800.0,)
    (reg,) = model.heat.regions
    r = np.linalg.norm(p.x - C, axis=1)
    inside = reg.inside(p.x)
    print(f"USD power source: gain {_energy(p) - E0:.9e} J (P t = 12.5 J), {inside.sum()} particles inside")
    assert abs(_energy(p) - E0 - 12.5) < 1e-10 * E0
    assert inside[r < R - reg.spacing].all() and not inside[r > R + reg.spacing].any()
    # the same prim named by a scene entry, held at a temperature instead (the entry wins)
    scene = _scene(tmp_path, '[[usd]]\npath = "shot.usda"\n[[heat_source]]\nname = "hot"\nusd = "shot.usda"\n'
                             'prim = "/World/heater"\ntemperature = 330.0\n')
    (src,) = scene.heat.meshes
    assert (src.name, src.temperature, src.power) == ("hot", 330.0, None)


def test_mesh_heat_sources_survive_the_farm_s_toml_round_trip(tmp_path):
    from pipeline.scene_heat import take_heat_keys
    _sphere_obj(tmp_path)
    scene = _scene(tmp_path, '[[heat_source]]\nname = "ball"\nobj = "heater.obj"\npower = 40.0\ntransfer = 2e6\n')
    data = toml_keys(scene.heat, {"material": [{"name": "water"}]})
    assert data["heat_source"][0]["obj"] == str(tmp_path / "heater.obj")
    _, again = take_heat_keys(data, "again.toml")
    (a,), (b,) = again.meshes, scene.heat.meshes
    assert (a.name, a.obj, a.power, a.transfer) == (b.name, b.obj, b.power, b.transfer)


def test_collider_temperature_and_heat_transfer_as_collider_keys(tmp_path):
    scene = _scene(tmp_path, '[[collider]]\nname = "glass"\nbox = [0, 0, 0, 0.1, 0.1, 0.005]\ntemperature = 330.0\n'
                             'heat_transfer = 500.0\n[[collider]]\nname = "lid"\nbox = [0, 0, 0.095, 0.1, 0.1, 0.1]\n'
                             'friction = 0.3\ntemperature = 280.0\n')
    assert scene.collider[0].temperature is None       # taken by the heat keys, not an emitter field
    assert scene.heat.colliders == (("glass", 330.0, 500.0), ("lid", 280.0, COLLIDER_TRANSFER))
    sdf = np.ones((2, 2, 2))
    cols = (Collider(sdf=sdf, origin=(0.0, 0.0, 0.0), spacing=1.0, name="lid"),
            Collider(sdf=sdf, origin=(0.0, 0.0, 0.0), spacing=1.0, name="glass"))
    st = heat_settings(scene.heat, materials(scene), cols, scene.source)
    assert st.collider_temperature == (280.0, 330.0) and st.collider_transfer == (COLLIDER_TRANSFER, 500.0)
    # two static colliders merged by the simulation (same boundary and friction) must agree
    merged = (Collider(sdf=sdf, origin=(0.0, 0.0, 0.0), spacing=1.0, name="glass + lid"),)
    with pytest.raises(SceneError, match=r"merges them into one, but their temperature or heat_transfer differ"):
        heat_settings(scene.heat, materials(scene), merged, scene.source)


def test_a_hot_collider_heats_the_liquid_touching_it(tmp_path):
    """A plate collider at 350 K (its key in the scene file; the solver's collider a plane SDF of the
    same name) under the blob: the liquid near it warms, the liquid far above does not."""
    from conftest import flat_collider
    scene = _scene(tmp_path, '[[collider]]\nname = "plate"\nbox = [0, 0, 0, 0.1, 0.1, 0.008]\ntemperature = 350.0\n')
    grid = GridSpec((0.0, 0.0, 0.0), 0.01, (11, 11, 11))
    plate = flat_collider(grid, 0.008, 0.005, name="plate")
    p = _blob()      # its lowest particles sit 4.5 mm above the plate: within dx/2, they touch it
    _, p = _heat(scene, p, 1.0, 2, colliders=(plate,))
    T, z = p.field("temperature"), p.x[:, 2]
    print(f"hot plate: T near it {T[z < 0.015].mean():.3f} K, far above {T[z > 0.05].mean():.6f} K")
    assert T[z < 0.015].mean() > 300.5 and abs(T[z > 0.05].mean() - 300.0) < 1e-3


def test_usd_material_heat_attributes(tmp_path):
    from pxr import Sdf
    stage = Usd.Stage.CreateNew(str(tmp_path / "mats.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    prim = stage.DefinePrim("/Materials/oil")
    for name, v in (("density", 900.0), ("heatCapacity", 2000.0), ("conductivity", 0.15),
                    ("temperatureCoefficient", 1e-4), ("referenceTemperature", 293.15)):
        prim.CreateAttribute("marangoni:" + name, Sdf.ValueTypeNames.Float).Set(v)
    b = trimesh.creation.box(bounds=[[0.02, 0.02, 0.02], [0.06, 0.06, 0.06]])
    em = UsdGeom.Mesh.Define(stage, "/World/drop")
    em.CreatePointsAttr([Gf.Vec3f(*v) for v in b.vertices])
    em.CreateFaceVertexCountsAttr([3] * len(b.faces))
    em.CreateFaceVertexIndicesAttr([int(i) for i in b.faces.ravel()])
    em.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    em.GetPrim().CreateAttribute("marangoni:material", Sdf.ValueTypeNames.Token).Set("oil")
    stage.GetRootLayer().Save()
    scene = load_scene(str(tmp_path / "mats.usda"))
    (oil,) = [m for m in materials(scene) if m.name == "oil"]
    assert (oil.heat_capacity, oil.conductivity) == pytest.approx((2000.0, 0.15))
    assert oil.surface_tension_law.temperature_coefficient == pytest.approx(1e-4)
    prim.GetAttribute("marangoni:conductivity").Set(-1.0)
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match=r"mats.usda: prim '/Materials/oil': marangoni:conductivity = -1 must be > 0"):
        load_scene(str(tmp_path / "mats.usda"))


@pytest.mark.parametrize("extra, match", [
    ('[[heat_source]]\nobj = "nothere.obj"\npower = 1.0\n', r"heated.toml: heat_source\[0\].obj: file not found"),
    ('[[heat_source]]\nobj = "heater.obj"\nbox = [0, 0, 0, 1, 1, 1]\npower = 1.0\n',
     r"heat_source\[0\] needs exactly one of box .* got \['box', 'obj'\]"),
    ('[[heat_source]]\nobj = "heater.obj"\n', r"heat_source\[0\] needs exactly one of power \[W\] and temperature"),
    ('[[heat_source]]\nusd = "x.usda"\nprim = "World"\npower = 1.0\n', r"heat_source\[0\].prim must be an absolute"),
    ('[[heat_source]]\nobj = "heater.obj"\npower = 1.0\ntransfer = 0\n', r"heat_source\[0\].transfer = 0.0 must be > 0"),
    ('[[collider]]\nbox = [0, 0, 0, 1, 1, 0.1]\ntemperature = -5.0\n', r"collider\[0\].temperature = -5.0 K is below"),
    ('[[collider]]\nbox = [0, 0, 0, 1, 1, 0.1]\nheat_transfer = 5.0\n',
     r"collider\[0\].heat_transfer needs collider\[0\].temperature"),
    ('[[collider]]\nbox = [0, 0, 0, 1, 1, 0.1]\ntemperature = 300.0\nheat_transfer = -1.0\n',
     r"collider\[0\].heat_transfer = -1.0 must be >= 0"),
])
def test_bad_heat_source_and_collider_keys_name_file_key_and_fix(tmp_path, extra, match):
    _sphere_obj(tmp_path)
    with pytest.raises(SceneError, match=match):
        _scene(tmp_path, extra)


def test_bad_usd_heat_tags_name_stage_prim_and_attribute(tmp_path):
    from pxr import Sdf
    _usd_heater(tmp_path / "ok.usda", {})
    with pytest.raises(SceneError, match=r"heated.toml: heat_source\[0\].prim: prim '/World/heatr' is not on the stage"):
        _scene(tmp_path, '[[heat_source]]\nusd = "ok.usda"\nprim = "/World/heatr"\npower = 1.0\n')
    _usd_heater(tmp_path / "a.usda", {"heatSource": (Sdf.ValueTypeNames.Bool, True)})
    with pytest.raises(SceneError, match=r"a.usda: prim '/World/heater': a heat source .* needs exactly one of"):
        _scene(tmp_path, '[[usd]]\npath = "a.usda"\n')
    _usd_heater(tmp_path / "b.usda", {"heatSource": (Sdf.ValueTypeNames.Bool, True),
                                      "temperature": (Sdf.ValueTypeNames.Float, -2.0)})
    with pytest.raises(SceneError, match=r"b.usda: prim '/World/heater': marangoni:temperature must be a finite "
                                         r"number > 0 K, got -2"):
        _scene(tmp_path, '[[usd]]\npath = "b.usda"\n')
    _usd_heater(tmp_path / "c.usda", {}, {"heatTransfer": (Sdf.ValueTypeNames.Float, 5.0)})
    with pytest.raises(SceneError, match=r"c.usda: prim '/World/plate': marangoni:heatTransfer on a collider needs"):
        _scene(tmp_path, '[[usd]]\npath = "c.usda"\n')


def _open_sphere_obj(folder):
    m = trimesh.creation.icosphere(subdivisions=2, radius=R)
    m.apply_translation(C)
    m.update_faces(np.arange(len(m.faces)) > 40)    # a hole
    (folder / "open.obj").write_text(trimesh.exchange.obj.export_obj(m))


def test_an_open_mesh_is_refused_as_a_heat_source_when_the_scene_loads(tmp_path):
    """Not at the first frame: loading the scene fails, naming the file, the key and the fix."""
    from pipeline.errors import AssetError
    _open_sphere_obj(tmp_path)
    with pytest.raises(AssetError, match=r"heated.toml: heat_source\[0\].obj: heat source 'heat_source\[0\]': the mesh "
                                         r".*open.obj.* is not closed .*close the mesh \(fill its holes\)"):
        _scene(tmp_path, '[[heat_source]]\nobj = "open.obj"\npower = 1.0\n')


def test_an_open_heat_source_mesh_stops_the_bake_cli_before_it_simulates(tmp_path, capsys):
    """``marangoni bake``: exit status 2 with the message and no traceback; nothing is simulated."""
    from pipeline import cli
    _open_sphere_obj(tmp_path)
    (tmp_path / "heated.toml").write_text(SCENE.format(extra='[[heat_source]]\nobj = "open.obj"\npower = 1.0\n',
                                                       kappa=0.6))
    cache = tmp_path / "cache"
    assert cli.main(["bake", str(tmp_path / "heated.toml"), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err
    assert "heat_source[0].obj: heat source 'heat_source[0]'" in err and "is not closed" in err
    assert "Traceback" not in err
    assert not list(cache.glob("simulate/*/state.*.npz"))


BAKED = """
[scene]
name = "hot"
frames = "1001-1003"
integrator = "explicit"

[domain]
lo = [0, 0, 0]
hi = [0.2, 0.2, 0.2]
dx = 0.02

[[material]]
name = "water"
heat_capacity = 4181.0
conductivity = 0.6

[[emitter]]
box = [0.04, 0.04, 0.02, 0.16, 0.16, 0.1]
temperature = 300.0

[[heat_source]]
name = "ball"
obj = "heater.obj"
up_axis = "Z"
power = 500.0

[surface]
enabled = false
"""


def test_a_bake_with_an_obj_heat_source_gains_p_t_in_its_checkpoints(tmp_path):
    """``marangoni bake`` end to end: the simulate stage builds the OBJ region (once) and every
    checkpoint's Σ c_p m T has grown by P t since the first frame, to round-off (insulated water,
    moving under gravity through the heater's volume)."""
    import glob

    from pipeline import cli
    _sphere_obj(tmp_path, centre=np.array([0.1, 0.1, 0.06]), radius=0.04)
    (tmp_path / "hot.toml").write_text(BAKED)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", str(tmp_path / "hot.toml"), "--cache", cache, "--threads", "1", "-q"]) == 0
    E, t = [], []
    for f in sorted(glob.glob(f"{cache}/simulate/*/state.*.npz")):
        with np.load(f) as z:
            E.append(float((4181.0 * z["mass"] * z["temperature"]).sum()))
            t.append(float(z["time"]))
    gain, expect = np.array(E) - E[0], 500.0 * np.array(t)
    print(f"bake with an OBJ heater: gains {gain} J, P t {expect} J")
    assert len(E) == 3 and np.abs(gain - expect).max() < 1e-12 * E[0]


PLATE = """
[scene]
name = "plate"
frames = "1001-1004"
integrator = "explicit"

[domain]
lo = [0, 0, 0]
hi = [0.12, 0.12, 0.12]
dx = 0.01

[[material]]
name = "water"
heat_capacity = 4181.0
conductivity = 0.6

[[emitter]]
box = [0.03, 0.03, 0.035, 0.09, 0.09, 0.06]
temperature = 300.0

[[usd]]
path = "plate.usda"
prims = ["/World/plate"]

[[collider]]
name = "post"
box = [0.095, 0.095, 0.02, 0.1, 0.1, 0.06]
temperature = 360.0
heat_transfer = 2000.0

[surface]
enabled = false
"""


def test_a_bake_with_a_hot_usd_collider_warms_the_liquid_on_it(tmp_path):
    """``marangoni bake`` end to end with a collider prim carrying ``marangoni:temperature`` (and a
    scene-file collider with the same heat keys and boundary, which the simulation merges with it):
    the prim's temperature reaches the heat stage by its name, the liquid on the plate warms and none
    cools."""
    import glob

    from pxr import Sdf

    from pipeline import cli
    _usd_heater(tmp_path / "plate.usda", {}, {"temperature": (Sdf.ValueTypeNames.Float, 360.0),
                                               "heatTransfer": (Sdf.ValueTypeNames.Float, 2000.0)},
                plate=((2, 2, 2), (10, 10, 3)))
    (tmp_path / "plate.toml").write_text(PLATE)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", str(tmp_path / "plate.toml"), "--cache", cache, "--threads", "1", "-q"]) == 0
    states = []
    for f in sorted(glob.glob(f"{cache}/simulate/*/state.*.npz")):
        with np.load(f) as z:
            states.append((z["x"].copy(), z["temperature"].copy()))
    (_, T0), (x1, T1) = states[0], states[-1]
    low = x1[:, 2] < 0.04
    print(f"hot USD plate: T near it {T1[low].mean():.3f} K (max {T1.max():.3f}), above {T1[~low].mean():.4f} K")
    assert np.all(T0 == 300.0) and T1.min() > 300.0 - 1e-4     # (the scheme undershoots by 2e-6 K)
    assert T1[low].mean() > 300.2 and T1[low].mean() > T1[~low].mean()


def test_colliders_with_different_heat_keys_are_simulated_apart(tmp_path):
    """Two static slip colliders with the same boundary, friction and contact angle: the ColliderSet
    merges them into one (SDF = pointwise min) unless their heat keys differ (``heat_key``,
    :func:`pipeline.scene_heat.collider_heat_key`), then each keeps its own SDF and name."""
    import json
    from pipeline import vdb as vdbio
    from pipeline.geometry import MeshDesc, SceneDesc
    from pipeline.scene_heat import HeatScene, collider_heat_key
    from pipeline.simulate import ColliderSet

    n, h = 20, 0.05
    X = np.indices((n, n, n)).transpose(1, 2, 3, 0) * h
    entries = []
    for name, cx in (("/World/a", 0.3), ("/World/b", 0.7)):
        phi = np.linalg.norm(X - [cx, 0.5, 0.5], axis=-1) - 0.15
        fname = name.strip("/").replace("/", "_") + ".vdb"
        vdbio.write(str(tmp_path / fname), [vdbio.level_set_from_dense(phi, (0.0, 0.0, 0.0), h)], {"frame": 1001})
        entries.append({"name": name, "files": [fname], "offsets": [], "origin": [0.0, 0.0, 0.0], "voxel": h,
                        "shape": [n, n, n], "boundary": "slip", "friction": 0.0, "contact_angle": 90.0})
    (tmp_path / "colliders.json").write_text(json.dumps({"colliders": entries}))
    desc = SceneDesc(meshes=[MeshDesc(e["name"], "t.usda", "collider", np.eye(3), np.array([[0, 1, 2]]),
                                      np.array([1001]), np.eye(4)[None]) for e in entries],
                     lo=(0, 0, 0), hi=(1, 1, 1), dx=h)
    merged = ColliderSet(str(tmp_path), desc, 24.0, 1001).at(1001)
    assert [c.name for c in merged] == ["/World/a + /World/b"]
    hot = HeatScene(colliders=(("/World/a", 350.0, 1e4), ("/World/b", 290.0, 1e4)))
    apart = ColliderSet(str(tmp_path), desc, 24.0, 1001, heat_key=collider_heat_key(hot)).at(1001)
    assert sorted(c.name for c in apart) == ["/World/a", "/World/b"]
    same = HeatScene(colliders=(("/World/a", 350.0, 1e4), ("/World/b", 350.0, 1e4)))
    assert len(ColliderSet(str(tmp_path), desc, 24.0, 1001, heat_key=collider_heat_key(same)).at(1001)) == 1
