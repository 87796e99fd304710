"""Substeps from t0 to exactly t1 with failure handling: the loop every integrator's ``advance`` shares.

:func:`substeps` takes the integrator's step bound and its step, and does the rest the same way for the
explicit, implicit and surface-tension integrators:

* equal substeps landing exactly on t1: dt = (t1 − t) / ceil((t1 − t) / bound);
* every numerical failure inside a step is a *step failure*: a :class:`StepFailure` raised by the step
  (a singular preconditioner block, Newton not converging, a non-finite value), a ``ZeroDivisionError``,
  ``FloatingPointError`` or ``LinAlgError`` from a kernel, a non-finite particle velocity or position,
  or a particle that left the grid's interior during the step. The particle state is restored to its
  value before the step, the step is retried with half the step size, and an ``{"event": "retry", "t",
  "dt", "reason"}`` entry goes to ``stats.events``. The halved bound is a cap that doubles again after
  every :data:`GROW_AFTER` successful steps in a row (up to the integrator's own bound), so one hard
  moment (an impact, a start from rest) does not hold the small step for the rest of the frame
  (measured: a 3 mm water drop, one failure at the frame's first step held dt at 1/32 of the bound
  for 160 steps); a failure after a regrowth doubles the count of successes the next regrowth needs;
* after ``model.max_retries`` consecutive failures, or when dt would fall below ``model.dt_min``, the
  advance stops with a :class:`StepFailure` whose message names the time, the step size, the number of
  retries and what failed (the pipeline adds the frame).

Deterministic: the same input state gives the same substeps and the same bits, failures included.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from solver.grid import transfer
from solver.errors import StepFailure
from solver.state import Model, Particles, StepStats

log = logging.getLogger(__name__)

GROW_AFTER = 4
"""Successful steps in a row after which a retry's halved step cap doubles again (:func:`substeps`)."""

# what a step may raise that counts as a numerical failure of that step (retried at dt/2)
NUMERICAL_FAILURES = (StepFailure, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError)


def copy_into(dst: Particles, src: Particles) -> None:
    """Overwrite the arrays of ``dst`` in place by those of ``src`` (same particle count and order),
    its particle fields (:mod:`solver.fields`) included."""
    for name in Particles.ARRAYS:
        a = getattr(src, name)
        if a is not None:
            getattr(dst, name)[...] = a
    for name, a in src.fields.items():
        b = dst.fields.get(name)
        if b is not None and b.shape == a.shape and b.dtype == a.dtype:
            b[...] = a
        else:
            dst.fields[name] = a.copy()


class StateBackup:
    """The particle arrays a step changes (x, v, C, J, F), saved into buffers allocated once per
    advance (``np.copyto``: no allocation per step) and restored in place after a failed step.

    Measured on a 3D block of 192k liquid particles at dx = 1/64, one thread, CPU time: a full
    ``Particles.copy()`` costs 12–15 % of an explicit step (27 of 186 ms), these arrays in reused
    buffers 3.8 % (7.0 ms); an implicit step is costlier still, so there it is below 1 %."""

    NAMES = ("x", "v", "C", "J", "F")

    def __init__(self, names=NAMES):
        self.names = tuple(names)
        self.buf = {}

    def save(self, p: Particles) -> None:
        """Copy the named arrays and every particle field of ``p`` into the buffers."""
        items = [(name, getattr(p, name)) for name in self.names]
        items += [("field:" + name, a) for name, a in p.fields.items()]
        for key, a in items:
            if a is None:
                continue
            b = self.buf.get(key)
            if b is None or b.shape != a.shape or b.dtype != a.dtype:
                b = self.buf[key] = np.empty_like(a)
            np.copyto(b, a)

    def restore(self, p: Particles) -> None:
        for name in self.names:
            a = getattr(p, name)
            if a is not None:
                np.copyto(a, self.buf[name])
        for name, a in p.fields.items():
            np.copyto(a, self.buf["field:" + name])


def check_after_step(model: Model, p: Particles, origin: np.ndarray, shape: np.ndarray, t: float,
                     dt: float) -> None:
    """Raise :class:`StepFailure` when a particle position or velocity is not finite or a particle left
    the grid's interior (the stencil margin) during the step [t, t + dt]."""
    g = model.grid
    if not (np.isfinite(p.x).all() and np.isfinite(p.v).all()):
        bad = np.flatnonzero(~(np.isfinite(p.x).all(axis=1) & np.isfinite(p.v).all(axis=1)))
        raise StepFailure(f"non-finite position or velocity of {bad.size} particle(s), first id "
                          f"{int(p.ids[bad[0]])}")
    if transfer.first_outside(p.x, origin, 1.0 / g.dx, shape) >= 0:
        out = g.outside(p.x)
        i = int(out[0]) if out.size else int(transfer.first_outside(p.x, origin, 1.0 / g.dx, shape))
        lo, hi = g.interior_bounds()
        raise StepFailure(f"{max(out.size, 1)} particle(s) left the simulation domain at t = {t + dt:.6g} s, first id "
                          f"{int(p.ids[i])} at {p.x[i].tolist()} m (interior {lo.tolist()} .. {hi.tolist()}); "
                          "enable walls or enlarge the domain")


def substeps(model: Model, p: Particles, t0: float, t1: float, stats: StepStats, bound, step,
             origin: np.ndarray, shape: np.ndarray, name: str, too_small=None,
             changes=StateBackup.NAMES) -> StepStats:
    """Advance ``p`` in place from t0 to exactly t1 [s] (module docstring).

    bound(vmax) -> the integrator's largest stable step [s] at max particle speed vmax [m/s];
    step(p, dt, t) -> (new max speed [m/s], event dict or None): one step, in place on ``p``; it may
    raise any of :data:`NUMERICAL_FAILURES` (the state is restored here, whatever the step left in it).
    origin (d,), shape (d,) int64: the grid's node origin [m] and node counts (domain check).
    name: the integrator's name for messages; too_small(dt, t, vmax) -> str: the message when the
    bound falls below ``model.dt_min`` (the last failure, if any, is appended); changes: the particle
    arrays a step may change (saved before and restored after a failed step).
    """
    vmax = float(np.sqrt((p.v * p.v).sum(axis=1).max())) if p.n else 0.0
    t = t0
    cap = math.inf
    fails = 0
    good = 0                 # successful steps in a row since the cap last changed
    grow_after = GROW_AFTER  # doubles when a step fails after a regrowth (back-off)
    grown = False
    last_reason = ""
    backup = StateBackup(changes)
    while t < t1:
        dt = min(bound(vmax), cap)
        remaining = t1 - t
        nsub = max(1, math.ceil(remaining / dt * (1.0 - 1e-12)))
        dt = remaining / nsub
        if dt < model.dt_min:
            msg = (too_small(dt, t, vmax) if too_small is not None else
                   f"the {name} step needs dt = {dt:.3g} s < dt_min = {model.dt_min:.3g} s at t = {t:.6g} s")
            after = f"; {stats.retries} retried step(s), the last failure: {last_reason}" if last_reason else ""
            raise StepFailure(msg + after)
        backup.save(p)
        try:
            vnew, ev = step(p, dt, t)
            check_after_step(model, p, origin, shape, t, dt)
            if not math.isfinite(vnew):
                raise StepFailure("non-finite particle speed after the step")
        except NUMERICAL_FAILURES as exc:
            backup.restore(p)
            fails += 1
            stats.retries += 1
            last_reason = str(exc) or type(exc).__name__
            stats.events.append({"event": "retry", "t": t, "dt": dt, "reason": last_reason})
            if fails > model.max_retries:
                raise StepFailure(f"the {name} step at t = {t:.6g} s failed {fails} times in a row, the "
                                  f"last at dt = {dt:.3g} s: {last_reason}") from None
            # INFO: a retry is the designed recovery (a frame's summary warns once with the count)
            log.info("%s step at t = %.6g s, dt = %.3g s failed (%s); retrying with dt/2", name, t, dt,
                     last_reason)
            cap = 0.5 * dt
            good = 0
            if grown:
                grow_after *= 2
                grown = False
            continue
        fails = 0
        if math.isfinite(cap):
            good += 1
            if good >= grow_after:
                cap = 2.0 * cap if 2.0 * cap < bound(vnew) else math.inf
                good = 0
                grown = True
        vmax = vnew
        stats.steps += 1
        stats.dt_min_used = min(stats.dt_min_used, dt)
        stats.dt_max_used = max(stats.dt_max_used, dt)
        stats.max_speed = max(stats.max_speed, vmax)
        if ev is not None:
            stats.events.append(ev)
        t = t1 if nsub == 1 else t + dt
    return stats
