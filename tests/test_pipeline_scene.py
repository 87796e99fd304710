"""Scene TOML schema: defaults, parsing, and bad input with messages naming file and key."""
from __future__ import annotations

import os

import pytest

from pipeline.errors import SceneError
from pipeline.scene import default_scene, load_scene, parse_frames


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_default_scene_and_defaults(tmp_path):
    s = default_scene()
    assert s.name == "dam_break" and s.frames.start == 1001 and len(s.frames) == 20
    assert s.scene.integrator == "explicit" and s.emitter[0].box
    assert load_scene("default") == s
    empty = load_scene(write(tmp_path, ""))
    assert empty.scene.fps == 24.0 and empty.surface.voxel_scale == 0.5 and empty.emit.particles_per_cell == 8


def test_full_scene_parses_and_resolves_paths(tmp_path):
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "rock.obj").write_text("v 0 0 0\n")
    p = write(tmp_path, """
[scene]
name = "splash"
frames = "1001-1010"
fps = 30

[domain]
lo = [0, 0, 0]
hi = [1, 1, 2]
dx = 0.05

[[material]]
name = "honey"
density = 1400
bulk = 1e5

[[emitter]]
name = "blob"
box = [0.2, 0.2, 0.2, 0.4, 0.4, 0.4]
material = "honey"
velocity = [0, 0, -1]

[[collider]]
obj = "assets/rock.obj"
up_axis = "Z"
boundary = "slip"

[surface]
voxel_scale = 0.25
""")
    s = load_scene(p)
    assert s.name == "splash" and s.frames.end == 1010 and s.scene.fps == 30.0
    assert s.domain.hi == (1.0, 1.0, 2.0) and s.domain.dx == 0.05
    assert s.emitter[0].velocity == (0.0, 0.0, -1.0) and s.emitter[0].material == "honey"
    assert s.collider[0].obj == str(tmp_path / "assets" / "rock.obj") and s.collider[0].name == "rock"
    assert s.surface.voxel_scale == 0.25


@pytest.mark.parametrize("text,message", [
    ("[domain]\ndxx = 1\n", r"scene.toml: unknown key 'domain.dxx' \(known keys in \[domain\]: contact_angle, contact_angle_advancing, contact_angle_receding, dx, gravity"),
    ("[sceen]\nname='a'\n", r"scene.toml: unknown table or key 'sceen'"),
    ("[domain]\ndx = 'fine'\n", r"scene.toml: domain.dx: expected a number, got string 'fine'"),
    ("[surface]\nenabled = 1\n", r"scene.toml: surface.enabled: expected true or false, got integer 1"),
    ("[scene]\nframes = '1100-1001'\n", r"scene.frames: invalid frame range '1100-1001': end 1001 is before start 1100"),
    ("[scene]\nframes = '10x'\n", r"scene.frames: invalid frame range '10x'"),
    ("[[emitter]]\nbox = [0, 0, 0, 1, 1]\n", r"emitter\[0\].box: expected 6 numbers"),
    ("[[emitter]]\nobj = 'missing.obj'\n", r"emitter\[0\].obj: file not found: .*missing.obj"),
    ("[[emitter]]\nbox = [0,0,0,1,1,1]\nmaterial = 'lava'\n", r"emitter\[0\].material 'lava' is not a \[\[material\]\]"),
    ("[[emitter]]\nbox = [0,0,0,1,1,1]\nobj = 'x.obj'\n", r"emitter\[0\] needs exactly one of 'box', 'obj' or 'usd'"),
    ("[emit]\nparticles_per_cell = 6\n", r"emit.particles_per_cell must be a cube number"),
    ("[scene]\nintegrator = 'rk4'\n", r"scene.integrator must be one of explicit, implicit"),
    ("[[usd]]\npath = 'nope.usda'\n", r"usd\[0\].path: file not found"),
    ("[domain\n", r"scene.toml: not valid TOML"),
])
def test_bad_scene_files(tmp_path, text, message):
    with pytest.raises(SceneError, match=message):
        load_scene(write(tmp_path, text))


def test_frame_ranges():
    assert (parse_frames("1001-1100").start, parse_frames("1001-1100").end) == (1001, 1100)
    assert len(parse_frames("1050")) == 1
    with pytest.raises(SceneError, match=r"--frames: invalid frame range '1001:1100'"):
        parse_frames("1001:1100")


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match=r"nothere.toml: scene file not found"):
        load_scene(str(tmp_path / "nothere.toml"))


ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets")


@pytest.mark.parametrize("name", ["scenes/dam_break.toml", "scenes/pour.toml", "scenes/obj_rock.toml",
                                  "scenes/wine_glass.toml", "scenes/inflow.toml", "usd/pour.usda",
                                  "scenes/settle.toml", "scenes/rebound.toml", "scenes/ramps.toml",
                                  "scenes/ramps_pinned.toml"])
def test_sample_scenes_load_and_import(name):
    from pipeline.assets import import_scene

    scene = load_scene(f"{ASSETS}/{name}")
    desc = import_scene(scene)
    assert desc.emitters and desc.dx > 0


def test_dam_break_sample_is_the_default_scene():
    from pipeline.stages import stage_keys

    a, b = stage_keys(default_scene()), stage_keys(load_scene(f"{ASSETS}/scenes/dam_break.toml"))
    assert {k: v[0] for k, v in a.items()} == {k: v[0] for k, v in b.items()}


def test_stage_list_fixes_the_cache_layout():
    """The stage graph of ``pipeline.stages.PIPELINE`` and what each key is made of: a change here
    recomputes every existing cache (update this test only on purpose)."""
    from pipeline import stages

    assert stages.STAGES == ("import", "voxelize", "emit", "simulate", "surface", "export")
    docs = {k: v[1] for k, v in stages.stage_keys(default_scene()).items()}
    assert {k: sorted(d["upstream"]) for k, d in docs.items()} == {
        "import": [], "voxelize": ["import"], "emit": ["import", "voxelize"],
        "simulate": ["emit", "import", "voxelize"], "surface": ["import", "simulate"],
        "export": ["simulate", "surface"]}
    sc = default_scene()
    assert sorted(docs["import"]["config"]) == ["collider", "domain", "emitter", "frames", "materials", "usd"]
    assert docs["voxelize"]["config"] == sc.section("voxelize")
    assert docs["emit"]["config"] == {"emit": sc.section("emit"), "material": sc.section("material")}
    assert docs["simulate"]["config"] == {"solver": sc.section("solver"), "material": sc.section("material"),
                                          "integrator": sc.scene.integrator, "fps": sc.scene.fps,
                                          "first_frame": sc.frames.start, "domain": sc.section("domain")}
    assert docs["surface"]["config"] == sc.section("surface")
    assert docs["export"]["config"] == {"export": sc.section("export"), "name": sc.name, "fps": sc.scene.fps}
    assert [k for k, d in docs.items() if d["inputs"] or k == "import"] == ["import"]
    for st in stages.PIPELINE:   # every upstream stage comes earlier; per-frame stages after simulate
        assert all(stages.STAGES.index(u) < stages.STAGES.index(st.name) for u in st.upstream)
        if st.per_frame and st.run is not None:
            assert st.output is not None and stages.STAGES.index(st.name) > stages.STAGES.index("simulate")
