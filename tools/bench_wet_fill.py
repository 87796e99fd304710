"""What the continuous fill rule of the wetted facets costs (issue 11, session 16).

``surface_step._liquid_fill`` (cloud-in-cell deposit, 3^d box filter, cloud-in-cell read) against the
rule it replaced (the volume binned by each particle's cell, kept here as the reference), on the
parents of the wetted facets of the 3D 60° lattice cap of ``validation/caps.py`` (radius 10
cells) and of the 2D 30° cap (radius 30 cells), alternated ``--reps`` times in one process after a
warm-up, wall time per call; also the facets' wetting share averaged over the particles within 1.5
cells (``surface_step.wetting_share``, session 23) against the parent's share it replaced
(``fill_scale`` of the continuous fill at the parents); and one ``make_surfaces`` of the 3D cap for
scale. Usage:

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/bench_wet_fill.py --reps 20
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def binned_fill(grid, p, rows):
    """The rule until session 16: Σ vol0 J of the particles in the 3^d cells around each particle's
    cell (binned by cell), / (3^d dx^d)."""
    from scipy import ndimage
    from solver.surface.surface_step import _grid_cells

    cell = _grid_cells(grid, p.x)
    lo = cell[rows].min(axis=0) - 1
    hi = cell[rows].max(axis=0) + 2
    inside = ((cell >= lo) & (cell < hi)).all(axis=1)
    vol = np.zeros(tuple(int(c) for c in hi - lo))
    np.add.at(vol, tuple((cell[inside] - lo).T), (p.vol0 * p.J)[inside])
    fill = ndimage.uniform_filter(vol, size=3, mode="constant") / grid.dx ** grid.dim
    return fill[tuple((cell[rows] - lo).T)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    import validation.caps as tca
    from solver.surface import surface_step as ss
    from solver.surface.surface_step import SurfaceOptions, make_surfaces

    for theta, dim, R in ((60.0, 3, 10.0), (30.0, 2, 30.0)):
        model, p, _ = tca.cap_scene(theta, theta, dim=dim, Rfinal=R)
        make_surfaces(model, p, tca.K, 0.0, SurfaceOptions())          # compile and warm up
        t0 = time.perf_counter()
        _, wet = make_surfaces(model, p, tca.K, 0.0, SurfaceOptions())
        t_make = time.perf_counter() - t0
        rows = wet.parent
        times = {"continuous": [], "binned": [], "averaged share": [], "parent's share": []}
        fills = {}
        rules = ((lambda g, q, r: ss._liquid_fill(g, q, r), "continuous"), (binned_fill, "binned"),
                 (lambda g, q, r: ss.wetting_share(g, q, wet.s, r), "averaged share"),
                 (lambda g, q, r: ss.fill_scale(ss._liquid_fill(g, q, r)), "parent's share"))
        for f, name in rules:
            fills[name] = f(model.grid, p, rows)            # warm-up
        for _ in range(args.reps):
            for f, name in rules:
                t0 = time.perf_counter()
                f(model.grid, p, rows)
                times[name].append(time.perf_counter() - t0)
        tc, tb = np.median(times["continuous"]), np.median(times["binned"])
        ta, tp = np.median(times["averaged share"]), np.median(times["parent's share"])
        sa, sp = fills["averaged share"].min(), fills["parent's share"].min()
        print(f"{dim}D {theta:.0f} deg cap, radius {R:.0f} cells: {p.n} particles, {rows.size} wetted facets; "
              f"fill continuous {tc * 1e3:.2f} ms, binned {tb * 1e3:.2f} ms (ratio {tc / tb:.2f}, medians of "
              f"{args.reps}); make_surfaces {t_make * 1e3:.0f} ms; fills min {fills['continuous'].min():.3f} "
              f"(binned {fills['binned'].min():.3f}); share averaged {ta * 1e3:.2f} ms, the parent's "
              f"{tp * 1e3:.2f} ms (ratio {ta / tp:.2f}), shares min {sa:.3f} (the parent's {sp:.3f})")


if __name__ == "__main__":
    main()
