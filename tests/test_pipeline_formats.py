"""Write -> read round trips of every format the pipeline writes (VDB, USD Points + top-level stage,
checkpoints) and the geometry helpers behind them (voxelized SDF, emitter lattice, surfacing)."""
from __future__ import annotations

import os

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdVol

from pipeline import cache, emit, surface, usd_export, vdb, voxelize
from pipeline.errors import CacheError
from pipeline.obj_import import box_mesh
from pipeline.scene import SurfaceConfig
from pipeline.simulate import particles_from, state_arrays
from solver.state import Particles


# ------------------------------------------------------------------------------------------------ VDB


def sphere_phi(n, h, origin, centre, radius):
    ax = [origin[a] + np.arange(n) * h for a in range(3)]
    X = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1)
    return (np.linalg.norm(X - centre, axis=-1) - radius).astype(np.float32)


def test_vdb_round_trip_names_class_transform_values(tmp_path):
    h, origin = 0.05, np.array([-1.0, 0.5, 2.0])
    phi = sphere_phi(24, h, origin, origin + 0.6, 0.35)
    ls = vdb.level_set_from_dense(phi, origin, h)
    vel = np.zeros(phi.shape + (3,), np.float32)
    band = np.abs(phi) < 3 * h
    vel[band] = (1.0, -2.0, 0.5)
    vg = vdb.vector_grid(vel, ls)
    temp = np.where(band, 300.0, 0.0).astype(np.float32)
    tg = vdb.scalar_grid(temp, ls, name="temperature")
    path = str(tmp_path / "surface.1001.vdb")
    vdb.write(path, [ls, vg, tg], {"frame": 1001, "dx": h, "solver_version": "0.1.0", "cache_key": "abc"})
    assert not [n for n in os.listdir(tmp_path) if n != "surface.1001.vdb"]  # no temporaries left
    grids, meta = vdb.read(path)
    assert set(grids) == {"surface", "vel", "temperature"}
    assert meta["creator"] == "Marangoni" and meta["frame"] == 1001 and meta["cache_key"] == "abc"
    assert meta["dx"] == pytest.approx(h)
    s, v, t = grids["surface"], grids["vel"], grids["temperature"]
    assert s.gridClass == "level set" and s.background == pytest.approx(3 * h)
    assert v.vectorType == "contravariant relative" and isinstance(v, vdb.vdb.Vec3SGrid)
    for g in (s, v, t):
        np.testing.assert_allclose(vdb.transform_origin(g), origin, atol=1e-12)
        assert vdb.voxel_size(g) == pytest.approx(h)
    back = vdb.to_dense(s, (0, 0, 0), phi.shape)
    np.testing.assert_array_equal(back[band], phi[band])  # band values exact
    assert (back[~band & (phi < 0)] == np.float32(-3 * h)).all()  # interior flood-filled
    assert (back[~band & (phi > 0)] == np.float32(3 * h)).all()
    np.testing.assert_array_equal(vdb.to_dense(v, (0, 0, 0), phi.shape), vel)
    np.testing.assert_array_equal(vdb.to_dense(t, (0, 0, 0), phi.shape), temp)
    assert s.activeVoxelCount() == band.sum()


def test_voxelized_box_sdf_matches_analytic_beyond_the_band():
    m = box_mesh("box", "t", "collider", (0.2, 0.2, 0.2, 0.6, 0.7, 0.5), {})
    origin, voxel, shape = voxelize.index_space((0, 0, 0), (1, 1, 1), 0.05, 1)
    g = voxelize.mesh_level_set(m, None, origin, voxel, 3.0)
    sdf = voxelize.dense_sdf(g, shape)
    ax = np.arange(shape[0]) * voxel
    X = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1)
    lo, hi = np.array([0.2, 0.2, 0.2]), np.array([0.6, 0.7, 0.5])
    q = np.maximum(lo - X, X - hi)
    exact = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    assert (np.sign(sdf) == np.sign(exact))[np.abs(exact) > 1e-6].all()
    band = np.abs(exact) < 2.5 * voxel
    assert np.abs(sdf - exact)[band].max() < 0.1 * voxel
    # extension beyond the narrow band: within about a voxel and never inside the band values
    assert np.abs(sdf - exact)[~band].max() < 1.5 * voxel
    far = np.abs(exact) > 3.5 * voxel
    assert (np.abs(sdf[far]) >= 3 * voxel * (1 - 1e-6)).all()


# ---------------------------------------------------------------------------------------- checkpoints


def random_particles(n=50, seed=1):
    rng = np.random.default_rng(seed)
    p = Particles.create(rng.random((n, 3)), 1000.0, v=rng.normal(size=(n, 3)), vol0=1e-6, first_id=7)
    p.C[:] = rng.normal(size=p.C.shape)
    p.J[:] = 1 + 0.01 * rng.normal(size=n)
    p.permute(rng.permutation(n))
    return p


def test_checkpoint_round_trip_is_bit_identical_and_deterministic(tmp_path):
    p = random_particles()
    data = cache.npz_bytes(state_arrays(p, 1005, 0.1666, 57))
    assert data == cache.npz_bytes(state_arrays(p.copy(), 1005, 0.1666, 57))  # byte-deterministic
    path = str(tmp_path / "state.1005.npz")
    cache.atomic_write_bytes(path, data)
    q, frame, t, next_id = particles_from(cache.load_npz_verified(path, cache.sha256_bytes(data), "checkpoint"))
    assert (frame, t, next_id) == (1005, 0.1666, 57)
    for k, a in p.arrays().items():
        b = getattr(q, k)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), k


def test_corrupted_or_truncated_checkpoint_is_never_loaded(tmp_path):
    p = random_particles()
    data = cache.npz_bytes(state_arrays(p, 1002, 0.04, 57))
    digest = cache.sha256_bytes(data)
    path = tmp_path / "state.1002.npz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CacheError, match=r"state.1002.npz: checkpoint of frame 1002 is corrupted or truncated"):
        cache.load_npz_verified(str(path), digest, "checkpoint of frame 1002")
    flipped = bytearray(data)
    flipped[-100] ^= 1
    path.write_bytes(bytes(flipped))
    with pytest.raises(CacheError, match="it was not loaded"):
        cache.load_npz_verified(str(path), digest, "checkpoint of frame 1002")


# ------------------------------------------------------------------------------------------------ USD


def write_clip_sequence(folder, counts, fps=24.0, start=1001):
    rng = np.random.default_rng(3)
    data = {}
    for i, n in enumerate(counts):
        f = start + i
        x = rng.random((n, 3))
        v = rng.normal(size=(n, 3))
        ids = rng.permutation(100)[:n].astype(np.int64)
        data[f] = (x, v, ids)
        usd_export.write_points(str(folder / f"points.{f}.usdc"), f, fps, x, v, np.full(n, 0.02), ids,
                                {"J": np.ones(n), "material": np.zeros(n, np.int32)})
    return data


@pytest.mark.parametrize("contiguous", [True, False])
def test_usd_points_clips_volume_and_metadata(tmp_path, contiguous):
    counts = [3, 5, 4, 6]
    data = write_clip_sequence(tmp_path, counts)
    frames = sorted(data) if contiguous else [1001, 1002, 1004]
    vdbs = {f: f"../surf/surface.{f}.vdb" for f in frames}
    top = tmp_path / "fluid.usda"
    text, _ = usd_export.write_top_level(str(top), "fluid", 24.0, frames, ".", vdbs)
    top.write_bytes(text)
    stage = Usd.Stage.Open(str(top))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 24 and stage.GetFramesPerSecond() == 24
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (frames[0], frames[-1])
    assert stage.GetDefaultPrim().GetPath() == "/fluid"
    assert UsdGeom.StageHasAuthoredMetersPerUnit(stage)
    assert all(stage.HasAuthoredMetadata(k) for k in ("upAxis", "timeCodesPerSecond", "framesPerSecond",
                                                      "startTimeCode", "endTimeCode", "defaultPrim"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    for f in frames:
        x, v, ids = data[f]
        order = np.argsort(ids)
        got = np.asarray(pts.GetPointsAttr().Get(f))
        np.testing.assert_allclose(got, x[order].astype(np.float32))
        np.testing.assert_allclose(np.asarray(pts.GetVelocitiesAttr().Get(f)), v[order].astype(np.float32))
        assert list(pts.GetIdsAttr().Get(f)) == sorted(ids.tolist())
        assert len(pts.GetWidthsAttr().Get(f)) == len(ids)
        assert UsdGeom.PrimvarsAPI(pts).GetPrimvar("J").Get(f) is not None
    if contiguous:
        assert Usd.ClipsAPI(pts.GetPrim()).GetClipTemplateAssetPath() == "./points.####.usdc"
        assert os.path.exists(tmp_path / "points.manifest.usda")
    vol = UsdVol.Volume(stage.GetPrimAtPath("/fluid/surface"))
    assert set(vol.GetFieldPaths()) == {"surface", "vel"}
    sdf = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPath("surface")))
    assert sdf.GetFieldNameAttr().Get() == "surface" and sdf.GetFieldClassAttr().Get() == "levelSet"
    for f in frames:
        assert sdf.GetFilePathAttr().Get(f).path == vdbs[f]
    velf = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPath("vel")))
    assert velf.GetFieldDataTypeAttr().Get() == "float3"


def test_root_entry_layer_sublayers_export(tmp_path):
    data = write_clip_sequence(tmp_path / ".", [2, 2])
    sub = tmp_path / "export"
    sub.mkdir()
    for f in data:
        os.replace(tmp_path / f"points.{f}.usdc", sub / f"points.{f}.usdc")
    text, _ = usd_export.write_top_level(str(sub / "fluid.usda"), "fluid", 30.0, sorted(data), ".", None)
    (sub / "fluid.usda").write_bytes(text)
    (tmp_path / "fluid.usda").write_bytes(usd_export.root_layer_text("fluid", 30.0, 1001, 1002, "export/fluid.usda"))
    stage = Usd.Stage.Open(str(tmp_path / "fluid.usda"))
    assert stage.GetTimeCodesPerSecond() == 30 and UsdGeom.GetStageUpAxis(stage) == "Z"
    assert stage.GetDefaultPrim().GetPath() == "/fluid"
    assert len(UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr().Get(1002)) == 2


# ------------------------------------------------------------------------------------- emit, surface


def test_emitter_lattice_is_deterministic_and_fills_the_volume():
    m = box_mesh("b", "t", "emitter", (0.1, 0.1, 0.1, 0.3, 0.2, 0.4), {})
    s = emit.lattice_spacing(0.05, 8)
    a = emit.sample_mesh(m, (0, 0, 0), s, 0.5, [0, 0])
    b = emit.sample_mesh(m, (0, 0, 0), s, 0.5, [0, 0])
    c = emit.sample_mesh(m, (0, 0, 0), s, 0.5, [1, 0])
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()
    assert len(a) == pytest.approx(0.2 * 0.1 * 0.3 / s ** 3, rel=0.02)
    assert (a.min(axis=0) > 0.1).all() and (a.max(axis=0) < [0.3, 0.2, 0.4]).all()


def test_surface_of_a_particle_ball():
    s = 0.02
    ax = np.arange(-0.2, 0.2 + 1e-9, s)
    X = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    X = X[np.linalg.norm(X, axis=1) < 0.15] + 0.5
    v = np.tile([0.0, 0.0, -1.0], (len(X), 1))
    cfg = SurfaceConfig()
    grids = surface.surface_grids(X, v, np.full(len(X), s ** 3), (0, 0, 0), 0.04, cfg)
    ls, vel = grids
    assert ls.name == "surface" and vel.name == "vel" and ls.gridClass == "level set"
    pts, _, _ = ls.convertToPolygons(isovalue=0.0)
    r = np.linalg.norm(np.asarray(pts) - 0.5, axis=1)
    assert abs(np.median(r) - (0.15 + s / 2)) < 0.75 * s  # surface sits about half a spacing out
    acc = vel.getConstAccessor()
    ijk = tuple(int(round(c)) for c in ls.transform.worldToIndex((0.5, 0.5, 0.5 + np.median(r))))
    np.testing.assert_allclose(acc.getValue(ijk), (0, 0, -1), atol=1e-6)
    assert surface.surface_grids(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), (0, 0, 0), 0.04, cfg)[0] \
        .activeVoxelCount() == 0


def test_top_level_stage_in_y_up_centimetres(tmp_path):
    data = write_clip_sequence(tmp_path, [4, 4])
    top = tmp_path / "fluid.usda"
    text, _ = usd_export.write_top_level(str(top), "fluid", 24.0, sorted(data), ".", None,
                                         up_axis="Y", meters_per_unit=0.01)
    top.write_bytes(text)
    stage = Usd.Stage.Open(str(top))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    prim = stage.GetPrimAtPath("/fluid/particles")
    m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(1002))
    x, _, ids = data[1002]
    local = np.asarray(UsdGeom.Points(prim).GetPointsAttr().Get(1002), float)
    world = local @ m[:3, :3] + m[3, :3]
    want = x[np.argsort(ids)] @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) * 100.0  # Z-up m -> Y-up cm
    np.testing.assert_allclose(world, want, rtol=1e-6, atol=1e-4)
