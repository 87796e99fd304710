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
one thread, compiled beforehand. Prints a markdown table; the total areas are printed to show both
produce the same surface (they differ by the triangulation only: marching tetrahedra splits each cube
into 6 tetrahedra).

Usage: ``.venv/bin/python tools/bench_isocontour.py``
"""
from __future__ import annotations

import sys
import time

import numpy as np

from solver.surface.surface_particles import marching_cubes_facets, marching_tetrahedra, particle_level_set


def best(f, n=5):
    f()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def main() -> int:
    import numba
    numba.set_num_threads(1)
    dx = 1.0 / 32
    print("| R [cells] | particles | level-set nodes | level set [ms] | ours: marching tetrahedra [ms] | "
          "scikit-image marching_cubes + NumPy [ms] | ratio | area ours / skimage |")
    print("|---|---|---|---|---|---|---|---|")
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
        print(f"| {nc} | {len(x)} | {phi.size} | {1e3 * t_ls:.1f} | {1e3 * t_ours:.2f} | {1e3 * t_sk:.2f} | "
              f"{t_sk / t_ours:.2f} | {a_ours / a_sk:.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
