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
from .geometry import MeshDesc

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
    """Level-set ``FloatGrid`` (name ``surface``) of ``mesh`` at ``frame``'s pose."""
    return vdbio.level_set_from_mesh(mesh.world_points(frame), mesh.triangles, origin, voxel, half_width)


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
    """Warn when a collider is too thin for the voxel lattice; returns its inside-voxel count.

    A slab thinner than about one voxel may have no sample inside it, so the solver would see only
    positive distances and particles could pass through. Compares the inside voxel count with the
    mesh volume / voxel volume.
    """
    import trimesh

    h = vdbio.voxel_size(grid)
    inside = int((vdbio.to_dense(grid, (0, 0, 0), shape) < 0).sum())
    vol = abs(float(trimesh.Trimesh(mesh.world_points(), mesh.triangles, process=True).volume))
    expect = vol / h ** 3
    if expect >= 1 and inside < 0.5 * expect:
        log.warning("voxelize: collider '%s' (%s) is thin for the %.3g m voxels (%d of ~%d voxels inside): "
                    "liquid may leak through it; raise [voxelize] oversample or make it at least 2 grid "
                    "cells thick", mesh.name, mesh.source, h, inside, int(expect))
    return inside
