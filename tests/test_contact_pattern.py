"""A contact angle that varies over a collider (issue 11): the USD primvar
``primvars:marangoni:contactAngle`` (uniform / vertex / faceVarying) → the voxelize stage's
``contact_angle`` FloatGrid beside the collider's level set (a real .vdb written and read back) →
``Collider.contact_angle_grid`` → θ at every wetted facet; and the physics: a drop placed on the
border of a wetting and a non-wetting patch moves onto the wetting one."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import flat_collider
from solver import Collider
from solver.errors import InputError
from solver.integrators import driver
from solver.surface.surface_step import SurfaceOptions, SurfaceStage, make_surfaces

pytestmark = pytest.mark.usefixtures("one_thread")


def _slab_stage(path, interp="uniform", values=None, boundary="slip", count_off=0):
    """A USD stage: a slab collider (2 × 2 × 0.4 m, top at z = 0, triangles of a 3× subdivided box)
    with the contact-angle primvar (``values(face centroids, points)`` → array), and an emitter cube."""
    import trimesh
    from pxr import Sdf, UsdGeom, UsdPhysics, Vt, Gf
    from test_pipeline_import import cube, emitter, make_stage

    box = trimesh.creation.box(extents=(2.0, 2.0, 0.4))
    for _ in range(3):
        box = box.subdivide()
    pts = box.vertices + np.array([0.0, 0.0, -0.2])
    stage = make_stage(path)
    UsdGeom.Xform.Define(stage, "/World")
    m = UsdGeom.Mesh.Define(stage, "/World/table")
    m.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts]))
    m.CreateFaceVertexCountsAttr([3] * len(box.faces))
    m.CreateFaceVertexIndicesAttr([int(i) for i in box.faces.reshape(-1)])
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    prim = m.GetPrim()
    UsdPhysics.CollisionAPI.Apply(prim)
    prim.CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set(boundary)
    cen = pts[box.faces].mean(axis=1)
    vals = values(cen, pts) if values else np.where(cen[:, 0] < 0.0, 60.0, 120.0)
    vals = np.asarray(vals, float)[: len(vals) - count_off]
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("marangoni:contactAngle", Sdf.ValueTypeNames.FloatArray,
                                                 getattr(UsdGeom.Tokens, interp))
    pv.Set(Vt.FloatArray([float(v) for v in vals]))
    e = cube(stage, "/World/drop", size=0.2)
    xf = UsdGeom.Xformable(e.GetPrim())
    xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.5))
    emitter(e.GetPrim())
    stage.GetRootLayer().Save()
    return path


def _import(tmp_path, path):
    from pipeline.assets import import_scene
    from test_pipeline_import import _scene_with
    desc = import_scene(_scene_with(tmp_path, path))
    (col,) = desc.colliders
    return desc, col


def _angle_at(grid, pts):
    """The FloatGrid's value at world points (nearest voxel), (M,)."""
    from pipeline import vdb as vdbio
    o, h = vdbio.transform_origin(grid), vdbio.voxel_size(grid)
    ijk = np.rint((np.asarray(pts) - o) / h).astype(int)
    acc = grid.getConstAccessor()
    return np.array([acc.getValue(tuple(int(c) for c in q)) for q in ijk])


def test_a_uniform_primvar_becomes_the_angle_grid_of_the_collider_vdb(tmp_path):
    """θ = 60° on the faces with x < 0 and 120° elsewhere: the imported corners carry their face's
    angle; the voxelize grid, written to a .vdb and read back, is 60° on the top's x < 0 half and 120°
    on the other (away from the border), and 90° (the background) far from the mesh; the ColliderSet
    hands the solver a Collider whose angle grid has the same values on its SDF samples."""
    from pipeline import vdb as vdbio
    from pipeline import voxelize
    from pipeline.simulate import ColliderSet

    desc, col = _import(tmp_path, _slab_stage(tmp_path / "pattern.usda"))
    corners, vals = col.angles
    assert corners.shape[1:] == (3, 3) and vals.shape == corners.shape[:2]
    left = corners.mean(axis=1)[:, 0] < 0.0
    assert np.all(vals[left] == 60.0) and np.all(vals[~left] == 120.0)
    origin, voxel = np.array([-1.5, -1.5, -1.0]), 0.05
    g = voxelize.mesh_level_set(col, None, origin, voxel, 3.0)
    ga = voxelize.contact_angle_grid(col, None, g, 90.0)
    assert ga.name == "contact_angle"
    out = tmp_path / "vox"
    out.mkdir()
    vdbio.write(str(out / "table.vdb"), [g, ga], {"frame": 1001})
    grids, _ = vdbio.read(str(out / "table.vdb"))
    back = grids["contact_angle"]
    top = np.array([[x, y, 0.0] for x in (-0.8, -0.5, -0.2) for y in (-0.5, 0.0, 0.5)])
    np.testing.assert_allclose(_angle_at(back, top), 60.0, atol=1e-4)
    np.testing.assert_allclose(_angle_at(back, top * [-1, 1, 1]), 120.0, atol=1e-4)
    assert back.background == pytest.approx(90.0)
    assert _angle_at(back, [[0.0, 0.0, 0.9]])[0] == pytest.approx(90.0)
    # the simulate stage's reader
    entry = {"name": col.name, "files": ["table.vdb"], "offsets": [], "origin": origin.tolist(), "voxel": voxel,
             "shape": [61, 61, 41], "boundary": "slip", "friction": 0.0, "contact_angle": 90.0,
             "angle_pattern": True}
    (out / "colliders.json").write_text(json.dumps({"colliders": [entry]}))
    (c,) = ColliderSet(str(out), desc, 24.0, 1001).at(1001)
    assert c.contact_angle_grid is not None and c.contact_angle_grid.shape == c.sdf.shape and c.wets
    from solver.surface.wetting import multilinear
    th = multilinear(c.contact_angle_grid, c.origin, c.spacing, np.r_[top, top * [-1, 1, 1]])[0]
    np.testing.assert_allclose(th, [60.0] * 9 + [120.0] * 9, atol=1e-4)


@pytest.mark.parametrize("interp", ["vertex", "faceVarying"])
def test_vertex_and_face_varying_primvars_interpolate_over_the_faces(tmp_path, interp):
    """θ = 90 + 40 x [degrees] given at the points (vertex) or at each face corner (faceVarying): the
    grid at the top surface follows the linear law (barycentric within each triangle, exact for a
    linear field) to float32 round-off."""
    from pipeline import voxelize

    def law(cen, pts):
        return 90.0 + 40.0 * pts[:, 0]

    if interp == "faceVarying":
        import trimesh
        box = trimesh.creation.box(extents=(2.0, 2.0, 0.4))
        for _ in range(3):
            box = box.subdivide()
        fv = (90.0 + 40.0 * box.vertices[box.faces.reshape(-1), 0])

        def law(cen, pts):  # noqa: F811  (one value per face-vertex)
            return fv
    _desc, col = _import(tmp_path, _slab_stage(tmp_path / f"{interp}.usda", interp=interp, values=law))
    g = voxelize.mesh_level_set(col, None, np.array([-1.5, -1.5, -1.0]), 0.05, 3.0)
    ga = voxelize.contact_angle_grid(col, None, g, 90.0)
    xs = np.array([-0.7, -0.3, 0.1, 0.45, 0.8])
    pts = np.c_[xs, np.zeros(5), np.zeros(5)]
    np.testing.assert_allclose(_angle_at(ga, pts), 90.0 + 40.0 * xs, atol=1e-3)


@pytest.mark.parametrize("kw,match", [
    ({"count_off": 1}, r"primvars:marangoni:contactAngle \(uniform\) has \d+ value\(s\) but the mesh needs \d+"),
    ({"values": lambda cen, pts: np.where(cen[:, 0] < 0, 60.0, 180.0)}, r"contactAngle\[\d+\] = 180; contact angles must"),
    ({"boundary": "sticky"}, "sticky support holds the liquid"),
])
def test_bad_angle_primvars_name_the_prim_and_the_fix(tmp_path, kw, match):
    from pipeline.errors import AssetError
    with pytest.raises(AssetError, match=match) as err:
        _import(tmp_path, _slab_stage(tmp_path / "bad.usda", **kw))
    assert "bad.usda: prim '/World/table'" in str(err.value)


def test_the_solver_refuses_bad_angle_grids():
    sdf = np.ones((4, 4))
    with pytest.raises(InputError, match="contact_angle_grid has shape"):
        Collider(sdf, (0.0, 0.0), 1.0, boundary="slip", name="c", contact_angle_grid=np.ones((3, 4)))
    with pytest.raises(InputError, match=r"contact_angle_grid\[0, 0\] = 0"):
        Collider(sdf, (0.0, 0.0), 1.0, boundary="slip", name="c", contact_angle_grid=np.zeros((4, 4)))
    with pytest.raises(InputError, match="pattern on a sticky boundary"):
        Collider(sdf, (0.0, 0.0), 1.0, boundary="sticky", name="c", contact_angle_grid=np.full((4, 4), 60.0))


def _patterned_cap(left, right):
    """The 2D 90° cap of tests/test_contact_angle.py (R = 6 cells) on a flat slip collider whose angle is
    ``left`` [deg] for x < the cap's centre and ``right`` beyond, the border under the cap's centre."""
    from validation.caps import DX, cap_scene
    model, p, floor = cap_scene(90.0, 90.0, R=6, collider=True)
    c = model.colliders[0]
    xc = float(p.x[:, 0].mean())
    ax = c.origin[0] + c.spacing * np.arange(c.sdf.shape[0])
    grid = np.where(ax[:, None] < xc, left, right) * np.ones_like(c.sdf)
    col = flat_collider(model.grid, floor, DX / 2, name="table", contact_angle_grid=grid)
    import dataclasses
    return dataclasses.replace(model, colliders=(col,)), p, floor, xc


@pytest.mark.parametrize("left,right", [(60.0, 120.0), (120.0, 60.0)])
def test_a_drop_on_the_border_of_two_patches_moves_onto_the_wetting_one(left, right):
    """θ = 60° on one side of the border, 120° on the other, the drop's centre on the border (2D, R = 6
    cells, zero gravity, 0.4 s): the wetted facets carry each side's k_w = −k cos θ, and the drop's
    centroid moves towards the 60° side (the lateral Young force (cos 60° − cos 120°) k on the drop;
    measured +0.67 dx in 0.4 s, the contact lines creep on this lattice), more than 0.3 dx; the mirrored
    pattern moves it the other way; the area within 1 %."""
    from validation.caps import DX, K
    model, p, floor, xc = _patterned_cap(left, right)
    surf, wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())
    kw = wet.k / (K * np.ones_like(wet.k))
    lside = wet.s[:, 0] < xc - DX
    rside = wet.s[:, 0] > xc + DX
    np.testing.assert_allclose(kw[lside], -math.cos(math.radians(left)), atol=1e-9)
    np.testing.assert_allclose(kw[rside], -math.cos(math.radians(right)), atol=1e-9)
    A0 = float((p.vol0 * p.J).sum())
    x0 = float((p.mass * p.x[:, 0]).sum() / p.mass.sum())
    driver.advance(model, p, 0.0, 0.4, integrator="implicit", stages=[SurfaceStage(K)])
    x1 = float((p.mass * p.x[:, 0]).sum() / p.mass.sum())
    shift = (x1 - x0) / DX
    print(f"left {left}, right {right}: centroid shift {shift:+.2f} dx")
    towards_wetting = -1.0 if left < right else 1.0
    assert towards_wetting * shift > 0.3
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01
