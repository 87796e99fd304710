"""Numba threading layers side by side on a small 2D column (why the solver prefers OpenMP).

Runs the same scene once per layer in a fresh process and prints the wall time per frame at the
start and at the end of a 2 s run. Usage: .venv/bin/python tools/bench_threading.py [--threads 2]
"""
import argparse
import json
import os
import subprocess
import sys
import time

CHILD = r"""
import json, sys, time
import numpy as np
from solver import GridSpec, Material, Model, Particles
from solver.integrators.explicit import advance
import numba
dx = 1 / 32
h = dx / 2
ax = [2 * dx + (np.arange(int(round((0.5 - 4 * dx) / h))) + 0.5) * h,
      2 * dx + (np.arange(int(round(0.25 / h))) + 0.5) * h]
x = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 2)
p = Particles.create(x, 1000.0, vol0=h * h)
m = Model(GridSpec.box((0, 0), (0.5, 0.5), dx), materials=(Material(bulk=1e5),), sound_cfl=0.3)
advance(m, p, 0.0, 0.05)  # compile / load cache
times = []
for k in range(1, 41):
    t = time.perf_counter()
    s = advance(m, p, k * 0.05, (k + 1) * 0.05)
    times.append((time.perf_counter() - t) / s.steps)
print(json.dumps({"layer": numba.threading_layer(), "first": times[:5], "last": times[-5:], "n": p.n}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    for layer in ("omp", "tbb", "workqueue"):
        env = dict(os.environ, NUMBA_THREADING_LAYER=layer, NUMBA_NUM_THREADS=str(args.threads))
        r = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"{layer:10s} unavailable: {r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}")
            continue
        d = json.loads(r.stdout.strip().splitlines()[-1])
        first = 1e3 * min(d["first"])
        last = 1e3 * min(d["last"])
        print(f"{d['layer']:10s} {d['n']} particles, {args.threads} threads: ms/step first frames {first:.3f}, "
              f"last frames {last:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
