"""Where a spreading sessile drop's fringe particles come from: the drop of the contact-angle tests
(``validation.caps.cap_scene``, the cap whose settled radius is 10 cells, 30 at 30°, from θ ∓ 15°)
advanced in segments, each segment's fastest particle and its fringe particles (fewer than three others
within 2 particle spacings, :func:`validation.sessile.fringe`) tracked by id back to where they sat on
the starting lattice.

    .venv/bin/python tools/contact_line_fringe.py --theta 60 [--dim 3] [--collider] [--segment 0.02]
        [--time 0.3] [--per-cell auto|on|off|normals] [--prune 2] [--eta 1.0] [--start 45]
        [--support 2.5] [--set 'WET_FILL=(0.05, 0.09)'] [--angles] [--balance] [--relax-j 1]

Per segment: the fastest particle (speed, id, height z above the support and distance r from the
drop's axis [cells], its neighbours within 2 spacings), the number of fringe particles, how many of
them started as *corners* of the lowest layer (at most ``--corner`` others within one spacing: the
stair-step ends of the lattice's digitised footprint) and the four fastest of them. At the end the
contact line's and the sphere fit's angles (the tests' measures). ``--prune N`` removes the lowest
layer's particles with at most N others within one spacing before the run (the corners; a diagnosis,
it changes the volume by about 0.6 % at N = 2 in 3D). ``--start``, ``--support`` and ``--set`` change the
starting cap, the level set's kernel and the surface stage's rules (:func:`validation.caps.set_surface_switches`).
``--balance`` prints the running drop's balance (:func:`validation.contact_mode.running_balance`: the
affine mode's power with a uniform pressure and with the particles' own J, and the lowest rows'
pressures) and ``--relax-j ALPHA`` sets the support rows' J relaxation after every step
(``Model.j_relax``, :mod:`solver.grid.j_relaxation`; off (0) in every scene). Session 21's figures are in docs/validation/contact.md
("The first fringe particles are the footprint's corners"), session 22's 2D 30° runs in "The 2D 30°
drop, measured again", session 24's in "The bottom row's frozen tension".
"""
from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from validation.caps import add_drop_arguments, drop_from_arguments  # noqa: E402


def neighbours(x: np.ndarray, reach: float) -> np.ndarray:
    """(N,) int: how many other particles of x (N, d) [m] lie within ``reach`` [m] of each."""
    from scipy.spatial import cKDTree

    return cKDTree(x).query_ball_point(x, reach, return_length=True) - 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_drop_arguments(ap, dim=3, theta=60.0)
    ap.add_argument("--segment", type=float, default=0.02, help="the advance per report [s]")
    ap.add_argument("--time", type=float, default=0.3, help="simulated time [s]")
    ap.add_argument("--per-cell", choices=("auto", "on", "off", "normals"), default="auto",
                    help="surface particles: one per level-set cell (auto: on in 3D), one per facet (off), "
                         "or one per facet with its cell's normal (SurfaceOptions(cell_normals=True))")
    ap.add_argument("--corner", type=int, default=2, help="a corner has at most this many others within a spacing")
    ap.add_argument("--prune", type=int, default=None, metavar="N",
                    help="remove the lowest layer's particles with at most N others within a spacing first")
    ap.add_argument("--angles", action="store_true",
                    help="also print the contact line's and the fit's angles at every segment's end")
    ap.add_argument("--balance", action="store_true",
                    help="also print, at every segment's end, the affine mode's power with a uniform pressure and "
                         "with the particles' own J, and the mean pressure of the two lowest rows "
                         "(validation.contact_mode.running_balance)")
    a = ap.parse_args(argv)
    if not (a.segment > 0 and a.time > 0):
        ap.error("--segment and --time must be positive")

    import numba

    from solver import Particles
    from solver.errors import StepFailure
    from solver.integrators import driver
    from solver.surface.surface_step import SurfaceOptions, SurfaceStage
    from validation.caps import DX, K, cap_angle, contact_angle_from_contact_line, drop_radius
    from validation.contact_mode import running_balance
    from validation.sessile import fringe

    model, p, floor, th0, switches = drop_from_arguments(ap, a)
    numba.set_num_threads(a.threads)
    d, sp = a.dim, DX / 2
    z0 = (p.x[:, -1] - floor) / DX
    lowest = z0 < z0.min() + 0.01                                   # the lattice's lowest layer
    nn = neighbours(p.x, 1.01 * sp)
    if a.prune is not None:
        keep = ~(lowest & (nn <= a.prune))
        print(f"pruned {int((~keep).sum())} corner particle(s) of the lowest layer", flush=True)
        p = Particles.create(p.x[keep], 1000.0, vol0=sp ** d)
        lowest, nn = lowest[keep], neighbours(p.x, 1.01 * sp)       # the pruned lattice's own corners
    corner = dict(zip(p.ids.tolist(), (lowest & (nn <= a.corner)).tolist()))
    axis = p.x[:, :-1].mean(axis=0)
    opts = SurfaceOptions(per_cell={"auto": None, "on": True, "off": False, "normals": None}[a.per_cell],
                          cell_normals=a.per_cell == "normals", support=a.support)
    stage = SurfaceStage(K, opts)
    print(f"{d}D drop, {p.n} particles, {'flat collider' if a.collider else 'box floor'} {a.theta:g} deg from "
          f"{th0:g} deg, eta {a.eta:g} Pa s, {int(sum(corner.values()))} corner particles in the lowest layer, per-cell {a.per_cell}, "
          f"{a.threads} thread(s)" + (f", kernel support {a.support:g} dx" if a.support else "")
          + (", " + ", ".join(switches) if switches else ""), flush=True)
    t, c0 = 0.0, time.perf_counter()
    def angles() -> str:
        try:
            fit = f"{cap_angle(model, p, floor)[1]:.2f} deg"
        except ValueError:      # too few free-surface facets 2 cells above the support for a circle
            fit = "none"
        return f"contact line {contact_angle_from_contact_line(model, p, floor):.2f} deg, fit {fit}"

    while t < a.time - 1e-12:
        t1 = min(a.time, t + a.segment)
        try:
            driver.advance(model, p, t, t1, integrator="implicit", stages=[stage])
        except StepFailure as e:
            print(f"t {t:.3f} .. {t1:.3f} s: the step failed ({e})")
            return 1
        t = t1
        v = np.linalg.norm(p.v, axis=1)
        r = np.linalg.norm(p.x[:, :-1] - axis, axis=1) / DX
        z = (p.x[:, -1] - floor) / DX
        nb = neighbours(p.x, 2 * sp)
        fr = np.flatnonzero(fringe(p.x, sp))
        from_corner = sum(corner[int(i)] for i in p.ids[fr])
        i = int(np.argmax(v))
        print(f"t {t:.3f} s  fastest {v[i] * 1e3:.1f} mm/s (id {p.ids[i]}, z {z[i]:.2f}, r {r[i]:.2f}, "
              f"{nb[i]} within 2 sp)  fringe {fr.size}, {from_corner} of them corners  "
              f"wall {time.perf_counter() - c0:.0f} s" + (f"  {angles()}" if a.angles else ""), flush=True)
        if a.balance:
            b = running_balance(model, p, floor, K, drop_radius(a) * DX)
            rows = "  ".join(f"z {z0:.1f}: {m:+.2f} ({c})" for z0, m, c in b["rows"][:2])
            print(f"    mode power [k dx]: uniform p_L {b['uniform']['total']:+.4f}, own J {b['own']['total']:+.4f} "
                  f"(bulk {b['own']['bulk']:+.4f}), own J with the bottom row at p_L {b['own_bottom_uniform']['total']:+.4f};"
                  f"  rows' p / p_L {rows}", flush=True)
        for j in fr[np.argsort(-v[fr])][:4]:
            print(f"    id {p.ids[j]} {'corner' if corner[int(p.ids[j])] else 'other '} {v[j] * 1e3:.1f} mm/s "
                  f"z {z[j]:.2f} r {r[j]:.2f}", flush=True)
    print(f"after {t:.3f} s: {angles()}, fastest {np.linalg.norm(p.v, axis=1).max() * 1e3:.1f} mm/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
