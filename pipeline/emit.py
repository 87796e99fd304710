"""Emitters -> particles on a jittered lattice.

Lattice spacing ``s = dx / particles_per_cell**(1/3)``; sample k sits at ``lo + (k + 0.5) s`` on the
global lattice anchored at the domain's node origin (so neighbouring emitters line up), displaced by
a uniform jitter in ``[-jitter/2, jitter/2] * s`` per axis from ``numpy.random.default_rng([seed, i])``
for emitter i (deterministic, independent of the other emitters). Samples outside the mesh, inside a
collider, or outside the box walls are dropped. An emitter that is not closed (holes, cracks, doubled
faces) is filled where its generalized winding number exceeds 1/2
(:func:`pipeline.geometry.winding_number`), which bridges small holes. Inside/outside of a closed one comes from the mesh's OpenVDB level set
(``createLevelSetFromPolygons`` at voxel ``s / 2``, trilinear lookup): memory and time scale with the
emitter's volume, unlike ray-casting ``trimesh.Trimesh.contains``, which ran out of memory on a
200k-point, 5k-triangle test here. Each particle
gets ``vol0 = s**3`` and ``mass = density * vol0``.

``fill`` emitters create their particles once, at the first frame. ``inflow`` emitters keep their
volume full over ``[start_frame, end_frame]``: at every frame, template samples farther than
``0.75 s`` from any existing particle are added with the emitter's velocity (see :func:`inflow`).

Particle fields (:mod:`solver.fields`): an emitter's ``temperature`` [K], ``concentration`` [1] and
``surface_tension`` [N/m] become fields of its particles only when some emitter of the scene sets
them (a scene that sets none has no fields: the same checkpoints as before fields existed). Once one
emitter sets a field, every emitter's particles carry it: its own value, else the field's default
(temperature 293.15 K, concentration 0) or, for ``surface_tension``, its material's value
(:func:`emitter_fields`).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from solver.fields import spec as field_spec
from solver.state import Particles

from . import vdb as vdbio
from .geometry import MeshDesc, winding_number


def lattice_spacing(dx: float, ppc: int) -> float:
    """Particle spacing [m] for ``ppc`` particles per cell of edge ``dx`` [m]."""
    return dx / round(ppc ** (1.0 / 3.0))


def sample_mesh(mesh: MeshDesc, anchor, spacing: float, jitter: float, seed, frame: int | None = None) -> np.ndarray:
    """(N, 3) jittered lattice points [m] inside ``mesh`` (its pose at ``frame``)."""
    pts, tris = mesh.world_mesh(frame)
    anchor = np.asarray(anchor, float)
    k0 = np.floor((pts.min(axis=0) - anchor) / spacing).astype(int) - 1
    k1 = np.ceil((pts.max(axis=0) - anchor) / spacing).astype(int) + 1
    axes = [anchor[a] + (np.arange(k0[a], k1[a]) + 0.5) * spacing for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    grid = grid + (rng.random(grid.shape) - 0.5) * (jitter * spacing)
    if mesh.attrs.get("topology", "closed") != "closed":  # open or non-manifold: holes bridged
        inside = winding_number(pts, tris, grid) > 0.5
    else:
        inside = inside_mesh(pts, tris, grid, anchor, spacing / 2)
    return np.ascontiguousarray(grid[inside])


def inside_mesh(vertices: np.ndarray, triangles: np.ndarray, x: np.ndarray, anchor, voxel: float) -> np.ndarray:
    """Boolean (N,): points ``x`` (N, 3) inside the closed mesh, from its level set at ``voxel`` [m]."""
    g = vdbio.level_set_from_mesh(vertices, triangles, anchor, voxel, half_width=3.0)
    anchor = np.asarray(anchor, float)
    lo = np.floor((vertices.min(axis=0) - anchor) / voxel).astype(int) - 4
    hi = np.ceil((vertices.max(axis=0) - anchor) / voxel).astype(int) + 4
    phi = vdbio.to_dense(g, lo, hi - lo + 1)
    return sample_trilinear(phi, anchor + lo * voxel, voxel, x) < 0


def keep_mask(x: np.ndarray, walls_lo, walls_hi, collider_sdfs=()) -> np.ndarray:
    """Boolean mask of points (N, 3) strictly inside the walls and outside every collider.

    ``collider_sdfs`` is a sequence of ``(sdf, origin, spacing)`` dense grids (negative inside).
    """
    keep = ((x > np.asarray(walls_lo)) & (x < np.asarray(walls_hi))).all(axis=1)
    for sdf, origin, spacing in collider_sdfs:
        keep &= sample_trilinear(sdf, origin, spacing, x) > 0
    return keep


def sample_trilinear(sdf: np.ndarray, origin, spacing: float, x: np.ndarray) -> np.ndarray:
    """Trilinear lookup of a dense grid (nx, ny, nz) at points (N, 3); outside the grid: far outside
    (+1e30, as the solver reads it)."""
    from scipy.ndimage import map_coordinates

    idx = ((x - np.asarray(origin)) / spacing).T
    return map_coordinates(sdf, idx, order=1, mode="constant", cval=1.0e30)


EMITTER_FIELDS = ("temperature", "concentration", "surface_tension")
"""Emitter attributes (``MeshDesc.attrs`` keys, None = not set) that become particle fields."""


def scene_field_names(emitters) -> tuple:
    """The fields the scene's particles carry: those of :data:`EMITTER_FIELDS` that at least one of
    ``emitters`` (:class:`pipeline.geometry.MeshDesc`, emitter role) sets."""
    return tuple(k for k in EMITTER_FIELDS if any(e.attrs.get(k) is not None for e in emitters))


def emitter_fields(scene, emitters, mesh) -> dict:
    """name -> value of the particle fields for the particles of emitter ``mesh``.

    scene : :class:`pipeline.scene.Scene` (materials); emitters : every emitter mesh of the scene
    (decides which fields exist, :func:`scene_field_names`); mesh : one of them. A field ``mesh`` does
    not set gets the field's default, or for ``surface_tension`` the value of the emitter's material
    [N/m]. Empty when no emitter sets any field."""
    out = {}
    for k in scene_field_names(emitters):
        v = mesh.attrs.get(k)
        if v is None:
            if k == "surface_tension":
                mat = mesh.attrs.get("material") or scene.material[0].name
                v = next(m.surface_tension for m in scene.material if m.name == mat)
            else:
                v = field_spec(k).default
        out[k] = float(v)
    return out


def make_particles(x: np.ndarray, spacing: float, density: float, material: int, velocity, first_id: int,
                   with_F: bool = False, fields: dict | None = None) -> Particles:
    """Particles at ``x`` (N, 3) with ``vol0 = spacing**3`` and the given velocity [m/s]; ``with_F``
    gives them a deformation gradient (scenes with a solid material); ``fields``: name -> one value
    for every particle (:func:`emitter_fields`)."""
    p = Particles.create(x, density, material=material, v=np.asarray(velocity, float), first_id=first_id,
                         vol0=spacing ** 3, with_F=with_F)
    for k in sorted(fields or {}):
        p.set_field(k, fields[k])
    return p


def empty_particles(with_F: bool = False) -> Particles:
    return Particles.create(np.zeros((0, 3)), 1000.0, vol0=1.0, with_F=with_F)


def inflow(state: Particles, template: np.ndarray, spacing: float, density: float, material: int,
           velocity, first_id: int, fields: dict | None = None) -> Particles:
    """Template points (M, 3) not within ``0.75 spacing`` of a particle of ``state``, as new particles
    (with the emitter's ``fields``, see :func:`make_particles`)."""
    if state.n:
        d, _ = cKDTree(state.x).query(template, k=1, distance_upper_bound=0.75 * spacing)
        template = template[~np.isfinite(d)]
    return make_particles(template, spacing, density, material, velocity, first_id, with_F=state.F is not None,
                          fields=fields)
