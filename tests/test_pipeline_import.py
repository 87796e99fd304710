"""Asset import: USD stages authored here (units, up axis, nested and animated transforms, instancing,
quads and n-gons) and OBJ files; imported world geometry must match what usd-core reports."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt

from pipeline.assets import import_scene
from pipeline.errors import AssetError
from pipeline.geometry import Y_UP_TO_Z_UP, fan_triangulate
from pipeline.scene import Scene, SceneInfo, ShapeConfig, UsdAssetConfig, load_scene, validate, with_strict
from pipeline.usd_import import import_usd

CUBE_PTS = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
CUBE_QUADS = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]


def cube(stage, path, size=1.0, ngon_top=False):
    """A closed cube mesh of half-size ``size``. With ``ngon_top`` two extra points sit on the top
    edges, so the mesh has quads, two pentagons and a hexagon (still closed)."""
    m = UsdGeom.Mesh.Define(stage, path)
    pts = [tuple(size * c for c in p) for p in CUBE_PTS]
    counts, idx = [4] * 6, list(CUBE_QUADS)
    if ngon_top:
        pts += [(0.0, -size, size), (0.0, size, size)]
        faces = [[0, 3, 2, 1], [4, 8, 5, 6, 9, 7], [0, 1, 5, 8, 4], [1, 2, 6, 5], [2, 3, 7, 9, 6], [3, 0, 4, 7]]
        counts, idx = [len(f) for f in faces], [i for f in faces for i in f]
    m.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in pts]))
    m.CreateFaceVertexCountsAttr(counts)
    m.CreateFaceVertexIndicesAttr(idx)
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return m


def make_stage(path, up="Z", mpu=1.0):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetStartTimeCode(1001)
    stage.SetEndTimeCode(1004)
    return stage


def emitter(prim, **attrs):
    prim.CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    for k, (tn, v) in attrs.items():
        prim.CreateAttribute("marangoni:" + k, tn).Set(v)


def world_from_usd(prim, frame, up, mpu):
    """World points as usd-core computes them, converted to metres Z-up."""
    m = UsdGeom.Mesh(prim)
    pts = np.asarray(m.GetPointsAttr().Get(frame), float)
    w = np.array(UsdGeom.Imageable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(frame)))
    p = pts @ w[:3, :3] + w[3, :3]
    if up == "Y":
        p = p @ Y_UP_TO_Z_UP
    return p * mpu


def test_fan_triangulation_quads_ngons_holes_and_orientation():
    tris = fan_triangulate([4, 5, 3], [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11], holes=[2])
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]]
    assert fan_triangulate([3], [0, 1, 2], left_handed=True).tolist() == [[2, 1, 0]]
    with pytest.raises(AssetError, match="face 0 has 2 vertices"):
        fan_triangulate([2], [0, 1], where="x.usda: prim '/m'")


@pytest.mark.parametrize("up,mpu", [("Z", 1.0), ("Y", 0.01), ("Z", 0.01)])
def test_usd_units_up_axis_nested_transforms(tmp_path, up, mpu):
    stage = make_stage(tmp_path / "s.usda", up, mpu)
    outer = UsdGeom.Xform.Define(stage, "/World")
    outer.AddTranslateOp().Set(Gf.Vec3d(10, 20, 30))
    outer.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    inner = UsdGeom.Xform.Define(stage, "/World/inner")
    inner.AddRotateZOp().Set(30.0)
    inner.AddTranslateOp().Set(Gf.Vec3d(1, 0, 0))
    c = cube(stage, "/World/inner/tank")
    UsdPhysics.CollisionAPI.Apply(c.GetPrim())
    c.GetPrim().CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set("slip")
    e = cube(stage, "/World/water", size=0.5, ngon_top=True)
    emitter(e.GetPrim(), velocity=(Sdf.ValueTypeNames.Float3, Gf.Vec3f(0, 100, 0)),
            material=(Sdf.ValueTypeNames.Token, "water"))
    stage.GetRootLayer().Save()
    meshes = {m.name: m for m in import_usd(str(tmp_path / "s.usda"), frames=[1001, 1002])}
    assert set(meshes) == {"/World/inner/tank", "/World/water"}
    tank, water = meshes["/World/inner/tank"], meshes["/World/water"]
    assert tank.role == "collider" and tank.attrs["boundary"] == "slip"
    assert water.role == "emitter" and water.attrs["material"] == "water"
    for m in (tank, water):
        want = world_from_usd(stage.GetPrimAtPath(m.name), 1001, up, mpu)
        np.testing.assert_allclose(m.world_points(1001), want, atol=1e-9)
        assert not m.animated
    # velocity: 100 units/s along stage +y -> metres/s, converted axes
    v = np.array([0, 100.0, 0]) @ (Y_UP_TO_Z_UP if up == "Y" else np.eye(3)) * mpu
    np.testing.assert_allclose(water.attrs["velocity"], v, atol=1e-12)
    # 3 quads, 2 pentagons and a hexagon fan-triangulate into 3*2 + 2*3 + 4 triangles
    assert water.triangles.shape == (3 * 2 + 2 * 3 + 4, 3)


def test_usd_instanced_colliders_and_animated_collider(tmp_path):
    stage = make_stage(tmp_path / "inst.usda", "Z", 1.0)
    proto = UsdGeom.Xform.Define(stage, "/Proto")
    m = cube(stage, "/Proto/rock", size=0.2)
    UsdPhysics.CollisionAPI.Apply(m.GetPrim())
    for i in range(2):
        x = UsdGeom.Xform.Define(stage, f"/World/inst{i}")
        x.AddTranslateOp().Set(Gf.Vec3d(i * 1.0, 0, 0))
        x.GetPrim().GetReferences().AddInternalReference("/Proto")
        x.GetPrim().SetInstanceable(True)
    paddle = cube(stage, "/World/paddle", size=0.1)
    UsdPhysics.CollisionAPI.Apply(paddle.GetPrim())
    op = paddle.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1001)
    op.Set(Gf.Vec3d(0, 0, 0.3), 1004)
    e = cube(stage, "/World/water", size=0.3)
    emitter(e.GetPrim())
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    stage.GetRootLayer().Save()
    meshes = {m.name: m for m in import_usd(str(tmp_path / "inst.usda"), frames=range(1001, 1005),
                                             roots=["/World"])}
    assert "/World/inst0/rock" in meshes and "/World/inst1/rock" in meshes
    assert stage.GetPrimAtPath("/World/inst1/rock").IsInstanceProxy()
    np.testing.assert_allclose(meshes["/World/inst1/rock"].world_points().mean(axis=0), [1, 0, 0], atol=1e-12)
    pad = meshes["/World/paddle"]
    assert pad.animated and pad.frames.tolist() == [1001, 1002, 1003, 1004]
    assert pad.rigid_motion_is_translation()
    for f in (1001, 1002, 1004):
        np.testing.assert_allclose(pad.world_points(f), world_from_usd(pad_prim(stage), f, "Z", 1.0), atol=1e-9)
    np.testing.assert_allclose(pad.world_points(1003).mean(axis=0), [0, 0, 0.2], atol=1e-9)


def pad_prim(stage):
    return stage.GetPrimAtPath("/World/paddle")


def test_usd_stage_as_scene_and_obj(tmp_path):
    stage = make_stage(tmp_path / "direct.usda", "Y", 0.01)
    e = cube(stage, "/water", size=10.0)  # 20 cm cube
    emitter(e.GetPrim())
    stage.GetRootLayer().Save()
    scene = load_scene(str(tmp_path / "direct.usda"))
    assert scene.frames.start == 1001 and scene.frames.end == 1004
    desc = import_scene(scene)
    (w,) = desc.emitters
    np.testing.assert_allclose(np.ptp(w.world_points(), axis=0), [0.2, 0.2, 0.2], atol=1e-9)
    assert desc.dx == pytest.approx(0.2 / 32)
    np.testing.assert_allclose(desc.lo, [-0.1 - 3 * desc.dx] * 3)
    # OBJ, Y-up centimetres, with a translation
    obj = tmp_path / "box.obj"
    obj.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_PTS) + "".join(
        "f " + " ".join(str(i + 1) for i in CUBE_QUADS[k:k + 4]) + "\n" for k in range(0, 24, 4)))
    sc = validate(Scene(emitter=(ShapeConfig(obj=str(obj), up_axis="Y", meters_per_unit=0.1,
                                             translate=(0.5, 0.5, 0.5)),),
                        domain=dataclasses.replace(Scene().domain, lo=(0, 0, 0), hi=(1, 1, 1))), "t.toml")
    (o,) = import_scene(sc).emitters
    assert o.name == "box"
    np.testing.assert_allclose(o.world_points().min(axis=0), [0.4, 0.4, 0.4], atol=1e-12)
    np.testing.assert_allclose(o.world_points().max(axis=0), [0.6, 0.6, 0.6], atol=1e-12)


# ---------------------------------------------------------------------------------------------- bad input


def _scene_with(tmp_path, stage_path, prims=()):
    return Scene(usd=(UsdAssetConfig(path=str(stage_path), prims=tuple(prims)),), source="t.toml",
                 scene=SceneInfo(frames="1001-1002"))


def test_bad_usd_inputs(tmp_path):
    stage = make_stage(tmp_path / "bad.usda")
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    with pytest.raises(AssetError, match=r"bad.usda: prim '/Nope' not found on the stage \(top-level prims: /World\)"):
        import_scene(_scene_with(tmp_path, tmp_path / "bad.usda", ["/Nope"]))
    with pytest.raises(AssetError, match="the scene is empty: no colliders or emitters found"):
        import_scene(_scene_with(tmp_path, tmp_path / "bad.usda"))
    c = cube(stage, "/World/tank")
    UsdPhysics.CollisionAPI.Apply(c.GetPrim())
    stage.GetRootLayer().Save()
    with pytest.raises(AssetError, match="the scene has no emitter"):
        import_scene(_scene_with(tmp_path, tmp_path / "bad.usda"))
    # open emitter: drop the top face
    e = cube(stage, "/World/leaky", size=0.5)
    e.GetFaceVertexCountsAttr().Set([4] * 5)
    e.GetFaceVertexIndicesAttr().Set(CUBE_QUADS[:20])
    emitter(e.GetPrim())
    stage.GetRootLayer().Save()
    with pytest.raises(AssetError, match=r"emitter '/World/leaky': mesh is not watertight .*4 open edge\(s\) in 1 "
                                         r"boundary loop.*--strict refuses it"):
        import_scene(with_strict(_scene_with(tmp_path, tmp_path / "bad.usda")))
    (leaky,) = import_scene(_scene_with(tmp_path, tmp_path / "bad.usda")).emitters  # repaired: holes bridged
    assert leaky.attrs["topology"] == "bridged"
    # flat (degenerate) emitter: all z equal, closed topology
    e.GetFaceVertexCountsAttr().Set([4] * 6)
    e.GetFaceVertexIndicesAttr().Set(CUBE_QUADS)
    e.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(p[0], p[1], 0) for p in CUBE_PTS]))
    stage.GetRootLayer().Save()
    with pytest.raises(AssetError, match=r"emitter '/World/leaky': mesh (is degenerate|is not watertight)"):
        import_scene(_scene_with(tmp_path, tmp_path / "bad.usda"))


def test_bad_usd_file(tmp_path):
    p = tmp_path / "garbage.usda"
    p.write_text("#usda 1.0\n(\n this is not usd\n")
    with pytest.raises(AssetError, match="garbage.usda: cannot open USD stage"):
        import_usd(str(p), frames=[1001])


def test_import_key_follows_usd_content_and_sublayers(tmp_path):
    from pipeline.stages import stage_keys

    sub = make_stage(tmp_path / "sub.usda")
    e = cube(sub, "/World/water", size=0.2)
    emitter(e.GetPrim())
    sub.GetRootLayer().Save()
    top = make_stage(tmp_path / "top.usda")
    top.GetRootLayer().subLayerPaths.append("./sub.usda")
    top.GetRootLayer().Save()
    scene = load_scene(str(tmp_path / "top.usda"))
    k0 = {k: v[0] for k, v in stage_keys(scene).items()}
    assert str(tmp_path / "sub.usda") in stage_keys(scene)["import"][1]["inputs"]
    e.GetPointsAttr().Set([Gf.Vec3f(*(0.3 * c for c in p)) for p in CUBE_PTS])  # edit the sublayer only
    sub.GetRootLayer().Save()
    k1 = {k: v[0] for k, v in stage_keys(scene).items()}
    assert all(k0[st] != k1[st] for st in k0)  # import changed, so every downstream key changed


def test_bad_obj_inputs(tmp_path):
    from pipeline.obj_import import import_obj

    empty = tmp_path / "empty.obj"
    empty.write_text("v 0 0 0\n")
    with pytest.raises(AssetError, match=r"empty.obj: OBJ file has no faces; an emitter must be a closed mesh"):
        import_obj(str(empty), "e", "emitter", {})
    sheet = tmp_path / "sheet.obj"  # a single quad: open
    sheet.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    sc = validate(Scene(collider=(ShapeConfig(obj=str(sheet)),), emitter=(ShapeConfig(box=(0.1,) * 3 + (0.2,) * 3),),
                        domain=dataclasses.replace(Scene().domain, lo=(0, 0, 0), hi=(1, 1, 1))), "t.toml")
    with pytest.raises(AssetError, match=r"sheet.obj: collider 'sheet': mesh is not watertight .* give thin "
                                         r"geometry a thickness"):
        import_scene(with_strict(sc))
    sheet_c = import_scene(sc).colliders[0]  # without --strict: a single-sided shell, 2 cells thick
    assert sheet_c.attrs["topology"] == "shell" and sheet_c.attrs["thickness"] == pytest.approx(2 * (1 / 32))


def test_scene_fps_maps_to_stage_time_codes(tmp_path):
    stage = make_stage(tmp_path / "anim48.usda")
    stage.SetTimeCodesPerSecond(48)
    m = cube(stage, "/World/paddle", size=0.1)
    UsdPhysics.CollisionAPI.Apply(m.GetPrim())
    op = m.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1001)
    op.Set(Gf.Vec3d(0, 0, 1.0), 1049)  # one second at 48 time codes per second
    stage.GetRootLayer().Save()
    (pad,) = import_usd(str(tmp_path / "anim48.usda"), frames=range(1001, 1026), fps=24.0)
    np.testing.assert_allclose(pad.world_points(1013).mean(axis=0), [0, 0, 0.5], atol=1e-9)  # 0.5 s in
    (same,) = import_usd(str(tmp_path / "anim48.usda"), frames=range(1001, 1026))
    np.testing.assert_allclose(same.world_points(1013).mean(axis=0), [0, 0, 0.25], atol=1e-9)
