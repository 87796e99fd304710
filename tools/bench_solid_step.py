"""Cost of one implicit step of a fixed-corotated solid: the candle's wax block without heat.

    .venv/bin/python tools/bench_solid_step.py [--steps 6] [--threads 1]

A 3 × 3 × 7 cm block (dx = 5 mm, 8 particles per cell, 4032 particles; ρ = 900 kg/m³, μ = λ = 2e5 Pa,
the wax of assets/scenes/candle.toml) dropped 1 mm onto a slip floor, dt = 1/72 s (the candle's
step), ``steps`` implicit steps after one warm-up advance (compile / cache load). Prints Newton and CG
iterations per step, a checksum of the final positions (the same checksum means the same trajectory,
so two versions can be compared side by side: run this file from each checkout, one after the
other; ``tools/ab_solid_step.sh``), and the CPU time per step. Last line: ``solid_step_cpu_ms: X``.
"""
from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from solver.integrators import driver
from solver.state import GridSpec, Material, Model, Particles


def block(dx=0.005):
    grid = GridSpec.box((0.0, 0.0, 0.0), (0.1, 0.1, 0.12), dx)
    lo, _ = grid.walls_bounds()
    h = dx / 2
    ax = [np.arange(0.035 + h / 2, 0.065, h), np.arange(0.035 + h / 2, 0.065, h),
          np.arange(lo[2] + 0.001 + h / 2, lo[2] + 0.001 + 0.07, h)]
    x = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    wax = Material(name="wax", density=900.0, bulk=2.0e5, kind="solid", mu=2.0e5)
    model = Model(grid, materials=(wax,), walls="slip", dt_max=1.0 / 72.0)
    p = Particles.create(x, 900.0, vol0=h ** 3, with_F=True)
    return model, p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    numba.set_num_threads(a.threads)
    model, p = block()
    driver.advance(model, p, 0.0, 1.0 / 72.0, integrator="implicit")      # compile / load kernels
    model, p = block()
    c = time.process_time()
    st = driver.advance(model, p, 0.0, a.steps / 72.0, integrator="implicit")
    cpu = time.process_time() - c
    ev = [e for e in st.events if "newton" in e]
    print(f"{p.n} particles, {st.steps} steps, threads {a.threads}; Newton per step "
          f"{np.mean([e['newton'] for e in ev]):.2f}, CG per step {np.mean([e['cg'] for e in ev]):.1f}; "
          f"checksum {float(np.abs(p.x).sum()):.12e}")
    print(f"solid_step_cpu_ms: {1e3 * cpu / st.steps:.1f}")


if __name__ == "__main__":
    main()
