"""Bad production assets (issue 15): each error names the file, the prim and the fix, and a failed
import leaves what is cached untouched."""
from __future__ import annotations

import os

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

from pipeline import cli
from pipeline.assets import import_scene
from pipeline.errors import AssetError
from pipeline.scene import load_scene

pytestmark = pytest.mark.usefixtures("one_thread")

PTS = [(0.1, 0.1, 0.1), (0.2, 0.1, 0.1), (0.2, 0.2, 0.1), (0.1, 0.2, 0.1), (0.1, 0.1, 0.2), (0.2, 0.1, 0.2),
       (0.2, 0.2, 0.2), (0.1, 0.2, 0.2)]
QUADS = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]


def stage_with(path, extra=None):
    st = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(st, "Z")
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    st.SetStartTimeCode(1001)
    st.SetEndTimeCode(1002)
    m = UsdGeom.Mesh.Define(st, "/World/water")
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in PTS])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr(QUADS)
    m.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    if extra:
        extra(st)
    st.GetRootLayer().Save()


def test_usd_mesh_without_faces_and_negative_thickness(tmp_path):
    def faceless(st):
        m = UsdGeom.Mesh.Define(st, "/World/floor")
        m.CreatePointsAttr([Gf.Vec3f(*p) for p in PTS])
        UsdPhysics.CollisionAPI.Apply(m.GetPrim())

    stage_with(tmp_path / "a.usda", faceless)
    with pytest.raises(AssetError, match=r"a.usda: collider '/World/floor': the mesh has no faces .* give a collider "
                                         r"polygons \(faceVertexCounts/faceVertexIndices"):
        import_scene(load_scene(str(tmp_path / "a.usda")))

    def negative(st):
        m = UsdGeom.Mesh.Define(st, "/World/floor")
        m.CreatePointsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(1, 0, 0), Gf.Vec3f(1, 1, 0)])
        m.CreateFaceVertexCountsAttr([3])
        m.CreateFaceVertexIndicesAttr([0, 1, 2])
        UsdPhysics.CollisionAPI.Apply(m.GetPrim())
        m.GetPrim().CreateAttribute("marangoni:thickness", Sdf.ValueTypeNames.Float).Set(-0.01)

    stage_with(tmp_path / "b.usda", negative)
    with pytest.raises(AssetError, match=r"b.usda: prim '/World/floor': marangoni:thickness must be >= 0 .* fix the "
                                         r"attribute"):
        import_scene(load_scene(str(tmp_path / "b.usda")))


def test_a_failed_import_keeps_the_cache(tmp_path, capsys):
    stage_with(tmp_path / "shot.usda")
    (tmp_path / "s.toml").write_text('[[usd]]\npath = "shot.usda"\n[domain]\nresolution = 8\n')
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", str(tmp_path / "s.toml"), "--cache", cache, "-q"]) == 0
    before = {os.path.join(d, f): os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(cache) for f in fs}

    def domain_xform(st):
        UsdGeom.Xform.Define(st, "/World/box").GetPrim().CreateAttribute(
            "marangoni:domain", Sdf.ValueTypeNames.Bool).Set(True)

    os.remove(tmp_path / "shot.usda")
    stage_with(tmp_path / "shot.usda", domain_xform)
    capsys.readouterr()
    assert cli.main(["bake", str(tmp_path / "s.toml"), "--cache", cache]) == 2
    err = capsys.readouterr().err
    assert "shot.usda: marangoni:domain: prim '/World/box' is a Xform, not a box (UsdGeom.Cube) or mesh" in err
    after = {os.path.join(d, f): os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(cache) for f in fs}
    assert {k: v for k, v in after.items() if k in before} == before  # nothing cached was touched or lost
