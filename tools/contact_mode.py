"""The angle a discretization holds a sessile drop at, from lattice caps in seconds
(:mod:`validation.contact_mode`): the affine mode's generalized force on caps of θ_Y − 6° … θ_Y + 6° on a
slip floor of θ_Y, and where it crosses zero.

    .venv/bin/python tools/contact_mode.py --dim 3 --theta 150 [--radius 10] [--collider] [--rim] [--set BAND_AREA=False]

``--set NAME=VALUE`` (repeatable) sets a module constant of :mod:`solver.surface.surface_step` first
(its switches that exist "only to measure what they change"). Prints per cap the terms' powers (k dx per
unit of contact line) and the zero of their total's linear fit. ``--rim`` also prints, for the cap of
exactly θ_Y, the local balance at its contact line (:func:`validation.contact_mode.rim_balance`: the
mean radial acceleration of the lowest layer's rim and corner particles per term, k / (ρ dx²)).
Session 18's and 21's figures are in docs/validation/contact.md.
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from validation.caps import DX, K, cap_scene, set_surface_switches  # noqa: E402
from validation.contact_mode import mode_power, rim_balance, zero_crossing  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dim", type=int, default=3, choices=(2, 3))
    ap.add_argument("--theta", type=float, default=150.0, help="the floor's contact angle [deg]")
    ap.add_argument("--radius", type=float, default=10.0, help="the settled cap's radius [cells]")
    ap.add_argument("--span", type=float, default=6.0, help="caps from theta - span to theta + span [deg]")
    ap.add_argument("--step", type=float, default=2.0)
    ap.add_argument("--collider", action="store_true", help="a flat slip collider 3 cells above the box floor")
    ap.add_argument("--rim", action="store_true", help="the cap of exactly theta's balance at its contact line")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    a = ap.parse_args(argv)
    try:
        set_surface_switches(a.set)
    except ValueError as e:
        ap.error(f"--set: {e}")
    n = int(round(2 * a.span / a.step)) + 1
    angles = [a.theta - a.span + i * a.step for i in range(n)]
    totals = []
    for th in angles:
        model, p, floor = cap_scene(a.theta, th, dim=a.dim, Rfinal=a.radius, collider=a.collider)
        out = mode_power(model, p, floor, K, (a.dim - 1) * K / (a.radius * DX))
        totals.append(out["total"])
        print(f"cap {th:6.1f}: " + "  ".join(f"{k} {v:+.4f}" for k, v in out.items() if v != 0.0), flush=True)
    print(f"{a.dim}D, {'collider' if a.collider else 'floor'} {a.theta:g} deg, radius {a.radius:g} cells{', ' + ', '.join(a.set) if a.set else ''}: "
          f"zero of the total at {zero_crossing(angles, totals):.2f} deg")
    if a.rim:
        model, p, floor = cap_scene(a.theta, a.theta, dim=a.dim, Rfinal=a.radius, collider=a.collider)
        rb = rim_balance(model, p, floor, K, (a.dim - 1) * K / (a.radius * DX))
        print(f"the {a.theta:g} deg cap's contact line, radial acceleration [k / (rho dx^2)], corners / rim: "
              + "  ".join(f"{k} {c:+.3f} / {r:+.3f}" for k, (c, r) in rb.items() if r != 0.0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
