"""The one step driver: every advance, explicit or implicit, with or without surface tension.

:func:`advance` steps a particle state from t0 to exactly t1 with one integrator ("explicit" or
"implicit") and the step stages the scene needs (today :class:`solver.surface.surface_step.SurfaceStage` when
a material has surface tension; heat and concentration, melting and solidification: :func:`scene_stages`):

    for each substep of [t0, t1] (equal substeps under the bound, :func:`solver.integrators.stepping.substeps`):
        q, terms ← each stage's ``before`` (e.g. surface particles + conservative split)
        the integrator's core on q with those extra energy terms (solve / forces, P2G, G2P)
        q ← each stage's ``after``, in reverse order (e.g. merge)
        the support rows' J relaxed (``Model.j_relax``, off by default; :mod:`solver.grid.j_relaxation`)
        particle projections onto colliders and box walls

The bound of a substep is the integrator's (advection CFL; explicit: also the acoustic and viscous
limits) and every stage's (explicit surface tension: the capillary limit). Failures are retried at
dt/2 from the restored state (:mod:`solver.integrators.stepping`; an implicit step whose surface stage chose the
exact surface and pressure forms is first retried at the same dt with the convex ones, :func:`convex_fallback`,
which then stay for the rest of the advance),
empty particle sets and bad times are refused here once. A stage has ``begin(model, p, t0, t1)``, ``bound(model, integrator)``,
``before(model, p, dt, t, ws, integrator) -> (q, terms, ctx)`` and ``after(model, q, ctx, ws) -> p``.
"""
from __future__ import annotations

import copy
import logging
import math

import numba
import numpy as np

from solver.integrators import explicit
from solver.integrators import implicit
from solver.grid import transfer
from solver.errors import InputError
from solver.state import Model, Particles, StepStats
from solver.integrators.stepping import copy_into, substeps
from solver.surface.surface_law import SurfaceTensionLaw, from_materials
from solver.surface.surface_step import SurfaceStage, auto_surface_fix
from solver.heat.heat_stage import scene_heat_stage
from solver.phase.phase_stage import scene_phase_stage
from solver.grid.j_relaxation import held_nodes, relax_J

log = logging.getLogger(__name__)

INTEGRATORS = ("explicit", "implicit", "midpoint")
"""The integrators: "explicit" (symplectic Euler), "implicit" (backward Euler) and "midpoint" (the implicit
midpoint rule: the backward-Euler solve of the half step, second order and without numerical damping,
:func:`solver.integrators.implicit.core`). The two implicit ones share everything but that."""
IMPLICIT = ("implicit", "midpoint")
solve_dt = implicit.solve_dt      # the step the implicit solve sees (dt/2 for "midpoint")


def scene_stages(model: Model, p: Particles | None = None) -> list:
    """The step stages the scene needs: surface tension where a material has k > 0 (the law of
    :func:`solver.surface.surface_law.from_materials`) or the particles carry a ``surface_tension`` field with
    a positive value (an emitter's override of its material's coefficient); before it, heat and
    concentration diffusion where the particles carry a ``temperature`` / ``concentration`` field that
    a material diffuses or a k(T, c) law reads (:func:`solver.heat.heat_stage.scene_heat_stage`); first of
    all the phase stage where ``Model.phase`` has a melting material and the particles carry a
    temperature (:func:`solver.phase.phase_stage.scene_phase_stage`: listed first, its ``after`` runs
    last, right after the heat diffusion)."""
    law = from_materials(model.materials)
    own = None if p is None else p.fields.get("surface_tension")
    if law is None and own is not None and own.size and float(own.max()) > 0.0:
        law = SurfaceTensionLaw(k=(0.0,) * len(model.materials))   # every k from the field
    heat, law = scene_heat_stage(model, p, law, law is not None)
    phase = scene_phase_stage(model, p)
    return ([] if phase is None else [phase]) + ([] if heat is None else [heat]) + (
        [] if law is None else [SurfaceStage(law)])


def convex_fallback(model: Model, stages, dt: float):
    """3D (dt: the solve's step, :func:`solve_dt`): the stages with every surface stage whose ``surface_fix="auto"`` chose the exact forms at this dt
    switched to the convex ones (the convex surface surrogate and Ψ_p⁺,
    :func:`solver.surface.surface_step.auto_surface_fix`), or None when there is none to switch.

    The exact forms are fast where the node masses dominate (k dt² ≤ ρ dx³), but that criterion is
    on the mean node: a liquid with corners and jittered particles (a 3 mm water drop emitted as a
    cube, dt = 0.9 ms = 0.68 × that bound) still gets an indefinite Newton system (CG meets negative
    curvature, Newton fails; with clamped surface blocks the cubic Ψ_p lets E fall without bound),
    where the convex forms converge in 3 Newton iterations. The driver retries such a failed step once
    with these stages at the same dt before halving it."""
    out, changed = [], False
    for st in stages:
        if (model.dim == 3 and isinstance(st, SurfaceStage) and st.surface_fix == "auto" and st.k_max is not None
                and math.isfinite(st.k_max)
                and auto_surface_fix(model.dim, dt, model.grid.dx, st.k_max, st.rho_min) != "convex"):
            st = copy.copy(st)
            st.surface_fix = "convex"
            changed = True
        out.append(st)
    return out if changed else None


def step(model: Model, p: Particles, dt: float, t: float, ws, integrator: str, stages=(),
         report: dict | None = None):
    """One step of ``integrator`` with ``stages`` on ``p`` (module docstring). Returns (state after the
    step, info {"max_speed" [m/s], "surface" (the stage's surface particles or None)}); the state is
    ``p`` itself, changed in place, when there are no stages, else the stages' merged result (``p``
    is then left as it was). ``report`` receives the implicit solver's report."""
    q, terms, ctxs = p, [], []
    warm0 = getattr(ws, "warm_dv", None)
    try:
        for st in stages:
            q, extra, ctx = st.before(model, q, dt, t, ws, integrator)
            terms += extra
            ctxs.append(ctx)
        surf = next((ctx[1] for st, ctx in zip(stages, ctxs) if st.name == "surface"), None)
        for ctx in ctxs:   # a stage context with surface = None gets the step's surface particles (heat)
            if getattr(ctx, "surface", False) is None:
                ctx.surface = surf
        if integrator in IMPLICIT:
            implicit.core(model, q, implicit._check_dt(dt), t, ws, terms, report, midpoint=integrator == "midpoint")
        else:
            explicit.core(model, q, dt, t, ws, terms)
        for st, ctx in zip(reversed(stages), reversed(ctxs)):
            q = st.after(model, q, ctx, ws)
        if model.j_relax > 0.0:
            relax_J(model, q, model.j_relax, held_nodes(model, ws))   # the support rows' J (merged particles)
    except BaseException:
        if stages and hasattr(ws, "warm_dv"):
            ws.warm_dv = warm0          # a failed step leaves the warm start as it was
        raise
    vmax = explicit.finish(model, q, dt, t, ws, speed_from_grid=not stages)
    return q, {"max_speed": vmax, "surface": surf}


def advance(model: Model, particles: Particles, t0: float, t1: float, nthreads: int | None = None,
            stats: StepStats | None = None, *, integrator: str = "explicit", stages=None) -> StepStats:
    """Step ``particles`` in place from ``t0`` to exactly ``t1`` [s] (module docstring).

    integrator : "explicit", "implicit" or "midpoint" (:data:`INTEGRATORS`); stages : the step stages (default :func:`scene_stages`,
    what the model's materials need). Particles are reordered once by block at the start (ids stay
    attached). Raises :class:`InputError` on bad times, an empty particle set or an unknown
    integrator; :class:`StepFailure` when dt would drop below ``model.dt_min`` or ``model.max_retries``
    retries in a row failed. Events: ``{"event": "explicit_step" | "implicit_step", "t", "dt", ...}``
    with the Newton/CG counts (implicit) and the surface particle count (with surface tension).
    """
    if integrator not in INTEGRATORS:
        raise InputError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if not (math.isfinite(t0) and math.isfinite(t1)) or t1 <= t0:
        raise InputError(f"advance needs finite times with t1 > t0, got t0={t0!r}, t1={t1!r}")
    if particles.n == 0:
        raise InputError("the particle set is empty: nothing to advance (emit particles first)")
    model.check_particles(particles)
    if nthreads is not None:
        numba.set_num_threads(int(nthreads))
    stats = stats if stats is not None else StepStats()
    stages = scene_stages(model, particles) if stages is None else list(stages)
    p = particles
    implicit_kind = integrator in IMPLICIT
    kind = "implicit" if implicit_kind else "explicit"     # the events' and the bounds' kind
    ws = (implicit.ImplicitWorkspace if implicit_kind else explicit.Workspace)(model, p.n, p.x.dtype)
    order = transfer.sort_particles(p.x, ws.origin, 1.0 / model.grid.dx, ws.shape, transfer.BLOCK)[0]
    p.permute(order)
    for st in stages:
        st.begin(model, p, t0, t1)
    base = explicit.stable_dt if integrator == "explicit" else implicit.stable_dt
    bounds = [st.bound(model, integrator) for st in stages]
    cap = min(bounds, default=math.inf)

    def bound(vmax):
        return min(base(model, vmax), cap)

    surface = any(st.name == "surface" for st in stages)
    name = integrator + (" surface-tension" if surface else "")
    hdt = lambda dt: solve_dt(integrator, dt)   # noqa: E731

    # after a step that needed the convex fallback, the rest of this advance (a frame) starts convex:
    # the exact forms fail on the same liquid again, and every failed try costs a diverging Newton
    # solve (the candle scene's frame 1014: four failed tries, 86 % of its 138 s). {"why": ...} once set
    sticky: dict = {}

    def one(q, dt, t):
        rep: dict = {}
        try:
            if sticky:
                alt = convex_fallback(model, stages, hdt(dt)) if implicit_kind else None
                r, info = step(model, q, dt, t, ws, integrator, alt or stages, rep)
                fallback = sticky["why"] if alt is not None else None
            else:
                r, info = step(model, q, dt, t, ws, integrator, stages, rep)
                fallback = None
        except implicit.SolveFailure as exc:
            alt = convex_fallback(model, stages, hdt(dt)) if implicit_kind else None
            if alt is None or sticky:
                raise
            # the stages left q and the warm start as they were: the same step with the convex forms
            log.info("%s step at t = %.6g s, dt = %.3g s failed (%s); retrying it with the convex "
                     "surface and pressure terms, and taking them for the rest of the frame", integrator, t, dt, exc)
            fallback = str(exc)
            sticky["why"] = f"the exact forms failed at t = {t:.6g} s"
            rep = {}
            r, info = step(model, q, dt, t, ws, integrator, alt, rep)
        if r is not q:
            copy_into(q, r)
        ev = None
        if surface:
            surf = info["surface"]
            ev = {"event": "surface_step", "t": t, "dt": dt, "surface_particles": 0 if surf is None else surf.n_surface}
        for st in stages:
            extra = st.report() if hasattr(st, "report") else {}
            if extra:
                ev = ev or {"event": kind + "_step", "t": t, "dt": dt}
                ev.update(extra)
        if implicit_kind:
            log.debug("implicit step t=%.6g dt=%.3g newton=%d cg=%d residual=%.3g m/s (tol %.3g)", t, dt,
                      rep["newton"], rep["cg"], rep["residual"], rep["tol"])
            ev = ev or {"event": "implicit_step", "t": t, "dt": dt}
            if integrator == "midpoint":
                ev["rule"] = "midpoint"
            ev.update(newton=rep["newton"], cg=rep["cg"], residual=rep["residual"], tol=rep["tol"])
            if fallback is not None:
                ev["fallback"] = "convex: " + fallback
        return info["max_speed"], ev

    def too_small(dt, t, vmax):
        if surface and integrator == "explicit" and cap <= base(model, vmax):
            return (f"the surface-tension step needs dt = {dt:.3g} s < dt_min = {model.dt_min:.3g} s at t = "
                    f"{t:.6g} s (dx = {model.grid.dx:.4g} m, capillary bound {cap:.3g} s); use the implicit "
                    "integrator or lower dt_min")
        if implicit_kind:
            return (f"the implicit step needs dt = {dt:.3g} s < dt_min = {model.dt_min:.3g} s at t = {t:.6g} s "
                    f"(max speed {vmax:.4g} m/s, dx = {model.grid.dx:.4g} m)")
        i = int(np.argmax((p.v * p.v).sum(axis=1)))
        return (f"the CFL bound needs dt = {dt:.3g} s < dt_min = {model.dt_min:.3g} s at t = {t:.6g} s: "
                f"particle id {int(p.ids[i])} moves at {vmax:.4g} m/s (dx = {model.grid.dx:.4g} m); the "
                "scene is blowing up or dt_min is too large")

    # with stages the merged state replaces every array (masses by their children's sums)
    changes = Particles.ARRAYS if stages else None
    kw = {} if changes is None else {"changes": changes}
    return substeps(model, p, t0, t1, stats, bound, one, ws.origin, ws.shape, name, too_small, **kw)
