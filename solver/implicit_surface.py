"""Backward-Euler step with surface tension: the surface energy Ψ_σ added to the implicit integrator's
incremental potential (Chen et al. 2021, Alg. 1 with q̂ = v̂; Hyde et al. 2020).

A thin plug-in over :mod:`solver.implicit` (owned by the integrator): :class:`SurfaceProblem`
extends :class:`solver.implicit.Problem` by the per-point :class:`solver.energy_surface.SurfaceTerm`,

    E(v̂) = E_implicit(v̂) + Σ_r k_r dA_r |cof(I + dt ∇v̂(s_r)) n_r|,

with the surface particles' own stencil table over the Problem's compact active nodes (gather /
scatter kernels of :mod:`solver.energy_surface`), the PSD-projected 3D blocks in the Hessian-vector product, and
their node-diagonal blocks in the block-Jacobi preconditioner. The problem is no longer quadratic,
so Newton iterates with the integrator's line search and forcing terms.

One step (:func:`step`): surface particles → conservative split → P2G + Newton solve on the split
state → G2P → merge → collider / wall projections.
"""
from __future__ import annotations

import math

import numpy as np

from . import transfer
from .energy_surface import SurfaceTerm, surface_gather, surface_scatter, surface_stencil
from .errors import StepFailure
from .explicit import project_out_of_colliders
from .implicit import ImplicitWorkspace, Problem, _check_dt, solve
from .resample import merge, split
from .state import Model, Particles
from .surface_particles import SurfaceParticles
from .surface_step import SurfaceOptions, make_surface


class SurfaceProblem(Problem):
    """:class:`solver.implicit.Problem` plus Ψ_σ of the surface particles ``surf``."""

    def __init__(self, model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace,
                 surf: SurfaceParticles, project: bool = True, surface_fix="clamp"):
        super().__init__(model, p, dt, t, ws, project)
        g = model.grid
        d = g.dim
        R = surf.n_surface
        self.surf = surf
        # "convex" names the energy (its Hessian is exact and PSD): kept when project is False
        fix = surface_fix if (project or surface_fix == "convex") else False
        self.term = SurfaceTerm(surf.n, surf.dA, surf.k, dt, fix)
        ws.node_idx[self.act] = np.arange(self.act.size, dtype=np.int64)
        self.s_idx = np.empty((R, 3 ** d), np.int64)
        self.s_gw = np.empty((R, 3 ** d, d))
        surface_stencil(surf.s, ws.origin, g.dx, ws.shape, ws.node_idx, self.s_idx, self.s_gw)
        ws.node_idx[self.act] = -1
        self._Ls = np.empty((R, d, d))
        self.quadratic = False

    def _surface(self, v, want):
        surface_gather(v, self.s_idx, self.s_gw, self._Ls)
        return self.term.eval(self._Ls, want)

    def energy_parts(self, v: np.ndarray) -> dict:
        """{"inertia", "elastic", "viscous", "surface"} contributions to E(v) [J]."""
        e = super().energy_parts(v)
        e["surface"] = self._surface(v, 0)
        return e

    def energy(self, v: np.ndarray) -> float:
        return float(sum(self.energy_parts(v).values()))

    def gradient(self, v: np.ndarray, hessian: bool = False) -> np.ndarray:
        out = super().gradient(v, hessian)
        self._surface(v, 2 if hessian else 1)
        surface_scatter(self.term.S, self.s_idx, self.s_gw, out)
        return out

    def hessp(self, dv: np.ndarray) -> np.ndarray:
        out = super().hessp(dv)
        surface_gather(dv, self.s_idx, self.s_gw, self._Ls)
        surface_scatter(self.term.hvp(self._Ls), self.s_idx, self.s_gw, out)
        return out

    def block_diag(self) -> np.ndarray:
        D = super().block_diag()
        self.term.diag(self.s_idx, self.s_gw, D)
        return D

    def pcg(self, g, Minv, tol, maxit):
        """(P H P) x = −g by block-Jacobi PCG through :meth:`hessp` (the integrator's compiled PCG
        knows only its own energies). Returns (x, iterations, final velocity-error estimate [m/s])."""
        x = np.zeros_like(g)
        r = -g
        z = np.einsum("nij,nj->ni", Minv, r)
        d = z.copy()
        rz = float((r * z).sum())
        it = 0
        err = self.velocity_norm(z)
        while it < maxit and err > tol:
            Ad = self.project(self.hessp(d))
            dAd = float((d * Ad).sum())
            if not (dAd > 0.0 and math.isfinite(dAd)):
                break
            a = rz / dAd
            x += a * d
            r -= a * Ad
            z = np.einsum("nij,nj->ni", Minv, r)
            rz_new = float((r * z).sum())
            d = z + (rz_new / rz) * d
            rz = rz_new
            it += 1
            err = self.velocity_norm(z)
        return x, it, err


def solve_surface(prob: SurfaceProblem, trace: list | None = None) -> tuple:
    """:func:`solver.implicit.solve`, then — with no wall or collider constraints — the exact
    minimisation of E along the uniform translation v̂ → v̂ + c (returns (v̂, report) as solve does).

    Only the inertia depends on a uniform shift (Ψ_σ, elastic and viscous energies see ∇v̂ only, and
    Σ_i ∇N_i = 0), so c = −Σ_i g_i / Σ_i m_i [m/s] with g = ∂E/∂v̂, which makes Σ_i m_i (v̂_i − v_i*) =
    −Σ_i f_i^internal = 0: the step conserves linear momentum to round-off and E can only fall. The
    Newton stopping rule cannot see this error: it measures D⁻¹ g with D the Hessian's block diagonal,
    and at large steps D_i/m_i ~ λ dt²/(ρ dx²) + k dt²/(ρ dx³) ≫ 1 (measured median 1.2e5 at dt = 100 × the
    capillary limit, dx = 1/32, λ = 1e4 Pa), so the net force Σ g was 20 × tol Σ m at convergence.
    ``report["translation"]`` is |c| [m/s].
    """
    v, rep = solve(prob, trace)
    c = np.zeros(prob.d)
    if prob.cnode.size == 0:
        c = -prob.gradient(v).sum(axis=0) / prob.mass_total
        v = v + c[None, :]
        if trace is not None:
            trace.append(prob.energy(v))
    rep["translation"] = float(np.linalg.norm(c))
    return v, rep


def step(model: Model, p: Particles, dt: float, t: float, k, ws: ImplicitWorkspace | None = None,
         opts: SurfaceOptions = SurfaceOptions(), report: dict | None = None, surface_fix="clamp"):
    """One backward-Euler step with surface tension; returns (new Particles, info dict).

    k : [N/m] number or callable k(s (R, d), t). ``report`` receives the Newton/CG report.
    surface_fix : definiteness fix of the 3D surface Hessian blocks ("clamp", "abs", "gauss-newton"), or
    "convex": the convex surrogate energy of :mod:`solver.energy_surface` (exact PSD Hessian; the one
    that converges at large steps in 3D: 4–5 Newton iterations at dt = 3–100 × the capillary limit on
    a cube of 8 dx, where "clamp" needs 7, 24 and fails at 30 ×; 2D is convex and unaffected).
    info: ``surface`` (:class:`SurfaceParticles`), ``max_speed`` [m/s], ``energy`` (the parts of E at
    the solution [J]); a constant k == 0 runs :func:`solver.implicit.step` with no surface work. Raises :class:`solver.implicit.SolveFailure` (input state untouched) when the
    solve fails.
    """
    dt = _check_dt(dt)
    if not callable(k) and float(k) == 0.0:
        # no surface tension in this scene: the plain implicit step, no level set, no resampling
        from .implicit import step as plain_step
        q = p.copy()
        rep = {} if report is None else report
        vmax = plain_step(model, q, dt, t, ws, rep)
        return q, {"surface": None, "max_speed": vmax, "energy": None}
    g = model.grid
    d = g.dim
    surf = make_surface(model, p, k, t, opts)
    q, smap = split(p, surf.s, surf.parent, g.dx, opts.resampling)
    out = g.outside(q.x)
    if out.size:
        raise StepFailure(f"{out.size} particle(s) or surface particles left the simulation domain at "
                          f"t = {t:.6g} s; enlarge the domain")
    if ws is None:
        ws = ImplicitWorkspace(model, q.n, q.x.dtype)
    ws.resize(q.n)
    prob = SurfaceProblem(model, q, dt, t, ws, surf, surface_fix=surface_fix)
    v, rep = solve_surface(prob)
    if report is not None:
        report.update(rep)
    parts = prob.energy_parts(v)
    Gf = ws.G.reshape(-1, d + 1)
    Gf[prob.act, 1:] = v
    F = q.F if q.F is not None else np.zeros((0, d, d), q.x.dtype)
    g2p = transfer.g2p_3d if d == 3 else transfer.g2p_2d
    g2p(ws.G, q.x, q.v, q.C, q.J, F, ws.origin, g.dx, dt, ws.speed2)
    r = merge(q, smap)
    if model.colliders:
        project_out_of_colliders(model, r, t + dt)
    if ws.wall_kind >= 0:
        from . import boundary
        boundary.project_box(r.x, r.v, ws.wall_lo, ws.wall_hi, ws.wall_kind)
    vmax = float(np.sqrt((r.v * r.v).sum(axis=1).max()))
    if not math.isfinite(vmax):
        raise StepFailure(f"non-finite velocity after the implicit surface step at t = {t:.6g} s")
    return r, {"surface": surf, "max_speed": vmax, "energy": parts}
