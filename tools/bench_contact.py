"""What wetting costs per step: a 3D water-like cap on a slip box floor and on a flat slip collider,
contact angle θ against the same drop at 90° (the neutral wall: no wetted interface, no wetting term).

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/bench_contact.py [--theta 120] [--R 6] [--steps 8] [--pairs 3]

A hemisphere of R cells (dx = 1 mm, k = 1 N/m, ρ = 1000 kg/m³, η = 1 Pa s, zero gravity, implicit,
dt = 2 ms) is stepped ``steps`` steps from the same start, alternately at θ and at 90°, ``pairs``
times (after one untimed warm-up of each: the Numba kernels load from the on-disk cache). Prints the
CPU time per step of this process at each angle, the share of the wetted interface's construction
(:func:`solver.surface.surface_step.wetting_facets`) and of the wetting term's evaluations
(:class:`solver.terms.Wetting`), and the Newton / CG iterations per step: the figures of
``docs/benchmarks.md`` ("Contact angles"). Last line: ``contact_cost_ratio: X`` (θ over 90°, mean).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from solver import Collider, GridSpec, Material, Model, Particles  # noqa: E402
from solver import terms as T  # noqa: E402
from solver.integrators import driver  # noqa: E402
from solver.surface import surface_step as ss  # noqa: E402

DX = 1e-3
K = 1.0
CLOCK = {"facets": 0.0, "term": 0.0}


def _timed(fn, key):
    def wrap(*a, **kw):
        t = time.process_time()
        try:
            return fn(*a, **kw)
        finally:
            CLOCK[key] += time.process_time() - t
    return wrap


ss.wetting_facets = _timed(ss.wetting_facets, "facets")
for name in ("prepare", "value", "add_gradient"):
    setattr(T.Wetting, name, _timed(getattr(T.Wetting, name), "term"))


def scene(theta: float, R: int, collider: bool):
    """(model, particles): the hemisphere of R cells on the floor (a slip box wall, or a flat slip
    collider 3 cells above it with the walls off) whose contact angle is θ [deg]."""
    n = 2 * R + 16
    ny = R + 12 + (3 if collider else 0)
    grid = GridSpec((0.0,) * 3, DX, (n, n, ny))
    floor = grid.walls_bounds()[0][-1] + (3 * DX if collider else 0.0)
    h = DX / 2
    c = np.array([n * DX / 2, n * DX / 2, floor])
    ax = [np.arange(c[a] - R * DX + h / 2, c[a] + R * DX, h) for a in range(2)] + [
        np.arange(floor + h / 2, floor + R * DX, h)]
    x = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x - c, axis=1) < R * DX]
    cols = ()
    if collider:
        zs = np.arange(grid.shape[2]) * DX
        sdf = np.broadcast_to(zs - floor, grid.shape).copy()
        cols = (Collider(sdf, (0.0,) * 3, DX, boundary="slip", name="table", contact_angle=theta),)
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=1.0),), gravity=(0.0,) * 3,
                  walls=None if collider else "slip", colliders=cols, dt_max=2e-3,
                  contact_angle=90.0 if collider else theta)
    return model, Particles.create(x, 1000.0, vol0=h ** 3)


def run(theta: float, R: int, steps: int, collider: bool) -> dict:
    model, p = scene(theta, R, collider)
    CLOCK.update(facets=0.0, term=0.0)
    t0 = time.process_time()
    st = driver.advance(model, p, 0.0, steps * 2e-3, integrator="implicit", stages=[ss.SurfaceStage(K)])
    cpu = time.process_time() - t0
    ev = [e for e in st.events if "newton" in e]
    return {"ms": 1e3 * cpu / st.steps, "steps": st.steps, "facets": CLOCK["facets"] / cpu,
            "term": CLOCK["term"] / cpu, "newton": np.mean([e.get("newton", 0) for e in ev]),
            "cg": np.mean([e.get("cg", 0) for e in ev])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--theta", type=float, default=120.0)
    ap.add_argument("--R", type=int, default=6)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--pairs", type=int, default=3)
    a = ap.parse_args()
    ratios = []
    for collider in (False, True):
        where = "flat collider" if collider else "box floor"
        run(a.theta, a.R, 1, collider), run(90.0, a.R, 1, collider)      # warm-up
        rows = {a.theta: [], 90.0: []}
        for _ in range(a.pairs):
            for th in (a.theta, 90.0):
                rows[th].append(run(th, a.R, a.steps, collider))
        for th, rs in rows.items():
            print(f"{where}, theta {th:5.1f}: {np.mean([r['ms'] for r in rs]):8.1f} CPU ms/step "
                  f"(runs {', '.join('%.0f' % r['ms'] for r in rs)}), wetted facets "
                  f"{100 * np.mean([r['facets'] for r in rs]):.1f} %, wetting term {100 * np.mean([r['term'] for r in rs]):.1f} %, "
                  f"Newton {np.mean([r['newton'] for r in rs]):.2f}, CG {np.mean([r['cg'] for r in rs]):.1f} per step")
        ratio = np.mean([r["ms"] for r in rows[a.theta]]) / np.mean([r["ms"] for r in rows[90.0]])
        ratios.append(ratio)
        print(f"{where}: theta {a.theta:g} / 90 = {ratio:.3f} (R = {a.R} cells, {a.steps} steps, "
              f"{os.environ.get('NUMBA_NUM_THREADS', 'default')} thread(s))")
    print(f"contact_cost_ratio: {np.mean(ratios):.3f}")


if __name__ == "__main__":
    main()
