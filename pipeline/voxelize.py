"""Collider meshes -> OpenVDB level sets (written as ``.vdb``) -> dense SDF arrays for the solver.

The level set comes from ``FloatGrid.createLevelSetFromPolygons`` on the collider's world-space
triangles, in an index space aligned with the simulation grid: voxel (i, j, k) sits at
``domain.lo + (i, j, k) * dx / oversample``.

**Narrow band.** OpenVDB only stores distances within ``half_width`` voxels of the surface; beyond
it a level set reads ``+background`` outside and ``-background`` inside (background =
``half_width * voxel``). The solver needs a usable distance and normal further out (fast particles, thick
colliders), so :func:`dense_sdf` keeps the exact band values and extends them outside the band with a
Euclidean distance transform of the inside/outside mask (``scipy.ndimage.distance_transform_edt``),
clamped to stay beyond the band (|phi| >= background): the extension is exact to about one voxel,
monotone, and continuous with the band. The written ``.vdb`` holds only the true narrow band.

**Animation.** A collider whose poses only translate is voxelized once (pose of the first frame); the
solver moves it with the per-frame translation velocity. Otherwise every pose is voxelized
(``name.1001.vdb``, ...) and, within a frame, the snapshot moves with the translation velocity of
its centroid (rotation inside one frame is not represented).
"""
from __future__ import annotations

import logging
import re

import numpy as np
from scipy import ndimage

from . import vdb as vdbio
from .geometry import SAFE_CELLS, MeshDesc, winding_number

log = logging.getLogger(__name__)


def safe_name(name: str) -> str:
    """File-system-safe version of a prim path or label (``/World/tank`` -> ``World_tank``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "collider"


def index_space(lo, hi, dx: float, oversample: int):
    """(origin [m], voxel [m], shape) of the voxel lattice covering the node box [lo, hi]."""
    lo = np.asarray(lo, float)
    voxel = dx / oversample
    n = np.ceil((np.asarray(hi, float) - lo) / voxel - 1e-9).astype(int) + 1
    return lo, float(voxel), tuple(int(k) for k in n)


def mesh_level_set(mesh: MeshDesc, frame: int | None, origin, voxel: float, half_width: float):
    """Level-set ``FloatGrid`` (name ``surface``) of ``mesh`` at ``frame``'s pose.

    By ``mesh.attrs["topology"]`` (see :func:`pipeline.geometry.prepare_mesh`): ``closed`` meshes go
    through OpenVDB (``createLevelSetFromPolygons``); ``bridged`` ones get the sign of the generalized
    winding number (w > 1/2) and the distance min(distance to the mesh, distance to the w = 1/2
    interface, which bridges holes); ``shell`` ones are the slab ``thickness`` behind their faces
    (side from the winding number's sign, w > 0 behind). Any of them thinner than ``SAFE_CELLS`` grid
    cells (thickness estimate ``max(2 * deepest inside distance, 2 V / A)``) is thickened to that
    (``phi <- min(phi, d - delta)``, d the distance to the mesh), see :func:`check_resolved`. The
    grid's metadata records ``marangoni_thickness`` and ``marangoni_thickened`` [m].
    """
    if mesh.attrs.get("instances"):
        return _instanced_level_set(mesh, origin, voxel, half_width)
    pts = mesh.world_points(frame)
    tris = np.asarray(mesh.triangles, np.int64)
    topo = mesh.attrs.get("topology", "closed")
    dx = float(mesh.attrs.get("dx", 0.0) or 0.0)
    safe = SAFE_CELLS * dx
    bg = float(half_width) * voxel
    area = _area(pts, tris)
    if topo == "closed":
        g = vdbio.level_set_from_mesh(pts, tris, origin, voxel, half_width)
        lo_v, hi_v = g.evalMinMax() if g.activeVoxelCount() else (bg, bg)
        depth = bg if lo_v <= -bg * (1 - 1e-6) else max(-float(lo_v), 0.0)
        vol = abs(_volume(pts, tris))
        t_est = max(2.0 * depth, 2.0 * vol / area if area > 0 else 0.0)
        if safe and t_est < safe and area / (voxel / 4) ** 2 * 8 < 2e7:  # sub-voxel check of the depth
            gf = vdbio.level_set_from_mesh(pts, tris, origin, voxel / 4, half_width)
            if gf.activeVoxelCount():
                t_est = max(t_est, 2.0 * max(-float(gf.evalMinMax()[0]), 0.0))
        if not safe or t_est >= safe:
            return _tag(g, t_est, 0.0)
    delta_max = max(safe, float(mesh.attrs.get("thickness", 0.0) or 0.0))
    hw = float(half_width) + delta_max / voxel + 2.0
    g0 = vdbio.level_set_from_mesh(pts, tris, origin, voxel, hw)
    org = np.asarray(origin, float)
    ilo = np.floor((pts.min(axis=0) - org) / voxel).astype(int) - int(np.ceil(hw)) - 1
    ihi = np.ceil((pts.max(axis=0) - org) / voxel).astype(int) + int(np.ceil(hw)) + 1
    shape = tuple(int(c) for c in ihi - ilo + 1)
    raw = vdbio.to_dense(g0, ilo, shape).astype(np.float64)
    d = np.abs(raw)
    near = d < hw * voxel * (1 - 1e-6)
    d = np.where(near, d, np.inf)
    centres = org + (np.indices(shape).reshape(3, -1).T + ilo) * voxel
    if topo == "closed":
        phi = np.where(near, raw, np.where(raw < 0, -np.inf, np.inf))
    elif topo == "shell":
        t = float(mesh.attrs.get("thickness", 0.0) or 0.0) or safe
        w = np.zeros(d.size)
        idx = np.flatnonzero(near.reshape(-1))
        w[idx] = winding_number(pts, tris, centres[idx])
        sd = np.where(w.reshape(shape) > 0.0, -d, d)
        phi = np.abs(sd + 0.5 * t) - 0.5 * t
        phi = np.where(near, phi, np.inf)
        vol = 0.5 * t * area  # so that 2 V / A = t for a one-sided sheet
    else:  # bridged
        w = winding_number(pts, tris, centres).reshape(shape)
        inside = w > 0.5
        d_in = ndimage.distance_transform_edt(inside) * voxel
        d_out = ndimage.distance_transform_edt(~inside) * voxel
        iface = np.where(inside, d_in, d_out) - 0.5 * voxel
        phi = np.where(inside, -1.0, 1.0) * np.minimum(d, np.maximum(iface, 0.0))
        vol = float(inside.sum()) * voxel ** 3
    if topo != "closed":
        inner = phi[phi < 0]
        depth = float(-inner.min()) if inner.size else 0.0
        t_est = max(2.0 * depth, 2.0 * vol / area if area > 0 else 0.0)
    delta = 0.0
    if safe and t_est < safe:
        delta = 0.5 * (safe - t_est)
        phi = np.minimum(phi, d - delta)
    phi = np.clip(phi, -bg, bg)
    g = vdbio.vdb.FloatGrid(background=bg)
    g.copyFromArray(np.ascontiguousarray(phi, np.float32), ijk=tuple(int(c) for c in ilo), tolerance=0.0)
    g.prune()
    g.transform = vdbio.linear_transform(origin, voxel)
    g.gridClass = vdbio.vdb.GridClass.LEVEL_SET
    g.name = "surface"
    return _tag(g, t_est, delta)


def _instanced_level_set(mesh: MeshDesc, origin, voxel: float, half_width: float):
    """PointInstancer prototype: its level set is built once in its own space (voxel = ``voxel`` / the
    largest instance scale) and resampled (trilinear) into the world lattice at every instance
    (distances times the instance's smallest scale); the union is the pointwise minimum."""
    from .emit import sample_trilinear

    mats = mesh.instance_matrices()
    sv = np.array([np.linalg.svd(m[:3, :3], compute_uv=False) for m in mats])
    pvox = voxel / float(sv.max())
    attrs = {k: v for k, v in mesh.attrs.items() if k not in ("instances", "instance_ids")}
    if attrs.get("dx"):
        attrs["dx"] = attrs["dx"] / float(sv.max())
    if attrs.get("thickness"):
        attrs["thickness"] = attrs["thickness"] / float(sv.min())
    proto = MeshDesc(mesh.name, mesh.source, mesh.role, mesh.points, mesh.triangles, mesh.frames[:1],
                     np.eye(4)[None], attrs)
    porg = mesh.points.min(axis=0) - (half_width + 4) * pvox
    gp = mesh_level_set(proto, None, porg, pvox, half_width)
    box = vdbio.active_bbox(gp)
    pad = int(np.ceil(half_width)) + 2
    p0 = np.asarray(box[0]) - pad
    pshape = tuple(int(c) for c in np.asarray(box[1]) - box[0] + 1 + 2 * pad)
    psdf = dense_sdf(gp, pshape, p0)
    porigin = porg + p0 * pvox
    bg = float(half_width) * voxel
    org = np.asarray(origin, float)
    wpts = mesh.world_points()
    ilo = np.floor((wpts.min(axis=0) - org) / voxel).astype(int) - pad
    ihi = np.ceil((wpts.max(axis=0) - org) / voxel).astype(int) + pad
    phi = np.full(tuple(int(c) for c in ihi - ilo + 1), bg)
    nv = len(mesh.points)
    for i, m in enumerate(mats):
        pi = wpts[i * nv:(i + 1) * nv]
        a = np.floor((pi.min(axis=0) - org) / voxel).astype(int) - pad - ilo
        b = np.ceil((pi.max(axis=0) - org) / voxel).astype(int) + pad - ilo
        idx = np.indices(tuple(b - a + 1)).reshape(3, -1).T + a
        centres = org + (idx + ilo) * voxel
        local = (centres - m[3, :3]) @ np.linalg.inv(m[:3, :3])
        v = np.minimum(sample_trilinear(psdf, porigin, pvox, local) * sv[i].min(), bg)
        sl = tuple(slice(a[k], b[k] + 1) for k in range(3))
        phi[sl] = np.minimum(phi[sl], v.reshape(tuple(b - a + 1)))
    g = vdbio.vdb.FloatGrid(background=bg)
    g.copyFromArray(np.ascontiguousarray(np.clip(phi, -bg, bg), np.float32), ijk=tuple(int(c) for c in ilo),
                    tolerance=0.0)
    g.prune()
    g.transform = vdbio.linear_transform(origin, voxel)
    g.gridClass = vdbio.vdb.GridClass.LEVEL_SET
    g.name = "surface"
    s = float(sv.min())
    return _tag(g, float(gp["marangoni_thickness"]) * s, float(gp["marangoni_thickened"]) * s)


def _tag(g, t_est: float, delta: float):
    g["marangoni_thickness"] = float(t_est)
    g["marangoni_thickened"] = float(delta)
    return g


def _area(p, t) -> float:
    return float(0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1).sum())


def _volume(p, t) -> float:
    return float(np.einsum("ij,ij->i", p[t[:, 0]], np.cross(p[t[:, 1]], p[t[:, 2]])).sum() / 6.0)


def crop_box(grids, shape, pad: int) -> tuple:
    """(ijk0, sub_shape) of the index box holding every grid's active voxels plus ``pad`` voxels,
    clipped to [0, shape). Outside it a collider is at least ``pad`` voxels away (the solver reads
    points outside a collider's SDF grid as far outside)."""
    boxes = [vdbio.active_bbox(g) for g in grids]
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return (0, 0, 0), (2, 2, 2)
    lo = np.maximum(np.min([b[0] for b in boxes], axis=0) - pad, 0)
    hi = np.minimum(np.max([b[1] for b in boxes], axis=0) + pad, np.asarray(shape) - 1)
    hi = np.maximum(hi, lo + 1)
    return tuple(int(c) for c in lo), tuple(int(c) for c in hi - lo + 1)


def dense_sdf(grid, shape, ijk0=(0, 0, 0)) -> np.ndarray:
    """(nx, ny, nz) float64 signed distance [m] over the index box starting at ``ijk0`` with
    ``shape`` voxels, band extended (module doc)."""
    h = vdbio.voxel_size(grid)
    bg = float(grid.background)
    phi = vdbio.to_dense(grid, ijk0, shape).astype(np.float64)
    inside = phi < 0
    band = np.abs(phi) < bg * (1 - 1e-6)
    if band.all():
        return phi
    if not inside.any():
        return np.maximum(phi, bg)
    if inside.all():
        return np.minimum(phi, -bg)
    d_out = ndimage.distance_transform_edt(~inside) * h  # outside voxels: distance to the inside
    d_in = ndimage.distance_transform_edt(inside) * h
    ext = np.where(inside, -np.maximum(d_in - h, bg), np.maximum(d_out - h, bg))
    return np.where(band, phi, ext)


def collider_velocity(mesh: MeshDesc, frame: int, fps: float) -> tuple:
    """Translation velocity [m/s] of ``mesh`` over [frame, frame + 1] (centroid finite difference)."""
    if not mesh.animated:
        return (0.0, 0.0, 0.0)
    c0 = mesh.world_points(frame).mean(axis=0)
    c1 = mesh.world_points(frame + 1).mean(axis=0)
    return tuple(float(v) for v in (c1 - c0) * fps)


def check_resolved(grid, mesh: MeshDesc, shape) -> int:
    """Warn when ``mesh`` had to be thickened (it was thinner than ``SAFE_CELLS`` grid cells, so liquid
    could have passed through it); returns the number of voxels inside the level set.

    The thickness is a property of the mesh, not of how much of it lies inside the domain (a large
    board half outside the box is not thin).
    """
    dx = float(mesh.attrs.get("dx", 0.0) or 0.0) or vdbio.voxel_size(grid)
    t = float(grid["marangoni_thickness"]) if "marangoni_thickness" in grid else None
    delta = float(grid["marangoni_thickened"]) if "marangoni_thickened" in grid else 0.0
    if delta > 0 and t is not None:
        log.warning("voxelize: collider '%s' (%s) is %.2g grid cells thick (%.3g m, dx %.3g m): liquid could pass "
                    "through it, so it is thickened to %g cells (its surface moves out by %.2g cells); make it at "
                    "least %g cells thick or lower domain.dx to keep its exact shape", mesh.name, mesh.source,
                    t / dx, t, dx, SAFE_CELLS, delta / dx, SAFE_CELLS)
    lo, hi = vdbio.active_bbox(grid) or ((0, 0, 0), (0, 0, 0))
    return int((vdbio.to_dense(grid, lo, np.asarray(hi) - lo + 1) < 0).sum())


ANGLE_GRID = "contact_angle"
"""Name of the ``FloatGrid`` [degrees] beside a collider's level set when its contact angle varies over it."""


def contact_angle_grid(mesh: MeshDesc, frame: int | None, level_set, default: float):
    """``FloatGrid`` ``contact_angle`` [degrees] on ``level_set``'s voxels (same transform) from the
    collider's angle pattern :attr:`MeshDesc.angles` (``primvars:marangoni:contactAngle``), or None when
    it has none: at every narrow-band voxel the angle of the closest point on the mesh (barycentric
    between the triangle's corner values, so uniform primvars give each face's angle up to its edges
    and vertex primvars vary linearly), elsewhere the background ``default`` (the collider's scalar
    ``contact_angle``). The solver reads it multilinearly at each wetted facet
    (:attr:`solver.state.Collider.contact_angle_grid`)."""
    if mesh.angles is None:
        return None
    import trimesh

    box = vdbio.active_bbox(level_set)
    if box is None:
        return None
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    shape = tuple(int(c) for c in hi - lo + 1)
    phi = vdbio.to_dense(level_set, lo, shape)
    band = np.abs(phi) < float(level_set.background) * (1 - 1e-6)
    pts = vdbio.transform_origin(level_set) + (np.argwhere(band) + lo) * vdbio.voxel_size(level_set)
    corners, vals = (np.asarray(a, np.float64) for a in mesh.angles)
    if mesh.attrs.get("instances"):
        mats = mesh.instance_matrices()
    else:
        mats = [mesh.matrices[0 if frame is None else mesh.pose_index(frame)]]
    cw = np.concatenate([corners @ m[:3, :3] + m[3, :3] for m in mats])
    vw = np.concatenate([vals] * len(mats))
    soup = trimesh.Trimesh(vertices=cw.reshape(-1, 3), faces=np.arange(cw.shape[0] * 3).reshape(-1, 3),
                           process=False)
    cp, _dist, tri = trimesh.proximity.closest_point(soup, pts)
    bary = trimesh.triangles.points_to_barycentric(cw[tri], cp)
    dense = np.full(shape, float(default), np.float64)
    dense[band] = np.clip((bary * vw[tri]).sum(axis=1), vw.min(), vw.max())
    return vdbio.scalar_grid(dense, level_set, tuple(int(c) for c in lo), name=ANGLE_GRID, background=float(default))
