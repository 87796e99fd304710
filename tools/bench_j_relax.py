"""What the support rows' J relaxation costs per step (``Model.j_relax``, :mod:`solver.grid.j_relaxation`;
issue 11, session 25), against the step it would be added to.

A liquid block on the box floor of a unit box (the lattice of 2 particles per cell and axis from the
wall planes up to ``--height``), dx = 1/``--res``: the time of :func:`held_nodes`, :func:`touches` and
:func:`relax_J` (the rows' moving least squares), the best of ``--repeat`` after one warm-up, and of one
explicit step of the same block (:func:`solver.integrators.driver.advance` over one stable dt, its particle
sort included), with the
process's Numba thread count. Usage:

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/bench_j_relax.py --res 64 --height 0.5 --repeat 3
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from bench_isocontour import best  # noqa: E402  (the best of n timed calls after a warm-up)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=64, help="cells per unit length (dx = 1/res)")
    ap.add_argument("--height", type=float, default=0.5, help="the block's side [m] (a cube on the floor)")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    if a.res < 8 or not 0 < a.height < 1 or a.repeat < 1:
        ap.error("--res must be at least 8, --height in (0, 1) and --repeat at least 1")
    import numba
    import numpy as np

    from solver import GridSpec, Model, Particles
    from solver.grid.j_relaxation import held_nodes, relax_J, touches
    from solver.integrators import driver
    from solver.integrators.explicit import stable_dt
    from validation.drop import lattice

    dx = 1.0 / a.res
    grid = GridSpec.box((0.0,) * 3, (1.0,) * 3, dx)
    lo = np.asarray(grid.walls_bounds()[0])
    x = lattice(lo, lo + a.height, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 3)
    model = Model(grid, gravity=(0.0, 0.0, -9.81))
    held = held_nodes(model, None)
    rows = touches(p.x, grid.origin, dx, held)
    p.J[:] = 1.0 + np.random.default_rng(0).uniform(-1e-3, 1e-3, p.n)
    t_held = best(lambda: held_nodes(model, None), a.repeat)
    t_touch = best(lambda: touches(p.x, grid.origin, dx, held), a.repeat)
    t_relax = best(lambda: relax_J(model, p, 1.0, held), a.repeat)
    dt = stable_dt(model, 0.0)
    t = [0.0]

    def one_step():
        driver.advance(model, p, t[0], t[0] + dt)
        t[0] += dt
    t_step = best(one_step, a.repeat)
    print(f"{p.n} particles, {int(rows.sum())} support rows, grid {grid.shape}, {numba.get_num_threads()} Numba "
          f"thread(s): held_nodes {t_held * 1e3:.1f} ms, touches {t_touch * 1e3:.1f} ms, relax_J "
          f"{t_relax * 1e3:.1f} ms; one explicit step (dt {dt:.2e} s) {t_step * 1e3:.1f} ms: the relaxation "
          f"{t_relax / t_step:.2f} x the step")


if __name__ == "__main__":
    main()
