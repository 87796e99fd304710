"""Frame-to-frame stepping with surface tension: :func:`advance` for scenes whose liquid has k > 0.

The same signature and semantics as :func:`solver.explicit.advance` / :func:`solver.implicit.advance`
(step ``particles`` in place from t0 to exactly t1, equal substeps landing on t1, a
:class:`solver.state.StepStats` report) plus the surface tension coefficient ``k`` [N/m] and the
integrator:

* ``"explicit"`` — :func:`solver.surface_step.step` (symplectic Euler with the surface force
  −∂Ψ_σ/∂x̂); dt ≤ the bulk explicit limits (:func:`solver.explicit.stable_dt`) and ≤ ``capillary_cfl``
  × the capillary limit sqrt(ρ_min dx³ / (2π k)) (Brackbill et al. 1992; default ½, the step the
  validation report found stable);
* ``"implicit"`` — :func:`solver.implicit_surface.step` (backward Euler with Ψ_σ inside the Newton
  solve); dt bounded by the advection CFL only, the 3D surface Hessian treatment chosen by
  ``surface_fix`` ("auto": :func:`solver.implicit_surface.auto_surface_fix`).

Under both, a step that fails (a failed solve, a singular block, a non-finite value, a particle or
surface particle leaving the domain) is retried from the same state with half the step and logged in
``stats.events`` (:func:`solver.stepping.substeps`).

Each substep samples the surface afresh (level set, surface particles, conservative split and merge:
:mod:`solver.surface_particles`, :mod:`solver.resample`); the merged particles keep their rows, ids and
count, so the result is copied back into ``particles``. Deterministic: the same input gives the same
bits, and a run restarted at a frame boundary repeats the uninterrupted one (nothing is carried
between ``advance`` calls).
"""
from __future__ import annotations

import logging
import math

import numba

from . import explicit, implicit, implicit_surface, surface_step
from .errors import InputError
from .state import Model, Particles, StepStats
from .stepping import copy_into, substeps
from .surface_law import SurfaceTensionLaw
from .surface_step import SurfaceOptions, capillary_dt

log = logging.getLogger(__name__)

INTEGRATORS = ("explicit", "implicit")


def advance(model: Model, particles: Particles, t0: float, t1: float, nthreads: int | None = None,
            stats: StepStats | None = None, *, k: float, integrator: str = "implicit",
            opts: SurfaceOptions = SurfaceOptions(), capillary_cfl: float = 0.5,
            surface_fix: str = "auto") -> StepStats:
    """Step ``particles`` in place from ``t0`` to exactly ``t1`` [s] with surface tension k [N/m].

    k: a positive number (the coefficient of every liquid surface in the scene) or a
    :class:`solver.surface_law.SurfaceTensionLaw` (per material, linear in position and time; the
    capillary bound uses its largest value in the domain over [t0, t1]). integrator:
    "explicit" or "implicit" (module docstring). Raises :class:`InputError` on bad times, an empty
    particle set, k ≤ 0 or an unknown integrator; :class:`StepFailure` when the step would drop below
    ``model.dt_min`` (explicit: the capillary limit is below it) or ``model.max_retries`` retries in a
    row failed.
    """
    if integrator not in INTEGRATORS:
        raise InputError(f"surface tension integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    law = k if isinstance(k, SurfaceTensionLaw) else None
    if law is None:
        try:
            k = float(k)
        except (TypeError, ValueError):
            raise InputError(f"surface tension k must be a number [N/m] or a SurfaceTensionLaw, got {k!r}") from None
        if not (math.isfinite(k) and k > 0.0):
            raise InputError(f"surface tension k must be positive and finite [N/m], got {k!r} "
                             "(use the plain integrators for a scene without surface tension)")
    if not (math.isfinite(t0) and math.isfinite(t1)) or t1 <= t0:
        raise InputError(f"advance needs finite times with t1 > t0, got t0={t0!r}, t1={t1!r}")
    if particles.n == 0:
        raise InputError("the particle set is empty: nothing to advance (emit particles first)")
    model.check_particles(particles)
    if nthreads is not None:
        numba.set_num_threads(int(nthreads))
    stats = stats if stats is not None else StepStats()
    p = particles
    dx = model.grid.dx
    rho_min = min(m.density for m in model.materials)
    k_max = k if law is None else law.k_max(*model.grid.interior_bounds(), t0, t1)
    if not k_max > 0.0:
        raise InputError("the surface tension law is zero everywhere in the domain over this frame; use the "
                         "plain integrators for a scene without surface tension")
    cap = capillary_cfl * capillary_dt(rho_min, dx, k_max)
    ws = implicit.ImplicitWorkspace(model, p.n, p.x.dtype)

    def bound(vmax):
        if integrator == "explicit":
            return min(explicit.stable_dt(model, vmax), cap)
        return implicit.stable_dt(model, vmax)

    def one(q, dt, t):
        if integrator == "explicit":
            r, info = surface_step.step(model, q, dt, t, k, ws, opts)
            rep = None
        else:
            rep = {}
            fix = (implicit_surface.auto_surface_fix(model.grid.dim, dt, dx, k_max, rho_min)
                   if surface_fix == "auto" else surface_fix)
            r, info = implicit_surface.step(model, q, dt, t, k, ws, opts, rep, surface_fix=fix)
        copy_into(q, r)
        surf = info["surface"]
        ev = {"event": "surface_step", "t": t, "dt": dt, "surface_particles": 0 if surf is None else surf.n_surface}
        if rep:
            ev.update(newton=rep["newton"], cg=rep["cg"], residual=rep["residual"], tol=rep["tol"])
        return info["max_speed"], ev

    def too_small(dt, t, vmax):
        return (f"the surface-tension step needs dt = {dt:.3g} s < dt_min = {model.dt_min:.3g} s at t = {t:.6g} s "
                f"(k = {k_max:g} N/m, dx = {dx:.4g} m, capillary limit {capillary_dt(rho_min, dx, k_max):.3g} s); use "
                "the implicit integrator or lower dt_min")

    # the merged state replaces every array (masses by their children's sums)
    return substeps(model, p, t0, t1, stats, bound, one, ws.origin, ws.shape, f"{integrator} surface-tension",
                    too_small, changes=Particles.ARRAYS)
