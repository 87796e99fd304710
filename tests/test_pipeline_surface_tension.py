"""Surface tension from the scene file: ``[[material]] surface_tension`` routes the simulate stage
through :func:`solver.integrators.driver.advance` with the scene's integrator.

A cube of liquid in zero gravity (no walls) rounds toward a ball; the same scene without surface
tension keeps its corners. Re-simulating frames from a checkpoint reproduces the uninterrupted bake
bit for bit; bad values are named.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from pipeline import cli
from pipeline.cache import sha256_file
from pipeline.errors import SceneError
from pipeline.scene import load_scene
from pipeline.simulate import checkpoint_name, particles_from
from pipeline.stages import BakeOptions, bake

DROP = """
[scene]
name = "drop"
frames = "1001-1003"
fps = 6.0
integrator = "{integrator}"

[domain]
lo = [0, 0, 0]
hi = [0.5, 0.5, 0.5]
dx = 0.03125
gravity = [0, 0, 0]
walls = "none"

[solver]
dt_max = 0.0417

[[material]]
name = "mercury_like"
density = 1000.0
bulk = 1.0e4
viscosity = 0.5
surface_tension = {k}

[[emitter]]
name = "cube"
box = [0.156, 0.156, 0.156, 0.344, 0.344, 0.344]

[emit]
particles_per_cell = 8
jitter = 0.0

[surface]
enabled = false
"""


def drop_scene(folder, k=5.0, integrator="implicit"):
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "drop.toml")
    with open(path, "w") as f:
        f.write(DROP.format(k=k, integrator=integrator))
    return path


def final_state(cache, frame=1003):
    """The simulate stage's checkpoint of ``frame`` (Particles)."""
    import json
    doc = json.load(open(os.path.join(cache, "bake.json")))
    path = os.path.join(cache, "simulate", doc["keys"]["simulate"][:12], checkpoint_name(frame))
    with np.load(path) as a:
        return particles_from(dict(a))[0]


def corner_excess(p):
    """max |x − c| / mean |x − c| over the particles (c the centre of mass): ≈ 1.8 for a filled cube
    (corners at √3 a, mean distance ≈ 0.96 a), 4/3 for a filled ball."""
    c = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    r = np.linalg.norm(p.x - c, axis=1)
    return float(r.max() / r.mean())


@pytest.fixture(scope="module")
def baked_drop(tmp_path_factory):
    d = tmp_path_factory.mktemp("drop")
    scene = drop_scene(str(d))
    cache = str(d / "cache")
    bake(load_scene(scene), BakeOptions(cache=cache, threads=1))
    return scene, cache


def test_surface_tension_rounds_the_cube_and_conserves_momentum(baked_drop, tmp_path):
    scene, cache = baked_drop
    p = final_state(cache)
    plain = drop_scene(str(tmp_path / "plain"), k=0.0)
    bake(load_scene(plain), BakeOptions(cache=str(tmp_path / "plain" / "cache"), threads=1))
    q = final_state(str(tmp_path / "plain" / "cache"))
    assert p.n == q.n and np.isfinite(p.x).all()
    # the surface pulled the corners in (measured 1.658 → 1.372 → 1.327 over the frames; a ball is
    # 4/3); without surface tension the block stays a block (1.658)
    assert corner_excess(p) < 1.40 < 1.60 < corner_excess(q), (corner_excess(p), corner_excess(q))
    assert np.abs(q.v).max() < 1e-9
    # zero gravity, no walls: the surface force is internal, so the momentum stays zero
    P = (p.mass[:, None] * p.v).sum(0)
    assert np.abs(P).max() < 1e-9 * p.mass.sum()


def test_resim_of_a_surface_tension_scene_is_bit_identical(baked_drop, tmp_path):
    import shutil
    scene, cache = baked_drop
    ref = {}
    for root, _, names in os.walk(os.path.join(cache, "simulate")):
        for n in names:
            if n.endswith(".npz"):
                ref[n] = sha256_file(os.path.join(root, n))
    copy = str(tmp_path / "cache")
    shutil.copytree(cache, copy)
    assert cli.main(["bake", scene, "--cache", copy, "--frames", "1002-1003", "--resim", "-q", "--threads", "1"]) == 0
    got = {}
    for root, _, names in os.walk(os.path.join(copy, "simulate")):
        for n in names:
            if n.endswith(".npz"):
                got[n] = sha256_file(os.path.join(root, n))
    assert got == ref and len(ref) >= 3


def test_explicit_surface_tension_scene_bakes(tmp_path):
    scene = drop_scene(str(tmp_path), integrator="explicit")
    bake(load_scene(scene), BakeOptions(cache=str(tmp_path / "cache"), threads=1))
    p = final_state(str(tmp_path / "cache"))
    # measured 1.658 → 1.417 → 1.302 (symplectic Euler at half the capillary limit overshoots a little)
    assert np.isfinite(p.v).all() and corner_excess(p) < 1.40


@pytest.mark.parametrize("k,msg", [(-1.0, r"surface_tension must be >= 0 N/m, got -1.0"),
                                   ("nan", r"surface_tension must be >= 0")])
def test_bad_surface_tension_is_named(tmp_path, k, msg):
    path = drop_scene(str(tmp_path), k=k)
    with pytest.raises(SceneError, match=msg):
        load_scene(path)


TWO = """
[scene]
name = "two"
frames = "1001-1003"
fps = 6.0
integrator = "implicit"

[domain]
lo = [0, 0, 0]
hi = [0.75, 0.5, 0.5]
dx = 0.03125
gravity = [0, 0, 0]
walls = "none"

[solver]
dt_max = 0.0417

[[material]]
name = "strong"
density = 1000.0
bulk = 1.0e4
viscosity = 0.5
surface_tension = 5.0

[[material]]
name = "weak"
density = 1000.0
bulk = 1.0e4
viscosity = 0.5
surface_tension = 0.2

[[emitter]]
name = "a"
material = "strong"
box = [0.156, 0.156, 0.156, 0.344, 0.344, 0.344]

[[emitter]]
name = "b"
material = "weak"
box = [0.438, 0.156, 0.156, 0.625, 0.344, 0.344]

[emit]
particles_per_cell = 8
jitter = 0.0

[surface]
enabled = false
"""


def test_two_liquids_with_different_surface_tensions_in_one_bake(tmp_path):
    """Two cubes, k = 5 and 0.2 N/m, side by side in zero gravity: each surface particle takes its
    parent's material's k, so the strong one rounds (corner excess 1.658 → below 1.40, as the one-liquid
    drop) while the weak one barely moves; the total momentum stays zero."""
    path = tmp_path / "two.toml"
    path.write_text(TWO)
    cache = str(tmp_path / "cache")
    bake(load_scene(str(path)), BakeOptions(cache=cache, threads=1))
    p = final_state(cache)
    strong, weak = p.material == 0, p.material == 1
    from solver.state import Particles

    def part(mask):
        return Particles(**{k: getattr(p, k)[mask] for k in Particles.ARRAYS if getattr(p, k) is not None})

    e_strong, e_weak = corner_excess(part(strong)), corner_excess(part(weak))
    assert e_strong < 1.40 and e_weak > 1.55, (e_strong, e_weak)
    P = (p.mass[:, None] * p.v).sum(0)
    assert np.abs(P).max() < 1e-9 * p.mass.sum()


MARANGONI = DROP.replace("surface_tension = {k}", "surface_tension = {k}\nsurface_tension_gradient = [{g}, 0.0, 0.0]")


def test_scene_file_marangoni_drop_keeps_its_centroid_and_flows_toward_higher_k(tmp_path):
    """k = 2 + 8 x N/m (x [m]; 2.0 to 5.0 N/m across the cube, centre at x = 0.25 m): the surface
    energy's gradient carries the surface toward +x (higher k) while the net force is zero, so the
    centre of mass stays put and the momentum stays zero to round-off (the solver's 2D test, from a
    scene file and a bake)."""
    os.makedirs(tmp_path, exist_ok=True)
    path = tmp_path / "mar.toml"
    path.write_text(MARANGONI.format(k=2.0, g=8.0, integrator="implicit"))
    cache = str(tmp_path / "cache")
    bake(load_scene(str(path)), BakeOptions(cache=cache, threads=1))
    p0, p = final_state(cache, 1001), final_state(cache, 1003)
    com0 = (p0.mass[:, None] * p0.x).sum(0) / p0.mass.sum()
    com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    dx = 0.03125
    assert np.abs(com - com0).max() < 1e-9 * dx
    assert np.abs((p.mass[:, None] * p.v).sum(0)).max() < 1e-9 * p.mass.sum()
    rel = p.x - com
    r = np.linalg.norm(rel[:, 1:], axis=1)              # distance from the x axis
    outer, inner = r > 0.7 * r.max(), r < 0.35 * r.max()
    vmax = np.abs(p.v).max()
    # the skin (away from the axis) moves toward +x, the core returns toward −x
    assert p.v[outer, 0].mean() > 0.05 * vmax and p.v[inner, 0].mean() < -0.02 * vmax, (
        p.v[outer, 0].mean(), p.v[inner, 0].mean(), vmax)


@pytest.mark.parametrize("extra,msg", [
    ("surface_tension_gradient = [0.0, 1.0]", r"surface_tension_gradient: expected 3 numbers"),
    ("surface_tension_gradient = [-40.0, 0.0, 0.0]", r"falls to -15 N/m inside the domain"),
    ("surface_tension_rate = nan", r"surface_tension_rate must be finite"),
])
def test_bad_surface_tension_laws_are_named(tmp_path, extra, msg):
    path = tmp_path / "bad.toml"
    path.write_text(DROP.format(k=5.0, integrator="implicit").replace("surface_tension = 5.0",
                                                                      "surface_tension = 5.0\n" + extra))
    with pytest.raises(SceneError, match=msg):
        load_scene(str(path))
    path.write_text(DROP.format(k=0.0, integrator="implicit").replace(
        "surface_tension = 0.0", "surface_tension = 0.0\nsurface_tension_gradient = [1.0, 0.0, 0.0]"))
    with pytest.raises(SceneError, match=r"set surface_tension > 0 N/m"):
        load_scene(str(path))


def test_builtin_drop_scene_bakes_from_the_cli_and_rounds(tmp_path, capsys):
    from pipeline.scene import surface_tension
    scene = load_scene("drop")
    assert surface_tension(scene) == 0.7 and scene.scene.integrator == "implicit"
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", "drop", "--cache", cache, "--frames", "1001-1004", "-q", "--threads", "1"]) == 0
    assert os.path.isfile(os.path.join(cache, "drop.usda"))
    excess = [corner_excess(final_state(cache, f)) for f in (1001, 1004)]
    assert excess[1] < excess[0] - 0.2, excess      # the cube's corners are pulled in within 3 frames
    capsys.readouterr()
    assert cli.main(["info", cache, "--verify"]) == 0
    out = capsys.readouterr().out
    # the built-in scene is re-read for the key check: every stage is current, every checksum matches
    assert "scene  <drop>" in out and out.count("  current") == 6 and "all files match their checksums" in out


BLOB = """
[scene]
name = "blob"
frames = "1001-1004"
integrator = "implicit"

[domain]
lo = [0, 0, 0]
hi = [0.06, 0.06, 0.05]
dx = 0.0025
walls = "separate"

[solver]
dt_max = 0.0417
newton_tol = 0.01
newton_rtol = 0.1

[[material]]
name = "gallium"
density = 6100.0
bulk = 2.0e5
viscosity = 0.01
surface_tension = 0.7

[[emitter]]
name = "cube"
box = [0.02, 0.02, 0.01, 0.04, 0.04, 0.03]

[surface]
enabled = false
"""


def test_blob_falling_on_the_floor_bakes_with_surface_tension(tmp_path):
    """Gravity and box walls: a 2 cm liquid-metal cube lands on the floor. The level set closes the
    liquid below the floor plane too; those contact facets are dropped (90° contact), so no surface or
    balance particle leaves the grid (before: 'left the simulation domain' at frame 1003), and every
    particle stays on or above the floor plane."""
    path = tmp_path / "blob.toml"
    path.write_text(BLOB)
    cache = str(tmp_path / "cache")
    bake(load_scene(str(path)), BakeOptions(cache=cache, threads=1))
    p = final_state(cache, 1004)
    floor = 2 * 0.0025
    assert np.isfinite(p.x).all() and p.x[:, 2].min() >= floor - 1e-12
    assert p.x[:, 2].min() < floor + 1e-9           # it reached the floor


def test_midpoint_surface_tension_scene_bakes_and_resims_bit_identically(tmp_path):
    """``integrator = "midpoint"`` from the scene file: the cube rounds and oscillates about the ball, less
    damped than with backward Euler (corner excess measured 1.658 → 1.350 → 1.449 over the frames, backward
    Euler 1.365 → 1.326, both at dt = 0.0417 s; at dt = 0.0104 s midpoint 1.366 → 1.407 → 1.331 → 1.392 and
    backward Euler 1.366 → 1.370 → 1.324 → 1.366), the momentum stays zero, and re-simulating frames
    1002–1003 from the checkpoint gives the uninterrupted bake's bits."""
    import shutil
    scene = drop_scene(str(tmp_path), integrator="midpoint")
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q", "--threads", "1"]) == 0
    p = final_state(cache)
    assert np.isfinite(p.v).all() and corner_excess(final_state(cache, 1002)) < 1.40 and corner_excess(p) < 1.5
    assert np.abs((p.mass[:, None] * p.v).sum(0)).max() < 1e-9 * p.mass.sum()
    sums = lambda root: {n: sha256_file(os.path.join(d, n)) for d, _, names in os.walk(os.path.join(root, "simulate"))  # noqa: E731
                         for n in names if n.endswith(".npz")}
    ref = sums(cache)
    copy = str(tmp_path / "copy")
    shutil.copytree(cache, copy)
    assert cli.main(["bake", scene, "--cache", copy, "--frames", "1002-1003", "--resim", "-q", "--threads", "1"]) == 0
    assert sums(copy) == ref and len(ref) >= 3
