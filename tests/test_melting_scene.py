"""Scene keys of melting (pipeline/scene_phase.py): parsing, the solver rows, errors and warnings, and a
tiny bake whose outputs carry the melt fraction (USD primvars ``melt`` and ``phase``, VDB grid ``melt``)."""
import logging
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli, simulate, vdb
from pipeline.errors import SceneError
from pipeline.scene import parse_scene

SCENE = """
[scene]
name = "candle"
frames = "1001-1003"
integrator = "implicit"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.4]
dx = 0.04

[solver]
dt_max = 0.02

[[material]]
name = "wax"
kind = "solid"
density = 900.0
bulk = 1.0e5
mu = 1.0e5
viscosity = 0.5
surface_tension = 0.03
heat_capacity = 2000.0
conductivity = 0.2
melting_point = 330.0
latent_heat = 2.0e4

[[material]]
name = "water"

[[emitter]]
name = "cold"
box = [0.06, 0.06, 0.06, 0.18, 0.18, 0.18]
material = "wax"
temperature = 300.0

[[emitter]]
name = "hot"
box = [0.22, 0.22, 0.06, 0.34, 0.34, 0.18]
material = "wax"
temperature = 350.0
"""


def _parse(text, file="candle.toml"):
    return parse_scene(tomllib.loads(text), file=file, base_dir=".")


def test_melting_keys_become_two_solver_rows_and_the_phase_settings():
    scene = _parse(SCENE)
    assert [m.name for m in scene.material] == ["wax", "water"]
    assert scene.material[0].kind == "liquid"                 # the schema sees the liquid phase
    assert scene.phase.materials == (("wax", 330.0, 2.0e4, "solid"),)
    mats = simulate.materials(scene)
    assert [(m.name, m.kind) for m in mats] == [("wax", "solid"), ("water", "liquid"), ("wax", "liquid")]
    s, l = mats[0], mats[2]
    assert (s.mu, s.bulk, s.viscosity, s.surface_tension) == (1.0e5, 1.0e5, 0.0, 0.0)
    assert (l.viscosity, l.surface_tension, l.heat_capacity, l.conductivity) == (0.5, 0.03, 2000.0, 0.2)
    from pipeline.scene_phase import phase_settings
    ph = phase_settings(scene.phase, scene.material)
    (c,) = ph.changes
    assert (c.solid, c.liquid, c.melting_point, c.latent_heat, c.name) == (0, 2, 330.0, 2.0e4, "wax")
    liquid = _parse(SCENE.replace('kind = "solid"\n', ""))
    assert [m.kind for m in simulate.materials(liquid)] == ["liquid", "liquid", "solid"]
    assert phase_settings(liquid.phase, liquid.material).changes[0].liquid == 0


@pytest.mark.parametrize("old, new, match", [
    ("latent_heat = 2.0e4\n", "", r"candle.toml: material\[0\].melting_point needs material\[0\].latent_heat"),
    ("melting_point = 330.0\n", "", r"material\[0\].latent_heat needs material\[0\].melting_point"),
    ("latent_heat = 2.0e4", "latent_heat = -5.0", r"material\[0\].latent_heat = -5.0 must be > 0 \[J/kg\]"),
    ("melting_point = 330.0", "melting_point = 0.0", r"material\[0\].melting_point = 0.0 must be > 0 \[K\]"),
    ("mu = 1.0e5\n", "", r"material\[0\].mu: a melting material needs the shear modulus"),
    ("heat_capacity = 2000.0\nconductivity = 0.2\n", "",
     r"material\[0\].latent_heat needs material\[0\].heat_capacity"),
    ('kind = "solid"', 'kind = "glass"', r"material\[0\].kind must be 'liquid' or 'solid'"),
    ("temperature = 350.0\n", "", r"emitter\[1\] \('hot'\) emits the melting material 'wax' but sets no temperature"),
])
def test_bad_melting_keys_name_file_key_and_fix(old, new, match):
    assert old in SCENE
    with pytest.raises(SceneError, match=match):
        _parse(SCENE.replace(old, new, 1))


def test_a_melting_point_above_every_temperature_warns_that_nothing_will_melt(caplog):
    text = SCENE.replace("temperature = 350.0", "temperature = 310.0").replace("melting_point = 330.0",
                                                                                 "melting_point = 400.0")
    with caplog.at_level(logging.WARNING, logger="pipeline.scene_phase"):
        _parse(text)
    assert any("material[0].melting_point = 400 K is above every temperature" in r.getMessage()
               and "nothing will melt" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pipeline.scene_phase"):
        _parse(SCENE)
    assert not caplog.records


def test_a_scene_without_melting_keys_keeps_its_materials():
    text = SCENE.replace("melting_point = 330.0\n", "").replace("latent_heat = 2.0e4\n", "").replace(
        'kind = "solid"\n', "")
    scene = _parse(text)
    assert scene.phase.empty and len(simulate.materials(scene)) == 2


def test_tiny_melting_bake_exports_the_melt_fraction(tmp_path):
    """Two wax blocks, one below and one above T_m + L/c_p: the hot one is liquid from the first step,
    the cold one stays solid; the points carry ``melt`` and ``phase`` primvars and the surface VDB a
    ``melt`` FloatGrid."""
    from pxr import Usd, UsdGeom
    from pipeline import usd_export

    path = tmp_path / "candle.toml"
    path.write_text(SCENE)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", str(path), "--cache", cache, "-q"]) == 0
    pts = [os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n == "points.1003.usdc"]
    vdbs = [os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n == "surface.1003.vdb"]
    assert len(pts) == 1 and len(vdbs) == 1
    stage = Usd.Stage.Open(pts[0])
    api = UsdGeom.PrimvarsAPI(UsdGeom.Points(stage.GetPrimAtPath(usd_export.POINTS)))
    melt = np.asarray(api.GetPrimvar("melt").Get(1003))
    phase = np.asarray(api.GetPrimvar("phase").Get(1003))
    mat = np.asarray(api.GetPrimvar("material").Get(1003))
    x = np.asarray(UsdGeom.Points(stage.GetPrimAtPath(usd_export.POINTS)).GetPointsAttr().Get(1003))
    hot = x[:, 0] > 0.2
    print(f"{len(x)} points; hot block melt {melt[hot].min()}..{melt[hot].max()}, cold {melt[~hot].max()}")
    assert (melt[hot] == 1.0).all() and (phase[hot] == 0).all() and (mat[hot] == 2).all()
    assert (melt[~hot] == 0.0).all() and (phase[~hot] == 1).all() and (mat[~hot] == 0).all()
    grids, _ = vdb.read(vdbs[0])
    assert "melt" in grids and isinstance(grids["melt"], vdb.vdb.FloatGrid)
    # the emitted frame has the fields already (the phase stage's initial values), so every frame of the
    # cache can be previewed by melt fraction
    first = [os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n == "surface.1001.vdb"]
    g0, _ = vdb.read(first[0])
    stage0 = Usd.Stage.Open(pts[0].replace("points.1003", "points.1001"))
    f0 = np.asarray(UsdGeom.PrimvarsAPI(UsdGeom.Points(stage0.GetPrimAtPath(usd_export.POINTS))).GetPrimvar(
        "melt").Get(1001))
    assert "melt" in g0 and f0.size == len(x) and (f0 == 0.0).all()   # both emitted solid
    out = str(tmp_path / "preview")
    assert cli.main(["preview", cache, "--color", "melt", "--size", "160x120", "--out", out, "-q"]) == 0
    assert len([n for n in os.listdir(out) if n.endswith(".png")]) >= 3
    ckpt = [os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns
            if n.startswith("state.") and n.endswith(".npz")]
    before = {c: Path(c).read_bytes() for c in ckpt}
    assert cli.main(["bake", str(path), "--cache", cache, "--frames", "1002-1003", "--resim", "-q"]) == 0
    assert {c: Path(c).read_bytes() for c in ckpt} == before     # re-simulated frames: the same bits
    with np.load(max(ckpt)) as z:
        assert {"melt", "phase", "temperature", "F"} <= set(z.files)
    # bad input afterwards: exit 2 naming file and key, nothing cached is lost
    files = {os.path.join(d, n): os.path.getmtime(os.path.join(d, n)) for d, _, ns in os.walk(cache) for n in ns}
    path.write_text(SCENE.replace("latent_heat = 2.0e4", "latent_heat = -2.0e4"))
    assert cli.main(["bake", str(path), "--cache", cache, "-q"]) == 2
    assert {os.path.join(d, n): os.path.getmtime(os.path.join(d, n)) for d, _, ns in os.walk(cache) for n in ns
            if not n.startswith("crash")} == files


def test_a_farm_variant_keeps_the_melting_keys():
    """pipeline.farm writes a variant's scene file from the Scene: the melting keys come back."""
    from pipeline import farm

    scene = _parse(SCENE)
    back = parse_scene(tomllib.loads(farm.toml_text(farm.scene_data(scene))), file="candle.toml")
    assert back.phase == scene.phase and simulate.materials(back) == simulate.materials(scene)


@pytest.mark.slow
def test_the_candle_scene_melts_under_its_flame(tmp_path):
    """assets/scenes/candle.toml, its first 4 frames: the wax at the flame melts (liquid rows, f = 1,
    hotter than T_m), the foot of the candle stays solid at its start temperature."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", os.path.join(repo, "assets", "scenes", "candle.toml"), "--cache", cache,
                     "--frames", "1001-1004", "-q"]) == 0
    ckpt = sorted(os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n == "state.1004.npz")
    with np.load(ckpt[0]) as z:
        mat, f, T, x = z["material"], z["melt"], z["temperature"], z["x"]
    liquid = mat == 1
    print(f"frame 1004: {int(liquid.sum())} of {mat.size} particles liquid, T max {T.max():.1f} K")
    assert liquid.sum() > 20 and (f[liquid] >= 0.5).all() and (T[liquid] >= 330.0).all()
    foot = x[:, 2] < 0.03
    assert (mat[foot] == 0).all() and np.abs(T[foot] - 300.0).max() < 5.0


@pytest.mark.slow
def test_the_letter_candles_melt_at_their_flames_and_keep_their_feet(tmp_path):
    """assets/scenes/candle_letters.toml, its first 12 frames: each letter (H, O, T, told apart by x)
    melts under its flame (liquid rows, f ≥ ½, T ≥ T_m; the H last, its two thin posts taking the heat
    down), while the wax that started in its bottom row stays solid near its start temperature (drips
    land beside and on it); the total mass is kept."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", os.path.join(repo, "assets", "scenes", "candle_letters.toml"), "--cache", cache,
                     "--frames", "1001-1012", "-q"]) == 0
    ck = {n: os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n.startswith("state.")}
    with np.load(ck["state.1001.npz"]) as z:
        m0, ids0, x0s = z["mass"].sum(), z["ids"], z["x"]
    with np.load(ck["state.1012.npz"]) as z:
        mat, f, T, x, m, ids = z["material"], z["melt"], z["temperature"], z["x"], z["mass"], z["ids"]
    assert abs(m.sum() - m0) <= 1e-12 * m0
    liquid = mat == 1
    foot = np.isin(ids, ids0[x0s[:, 2] < 0.012])          # the bottom pixel row at emission
    for name, xc in (("H", -0.036), ("O", 0.0), ("T", 0.036)):
        mine = np.abs(x[:, 0] - xc) < 0.018
        print(f"frame 1012, letter {name}: {int((liquid & mine).sum())} of {int(mine.sum())} particles liquid, "
              f"bottom row T {T[foot & mine].min():.1f}..{T[foot & mine].max():.1f} K")
        assert (liquid & mine).sum() > 20 and (f[liquid & mine] >= 0.5).all() and (T[liquid & mine] >= 330.0).all()
        assert (foot & mine).sum() > 100 and (mat[foot & mine] == 0).all()
        assert np.abs(T[foot & mine] - 300.0).max() < 5.0
