"""Unit sanity and emitter overlap messages (issue 15): they name the asset, give the numbers and the
key that fixes it."""
from __future__ import annotations

import logging

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from pipeline.assets import import_scene
from pipeline.scene import load_scene

CUBE = "".join(f"v {x} {y} {z}\n" for x, y, z in [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1),
                                                   (1, -1, 1), (1, 1, 1), (-1, 1, 1)]) + \
    "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"


def warnings(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_obj_in_centimetres_read_as_metres_is_reported_with_the_fix(tmp_path, caplog):
    (tmp_path / "cow.obj").write_text(CUBE.replace("v ", "v 90*").replace("90*-1", "-90").replace("90*1", "90"))
    (tmp_path / "s.toml").write_text('[[collider]]\nobj = "cow.obj"\n[[emitter]]\nbox = [0, 0, 100, 10, 10, 110]\n')
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        import_scene(load_scene(str(tmp_path / "s.toml")))
    (w,) = [m for m in warnings(caplog) if "'cow'" in m]
    assert "collider 'cow'" in w and "cow.obj" in w and "is 180 m across" in w
    assert "s.toml: collider[0].meters_per_unit" in w and "if it is in centimetres (0.01)" in w


def test_tiny_asset_and_too_many_steps_per_frame(tmp_path, caplog):
    (tmp_path / "s.toml").write_text('[domain]\nlo = [0, 0, 0]\nhi = [0.04, 0.04, 0.04]\ndx = 0.001\n'
                                     '[[emitter]]\nname = "speck"\nbox = [0.01, 0.01, 0.01, 0.0105, 0.0105, 0.0105]\n')
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        import_scene(load_scene(str(tmp_path / "s.toml")))
    w = warnings(caplog)
    assert any("emitter 'speck'" in m and "0.0005 m across" in m and "emitter[0].box" in m for m in w)
    (steps,) = [m for m in w if "steps a frame" in m]
    # dt = sound_cfl dx / (c sqrt(3)), c = sqrt(2e5 / 1000) = 14.1 m/s: 1702 steps in 1/24 s
    assert "dx = 0.001 m needs about 1702 explicit steps a frame (sound speed 14.1 m/s" in steps
    assert "s.toml: domain.dx (or domain.resolution)" in steps
    # an implicit scene has no acoustic step limit: no such warning
    caplog.clear()
    (tmp_path / "i.toml").write_text('[scene]\nintegrator = "implicit"\n' + (tmp_path / "s.toml").read_text())
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        import_scene(load_scene(str(tmp_path / "i.toml")))
    assert not [m for m in warnings(caplog) if "steps a frame" in m]


def test_usd_layer_without_meters_per_unit_is_reported(tmp_path, caplog):
    stage = Usd.Stage.CreateNew(str(tmp_path / "nounits.usda"))
    UsdGeom.SetStageUpAxis(stage, "Z")
    m = UsdGeom.Mesh.Define(stage, "/box")
    pts = [(x, y, z) for z in (0, 20) for y in (0, 20) for x in (0, 20)]
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5])
    m.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    stage.GetRootLayer().Save()
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        desc = import_scene(load_scene(str(tmp_path / "nounits.usda")))
    (w,) = [m for m in warnings(caplog) if "metersPerUnit" in m]
    assert "nounits.usda: metersPerUnit is not authored" in w and "fallback 0.01" in w
    assert "author metersPerUnit = 1" in w
    assert desc.emitters[0].world_points().max() == pytest.approx(0.2)


def test_emitter_overlapping_a_collider_reports_volume_and_percentage(tmp_path, caplog):
    (tmp_path / "s.toml").write_text(
        '[domain]\nlo = [0, 0, 0]\nhi = [1, 1, 1]\ndx = 0.05\n'
        '[[collider]]\nname = "post"\nbox = [0.3, 0.3, 0.0, 0.5, 0.7, 0.8]\n'
        '[[emitter]]\nname = "water"\nbox = [0.1, 0.3, 0.3, 0.5, 0.7, 0.7]\n')
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        import_scene(load_scene(str(tmp_path / "s.toml")))
    (w,) = [m for m in warnings(caplog) if "overlaps" in m]
    assert "emitter 'water' overlaps collider 'post'" in w
    assert "0.032 m^3 (50% of its 0.064 m^3) lies inside it and is not emitted" in w
