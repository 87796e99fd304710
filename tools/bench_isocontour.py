#!/usr/bin/env python3
"""Zero isosurface → surface particles: our Numba marching tetrahedra against scikit-image.

Issue 4 asks for a well-kept library for the isocontour unless a measurement shows it is the
bottleneck. This measures, on the smoothed particle level set of a filled ball (R = 8, 12, 16 cells,
2 particles per cell per axis, level-set spacing h = dx/2 as the surface-tension step uses), the time
from φ to surface particles (centroids s, unit normals n, areas dA):

* ours: :func:`solver.surface.surface_particles.marching_tetrahedra` (one compiled pass);
* scikit-image: :func:`solver.surface.surface_particles.marching_cubes_facets` (``skimage.measure.marching_cubes``,
  Lewiner, + NumPy centroids / cross products);

and, for scale, the level set itself (:func:`solver.surface.surface_particles.particle_level_set`). Best of 5,
one thread (the compiled kernels also at 2 threads, wall-clock), compiled beforehand. Prints a
markdown table; the total areas are printed to show both produce the same surface (they differ by
the triangulation only: marching tetrahedra splits each cube into 6 tetrahedra).

Usage: ``.venv/bin/python tools/bench_isocontour.py``

``--step``: instead, the explicit surface-tension step (:func:`solver.surface.surface_step.step`, k = 0.072 N/m,
dx = 1.5 mm) of a 1.2 cm water cube of 4096 particles in a box with gravity and of a ball of radius
8 cells (17k particles, zero gravity), with the surface sampling of the frozen serial kernels
(``validation/surface_serial_reference.py``, "old") against the parallel ones ("new"), at 1 and 2 threads,
interleaved round by round (``--rounds``, best round kept). Prints per step the CPU time
(``time.process_time``, all threads: what the work costs on a shared machine) and wall time, and the
sampling part (level set, isocontour, per-cell merge, nearest particle: ``sample_surface``), and
checks that old and new give the same bits.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from solver.surface.surface_particles import marching_cubes_facets, marching_tetrahedra, particle_level_set  # noqa: E402


def best(f, n=5):
    f()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def _scene(kind):
    from solver import GridSpec, Material, Model, Particles
    dx = 1.5e-3
    if kind == "cube4k":   # 1.2 cm water cube (8 cells a side) in a box, gravity
        n = 20
        c = np.full(3, n * dx / 2)
        g = [c[a] - 0.006 + (np.arange(16) + 0.5) * dx / 2 for a in range(3)]
        model = Model(GridSpec((0.0,) * 3, dx, (n,) * 3),
                      materials=(Material(density=1000.0, bulk=2e5, viscosity=1e-3),))
    else:                  # ball of radius 8 cells, zero gravity, no walls
        n = 26
        c = np.full(3, n * dx / 2)
        g = [c[a] - 8 * dx + (np.arange(32) + 0.5) * dx / 2 for a in range(3)]
        model = Model(GridSpec((0.0,) * 3, dx, (n,) * 3), gravity=(0.0,) * 3, walls=None,
                      materials=(Material(density=1000.0, bulk=2e5, viscosity=1e-3),))
    x = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    if kind != "cube4k":
        x = x[np.linalg.norm(x - c, axis=1) < 8 * dx]
    return model, Particles.create(x, 1000.0, vol0=(dx / 2) ** 3)


def step_bench(rounds: int, steps: int) -> int:
    import numba
    import solver.surface.surface_step as ss
    from solver.integrators.explicit import Workspace
    from validation import surface_serial_reference as ref

    new_sample = ss.sample_surface
    clock = {"t": 0.0, "w": 0.0}

    def timed(f):
        def g(*a, **kw):
            c0, w0 = time.process_time(), time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                clock["t"] += time.process_time() - c0
                clock["w"] += time.perf_counter() - w0
        return g

    versions = {"old": timed(ref.sample_surface), "new": timed(new_sample)}
    print(f"numba {numba.__version__}, threading layer {numba.config.THREADING_LAYER_PRIORITY}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; {steps} steps per round, best of {rounds} rounds")
    print("| scene | particles | surface particles | kernels | threads | step CPU [ms] | step wall [ms] | "
          "sampling CPU [ms] | sampling wall [ms] | sampling share of step CPU |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kind in ("cube4k", "ball17k"):
        model, p0 = _scene(kind)
        dt = 1e-5
        best = {}
        finals = {}
        for rnd in range(rounds + 1):            # round 0 compiles / loads and is not counted
            for th in (1, 2):
                numba.set_num_threads(th)
                for name, f in versions.items():
                    ss.sample_surface = f
                    ws = Workspace(model, p0.n)
                    q = p0.copy()
                    q, info = ss.step(model, q, dt, 0.0, 0.072, ws)
                    clock["t"] = clock["w"] = 0.0
                    c0, w0 = time.process_time(), time.perf_counter()
                    for i in range(steps):
                        q, info = ss.step(model, q, dt, (i + 1) * dt, 0.072, ws)
                    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
                    key = (name, th)
                    finals[key] = q.x.tobytes() + q.v.tobytes()
                    row = (cpu / steps, wall / steps, clock["t"] / steps, clock["w"] / steps, info["surface"].n_surface)
                    if rnd and (key not in best or row[0] < best[key][0]):
                        best[key] = row
        ss.sample_surface = new_sample
        if len(set(finals.values())) != 1:
            print(f"ERROR: {kind}: old/new kernels or thread counts gave different particles")
            return 1
        for th in (1, 2):
            for name in ("old", "new"):
                c, w, sc, sw, ns = best[(name, th)]
                print(f"| {kind} | {p0.n} | {ns} | {name} | {th} | {1e3 * c:.1f} | {1e3 * w:.1f} | {1e3 * sc:.1f} | "
                      f"{1e3 * sw:.1f} | {sc / c:.0%} |", flush=True)
        for th in (1, 2):
            print(f"{kind}: step CPU old/new at {th} thread(s): {best[('old', th)][0] / best[('new', th)][0]:.2f}x, "
                  f"wall old(1 thread)/new({th}): {best[('old', 1)][1] / best[('new', th)][1]:.2f}x")
    print("bit-identical: yes (old and new kernels, 1 and 2 threads, particles after each run)")
    return 0


def main() -> int:
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--step", action="store_true", help="time the explicit surface-tension step, old vs new kernels")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    a = ap.parse_args()
    if a.step:
        return step_bench(a.rounds, a.steps)
    import numba
    numba.set_num_threads(1)
    dx = 1.0 / 32
    print("| R [cells] | particles | level-set nodes | level set [ms] | ours: marching tetrahedra [ms] | "
          "scikit-image marching_cubes + NumPy [ms] | ratio | area ours / skimage | level set, 2 threads [ms] | "
          "ours, 2 threads [ms] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for nc in (8, 12, 16):
        R = nc * dx
        g = (np.arange(-R, R, dx / 2) + dx / 4)
        x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        x = x[np.linalg.norm(x, axis=1) < R] + 1.0
        phi, origin = particle_level_set(x, 0.5 * dx, 0.5 * dx)
        t_ls = best(lambda: particle_level_set(x, 0.5 * dx, 0.5 * dx), 3)
        t_ours = best(lambda: marching_tetrahedra(phi, origin, 0.5 * dx))
        t_sk = best(lambda: marching_cubes_facets(phi, origin, 0.5 * dx))
        a_ours = marching_tetrahedra(phi, origin, 0.5 * dx)[2].sum()
        a_sk = marching_cubes_facets(phi, origin, 0.5 * dx)[2].sum()
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        t_ls2 = best(lambda: particle_level_set(x, 0.5 * dx, 0.5 * dx), 3)
        t_ours2 = best(lambda: marching_tetrahedra(phi, origin, 0.5 * dx))
        numba.set_num_threads(1)
        print(f"| {nc} | {len(x)} | {phi.size} | {1e3 * t_ls:.1f} | {1e3 * t_ours:.2f} | {1e3 * t_sk:.2f} | "
              f"{t_sk / t_ours:.2f} | {a_ours / a_sk:.4f} | {1e3 * t_ls2:.1f} | {1e3 * t_ours2:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
