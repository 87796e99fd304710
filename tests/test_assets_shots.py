"""USD shots (issue 15): the domain from a tagged prim or ``[domain] from``, fitted to the emitters'
reach otherwise; a TOML scene over a USD shot; materials named on the stage; names from file names."""
from __future__ import annotations

import logging

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

from pipeline.assets import import_scene
from pipeline.errors import AssetError, SceneError
from pipeline.scene import load_scene


def box(stage, path, lo, hi):
    m = UsdGeom.Mesh.Define(stage, path)
    pts = [(x, y, z) for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])]
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5])
    return m


def shot(path, mpu=1.0, domain_prim=None, frames=(1001, 1024), guide=False):
    """A 2 m board (collider) with a 10 cm block of liquid above its middle, Z up."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    if mpu is not None:
        UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[1])
    stage.SetFramesPerSecond(24)
    UsdGeom.Xform.Define(stage, "/World")
    board = box(stage, "/World/board", (-1, -1, 0), (1, 1, 0.05))
    UsdPhysics.CollisionAPI.Apply(board.GetPrim())
    w = box(stage, "/World/water", (-0.05, -0.05, 0.3), (0.05, 0.05, 0.4))
    w.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    if domain_prim == "cube":
        c = UsdGeom.Cube.Define(stage, "/World/sim_box")
        c.GetSizeAttr().Set(1.0)
        c.AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.3))
        c.AddScaleOp().Set(Gf.Vec3f(0.6, 0.6, 0.6))
        c.GetPrim().CreateAttribute("marangoni:domain", Sdf.ValueTypeNames.Bool).Set(True)
        if guide:
            c.CreatePurposeAttr(UsdGeom.Tokens.guide)
    elif domain_prim == "xform":
        x = UsdGeom.Xform.Define(stage, "/World/sim_box")
        x.GetPrim().CreateAttribute("marangoni:domain", Sdf.ValueTypeNames.Bool).Set(True)
    stage.GetRootLayer().Save()
    return stage


@pytest.mark.parametrize("guide", [False, True], ids=["render", "guide"])
def test_domain_from_a_tagged_box_prim(tmp_path, caplog, guide):
    """(A domain box authored as a guide, so that it does not render, has the same bounds: it read as
    empty.)"""
    shot(tmp_path / "shot.usda", domain_prim="cube", guide=guide)
    with caplog.at_level(logging.INFO, logger="pipeline"):
        desc = import_scene(load_scene(str(tmp_path / "shot.usda")))
    np.testing.assert_allclose(desc.lo, [-0.3, -0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(desc.hi, [0.3, 0.3, 0.6], atol=1e-6)
    assert desc.dx == pytest.approx(0.6 / 32)
    assert "domain from" in caplog.text and "'/World/sim_box' (marangoni:domain)" in caplog.text


def test_domain_from_key_and_bad_domain_prims(tmp_path):
    shot(tmp_path / "shot.usda", domain_prim="xform")
    with pytest.raises(AssetError, match=r"shot.usda: marangoni:domain: prim '/World/sim_box' is a Xform, not a "
                                         r"box \(UsdGeom.Cube\) or mesh; point it at a Cube or Mesh"):
        import_scene(load_scene(str(tmp_path / "shot.usda")))
    (tmp_path / "s.toml").write_text('[[usd]]\npath = "shot.usda"\n[domain]\nfrom = "/World/board"\n')
    desc = import_scene(load_scene(str(tmp_path / "s.toml")))
    np.testing.assert_allclose(desc.lo, [-1, -1, 0], atol=1e-6)
    np.testing.assert_allclose(desc.hi, [1, 1, 0.05], atol=1e-6)
    (tmp_path / "s2.toml").write_text('[[usd]]\npath = "shot.usda"\n[domain]\nfrom = "/World/nope"\n')
    with pytest.raises(AssetError, match=r"s2.toml: domain.from: prim '/World/nope' is not on the scene's USD"):
        import_scene(load_scene(str(tmp_path / "s2.toml")))
    (tmp_path / "s3.toml").write_text('[[usd]]\npath = "shot.usda"\n[domain]\nfrom = "World"\n')
    with pytest.raises(SceneError, match=r"s3.toml: domain.from must be an absolute prim path"):
        load_scene(str(tmp_path / "s3.toml"))


def test_fitted_domain_follows_the_emitters_reach_not_the_whole_set(tmp_path, caplog):
    """A 10 cm block 30 cm above a 2 m board, 1 s: the fitted box is the block plus its fall (clipped
    at the set's bottom, 0.3 m) and as much sideways, not the 2 m board (dx was 2 m / 32 = 6 cm)."""
    shot(tmp_path / "shot.usda")
    with caplog.at_level(logging.INFO, logger="pipeline"):
        desc = import_scene(load_scene(str(tmp_path / "shot.usda")))
    pad = 3 * desc.dx
    lo, hi = np.asarray(desc.lo) + pad, np.asarray(desc.hi) - pad
    np.testing.assert_allclose(lo, [-0.35, -0.35, 0.0], atol=1e-6)  # the fall stops at the set's bottom
    np.testing.assert_allclose(hi, [0.35, 0.35, 0.4], atol=1e-6)
    assert desc.dx == pytest.approx(0.7 / 32)
    assert "domain fitted to the 1 emitter(s) and how far their liquid can travel in 0.958 s" in caplog.text
    assert "smaller than all the geometry" in caplog.text


def test_toml_scene_over_a_usd_shot_with_materials_named_on_the_stage(tmp_path):
    stage = shot(tmp_path / "08_no_units.usda")
    mats = UsdGeom.Scope.Define(stage, "/Materials")
    wine = UsdGeom.Scope.Define(stage, "/Materials/wine").GetPrim()
    wine.CreateAttribute("marangoni:density", Sdf.ValueTypeNames.Float).Set(990.0)
    wine.CreateAttribute("marangoni:viscosity", Sdf.ValueTypeNames.Float).Set(0.0015)
    assert mats
    w = stage.GetPrimAtPath("/World/water")
    w.CreateAttribute("marangoni:material", Sdf.ValueTypeNames.Token).Set("wine")
    stage.GetRootLayer().Save()
    before = (tmp_path / "08_no_units.usda").read_bytes()
    direct = load_scene(str(tmp_path / "08_no_units.usda"))
    assert direct.name == "_08_no_units"  # sanitised from the file name instead of refused
    assert [m.name for m in direct.material] == ["wine"] and direct.material[0].density == 990.0
    (desc_e,) = import_scene(direct).emitters
    assert desc_e.attrs["material"] == "wine"
    # a TOML scene over the shot adds its own material, solver and output settings; frames from the stage
    (tmp_path / "over.toml").write_text(
        '[[usd]]\npath = "08_no_units.usda"\n[[material]]\nname = "water"\n[solver]\ncfl = 0.3\n'
        '[export]\nname = "wine_pour"\n')
    sc = load_scene(str(tmp_path / "over.toml"))
    assert [m.name for m in sc.material] == ["water", "wine"] and sc.solver.cfl == 0.3
    assert sc.name == "wine_pour" and str(sc.frames) == "1001-1024"
    assert import_scene(sc).emitters[0].attrs["material"] == "wine"
    assert (tmp_path / "08_no_units.usda").read_bytes() == before  # the USD file stays untouched
