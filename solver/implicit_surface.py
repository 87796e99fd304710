"""Backward-Euler step with surface tension: the surface energy Ψ_σ added to the implicit integrator's
incremental potential (Chen et al. 2021, Alg. 1 with q̂ = v̂; Hyde et al. 2020).

A thin plug-in over :mod:`solver.implicit` (owned by the integrator): :class:`SurfaceProblem`
extends :class:`solver.implicit.Problem` by the per-point :class:`solver.energy_surface.SurfaceTerm`,

    E(v̂) = E_implicit(v̂) + Σ_r k_r dA_r |cof(I + dt ∇v̂(s_r)) n_r|,

with the surface particles' own stencil table over the Problem's compact active nodes (gather /
scatter kernels of :mod:`solver.energy_surface`), the PSD-projected 3D blocks in the Hessian-vector
product, and their node-diagonal blocks in the block-Jacobi preconditioner. The problem is no longer quadratic,
so Newton iterates with the integrator's line search and forcing terms.

The liquid's pressure geometric term (:meth:`SurfaceProblem._pressure_geometric`). The integrator
linearises the volume ratio, Ĵ = J (1 + dt tr L̂), L̂ = ∇v̂, which drops the second-order part of
det(I + dt L̂). Under surface tension that part carries the O(1) Laplace pressure p = −λ (J − 1), and
it is what cancels the surface energy's own second-order loss: for the l = 2 mode v̂ = a G x of a ball
(G = diag(−1, −1, 2)) the area of the linearly mapped sphere changes by −(8π/5) R² (dt a)² (the map
I + dt a G loses volume 3 (dt a)²), and only with the pressure's 3 p V (dt a)² = 8π k R² (dt a)² does
the step's incremental stiffness become the mode's (32π/5) k R². Without it the implicit part of the
capillary force has the wrong sign: the oscillation grew (fitted e-folding rate −0.039 /s instead of
backward Euler's +0.17 /s) and its frequency was 0.6–1.1 % lower than atan(ω dt)/dt of the explicit
(semi-discrete) value at R = 6–8 cells, ω₀ dt = 0.125 (``docs/validation/surface_tension.md``). The term

    Ψ_p(v̂) = −Σ_p V_p p_p [det(I + dt L̂_p) − 1 − dt tr L̂_p],   V_p = V⁰_p J_p, p_p = −λ (J_p − 1),

(pressure frozen at the start of the step) is added to E; it vanishes with its gradient at v̂ = 0, so
static equilibria are unchanged. Its Hessian is indefinite (−V p [(tr dL)² − tr(dL²)] at F̂ = I); the
Hessian-vector product uses its PSD part V p dt² |dev sym dL|² (exact for traceless strains, the l = 2
mode; the dropped rotation/dilation parts are O(p/λ) next to the elastic term), so Newton stays a
descent method on the exact E.

One step (:func:`step`): surface particles → conservative split → P2G + Newton solve on the split
state → G2P → merge → collider / wall projections.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import transfer
from . import implicit_grid as _ig
from .energy_surface import SurfaceTerm, surface_gather, surface_scatter, surface_stencil
from .errors import StepFailure
from .explicit import project_out_of_colliders
from .implicit import ImplicitWorkspace, Problem, _check_dt, solve
from .resample import merge, split
from .state import Model, Particles
from .surface_particles import SurfaceParticles
from .surface_step import SurfaceOptions, make_surface


def auto_surface_fix(dim: int, dt: float, dx: float, k_max: float, rho_min: float) -> str:
    """The 3D surface treatment for ``surface_fix="auto"``: "convex" (the convex surrogate energy of
    :mod:`solver.energy_surface`) once k_max dt² > ρ_min dx³, i.e. dt > √(2π) ≈ 2.5 × the capillary
    limit sqrt(ρ dx³/(2π k)), where the area's negative in-plane-shear curvature (≈ k dt² per node)
    outgrows the node mass ρ dx³ and Newton with clamped eigenvalues slows down (measured on a cube of
    8 dx: 7 iterations at 3 ×, 24 at 10 ×, the cap of 100 at 30 ×; convex 4–5); "clamp" (the exact area,
    the more accurate at small steps: 3D l = 2 drop R = 6 dx, ω₀dt = 0.125, frequency −3.39 % with
    clamp (−3.51 % with the bounded pressure term Ψ_p⁺, −4.00 % without Ψ_p), −3.89 % with convex against
    atan(ω₀dt)/dt, fitted damping 0.29 /s instead of 0.18 /s: the surrogate's in-plane penalty damps
    the mode) below that and in 2D. dt [s], dx [m], k_max [N/m], rho_min [kg/m³]."""
    return "convex" if dim == 3 and k_max * dt * dt > rho_min * dx ** 3 else "clamp"


@njit(cache=True)
def pressure_geometric_eval(L, w, dt, want, S):
    """Ψ_p = −Σ_p w_p [det(I + dt L_p) − 1 − dt tr L_p] [J] (module docstring; w_p = V_p p_p [J]) and,
    when ``want``, its stress S_p = ∂Ψ_p/∂L_p = −w_p dt (cof(I + dt L_p) − I) [J s] into S (N, d, d).
    L (N, d, d) [1/s]; d = 2 or 3 (cofactors written out)."""
    n, d = L.shape[0], L.shape[1]
    e = 0.0
    for p in range(n):
        if d == 2:
            f00 = 1.0 + dt * L[p, 0, 0]
            f01 = dt * L[p, 0, 1]
            f10 = dt * L[p, 1, 0]
            f11 = 1.0 + dt * L[p, 1, 1]
            det = f00 * f11 - f01 * f10
            q = det - 1.0 - dt * (L[p, 0, 0] + L[p, 1, 1])
            e -= w[p] * q
            if want:
                c = -w[p] * dt
                S[p, 0, 0] = c * (f11 - 1.0)
                S[p, 0, 1] = c * (-f10)
                S[p, 1, 0] = c * (-f01)
                S[p, 1, 1] = c * (f00 - 1.0)
        else:
            f00 = 1.0 + dt * L[p, 0, 0]
            f01 = dt * L[p, 0, 1]
            f02 = dt * L[p, 0, 2]
            f10 = dt * L[p, 1, 0]
            f11 = 1.0 + dt * L[p, 1, 1]
            f12 = dt * L[p, 1, 2]
            f20 = dt * L[p, 2, 0]
            f21 = dt * L[p, 2, 1]
            f22 = 1.0 + dt * L[p, 2, 2]
            c00 = f11 * f22 - f12 * f21
            c01 = f12 * f20 - f10 * f22
            c02 = f10 * f21 - f11 * f20
            det = f00 * c00 + f01 * c01 + f02 * c02
            q = det - 1.0 - dt * (L[p, 0, 0] + L[p, 1, 1] + L[p, 2, 2])
            e -= w[p] * q
            if want:
                c = -w[p] * dt
                S[p, 0, 0] = c * (c00 - 1.0)
                S[p, 0, 1] = c * c01
                S[p, 0, 2] = c * c02
                S[p, 1, 0] = c * (f02 * f21 - f01 * f22)
                S[p, 1, 1] = c * (f00 * f22 - f02 * f20 - 1.0)
                S[p, 1, 2] = c * (f01 * f20 - f00 * f21)
                S[p, 2, 0] = c * (f01 * f12 - f02 * f11)
                S[p, 2, 1] = c * (f02 * f10 - f00 * f12)
                S[p, 2, 2] = c * (f00 * f11 - f01 * f10 - 1.0)
    return e


class SurfaceProblem(Problem):
    """:class:`solver.implicit.Problem` plus Ψ_σ of the surface particles ``surf``."""

    def __init__(self, model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace,
                 surf: SurfaceParticles, project: bool = True, surface_fix="clamp",
                 pressure_geometric: bool = True):
        super().__init__(model, p, dt, t, ws, project)
        g = model.grid
        d = g.dim
        R = surf.n_surface
        self.surf = surf
        if surface_fix == "auto":
            rho = float((p.mass / p.vol0).min()) if p.n else 1.0
            surface_fix = auto_surface_fix(d, dt, g.dx, float(np.max(surf.k, initial=0.0)), rho)
        self.surface_fix = surface_fix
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
        # V_p p_p [J] of the liquid particles for the pressure geometric term (module docstring)
        liquid = self.table[p.material, 3] < 0.5
        self.w_geo = (np.where(liquid, p.vol0 * p.J * (-self.table[p.material, 1] * (p.J - 1.0)), 0.0)
                      if pressure_geometric else None)
        self._Lp = np.empty((p.n, d, d)) if pressure_geometric else None
        self._Sp = np.empty((p.n, d, d)) if pressure_geometric else None
        if pressure_geometric:
            # the PSD Hessian of Ψ_p, V p⁺ dt² dev sym δL, applied inside the fused product (one pass)
            self.geo = np.ascontiguousarray(np.maximum(self.w_geo, 0.0) * dt * dt)

    def _pressure_geometric(self, v, want):
        """Ψ_p(v) [J] (module docstring) and, when ``want``, its stress ∂Ψ_p/∂L̂ (N, d, d) [J s]
        = −V p dt (cof(I + dt L̂) − I). With ``surface_fix="convex"``: its convex quadratic part
        (:meth:`_pressure_geometric_convex`)."""
        if self.surface_fix == "convex":
            return self._pressure_geometric_convex(v, want)
        _ig.gather_grad(v, self.idx, self.gw, self._Lp)
        S = self._Sp if want else np.zeros((0, self.d, self.d))
        e = pressure_geometric_eval(self._Lp, self.w_geo, self.dt, bool(want), S)
        return e, (S if want else None)

    def _pressure_geometric_convex(self, v, want):
        """The convex form of Ψ_p used with the convex surface surrogate:

            Ψ_p⁺(v̂) = ½ Σ_p V_p max(p_p, 0) dt² |dev sym L̂_p|²   [J],  stress V p⁺ dt² dev sym L̂ [J s],

        the second-order part of Ψ_p for traceless strains (the l = 2 mode) and exactly the quadratic
        form whose Hessian :meth:`_pressure_geometric_hvp` applies, so Newton is exact on it. The full
        Ψ_p is cubic in dt L̂ and, with p frozen, unbounded below: at dt = 100 × the capillary limit
        (cube of 8 dx, second step, p > 0) Newton diverged to non-finite values after 65 iterations with
        it and converged in 6 with this form."""
        _ig.gather_grad(v, self.idx, self.gw, self._Lp)
        sym = 0.5 * (self._Lp + self._Lp.transpose(0, 2, 1))
        tr = np.trace(sym, axis1=1, axis2=2) / self.d
        for a in range(self.d):
            sym[:, a, a] -= tr
        w = np.maximum(self.w_geo, 0.0) * self.dt ** 2
        e = 0.5 * float((w * (sym * sym).sum(axis=(1, 2))).sum())
        if not want:
            return e, None
        return e, np.ascontiguousarray(w[:, None, None] * sym)

    def _pressure_geometric_hvp(self, dv):
        """PSD part of the Hessian of Ψ_p applied to dv, as a stress (N, d, d): V p dt² dev sym dL
        (reference for the tests; :meth:`hessp` applies it inside the fused product via ``self.geo``)."""
        _ig.gather_grad(dv, self.idx, self.gw, self._Lp)
        d = self.d
        sym = 0.5 * (self._Lp + self._Lp.transpose(0, 2, 1))
        tr = np.trace(sym, axis1=1, axis2=2) / d
        for a in range(d):
            sym[:, a, a] -= tr
        return np.ascontiguousarray((np.maximum(self.w_geo, 0.0) * self.dt ** 2)[:, None, None] * sym)

    def _surface(self, v, want):
        surface_gather(v, self.s_idx, self.s_gw, self._Ls)
        return self.term.eval(self._Ls, want)

    def energy_parts(self, v: np.ndarray) -> dict:
        """{"inertia", "elastic", "viscous", "surface"} contributions to E(v) [J]."""
        e = super().energy_parts(v)
        e["surface"] = self._surface(v, 0)
        if self.w_geo is not None:
            e["pressure_geometric"] = self._pressure_geometric(v, 0)[0]
        return e

    def energy(self, v: np.ndarray) -> float:
        return float(sum(self.energy_parts(v).values()))

    def gradient(self, v: np.ndarray, hessian: bool = False) -> np.ndarray:
        out = super().gradient(v, hessian)
        self._surface(v, 2 if hessian else 1)
        surface_scatter(self.term.S, self.s_idx, self.s_gw, out)
        if self.w_geo is not None:
            _ig.scatter_stress(self._pressure_geometric(v, 1)[1], self.idx, self.gw, *self.sort, out)
        return out

    def hessp(self, dv: np.ndarray) -> np.ndarray:
        out = super().hessp(dv)
        surface_gather(dv, self.s_idx, self.s_gw, self._Ls)
        surface_scatter(self.term.hvp(self._Ls), self.s_idx, self.s_gw, out)
        return out       # Ψ_p's PSD Hessian is inside super().hessp (``self.geo``, hessp_fused)

    def block_diag(self) -> np.ndarray:
        D = super().block_diag()
        self.term.diag(self.s_idx, self.s_gw, D)
        return D

    def pcg(self, g, Minv, tol, maxit):
        """(P H P) x = −g by block-Jacobi PCG through :meth:`hessp` (NumPy loop; every product is
        compiled; why not the compiled CG: :func:`solver.energy_elastic.pcg_fused`). Returns (x,
        iterations, final velocity-error estimate [m/s])."""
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
         opts: SurfaceOptions = SurfaceOptions(), report: dict | None = None, surface_fix="clamp",
         pressure_geometric: bool = True, energy: bool = False):
    """One backward-Euler step with surface tension; returns (new Particles, info dict).

    k : [N/m] number or callable k(s (R, d), t). ``report`` receives the Newton/CG report.
    surface_fix : definiteness fix of the 3D surface Hessian blocks ("clamp", "abs", "gauss-newton"), or
    "auto" (:func:`auto_surface_fix`: "convex" above ~2.5 × the capillary limit in 3D), or
    "convex": the convex surrogate energy of :mod:`solver.energy_surface` (exact PSD Hessian; the one
    that converges at large steps in 3D: 4–5 Newton iterations at dt = 3–100 × the capillary limit on
    a cube of 8 dx, where "clamp" needs 7, 24 and fails at 30 ×; 2D is convex and unaffected; the
    pressure term is then its convex quadratic part, :meth:`SurfaceProblem._pressure_geometric_convex`).
    pressure_geometric : add the liquid pressure's second-order volume term Ψ_p (module docstring;
    False only to measure what it changes).
    info: ``surface`` (:class:`SurfaceParticles`), ``max_speed`` [m/s], ``energy`` (the parts of E at
    the solution [J] when ``energy=True``, else None: one more evaluation of every term). With a
    workspace ``ws`` kept across steps and ``model.warm_start``, Newton starts from v* plus the previous
    step's correction carried by the particles (:mod:`solver.implicit`); a constant k == 0 runs :func:`solver.implicit.step` with no surface work. Raises :class:`solver.implicit.SolveFailure` (input state untouched) when the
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
    # warm start: the previous step's correction v̂ − v* at the (merged) particles, copied to the
    # children of the split like every intensive field
    warm = ws.warm_dv if (ws is not None and model.warm_start and ws.warm_dv is not None
                          and ws.warm_dv.shape == (p.n, d)) else None
    if warm is not None:
        q, smap, ex = split(p, surf.s, surf.parent, g.dx, opts.resampling, extra={"warm": warm})
    else:
        q, smap = split(p, surf.s, surf.parent, g.dx, opts.resampling)
    out = g.outside(q.x)
    if out.size:
        raise StepFailure(f"{out.size} particle(s) or surface particles left the simulation domain at "
                          f"t = {t:.6g} s; enlarge the domain")
    if ws is None:
        ws = ImplicitWorkspace(model, q.n, q.x.dtype)
    ws.resize(q.n)
    ws.warm_dv = ex["warm"] if warm is not None else None
    try:
        prob = SurfaceProblem(model, q, dt, t, ws, surf, surface_fix=surface_fix,
                              pressure_geometric=pressure_geometric)
        v, rep = solve_surface(prob)
    finally:
        ws.warm_dv = warm          # a failed step leaves the warm start as it was
    if report is not None:
        report.update(rep)
    parts = prob.energy_parts(v) if energy else None
    Gf = ws.G.reshape(-1, d + 1)
    Gf[prob.act, 1:] = v
    corr = prob.correction_to_particles(v) if model.warm_start else None
    F = q.F if q.F is not None else np.zeros((0, d, d), q.x.dtype)
    g2p = transfer.g2p_3d if d == 3 else transfer.g2p_2d
    g2p(ws.G, q.x, q.v, q.C, q.J, F, ws.origin, g.dx, dt, ws.speed2)
    if corr is not None:
        r, ex = merge(q, smap, extra={"warm": corr})
        ws.warm_dv, ws.warm_dt = ex["warm"], dt
    else:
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
