"""Explicit (symplectic Euler) APIC MPM step: its core (P2G, forces, grid update, G2P) and finish
(particle projections), which the step driver (:mod:`solver.integrators.driver`) runs.

One step (Jiang et al. 2015 APIC; stresses from :mod:`solver.terms.materials`):

1. sort particles by coloured block (:func:`solver.grid.transfer.sort_particles`);
2. particle stresses V_p⁰ τ_p (liquid kernel unless the scene has a solid material);
3. P2G of mass, momentum and the force impulse −dt Σ_p V_p⁰ τ_p ∇w_ip;
4. grid update: v_i = (m v)_i / m_i + dt g, walls and colliders (:mod:`solver.grid.boundary`);
5. G2P of v, C, ∇v; J ← J (1 + dt tr ∇v); x ← x + dt v;
6. particles inside a collider are projected back to its surface, and particles past a box wall
   plane back onto it (the wall planes sit ``wall_cells`` cells inside the grid edge).

Time step (:func:`stable_dt`): dt = min(dt_max, cfl dx / max|v|, sound_cfl dx / (c √d), ρ dx²/(4 d η)); the
driver shortens it so that an integer number of equal substeps ends exactly on the frame boundary.
Extra energy terms (e.g. the surface energy of the surface stage) add their grid force in step 3.
"""
from __future__ import annotations

import math

import numpy as np

from solver.grid import boundary
from solver.terms import materials
from solver.grid import transfer
from solver.errors import StepFailure
from solver.state import BOUNDARY_KINDS, Model, Particles, StepStats


class Workspace:
    """Scratch arrays of one model, reused across steps (grid, stresses, collider node fields)."""

    def __init__(self, model: Model, n_particles: int, dtype=np.float64):
        g = model.grid
        d = g.dim
        self.dtype = dtype
        self.G = np.zeros(g.shape + (d + 1,), dtype)
        self.origin = np.asarray(g.origin, dtype)
        self.shape = np.asarray(g.shape, np.int64)
        self.gravity = np.asarray(model.gravity, dtype)
        self.table = model.material_table().astype(dtype)
        self.has_solid = any(m.kind == "solid" for m in model.materials)
        self.stress = np.zeros((n_particles, d, d), dtype)
        self.speed2 = np.zeros(n_particles, dtype)
        nc = len(model.colliders)
        self.col_kind = np.array([BOUNDARY_KINDS[c.boundary] for c in model.colliders], np.int64)
        self.col_mu = np.array([c.friction for c in model.colliders], dtype)
        self.col_vel = np.zeros((nc, d), dtype)
        for ci, c in enumerate(model.colliders):
            if c.velocity is not None:
                self.col_vel[ci] = c.velocity
        if nc:
            self.node_phi = np.empty(g.shape, dtype)
            self.node_n = np.zeros(g.shape + (d,), dtype)
            self.node_id = np.empty(g.shape, np.int32)
        else:
            self.node_phi = np.zeros((0,) * d, dtype)
            self.node_n = np.zeros((0,) * d + (d,), dtype)
            self.node_id = np.zeros((0,) * d, np.int32)
        self.sampled_at = None
        self.wall_kind = -1 if model.walls is None else BOUNDARY_KINDS[model.walls]
        lo, hi = g.walls_bounds()
        self.wall_lo = lo.astype(dtype)
        self.wall_hi = hi.astype(dtype)

    def resize(self, n_particles: int) -> None:
        if self.stress.shape[0] != n_particles:
            d = self.stress.shape[1]
            self.stress = np.zeros((n_particles, d, d), self.dtype)
            self.speed2 = np.zeros(n_particles, self.dtype)


def sample_colliders(model: Model, ws: Workspace, t: float) -> None:
    """Union of all colliders' SDFs at the grid nodes at time ``t`` (skipped when nothing moved), each
    less its ``node_band`` (the nodes with φ <= node_band get its condition)."""
    if not model.colliders:
        return
    moving = any(c.moving for c in model.colliders)
    if ws.sampled_at is not None and (not moving or ws.sampled_at == t):
        return
    d = model.dim
    ws.node_phi.fill(np.inf)
    ws.node_id.fill(-1)
    kern = boundary.sample_collider_3d if d == 3 else boundary.sample_collider_2d
    for ci, c in enumerate(model.colliders):
        # node_band: the condition reaches the nodes with φ <= node_band (Collider.node_band)
        sdf = c.sdf - c.node_band if c.node_band > 0.0 else c.sdf
        kern(sdf, np.asarray(c.origin, np.float64), float(c.spacing), c.offset(t), ci,
             ws.origin, model.grid.dx, ws.node_phi, ws.node_n, ws.node_id)
    ws.sampled_at = t


def project_out_of_colliders(model: Model, p: Particles, t: float) -> int:
    """Move particles that ended inside a collider to its surface; returns how many moved."""
    kern = boundary.project_particles_3d if model.dim == 3 else boundary.project_particles_2d
    moved = 0
    for c in model.colliders:
        vel = np.zeros(model.dim) if c.velocity is None else np.asarray(c.velocity, np.float64)
        moved += kern(c.sdf, np.asarray(c.origin, np.float64), float(c.spacing), c.offset(t), vel, p.x, p.v)
    return moved


def stable_dt(model: Model, max_speed: float) -> float:
    """Largest explicit step [s]: min(dt_max, cfl dx / max|v|, sound_cfl dx / (c √d), ρ dx² / (4 d η)).

    The acoustic limit scales with 1/√d because the stiffest grid mode is the diagonal one. Measured on
    the default 3D dam break at dx = 1/32 (bulk 2e5 Pa): dx / c · 0.5 blew up at t = 0.62 s, 0.4 and
    0.35 ran through 1 s; the default sound_cfl = 0.6 gives 0.35 in 3D and 0.42 in 2D.
    """
    dx = model.grid.dx
    dt = model.dt_max
    if max_speed > 0:
        dt = min(dt, model.cfl * dx / max_speed)
    for m in model.materials:
        if m.viscosity > 0:
            dt = min(dt, m.density * dx * dx / (4.0 * model.dim * m.viscosity))
    return min(dt, model.sound_cfl * dx / (model.max_sound_speed * math.sqrt(model.dim)))


def step(model: Model, p: Particles, dt: float, t: float = 0.0, ws: Workspace | None = None) -> float:
    """Advance ``p`` by one explicit step ``dt`` [s] in place; returns the new max particle speed."""
    if ws is None:
        ws = Workspace(model, p.n, p.x.dtype)
    core(model, p, dt, t, ws)
    return finish(model, p, dt, t, ws)


def core(model: Model, p: Particles, dt: float, t: float, ws: Workspace, terms=()) -> None:
    """Steps 1–5 of the module docstring on ``p`` in place (no particle projections): P2G with the
    particle stresses, plus each term's explicit grid force −∂Ψ/∂x̂ (``term.explicit_force(model, ws,
    dt)`` → (*grid.shape, d) [N] or None; e.g. the surface energy of a split state), grid update, G2P.
    ``ws.speed2`` holds the particles' squared speeds after G2P."""
    ws.resize(p.n)
    g = model.grid
    d = g.dim
    bad = transfer.first_outside(p.x, ws.origin, 1.0 / g.dx, ws.shape)
    if bad >= 0:
        out = g.outside(p.x)
        i = int(out[0]) if out.size else bad
        lo, hi = g.interior_bounds()
        raise StepFailure(f"{max(out.size, 1)} particle(s) left the simulation domain at t = {t:.6g} s, first "
                          f"id {int(p.ids[i])} at {p.x[i].tolist()} m (interior {lo.tolist()} .. {hi.tolist()}); "
                          "enable walls or enlarge the domain")
    order, starts, blocks, color_ptr = transfer.sort_particles(p.x, ws.origin, 1.0 / g.dx, ws.shape,
                                                               transfer.BLOCK)
    F = p.F if p.F is not None else np.zeros((0, d, d), p.x.dtype)
    fused = d == 3 and not ws.has_solid  # 3D liquids: the stress is formed inside P2G
    if ws.has_solid:
        materials.material_stress(p.J, F, p.C, p.vol0, p.material, ws.table, ws.stress)
    elif not fused:
        materials.liquid_stress(p.J, p.C, p.vol0, p.material, ws.table, ws.stress)
    ws.G.fill(0.0)
    sample_colliders(model, ws, t)
    if d == 3:
        if fused:
            transfer.p2g_liquid_3d(p.x, p.v, p.C, p.mass, p.J, p.vol0, p.material, ws.table, order, starts,
                                   blocks, color_ptr, ws.origin, g.dx, dt, ws.G)
        else:
            transfer.p2g_3d(p.x, p.v, p.C, p.mass, ws.stress, order, starts, blocks, color_ptr, ws.origin,
                            g.dx, dt, ws.G)
    else:
        transfer.p2g_2d(p.x, p.v, p.C, p.mass, ws.stress, order, starts, blocks, color_ptr, ws.origin,
                        g.dx, dt, ws.G)
    for term in terms:
        f = term.explicit_force(model, ws, dt)
        if f is not None:
            ws.G[..., 1:] += dt * f
    if d == 3:
        boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        _constrain(model, ws, terms)
        if p.F is None:
            transfer.g2p_liquid_3d(ws.G, p.x, p.v, p.C, p.J, ws.origin, g.dx, dt, ws.speed2)
        else:
            transfer.g2p_3d(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, dt, ws.speed2)
    else:
        boundary.grid_update_2d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        _constrain(model, ws, terms)
        transfer.g2p_2d(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, dt, ws.speed2)


def _constrain(model: Model, ws: Workspace, terms) -> None:
    """The terms' extra grid conditions after the grid update (the wetted contact of separating
    supports, :class:`solver.terms.ContactHold`)."""
    for term in terms:
        hold = getattr(term, "constrain_grid", None)
        if hold is not None:
            hold(model, ws)


def finish(model: Model, p: Particles, dt: float, t: float, ws: Workspace, speed_from_grid: bool = True) -> float:
    """Step 6 (particles back out of colliders and onto the box wall planes at t + dt) and the max
    particle speed [m/s]: from the G2P speeds ``ws.speed2`` (``speed_from_grid``) or from p.v (after a
    merge, where the rows changed). Raises :class:`StepFailure` on a non-finite speed."""
    if model.colliders:
        project_out_of_colliders(model, p, t + dt)
    if ws.wall_kind >= 0:
        boundary.project_box(p.x, p.v, ws.wall_lo, ws.wall_hi, ws.wall_kind)
    if speed_from_grid:
        sp2 = ws.speed2[:p.n]
    else:
        sp2 = (p.v * p.v).sum(axis=1)
    vmax2 = float(sp2.max()) if p.n else 0.0
    if not math.isfinite(vmax2):
        bad = np.flatnonzero(~np.isfinite(sp2))
        raise StepFailure(f"non-finite velocity after the step at t = {t:.6g} s (dt = {dt:.3g} s) for "
                          f"{bad.size} particle(s), first id {int(p.ids[bad[0]])}")
    return math.sqrt(vmax2)


def advance(model: Model, particles: Particles, t0: float, t1: float, nthreads: int | None = None,
            stats: StepStats | None = None) -> StepStats:
    """:func:`solver.integrators.driver.advance` with the explicit integrator (the scene's surface tension, if any,
    included): ``particles`` in place from ``t0`` to exactly ``t1`` [s]."""
    from solver.integrators.driver import advance as drive

    return drive(model, particles, t0, t1, nthreads, stats, integrator="explicit")
