"""Stiff 2D dam break (implicit against explicit MPM), surge front against Martin & Moyce 1952.

A water column of width a = ``A`` and height 2a in a 1.0 × 0.6 m tank with sticky walls, 2 × 2
particles per cell, J-based liquid with λ = ``LAMBDA`` (sound speed c = 150 m/s). :func:`column` builds
it, :func:`model_for` its model, :func:`run_dam_break` simulates it with an integrator module and
measures the surge front (:func:`surge_front`) against ``MARTIN_MOYCE`` (n² = 2) over 1 <= T <= 3.

Used by ``tools/bench_implicit.py``, ``tools/precond_two_level.py`` and ``tests/test_implicit_step.py``.
"""
from __future__ import annotations

import math
import time

import numpy as np

from solver import GridSpec, Material, Model, Particles

MARTIN_MOYCE = np.array([
    (0.41, 1.11), (0.84, 1.22), (1.19, 1.44), (1.43, 1.67), (1.63, 1.89), (1.83, 2.11), (1.98, 2.33),
    (2.20, 2.56), (2.32, 2.78), (2.51, 3.00), (2.65, 3.22), (2.83, 3.44), (2.98, 3.67), (3.11, 3.89),
    (3.33, 4.11)])
A = 0.2
G = 9.81
LAMBDA = 2.25e7


def column(res: int):
    dx = 1.0 / res
    grid = GridSpec.box((0.0, 0.0), (1.0, 0.6), dx)
    wall = grid.wall_cells * dx
    h = dx / 2
    axes = [wall + (np.arange(int(round(A / h))) + 0.5) * h, wall + (np.arange(int(round(2 * A / h))) + 0.5) * h]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    p = Particles.create(x, 1000.0, vol0=h * h)
    return grid, p, wall


# Explicit runs at the largest acoustic step found stable on this scene: dt = sound_cfl dx / (c sqrt(2))
# with sound_cfl = 1.0 (0.71 dx / c) ran 1 s; 1.2 blew up at t = 0.35 s, 1.4 at 0.014 s (/tmp sweep,
# 13 Dec 2026). The implicit integrator ignores sound_cfl.
EXPLICIT_SOUND_CFL = 1.0


def model_for(grid, **kw):
    return Model(grid, materials=(Material(bulk=LAMBDA),), walls="sticky", cfl=0.5,
                 sound_cfl=EXPLICIT_SOUND_CFL, **kw)


def surge_front(x, dx, spacing, wall, a):
    """Right edge of the last dx-wide column at least 0.047 a deep (as the validation test)."""
    bins = np.floor(x[:, 0] / dx).astype(int)
    depth = np.bincount(bins) * spacing * spacing / dx
    deep = np.flatnonzero(depth >= 0.047 * a)
    return (deep.max() + 1) * dx - wall


def run_dam_break(integrator, res, t_end, newton_tol, nthreads, newton_rtol=1e-3, cfl=0.5):
    grid, p, wall = column(res)
    model = model_for(grid, newton_tol=newton_tol, newton_rtol=newton_rtol)
    if cfl != 0.5:
        import dataclasses
        model = dataclasses.replace(model, cfl=cfl)
    scale = math.sqrt(2 * G / A)
    marks = [T / scale for T, _ in MARTIN_MOYCE] + [t_end]
    marks = sorted(m for m in set(marks) if m <= t_end)
    errs, events, steps = [], [], 0
    t = 0.0
    wall_time = cpu_time = 0.0
    for m in marks:
        t0, c0 = time.perf_counter(), time.process_time()
        st = integrator.advance(model, p, t, m, nthreads=nthreads)
        wall_time += time.perf_counter() - t0
        cpu_time += time.process_time() - c0
        steps += st.steps
        events += [e for e in st.events if e.get("event") == "implicit_step"]
        t = m
        T = m * scale
        for TT, Z in MARTIN_MOYCE:
            if abs(TT - T) < 1e-9 and 1.0 <= TT <= 3.0:
                errs.append(surge_front(p.x, grid.dx, grid.dx / 2, wall, A) / A / Z - 1.0)
    errs = np.array(errs)
    return {"wall": wall_time, "cpu": cpu_time, "steps": steps, "n": p.n, "rms_err": float(np.sqrt(np.mean(errs ** 2))),
            "max_err": float(np.abs(errs).max()), "events": events}
