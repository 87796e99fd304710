"""Cost of one implicit surface-tension step: the 3D l = 2 drop of tools/report_surface_tension.py.

    .venv/bin/python tools/bench_surface_step.py [--nc 8] [--steps 6] [--threads 1]

Runs the drop at R = nc cells, ω₀dt = 0.125 (the report's middle step) for ``steps`` steps after a
warm-up, and prints the wall time per step, Newton iterations per step and the second moment Q at the
end (the same Q means the same trajectory, so two versions can be compared side by side: run this file
from each checkout on the same machine, one after the other), and the CPU time per step (on a shared
machine steadier than the wall time). Last line:
``implicit_surface_ms_per_step: X``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import numba  # noqa: E402

from validation import drop as rep  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nc", type=int, default=8)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cold", action="store_true", help="no workspace across steps (no warm start)")
    a = ap.parse_args()
    numba.set_num_threads(a.threads)
    om0 = math.sqrt(8 * rep.K / (rep.RHO * rep.R_DROP ** 3))
    dt = 0.125 / om0
    rep.drop3d(4, "implicit", dt, periods=0.02)      # compile / load kernels
    periods = a.steps * dt * (math.atan(om0 * dt) / dt) / (2 * math.pi)
    import inspect
    kw = {"warm": not a.cold} if "warm" in inspect.signature(rep.drop3d).parameters else {}
    t = time.perf_counter()
    c = time.process_time()
    out = rep.drop3d(a.nc, "implicit", dt, periods=periods * (1 - 1e-9), **kw)
    wall = time.perf_counter() - t
    cpu = time.process_time() - c
    print(f"R = {a.nc} cells, {out['particles']} particles, {out['surface']} surface particles, "
          f"{out['steps']} steps, threads {a.threads}")
    print(f"Newton per step {out['newton_mean']:.2f}, Q_end {out['qs'][-1]:.12e}")
    print(f"CPU time per step {1e3 * cpu / out['steps']:.1f} ms (all threads; steadier than wall time on a "
          "shared machine)")
    print(f"implicit_surface_ms_per_step: {1e3 * wall / out['steps']:.1f}")


if __name__ == "__main__":
    main()
