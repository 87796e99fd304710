"""Explicit (symplectic Euler) APIC step with surface tension, for reference and cheap scenes.

One step (the explicit branch of Chen et al. 2021, Alg. 1, with the surface force of
:mod:`solver.energy_surface` evaluated at the current configuration):

1. surface particles from the particle level set (:func:`solver.surface_particles.sample_surface`);
   k_r = k(s_r, t);
2. conservative split (:func:`solver.resample.split`; or Hyde 2020's massless surface particles);
3. P2G of the split state with the pressure/viscous stress fused in (:mod:`solver.transfer`);
4. grid momentum += dt f_σ, f_σ,i = −Σ_r k_r dA_r (I − n_r n_rᵀ) ∇N_i(s_r);
5. grid update (gravity, walls, colliders), G2P and advection of the split state;
6. merge the children back into their parents (:func:`solver.resample.merge`), then the usual
   collider / wall projections.

Stable steps also respect the capillary limit dt < sqrt(ρ dx³ / (2π k_max)) (Brackbill et al. 1992),
see :func:`capillary_dt`. The implicit integrator replaces step 4 by adding
:class:`solver.energy_surface.SurfaceEnergy` to its incremental potential.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from . import boundary, materials, transfer
from .energy_surface import SurfaceEnergy
from .errors import StepFailure
from .explicit import Workspace, project_out_of_colliders, sample_colliders
from .resample import CONSERVATIVE, merge, split
from .state import Model, Particles
from .surface_law import SurfaceTensionLaw
from .surface_particles import SurfaceParticles, sample_surface


@dataclass(frozen=True)
class SurfaceOptions:
    """How surface particles are made (lengths in units of dx; see :func:`sample_surface`).

    method : "smooth" or "union" level set; radius, h, support : in dx (support None = 4 radius);
    per_cell : one surface particle per level-set cell rather than per facet; None = automatic, on in
    3D (marching cubes makes ~2x, marching tetrahedra ~6x more triangles than cut cells; same area to
    0.03 % on a ball of R = 10 dx, ``tests/test_surface_particles.py``), off in 2D (segments ≈ cells);
    resampling : "conservative" (Chen et al. 2021) or "massless" (Hyde et al. 2020).
    """

    method: str = "smooth"
    radius: float = 0.5
    h: float = 0.5
    support: float | None = None
    per_cell: bool | None = None
    resampling: str = CONSERVATIVE


def capillary_dt(density: float, dx: float, k_max: float) -> float:
    """Explicit capillary time-step limit sqrt(ρ dx³ / (2π k)) [s] (inf when k_max <= 0)."""
    if k_max <= 0:
        return math.inf
    return math.sqrt(density * dx ** 3 / (2.0 * math.pi * k_max))


def make_surface(model: Model, p: Particles, k, t: float, opts: SurfaceOptions):
    """Surface particles of ``p`` for the model's grid with the options ``opts`` (k evaluated at t: a
    number, a callable k(s, t), or a :class:`solver.surface_law.SurfaceTensionLaw` per parent
    material), without those on liquid–solid contact (:func:`drop_contact`)."""
    g = model.grid
    dx = g.dx
    law = isinstance(k, SurfaceTensionLaw)
    surf = sample_surface(p.x, dx, k=0.0 if law else k, t=t, radius=opts.radius * dx, h=opts.h * dx,
                          method=opts.method, support=None if opts.support is None else opts.support * dx,
                          anchor=np.asarray(g.origin),
                          per_cell=(g.dim == 3) if opts.per_cell is None else bool(opts.per_cell))
    if law:   # per material (the surface particle's parent), linear in position and time
        surf.k = k(surf.s, t, p.material[surf.parent])
    return drop_contact(model, p, surf, t)


def drop_contact(model: Model, p: Particles, surf: SurfaceParticles, t: float) -> SurfaceParticles:
    """Remove the surface particles that lie on a wall or inside a collider at time t (or whose
    balance particle 2 x_p − s_r, :func:`solver.resample.split`, would lie beyond a wall).

    The particle level set closes the liquid everywhere, also where it rests on a box wall (its
    contour lies up to ~½ dx beyond the wall plane, where the particles are held) or touches a
    collider. Those facets are liquid–solid interface, not free surface: dropping them gives the
    interface no surface energy, i.e. a neutral 90° contact angle (Young: γ_SL − γ_SV = −k cos θ = 0),
    and keeps every surface and balance particle inside the grid. Other contact angles are not built.
    """
    if surf.n_surface == 0 or (model.walls is None and not model.colliders):
        return surf
    keep = np.ones(surf.n_surface, bool)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        b = 2.0 * p.x[surf.parent] - surf.s
        keep &= ((surf.s >= lo) & (surf.s <= hi) & (b >= lo) & (b <= hi)).all(axis=1)
    if model.colliders:
        pts = np.concatenate([surf.s, 2.0 * p.x[surf.parent] - surf.s]).astype(np.float64)
        xs = pts.copy()
        vs = np.zeros_like(xs)
        kern = boundary.project_particles_3d if model.dim == 3 else boundary.project_particles_2d
        for c in model.colliders:
            vel = np.zeros(model.dim) if c.velocity is None else np.asarray(c.velocity, np.float64)
            kern(c.sdf, np.asarray(c.origin, np.float64), float(c.spacing), c.offset(t), vel, xs, vs)
        inside = (xs != pts).any(axis=1)         # a point the projection moved was inside a collider
        keep &= ~(inside[:surf.n_surface] | inside[surf.n_surface:])
    if keep.all():
        return surf
    return dataclasses.replace(surf, s=np.ascontiguousarray(surf.s[keep]), n=np.ascontiguousarray(surf.n[keep]),
                               dA=np.ascontiguousarray(surf.dA[keep]), parent=np.ascontiguousarray(surf.parent[keep]),
                               k=np.ascontiguousarray(surf.k[keep]))


def step(model: Model, p: Particles, dt: float, t: float, k, ws: Workspace | None = None,
         opts: SurfaceOptions = SurfaceOptions()):
    """Advance ``p`` by one explicit step with surface tension; returns (new Particles, info dict).

    k : surface tension coefficient [N/m], a number or a callable k(s (R, d), t) -> (R,).
    The particle order of the result is that of ``p`` (merged children sit on their parents' rows).
    info: ``surface`` (the :class:`SurfaceParticles`, None when k == 0), ``max_speed`` [m/s].
    A constant k == 0 runs the plain explicit step (:func:`solver.explicit.step`) with no surface work.
    """
    if not callable(k) and float(k) == 0.0:
        # no surface tension in this scene: skip the level set and the resampling entirely
        from .explicit import step as plain_step
        q = p.copy()
        vmax = plain_step(model, q, dt, t, ws)
        return q, {"surface": None, "max_speed": vmax}
    g = model.grid
    d = g.dim
    dx = g.dx
    surf = make_surface(model, p, k, t, opts)
    q, smap = split(p, surf.s, surf.parent, dx, opts.resampling)
    if ws is None:
        ws = Workspace(model, q.n, q.x.dtype)
    ws.resize(q.n)
    out = g.outside(q.x)
    if out.size:
        raise StepFailure(f"{out.size} particle(s) or surface particles left the simulation domain at "
                          f"t = {t:.6g} s; enlarge the domain")
    order, starts, blocks, color_ptr = transfer.sort_particles(q.x, ws.origin, 1.0 / dx, ws.shape,
                                                               transfer.BLOCK)
    materials.liquid_stress(q.J, q.C, q.vol0, q.material, ws.table, ws.stress)
    ws.G.fill(0.0)
    sample_colliders(model, ws, t)
    F = q.F if q.F is not None else np.zeros((0, d, d), q.x.dtype)
    energy = SurfaceEnergy.from_surface(surf, g, dt)
    if d == 3:
        transfer.p2g_3d(q.x, q.v, q.C, q.mass, ws.stress, order, starts, blocks, color_ptr, ws.origin,
                        dx, dt, ws.G)
    else:
        transfer.p2g_2d(q.x, q.v, q.C, q.mass, ws.stress, order, starts, blocks, color_ptr, ws.origin,
                        dx, dt, ws.G)
    ws.G[..., 1:] += dt * energy.explicit_force()
    if d == 3:
        boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        transfer.g2p_3d(ws.G, q.x, q.v, q.C, q.J, F, ws.origin, dx, dt, ws.speed2)
    else:
        boundary.grid_update_2d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        transfer.g2p_2d(ws.G, q.x, q.v, q.C, q.J, F, ws.origin, dx, dt, ws.speed2)
    r = merge(q, smap)
    if model.colliders:
        project_out_of_colliders(model, r, t + dt)
    if ws.wall_kind >= 0:
        boundary.project_box(r.x, r.v, ws.wall_lo, ws.wall_hi, ws.wall_kind)
    vmax = float(np.sqrt((r.v * r.v).sum(axis=1).max())) if r.n else 0.0
    if not math.isfinite(vmax):
        raise StepFailure(f"non-finite velocity after the surface-tension step at t = {t:.6g} s (dt = {dt:.3g} s)")
    return r, {"surface": surf, "max_speed": vmax}
