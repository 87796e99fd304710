#!/usr/bin/env python3
"""Capillary-dominated 3D benchmark: a liquid cube rounding to a ball and settling, explicit against
implicit surface tension at equal error (issue 10, "Must show").

    .venv/bin/python tools/bench_surface.py [--R 16] [--threads 1,2] [--quick] [--smoke]

Scene (SI; everything scales with R, the equivalent sphere radius in cells):

* a cube of water-like liquid (ρ = 1000 kg/m³, k = 1 N/m) of side a = (4π/3)^(1/3) R ≈ 1.61 R cells,
  filled at 2 particles per cell per axis (round(2a) particles a side: the cube of the same volume as
  the ball of radius R), zero gravity, no walls, dx = 1/64 m, a grid of round(2.9 R) + 10 nodes a side;
* the bulk modulus λ and viscosity η are chosen so that the explicit step is bounded by the capillary
  limit dt_cap = sqrt(ρ dx³ / (2π k)) (:func:`solver.surface_step.capillary_dt`): the explicit
  integrator runs at ``capillary_cfl`` × dt_cap (default 0.5, its validated step), and the acoustic
  limit sound_cfl dx / (c √3) and the viscous limit ρ dx² / (12 η) are both MARGIN = 1.2 × that step;
  so the liquid is as stiff and as viscous as the capillary limit allows (η then damps the cube's
  l = 4 mode with ζ₄ = 27 η / (ρ R² ω₄) ≈ 1.1 / sqrt(R / dx), ω₄² = 72 k / (ρ R³));
* simulated time T = SETTLE / (ζ₄ ω₄) (SETTLE = 2 e-folding times of the l = 4 amplitude, so the
  area excess, quadratic in it, has fallen ~e⁻⁴ but is still above the sampling floor: measured at
  R = 6, 4 e-folding times left every run at the floor, where the error no longer tells settings apart).

Error (the stated quantity): the **isoperimetric excess** of the final surface,
e = A / (36 π V²)^(1/3) − 1, with A = Σ dA and V = (1/3) Σ (s · n) dA of
:func:`solver.surface_particles.sample_surface` (the level-set surface the solver itself samples, one
particle per facet); 0 for a sphere, 0.2407 for the initial cube. Insensitive to the drop's uniform
compression (the Laplace pressure compresses it by ~2k/(Rλ) ≈ 1/R here: a capillary-bounded
explicit step means a soft liquid). Also printed: the second moment I = Σ m |x − x̄|² / Σ m against the
sphere's 3/5 R_V² (R_V from V), and the sampled-sphere floor of e (a static lattice ball of the same
volume, sampled the same way).

Runs (all with :func:`solver.surface_advance.advance` from 0 to T in one call, i.e. equal substeps):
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
import dataclasses
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numba  # noqa: E402

from solver import GridSpec, Material, Model, Particles  # noqa: E402
from solver.state import StepStats  # noqa: E402
from solver.surface_advance import advance  # noqa: E402
from solver.surface_particles import sample_surface  # noqa: E402
from solver.surface_step import capillary_dt  # noqa: E402

RHO = 1000.0
K = 1.0
DX = 1.0 / 64
MARGIN = 1.2          # acoustic and viscous explicit limits = MARGIN × the explicit capillary step
SETTLE = 2.0          # simulated time in e-folding times of the l = 4 amplitude (area excess ~ e^-2SETTLE)
EQUAL_SLACK = 0.05    # implicit reaches "equal error" at e <= (1 + EQUAL_SLACK) e_explicit


@dataclasses.dataclass
class Scene:
    model: Model
    p: Particles
    R: float          # equivalent sphere radius [m] (from the particle volume)
    T: float          # simulated time [s]
    dt_cap: float
    info: dict


def scene(R_cells: float, capillary_cfl: float = 0.5, settle: float = SETTLE) -> Scene:
    dx = DX
    dt_cap = capillary_dt(RHO, dx, K)
    dt_exp = capillary_cfl * dt_cap
    sound_cfl = Model.__dataclass_fields__["sound_cfl"].default
    c = sound_cfl * dx / (math.sqrt(3.0) * MARGIN * dt_exp)     # acoustic limit = MARGIN × dt_exp
    lam = RHO * c * c
    eta = RHO * dx * dx / (12.0 * MARGIN * dt_exp)                # viscous limit = MARGIN × dt_exp
    side = (4.0 * math.pi / 3.0) ** (1.0 / 3.0) * R_cells          # cube side [cells]
    npa = max(2, int(round(2.0 * side)))                           # particles per side
    n = int(round(2.9 * R_cells)) + 10
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    ctr = np.full(3, 0.5 * (n - 1) * dx)
    g = ctr[0] + (np.arange(npa) - 0.5 * (npa - 1)) * 0.5 * dx
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    p = Particles.create(x, RHO, vol0=(0.5 * dx) ** 3)
    R = (3.0 * float(p.vol0.sum()) / (4.0 * math.pi)) ** (1.0 / 3.0)
    # dt_max far above every bound (the default 0.01 s would cap the explicit step below 0.5 dt_cap here)
    model = Model(grid, materials=(Material(density=RHO, bulk=lam, viscosity=eta),), gravity=(0.0,) * 3,
                  walls=None, dt_max=100.0 * dt_cap)
    om4 = math.sqrt(72.0 * K / (RHO * R ** 3))
    zeta4 = 27.0 * eta / (RHO * R * R * om4)
    T = settle / (zeta4 * om4)
    info = {"lambda": lam, "eta": eta, "c": c, "omega4": om4, "zeta4": zeta4, "n_grid": n,
            "particles": p.n, "R_cells": R / dx, "laplace_compression": 2.0 * K / (R * lam)}
    return Scene(model, p, R, T, dt_cap, info)


def isoperimetric_excess(x: np.ndarray, dx: float) -> tuple[float, float]:
    """(e = A / (36 π V²)^(1/3) − 1, V [m³]) of the level-set surface of particles x (N, 3)."""
    S = sample_surface(x, dx, anchor=np.zeros(3), per_cell=False)
    A = float(S.dA.sum())
    V = float(np.sum(np.sum(S.s * S.n, axis=1) * S.dA)) / 3.0
    return A / (36.0 * math.pi * V * V) ** (1.0 / 3.0) - 1.0, V


def sphere_floor(sc: Scene) -> float:
    """e of a static lattice ball of the drop's volume, sampled the same way (the error floor)."""
    dx = DX
    n = sc.model.grid.shape[0]
    ctr = np.full(3, 0.5 * (n - 1) * dx)
    h = 0.5 * dx
    m = int(math.ceil(sc.R / h)) + 1
    g = ctr[0] + (np.arange(-m, m) + 0.5) * h
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x - ctr, axis=1) < sc.R]
    return isoperimetric_excess(x, dx)[0]


def second_moment_error(p: Particles, V: float) -> float:
    c = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    I = float((p.mass * ((p.x - c) ** 2).sum(1)).sum() / p.mass.sum())
    RV = (3.0 * V / (4.0 * math.pi)) ** (1.0 / 3.0)
    return I / (0.6 * RV * RV) - 1.0


def run(sc: Scene, integrator: str, threads: int, capillary_cfl: float = 0.5, mult: float | None = None,
        surface_fix: str = "auto", newton_tol: float | None = None, cfl: float | None = None) -> dict:
    numba.set_num_threads(threads)
    model = sc.model
    if integrator == "implicit":
        kw = {"dt_max": mult * sc.dt_cap}
        if newton_tol is not None:
            kw["newton_tol"] = newton_tol
        if cfl is not None:
            kw["cfl"] = cfl
        model = dataclasses.replace(model, **kw)
    p = sc.p.copy()
    stats = StepStats()
    c0, w0 = time.process_time(), time.perf_counter()
    err = None
    try:
        advance(model, p, 0.0, sc.T, stats=stats, k=K, integrator=integrator, capillary_cfl=capillary_cfl,
                surface_fix=surface_fix)
    except Exception as exc:   # a failed run is a row of the table, not the end of the benchmark
        err = f"{type(exc).__name__}: {str(exc)[:120]}"
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    row = {"integrator": integrator, "threads": threads, "steps": stats.steps, "retries": stats.retries,
           "wall": wall, "cpu": cpu, "mult": mult, "capillary_cfl": capillary_cfl, "surface_fix": surface_fix,
           "newton_tol": model.newton_tol if integrator == "implicit" else None, "failed": err,
           "cfl": model.cfl,
           "dt_max_used": stats.dt_max_used}
    if integrator == "implicit":
        nw = [e.get("newton", 0) for e in stats.events if e.get("event") == "surface_step"]
        row["newton"] = float(np.mean(nw)) if nw else float("nan")
    if err is None:
        row["e"], V = isoperimetric_excess(p.x, DX)
        row["I_err"] = second_moment_error(p, V)
        row["J_mean"] = float(np.average(p.J, weights=p.vol0))
    else:
        row["e"] = row["I_err"] = row["J_mean"] = float("nan")
    return row


def label(r: dict) -> str:
    if r["integrator"] == "explicit":
        return f"explicit, dt = {r['capillary_cfl']:g} dt_cap"
    return (f"implicit, dt_max = {r['mult']:g} dt_cap, {r['surface_fix']}, newton_tol {r['newton_tol']:g}, "
            f"cfl {r['cfl']:g}")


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
