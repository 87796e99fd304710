"""PointInstancer colliders and emitters (issue 15): every visible instance, placed by positions,
orientations, scales and protoIndices; one level set per prototype; bad arrays refused."""
from __future__ import annotations

import os

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt

from pipeline import emit, voxelize
from pipeline.assets import import_scene
from pipeline.errors import AssetError
from pipeline.geometry import prepare_mesh
from pipeline.scene import load_scene
from pipeline.stages import BakeOptions, bake
from pipeline.usd_import import import_usd

pytestmark = pytest.mark.usefixtures("one_thread")

CUBE_PTS = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
CUBE_QUADS = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]


def cube(stage, path, size):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*(size * c for c in p)) for p in CUBE_PTS]))
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr(CUBE_QUADS)
    return m


def instancer_stage(path, positions, proto_indices, orient=None, scales=None, invisible=(), animated=False,
                    emitter=False):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(1001)
    stage.SetEndTimeCode(1006)
    UsdGeom.Xform.Define(stage, "/World")
    pi = UsdGeom.PointInstancer.Define(stage, "/World/rocks")
    UsdGeom.Scope.Define(stage, "/World/rocks/Prototypes")
    a = cube(stage, "/World/rocks/Prototypes/small", 0.05)
    b = cube(stage, "/World/rocks/Prototypes/flat", 1.0)
    UsdGeom.Xformable(b).AddScaleOp().Set(Gf.Vec3f(0.1, 0.1, 0.02))  # the prototype's own transform
    for m in (a, b):
        if emitter:
            m.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
        else:
            UsdPhysics.CollisionAPI.Apply(m.GetPrim())
    pi.CreatePrototypesRel().SetTargets([a.GetPath(), b.GetPath()])
    pi.CreateProtoIndicesAttr(list(proto_indices))
    if animated:
        pi.CreatePositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*p) for p in positions]), 1001)
        pi.CreatePositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(p[0], p[1], p[2] + 0.5) for p in positions]), 1006)
    else:
        pi.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in positions]))
    if orient is not None:
        pi.CreateOrientationsAttr(Vt.QuathArray([Gf.Quath(*q) for q in orient]))
    if scales is not None:
        pi.CreateScalesAttr(Vt.Vec3fArray([Gf.Vec3f(*s) for s in scales]))
    if invisible:
        pi.CreateInvisibleIdsAttr(list(invisible))
    stage.GetRootLayer().Save()
    return stage


def usd_instances(stage):
    pi = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/rocks"))
    t = Usd.TimeCode(1001)
    return [np.array(m).reshape(4, 4) for m in pi.ComputeInstanceTransformsAtTime(
        t, t, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask)]


def test_instancer_colliders_every_visible_instance_one_level_set_per_prototype(tmp_path):
    rot = np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)  # 45 deg about z (w, x, y, z)
    pos = [(0, 0, 0.1), (0.3, 0, 0.1), (0.6, 0, 0.1), (0.3, 0.3, 0.1)]
    stage = instancer_stage(tmp_path / "inst.usda", pos, [0, 0, 0, 1], orient=[rot, (1, 0, 0, 0)] * 2,
                            scales=[(1, 1, 1), (2, 2, 2), (1, 1, 1), (1, 1, 1)], invisible=[2])
    meshes = {m.name: m for m in import_usd(str(tmp_path / "inst.usda"), frames=[1001, 1002])}
    assert set(meshes) == {"/World/rocks/small", "/World/rocks/flat"}
    small, flat = meshes["/World/rocks/small"], meshes["/World/rocks/flat"]
    assert small.role == "collider" and small.attrs["instance_ids"] == [0, 1]  # instance 2 is invisible
    assert flat.attrs["instance_ids"] == [3]
    want = usd_instances(stage)
    for m, ids in ((small, [0, 1]), (flat, [3])):
        proto = stage.GetPrimAtPath(m.name.replace("/World/rocks/", "/World/rocks/Prototypes/"))
        local = np.asarray(UsdGeom.Mesh(proto).GetPointsAttr().Get(), float)
        got = m.world_points().reshape(len(ids), -1, 3)
        for k, i in enumerate(ids):
            np.testing.assert_allclose(got[k], local @ want[i][:3, :3] + want[i][3, :3], atol=1e-6)
    np.testing.assert_allclose(np.ptp(flat.world_points(), axis=0), [0.2, 0.2, 0.04], atol=1e-6)
    # level set: one per prototype, inside every visible instance, not at the invisible one
    dx = 0.01
    for m in (small, flat):
        m.attrs["dx"] = dx
        prepare_mesh(m)
    g = voxelize.mesh_level_set(small, None, (-0.2, -0.2, -0.1), dx, 3.0)
    sdf = voxelize.dense_sdf(g, (100, 60, 40))
    phi = emit.sample_trilinear(sdf, (-0.2, -0.2, -0.1), dx, np.array([[0, 0, 0.1], [0.3, 0, 0.1], [0.6, 0, 0.1],
                                                                         [0.3, 0.0, 0.1 + 0.1 + 0.03]]))
    assert phi[0] == pytest.approx(-0.05, abs=0.5 * dx) and phi[1] == pytest.approx(-0.1, abs=0.5 * dx)
    assert phi[2] > 0.04  # invisible
    assert phi[3] == pytest.approx(0.03, abs=0.5 * dx)  # 3 cm above the scaled (10 cm half-size) instance
    # a point just beside the rotated instance: a 45 deg cube's corner reaches 0.05 * sqrt(2)
    c = emit.sample_trilinear(sdf, (-0.2, -0.2, -0.1), dx, np.array([[0.06, 0, 0.1]]))[0]
    assert c < 0


def test_instancer_emitters_fill_every_instance(tmp_path):
    instancer_stage(tmp_path / "e.usda", [(0, 0, 0.1), (0.3, 0, 0.1)], [0, 0], emitter=True)
    (m,) = import_usd(str(tmp_path / "e.usda"), frames=[1001])
    prepare_mesh(m)
    s = 0.1 / 12
    x = emit.sample_mesh(m, (0.0012, 0.0023, 0.0031), s, 0.5, [0, 0])
    assert len(x) * s ** 3 == pytest.approx(2 * 0.1 ** 3, rel=0.02)
    assert (x[:, 0] > 0.2).sum() == pytest.approx(len(x) / 2, abs=len(x) * 0.02)


def test_animated_instancer_gives_one_animated_collider_per_instance(tmp_path):
    instancer_stage(tmp_path / "a.usda", [(0, 0, 0.1), (0.3, 0, 0.1)], [0, 0], animated=True)
    meshes = import_usd(str(tmp_path / "a.usda"), frames=range(1001, 1007))
    assert sorted(m.name for m in meshes) == ["/World/rocks/small[0]", "/World/rocks/small[1]"]
    m = meshes[0]
    assert m.animated and m.rigid_motion_is_translation()
    np.testing.assert_allclose(m.world_points(1006).mean(axis=0) - m.world_points(1001).mean(axis=0),
                               [0, 0, 0.5], atol=1e-6)


def test_bad_instancer_arrays_are_refused_with_the_fix(tmp_path):
    instancer_stage(tmp_path / "bad.usda", [(0, 0, 0), (1, 0, 0)], [0, 0, 1])
    with pytest.raises(AssetError, match=r"bad.usda: PointInstancer '/World/rocks': positions has 2 entries but "
                                         r"protoIndices has 3; author one position per instance"):
        import_usd(str(tmp_path / "bad.usda"), frames=[1001])
    instancer_stage(tmp_path / "bad2.usda", [(0, 0, 0), (1, 0, 0)], [0, 0], scales=[(1, 1, 1)])
    with pytest.raises(AssetError, match=r"bad2.usda: PointInstancer '/World/rocks': scales has 1 entries but "
                                         r"protoIndices has 2; author one per instance or none"):
        import_usd(str(tmp_path / "bad2.usda"), frames=[1001])
    instancer_stage(tmp_path / "bad3.usda", [(0, 0, 0), (1, 0, 0)], [0, 5])
    with pytest.raises(AssetError, match=r"bad3.usda: PointInstancer '/World/rocks': protoIndices reference "
                                         r"prototype 5 but the prototypes relationship has 2 target"):
        import_usd(str(tmp_path / "bad3.usda"), frames=[1001])


def test_liquid_poured_on_instanced_colliders_stays_outside(tmp_path):
    """Three instanced blocks (one rotated, one scaled) under a falling sheet of liquid: no particle
    deeper than a cell inside any instance."""
    rot = np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)
    stage = instancer_stage(tmp_path / "pour.usda", [(0.15, 0.2, 0.1), (0.4, 0.2, 0.1), (0.65, 0.2, 0.1)], [0, 0, 0],
                            orient=[(1, 0, 0, 0), rot, (1, 0, 0, 0)], scales=[(1.5, 1.5, 1.5)] * 3)
    w = cube(stage, "/World/water", 1.0)
    UsdGeom.Xformable(w).AddTranslateOp().Set(Gf.Vec3d(0.4, 0.2, 0.3))
    UsdGeom.Xformable(w).AddScaleOp().Set(Gf.Vec3f(0.32, 0.1, 0.04))
    w.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    stage.GetRootLayer().Save()
    (tmp_path / "pour.toml").write_text(
        '[scene]\nname = "pour"\nframes = "1001-1008"\n[domain]\nlo = [0, 0, 0]\nhi = [0.8, 0.4, 0.4]\n'
        'dx = 0.025\n[[usd]]\npath = "pour.usda"\n')
    cache = str(tmp_path / "cache")
    bake(load_scene(str(tmp_path / "pour.toml")), BakeOptions(cache=cache))
    desc_inst = usd_instances(stage)
    out = Usd.Stage.Open(os.path.join(cache, "pour.usda"))
    pts = UsdGeom.Points(out.GetPrimAtPath("/fluid/particles")).GetPointsAttr()
    for f in range(1001, 1009):
        x = np.asarray(pts.Get(f), float)
        assert len(x) > 300
        for m in desc_inst:  # instance-local coordinates: the cube is |u| < 0.05
            u = (x - m[3, :3]) @ np.linalg.inv(m[:3, :3])
            deep = (np.abs(u) < 0.05 - 0.025 / 1.5).all(axis=1)
            assert not deep.any(), f
    assert np.asarray(pts.Get(1008))[:, 2].max() < 0.26
