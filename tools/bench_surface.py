#!/usr/bin/env python3
"""Capillary-dominated 3D benchmark: a liquid cube rounding to a ball and settling, explicit against
implicit surface tension at equal error (issue 10, "Must show").

    .venv/bin/python tools/bench_surface.py [--R 16] [--threads 1,2] [--quick] [--smoke]

Scene (SI; everything scales with R, the equivalent sphere radius in cells):

* a cube of water-like liquid (ρ = 1000 kg/m³, k = 1 N/m) of side a = (4π/3)^(1/3) R ≈ 1.61 R cells,
  filled at 2 particles per cell per axis (round(2a) particles a side: the cube of the same volume as
  the ball of radius R), zero gravity, no walls, dx = 1/64 m, a grid of round(2.9 R) + 10 nodes a side;
* the bulk modulus λ and viscosity η are chosen so that the explicit step is bounded by the capillary
  limit dt_cap = sqrt(ρ dx³ / (2π k)) (:func:`solver.surface.surface_step.capillary_dt`): the explicit
  integrator runs at ``capillary_cfl`` × dt_cap (default 0.5, its validated step), and the acoustic
  limit sound_cfl dx / (c √3) and the viscous limit ρ dx² / (12 η) are both MARGIN = 1.2 × that step;
  so the liquid is as stiff and as viscous as the capillary limit allows (η then damps the cube's
  l = 4 mode with ζ₄ = 27 η / (ρ R² ω₄) ≈ 1.1 / sqrt(R / dx), ω₄² = 72 k / (ρ R³));
* simulated time T = SETTLE / (ζ₄ ω₄) (SETTLE = 2 e-folding times of the l = 4 amplitude, so the
  area excess, quadratic in it, has fallen ~e⁻⁴ but is still above the sampling floor: measured at
  R = 6, 4 e-folding times left every run at the floor, where the error no longer tells settings apart).

Error (the stated quantity): the **isoperimetric excess** of the final surface,
e = A / (36 π V²)^(1/3) − 1, with A = Σ dA and V = (1/3) Σ (s · n) dA of
:func:`solver.surface.surface_particles.sample_surface` (the level-set surface the solver itself samples, one
particle per facet); 0 for a sphere, 0.2407 for the initial cube. Insensitive to the drop's uniform
compression (the Laplace pressure compresses it by ~2k/(Rλ) ≈ 1/R here: a capillary-bounded
explicit step means a soft liquid). Also printed: the second moment I = Σ m |x − x̄|² / Σ m against the
sphere's 3/5 R_V² (R_V from V), and the sampled-sphere floor of e (a static lattice ball of the same
volume, sampled the same way).

Runs (all with :func:`solver.integrators.driver.advance` and the surface stage from 0 to T in one call, i.e. equal substeps):
explicit at ``capillary_cfl`` × dt_cap; implicit for each dt multiple of dt_cap in ``--mults``
(model.dt_max = mult × dt_cap; the advection CFL, model.cfl × dx / max|v|, may shorten it), each
``--surface-fix``, ``--newton-tol`` and ``--cfl`` (model.cfl of the implicit runs); at each thread
count of ``--threads`` (numba.set_num_threads). An implicit setting reaches "equal error" when e_implicit ≤ (1 + EQUAL_SLACK) × e_explicit at the same thread count. Prints
a table (integrator, settings, threads, steps, wall s, CPU s, error) and as the last line
``implicit_vs_explicit_surface_speedup: X``: explicit CPU time / CPU time of the fastest implicit
setting at equal error, 1 thread (``nan`` when none reaches it).

The default sweep (dt_max 32 and 64 dt_cap, model.cfl 1 and 2, newton_tol 1e-2, surface_fix auto)
holds the fastest settings at equal error measured at R = 16 (docs/benchmarks.md, section 10: the
solver's cfl 0.5, dt_max ≤ 16 dt_cap and newton_tol ≤ 1e-3 were slower there for no gain that the
error registers; surface_fix "clamp" needs 2–3× the Newton iterations above 4 dt_cap).

``--quick``: R = 6 (about 1 CPU minute); ``--smoke``: R = 4, T cut to a tenth, one
implicit setting, one thread (about 5 s once the kernels are compiled; minutes on a cold Numba cache:
checks that the scene, both integrators and the table work; its speedup is not meaningful;
``tests/test_bench_surface.py`` runs the same scene). The default R = 16 takes about 5 CPU minutes for
the explicit run and 2–3 per implicit setting on this project's 2-core machine (see
docs/benchmarks.md, section 10).
"""
from __future__ import annotations

import argparse
import os
import sys

import numba

from validation.capillary_cube import DX, EQUAL_SLACK, K, MARGIN, RHO, SETTLE, isoperimetric_excess, label, run, scene, sphere_floor


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--R", type=float, default=16.0, help="equivalent sphere radius in cells (default 16)")
    ap.add_argument("--threads", default="1,2", help="comma-separated Numba thread counts (default 1,2)")
    ap.add_argument("--quick", action="store_true", help="R = 6 (a few minutes)")
    ap.add_argument("--smoke", action="store_true", help="R = 4, T/10, one implicit setting, 1 thread (< 1 min)")
    ap.add_argument("--capillary-cfl", type=float, default=0.5, help="explicit step in dt_cap (default 0.5)")
    ap.add_argument("--mults", default="32,64", help="implicit dt_max in dt_cap (default 32,64)")
    ap.add_argument("--surface-fix", default="auto", help="comma-separated surface_fix values (default auto)")
    ap.add_argument("--cfl", default="1,2", help="comma-separated advection CFL numbers of the implicit runs "
                    "(model.cfl; default 1,2; the solver's default is 0.5)")
    ap.add_argument("--newton-tol", default="1e-2",
                    help="comma-separated model.newton_tol values [cells per step] (default 1e-2)")
    a = ap.parse_args()
    R = 6.0 if a.quick else (4.0 if a.smoke else a.R)
    threads = [1] if a.smoke else [int(t) for t in a.threads.split(",")]
    mults = [8.0] if a.smoke else [float(m) for m in a.mults.split(",")]
    fixes = a.surface_fix.split(",")
    tols = [1e-3] if a.smoke else [float(t) for t in a.newton_tol.split(",")]
    cfls = [1.0] if a.smoke else [float(c) for c in a.cfl.split(",")]
    sc = scene(R, a.capillary_cfl, SETTLE / 10 if a.smoke else SETTLE)
    inf = sc.info
    print(f"cube -> ball, R = {inf['R_cells']:.2f} cells (equivalent sphere), {inf['particles']} particles, "
          f"grid {inf['n_grid']}^3, dx = {DX:.6g} m, rho = {RHO:g}, k = {K:g} N/m, lambda = {inf['lambda']:.4g} Pa "
          f"(c = {inf['c']:.4g} m/s), eta = {inf['eta']:.4g} Pa s, zeta4 = {inf['zeta4']:.3f}, "
          f"T = {sc.T:.4g} s = {sc.T / sc.dt_cap:.1f} dt_cap; Laplace compression 2k/(R lambda) = "
          f"{inf['laplace_compression']:.2%}")
    print(f"dt_cap = {sc.dt_cap:.4g} s; explicit step {a.capillary_cfl:g} dt_cap; acoustic and viscous limits "
          f"{MARGIN:g} x that; numba {numba.__version__}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    e0 = isoperimetric_excess(sc.p.x, DX)[0]
    floor = sphere_floor(sc)
    print(f"error = isoperimetric excess A/(36 pi V^2)^(1/3) - 1 of the final sampled surface: initial cube "
          f"{e0:.4f}, static sampled sphere (floor) {floor:.4f}")
    # compile / load every kernel once (a short run of each integrator) so timings exclude compilation
    warm = scene(3.0, a.capillary_cfl, SETTLE / 100)
    for th in threads:
        run(warm, "explicit", th, a.capillary_cfl)
        for fx in fixes:
            run(warm, "implicit", th, mult=8.0, surface_fix=fx, newton_tol=tols[0])
    rows = []
    print("| integrator | threads | steps | retries | wall s | CPU s | error e | I/I_sphere - 1 | mean J | Newton/step |")
    print("|---|---|---|---|---|---|---|---|---|---|")

    def show(r):
        nw = f"{r['newton']:.1f}" if r["integrator"] == "implicit" else "—"
        fail = f" FAILED ({r['failed']})" if r["failed"] else ""
        print(f"| {label(r)}{fail} | {r['threads']} | {r['steps']} | {r['retries']} | {r['wall']:.1f} | {r['cpu']:.1f} | "
              f"{r['e']:.4f} | {r['I_err']:+.4f} | {r['J_mean']:.4f} | {nw} |", flush=True)

    for th in threads:
        r = run(sc, "explicit", th, a.capillary_cfl)
        rows.append(r)
        show(r)
        for m in mults:
            for fx in fixes:
                for tol in tols:
                    for cf in cfls:
                        r = run(sc, "implicit", th, mult=m, surface_fix=fx, newton_tol=tol, cfl=cf)
                        rows.append(r)
                        show(r)
    speed = {}
    for th in threads:
        ex = [r for r in rows if r["integrator"] == "explicit" and r["threads"] == th][0]
        ok = [r for r in rows if r["integrator"] == "implicit" and r["threads"] == th and not r["failed"]
              and r["e"] <= (1.0 + EQUAL_SLACK) * ex["e"]]
        if ok:
            best = min(ok, key=lambda r: r["cpu"])
            speed[th] = ex["cpu"] / best["cpu"]
            print(f"{th} thread(s): explicit e = {ex['e']:.4f}, {ex['cpu']:.1f} CPU s; fastest implicit at e <= "
                  f"{1 + EQUAL_SLACK:g} x that: {label(best)}, e = {best['e']:.4f}, {best['cpu']:.1f} CPU s -> "
                  f"{speed[th]:.2f}x (wall {ex['wall'] / best['wall']:.2f}x)")
        else:
            speed[th] = float("nan")
            print(f"{th} thread(s): explicit e = {ex['e']:.4f}; no implicit setting reached e <= "
                  f"{1 + EQUAL_SLACK:g} x that")
    x = speed.get(1, float("nan"))
    print(f"implicit_vs_explicit_surface_speedup: {x:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
