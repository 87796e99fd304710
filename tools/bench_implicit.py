#!/usr/bin/env python3
"""Implicit (backward Euler, Newton–Krylov) against explicit MPM on a stiff dam break.

Scene (2D, as ``tests/test_validation_dam_break.py``): a water column of width a = 0.2 m and height
2a in a 1.0 × 0.6 m tank with sticky walls, 2 × 2 particles per cell, J-based liquid with
λ = 2.25·10⁷ Pa (sound speed c = 150 m/s, 50× the ~3 m/s surge speed, so the acoustic CFL step is
~50× shorter than the advection step at equal CFL numbers 0.5).

Part 1 — wall time to simulate 1 s of scene time, explicit at its stable step (``stable_dt``: the
sound-speed CFL) against implicit at the advection step (``solver.integrators.implicit.stable_dt``, CFL ``--cfl``, default 0.5 as the explicit sound CFL; Newton tolerance ``--newton-tol`` 0.01 cells per step, ``--newton-rtol`` 0.2), with the surge
front against Martin & Moyce 1952 (n² = 2) over 1 ≤ T ≤ 3 for both, and Newton / CG iterations per
implicit step. The last line printed is ``implicit_vs_explicit_speedup: X`` (explicit wall time divided
by implicit).

Part 2 — cost per step against particle count (the same column at finer grids, 10k particles up to
``--max-particles``): the median wall time of a few implicit steps (cold-started Newton: from rest the
warm start would make them nearly free) at the advection step of a 2.5 m/s flow and of explicit steps
at the acoustic step, and a least-squares fit cost ∝ N^q.

Threads default to 1: on the shared 2-core benchmark machine OpenMP wake-ups of small kernels cost more
than they give (use ``--threads`` on a dedicated machine).

Usage::

    .venv/bin/python tools/bench_implicit.py                  # both parts
    .venv/bin/python tools/bench_implicit.py --quick          # smoke run (coarse, short)
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from solver.integrators import explicit, implicit
# the scene and its surge-front measurement are shared with the tests: validation/dam_break.py
from validation.dam_break import EXPLICIT_SOUND_CFL, LAMBDA, column, model_for, run_dam_break

def step_costs(res, nthreads, cfl, newton_tol, newton_rtol, n_steps=3):
    import dataclasses
    import numba
    numba.set_num_threads(nthreads)
    grid, p0, _ = column(res)
    # cold starts: from rest the warm start makes later steps nearly free, which is not the cost of a flow
    model = dataclasses.replace(model_for(grid, newton_tol=newton_tol, newton_rtol=newton_rtol), cfl=cfl,
                                warm_start=False)
    dt_imp = model.cfl * grid.dx / 2.5
    dt_exp = explicit.stable_dt(dataclasses.replace(model, cfl=0.5), 2.5)
    out = {"n": p0.n}
    p = p0.copy()
    ws = implicit.ImplicitWorkspace(model, p.n)
    times, cg, newton = [], [], []
    for k in range(n_steps + 1):
        rep = {}
        t0 = time.perf_counter()
        implicit.step(model, p, dt_imp, k * dt_imp, ws, rep)
        if k:
            times.append(time.perf_counter() - t0)
            cg.append(rep["cg"])
            newton.append(rep["newton"])
    out.update(implicit=float(np.median(times)), cg=float(np.mean(cg)), newton=float(np.mean(newton)))
    p = p0.copy()
    ws = explicit.Workspace(model, p.n)
    times = []
    for k in range(3 * n_steps + 1):
        t0 = time.perf_counter()
        explicit.step(model, p, dt_exp, k * dt_exp, ws)
        if k:
            times.append(time.perf_counter() - t0)
    out.update(explicit=float(np.median(times)), dt_ratio=dt_imp / dt_exp)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64, help="cells per metre of the part-1 dam break")
    ap.add_argument("--t-end", type=float, default=1.0, help="scene time of part 1 [s]")
    ap.add_argument("--newton-tol", type=float, default=1e-2, help="implicit newton_tol [cells per step]")
    ap.add_argument("--newton-rtol", type=float, default=0.2,
                    help="implicit newton_rtol (residual reduction relative to the initial guess)")
    ap.add_argument("--cfl", type=float, default=0.5, help="implicit advection CFL number")
    ap.add_argument("--repeats", type=int, default=3, help="part 1 runs per integrator (best wall time)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-particles", type=float, default=1.05e6)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    args = ap.parse_args(argv)
    import numba
    numba.set_num_threads(args.threads)
    if args.quick:
        args.res, args.t_end, args.max_particles, args.repeats = 32, 0.35, 3e4, 1

    # warm the caches (compile) outside the timings
    grid, p, _ = column(16)
    for integ in (explicit, implicit):
        integ.advance(model_for(grid), p.copy(), 0.0, 0.01, nthreads=args.threads)

    print(f"# Part 1: stiff dam break, {args.res} cells/m, lambda = {LAMBDA:.3g} Pa "
          f"(c = {math.sqrt(LAMBDA / 1000):.0f} m/s), {args.t_end} s of scene time, {args.threads} thread(s)")
    res_e = res_i = None
    cpu_e = cpu_i = math.inf
    for _ in range(args.repeats):          # the best of a few runs: the benchmark machine is shared
        re_ = run_dam_break(explicit, args.res, args.t_end, 1e-5, args.threads)
        ri_ = run_dam_break(implicit, args.res, args.t_end, args.newton_tol, args.threads, args.newton_rtol,
                            args.cfl)
        res_e = re_ if res_e is None or re_["wall"] < res_e["wall"] else res_e
        res_i = ri_ if res_i is None or ri_["wall"] < res_i["wall"] else res_i
        cpu_e, cpu_i = min(cpu_e, re_["cpu"]), min(cpu_i, ri_["cpu"])
    ev = res_i["events"]
    newton = np.array([e["newton"] for e in ev])
    cg = np.array([e["cg"] for e in ev])
    print("| integrator | particles | steps | wall time [s] (best of runs) | CPU time [s] | front error RMS / max (1<=T<=3) |")
    print("|---|---|---|---|---|---|")
    for name, r in ((f"explicit (dt = {EXPLICIT_SOUND_CFL:g} dx / (c sqrt 2), its largest stable step)", res_e), (f"implicit (advection CFL {args.cfl:g}, newton_tol {args.newton_tol:g}, rtol {args.newton_rtol:g})", res_i)):
        cpu = cpu_e if r is res_e else cpu_i
        print(f"| {name} | {r['n']} | {r['steps']} | {r['wall']:.2f} | {cpu:.2f} | {100 * r['rms_err']:.1f} % / "
              f"{100 * r['max_err']:.1f} % |")
    print(f"implicit per step: Newton {newton.mean():.2f} (max {newton.max()}), CG {cg.mean():.1f} "
          f"(max {cg.max()}), CG per Newton {cg.sum() / max(newton.sum(), 1):.1f}; "
          f"explicit/implicit steps {res_e['steps'] / res_i['steps']:.1f}")

    if not args.skip_scaling:
        print("\n# Part 2: cost per step against particle count (column from rest, 3 steps each, implicit "
              "without warm start)")
        print("| particles | implicit step [s] | Newton | CG | explicit step [s] | dt_imp / dt_exp | implicit / (explicit x dt ratio) |")
        print("|---|---|---|---|---|---|---|")
        rows = []
        # particle counts ~10k · 2^k (grid spacing / sqrt 2 each time) up to --max-particles
        for res in (177, 250, 354, 500, 707, 1000, 1414, 1768):
            if 0.32 * res * res > args.max_particles:        # particles of the column at this res
                break
            r = step_costs(res, args.threads, args.cfl, args.newton_tol, args.newton_rtol)
            rows.append(r)
            print(f"| {r['n']} | {r['implicit']:.4f} | {r['newton']:.1f} | {r['cg']:.0f} | {r['explicit']:.5f} | "
                  f"{r['dt_ratio']:.0f} | {r['implicit'] / (r['explicit'] * r['dt_ratio']):.2f} |", flush=True)
            if len(rows) >= 4 and args.quick:
                break
        if len(rows) >= 2:
            n = np.array([r["n"] for r in rows], float)
            qi = np.polyfit(np.log(n), np.log([r["implicit"] for r in rows]), 1)[0]
            qe = np.polyfit(np.log(n), np.log([r["explicit"] for r in rows]), 1)[0]
            print(f"cost per step ~ N^q: implicit q = {qi:.2f}, explicit q = {qe:.2f}")
    print(f"CPU-time speedup (less sensitive to other load on a shared machine): {cpu_e / cpu_i:.2f}")
    speedup = res_e["wall"] / res_i["wall"]
    print(f"implicit_vs_explicit_speedup: {speedup:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
