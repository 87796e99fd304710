"""Backward-Euler step with surface tension: the surface energy Ψ_σ added to the implicit integrator's
incremental potential (Chen et al. 2021, Alg. 1 with q̂ = v̂; Hyde et al. 2020).

No integrator of its own: the surface stage (:class:`solver.surface.surface_step.SurfaceStage`) hands the
implicit step two energy terms of :mod:`solver.terms`, :class:`solver.terms.SurfaceTension`

    Ψ_σ(v̂) = Σ_r k_r dA_r |cof(I + dt ∇v̂(s_r)) n_r|

(the surface particles' own stencil over the Problem's compact nodes, PSD-projected 3D blocks in the
Hessian product and the preconditioner) and :class:`solver.terms.PressureGeometric`. The problem is
no longer quadratic, so Newton iterates with the integrator's line search and forcing terms. This
module holds the derivation of Ψ_p and two conveniences for tests and tools: :func:`surface_problem`
(the Problem of one split state) and :func:`step` (one implicit step with the surface stage).

The liquid's pressure geometric term (:class:`solver.terms.PressureGeometric`). The integrator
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

One step (:func:`solver.integrators.driver.step` with the surface stage): surface particles → conservative split
→ P2G + Newton solve on the split state → G2P → merge → collider / wall projections.
"""
from __future__ import annotations

import numpy as np

from solver import terms as _terms
from solver.errors import InputError
from solver.integrators.implicit import ImplicitWorkspace, Problem, _check_dt
from solver.state import Model, Particles
from solver.surface.surface_particles import SurfaceParticles
from solver.surface.surface_step import SurfaceOptions, SurfaceStage, auto_surface_fix  # noqa: F401  (auto_surface_fix: API)


def surface_problem(model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace,
                    surf: SurfaceParticles, project: bool = True, surface_fix="clamp",
                    pressure_geometric: bool = True) -> Problem:
    """The :class:`solver.integrators.implicit.Problem` of a split state ``p`` with the surface particles ``surf``:
    the materials' terms, Ψ_p (unless ``pressure_geometric`` is False) and Ψ_σ with the definiteness
    fix ``surface_fix`` ("auto": :func:`auto_surface_fix` from the densest k and the lightest ρ)."""
    if surface_fix == "auto":
        rho = float((p.mass / p.vol0).min()) if p.n else 1.0
        surface_fix = auto_surface_fix(model.grid.dim, dt, model.grid.dx, float(np.max(surf.k, initial=0.0)), rho)
    geo = _terms.PressureGeometric(convex=surface_fix == "convex", exact_hessian=surface_fix == "none")
    extra = [geo] if pressure_geometric else []
    extra.append(_terms.SurfaceTension(surf, surface_fix))
    return Problem(model, p, dt, t, ws, _terms.material_terms(model) + extra, project)


def step(model: Model, p: Particles, dt: float, t: float, k, ws: ImplicitWorkspace | None = None,
         opts: SurfaceOptions = SurfaceOptions(), report: dict | None = None, surface_fix="clamp",
         pressure_geometric: bool = True, energy: bool = False, integrator: str = "implicit"):
    """One backward-Euler step (``integrator="midpoint"``: one implicit-midpoint step) with surface tension k (:class:`solver.surface.surface_step.SurfaceStage` in
    :func:`solver.integrators.driver.step`); returns (new Particles, info dict); ``p`` is left unchanged.

    k : [N/m] number or callable k(s (R, d), t) or a law. ``report`` receives the Newton/CG report.
    surface_fix : definiteness fix of the 3D surface Hessian blocks ("clamp", "abs", "gauss-newton",
    "convex" or "auto", :func:`auto_surface_fix`). pressure_geometric : add Ψ_p (False only to
    measure what it changes). info: ``surface``, ``max_speed`` [m/s], ``energy`` (the parts of E at the
    solution [J] when ``energy=True``, else None). With a workspace ``ws`` kept across steps and
    ``model.warm_start``, Newton starts from v* plus the previous step's correction. A constant k == 0
    runs the plain implicit step. Raises :class:`solver.integrators.implicit.SolveFailure` (input untouched).
    """
    from solver.integrators.driver import IMPLICIT, step as drive_step

    dt = _check_dt(dt)
    q = p.copy()
    if ws is None:
        ws = ImplicitWorkspace(model, q.n, q.x.dtype)
    stages = [] if (not callable(k) and float(k) == 0.0) else [SurfaceStage(k, opts, surface_fix, pressure_geometric)]
    rep = {} if report is None else report
    rep["want_energy"] = bool(energy)
    if integrator not in IMPLICIT:
        raise InputError(f"integrator must be 'implicit' or 'midpoint', got {integrator!r}")
    r, info = drive_step(model, q, dt, t, ws, integrator, stages, rep)
    rep.pop("want_energy", None)
    info["energy"] = rep.pop("energy_parts", None)
    return r, info
