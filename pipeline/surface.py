"""Particles -> narrow-band level set per frame (``surface``), plus ``vel`` and scalar grids.

Method (all steps are library calls):

1. union of spheres on a voxel lattice of edge ``h = dx * voxel_scale`` aligned with the domain:
   ``phi(y) = |y - x_nearest| - r`` with ``r = radius_scale * s`` (``s`` the particle spacing,
   ``vol0**(1/3)``), nearest particles from ``scipy.spatial.cKDTree``;
2. optional Gaussian smoothing of ``phi`` (``scipy.ndimage.gaussian_filter``, sigma ``smooth`` voxels)
   to take the bumps of the spheres off;
3. zero isosurface with ``skimage.measure.marching_cubes``;
4. a true narrow-band signed distance of that closed mesh from OpenVDB
   (``FloatGrid.createLevelSetFromPolygons``, ``half_width`` voxels), named ``surface``. Union-of-spheres
   values are only distances close to the surface; re-levelling through the mesh makes the band exact;
5. ``vel`` [m/s] (and scalars) on the band voxels: a smooth-kernel average of the particles within
   ``2 r`` (weights ``(1 - (d / 2r)^2)^3``, Zhu & Bridson 2005), zero where no particle is near.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from . import vdb as vdbio
from .scene import SurfaceConfig


def particle_spacing(vol0: np.ndarray) -> float:
    """Typical particle spacing [m]: median of ``vol0**(1/3)``."""
    return float(np.median(np.cbrt(vol0))) if len(vol0) else 0.0


def surface_grids(x: np.ndarray, v: np.ndarray, vol0: np.ndarray, origin, dx: float, cfg: SurfaceConfig,
                  scalars: dict | None = None) -> list:
    """Grids of one frame: ``[surface, vel?, scalars...]`` (all share one transform).

    x, v : (N, 3) positions [m] and velocities [m/s]; vol0 : (N,) rest volumes [m^3];
    origin : (3,) domain node origin [m] (index (0,0,0)); dx : grid spacing [m];
    scalars : name -> (N,) per-particle values to splat (e.g. temperature [K]).
    With no particles the ``surface`` grid is empty (everything outside) and nothing else is written.
    """
    h = dx * cfg.voxel_scale
    origin = np.asarray(origin, float)
    if len(x) == 0:
        empty = vdbio.level_set_from_dense(np.full((1, 1, 1), cfg.half_width * h, np.float32), origin, h,
                                           half_width=cfg.half_width)
        return [empty]
    s = particle_spacing(vol0)
    r = cfg.radius_scale * s
    pad = r + (cfg.half_width + 2 + 3 * cfg.smooth) * h
    i0 = np.floor((x.min(axis=0) - pad - origin) / h).astype(int)
    i1 = np.ceil((x.max(axis=0) + pad - origin) / h).astype(int)
    shape = tuple((i1 - i0 + 1).tolist())
    axes = [origin[a] + (i0[a] + np.arange(shape[a])) * h for a in range(3)]
    y = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    tree = cKDTree(x)
    d, _ = tree.query(y, k=1, distance_upper_bound=pad)
    phi = np.minimum(d, pad) - r
    phi = phi.reshape(shape)
    if cfg.smooth > 0:
        phi = ndimage.gaussian_filter(phi, cfg.smooth, mode="nearest")
    phi[[0, -1], :, :] = phi[:, [0, -1], :] = phi[:, :, [0, -1]] = pad  # closed isosurface
    grids = [_level_set(phi, origin + i0 * h, origin, h, cfg.half_width)]
    if not (cfg.velocity or scalars):
        return grids
    ls = grids[0]
    box = vdbio.active_bbox(ls)
    if box is None:
        return grids
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    bshape = tuple((hi - lo + 1).tolist())
    band = np.abs(vdbio.to_dense(ls, lo, bshape)) < ls.background * (1 - 1e-6)
    idx = np.argwhere(band)
    yb = origin + (lo + idx) * h
    fields = {}
    if cfg.velocity:
        fields["vel"] = v
    for name, arr in (scalars or {}).items():
        fields[name] = np.asarray(arr, float)
    avg = _kernel_average(tree, yb, 2.0 * r, fields)
    if cfg.velocity:
        dense = np.zeros(bshape + (3,), np.float32)
        dense[tuple(idx.T)] = avg["vel"]
        grids.append(vdbio.vector_grid(dense, ls, ijk=lo, name="vel", half_float=cfg.half_float))
    for name in (scalars or {}):
        dense = np.zeros(bshape, np.float32)
        dense[tuple(idx.T)] = avg[name]
        grids.append(vdbio.scalar_grid(dense, ls, ijk=lo, name=name))
    return grids


def _level_set(phi, box_origin, origin, h, half_width):
    from skimage.measure import marching_cubes

    if phi.min() >= 0:
        return vdbio.level_set_from_dense(np.full((1, 1, 1), half_width * h, np.float32), origin, h,
                                          half_width=half_width)
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(h, h, h))
    return vdbio.level_set_from_mesh(verts + box_origin, faces, origin, h, half_width)


def _kernel_average(tree, y, radius, fields, k=16):
    """Kernel-weighted averages of particle ``fields`` at points ``y`` (M, 3); zero where none is near."""
    d, j = tree.query(y, k=k, distance_upper_bound=radius)
    ok = np.isfinite(d)
    w = np.where(ok, np.clip(1.0 - (np.where(ok, d, radius) / radius) ** 2, 0.0, None) ** 3, 0.0)
    wsum = w.sum(axis=1)
    jj = np.where(ok, j, 0)
    out = {}
    for name, a in fields.items():
        vals = a[jj]
        num = (w[..., None] * vals).sum(axis=1) if vals.ndim == 3 else (w * vals).sum(axis=1)
        den = wsum[:, None] if vals.ndim == 3 else wsum
        out[name] = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return out
