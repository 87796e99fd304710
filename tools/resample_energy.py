"""Whether the resampled energy of a settling sessile drop falls: its energy at every step's start.

The implicit step minimises its incremental potential for the surface particles it was given, so the
energy it sees never rises within a step. Between steps the surface is resampled from the level set of
the particles that moved (``solver.surface.surface_step.make_surfaces``), and a drop that settles with
viscosity should still lose energy step after step. This tool records, at the start of every step of
the contact-angle tests' drop (``validation.caps.cap_scene``, as ``tools/contact_line_fringe.py``),

    E = Σ_r k_r dA_r (free surface) + Σ_w k_w dA_w (wetted interface) + ½ Σ_p m_p |v_p|² + Σ_p V⁰_p λ/2 (J_p − 1)²

[J per m of depth in 2D, J in 3D; printed in k dx^(d−1)] with the surface particles as the step gets them,
and reports, for E and for E without the contact band (the free-surface facets beyond the support,
``surface_step.drop_contact``: their normals are turned along the support, so their tension pushes on
the support only and the dynamics do not see their area), how many steps raised it, the sum of the
rises and of the falls, the part of the rises at the support (facets less than ``--band`` cells above
it) and the largest rises term by term. The band line, the wall's traction and the hysteresis term are
not in E (they are linear forms, not energies).

    .venv/bin/python tools/resample_energy.py --theta 30 [--dim 2] [--radius 30] [--time 1.2]
        [--start 45] [--dt-max 5e-4] [--support 2.5] [--set 'WET_FILL=(0.06, 0.10)'] [--largest 8] [--band 1.5]

Session 23's figures (docs/validation/contact.md, "The resampled energy at the support"): in the 2D
30° drop's one 1.2 s advance E without the band rises in 415 of 736 steps, by 11.7 k dx in all, 10.8 of
it at the support, and by up to 0.63 k dx in one step (a lens of level set flickering around the wedge's
outermost particle); at 60°, 90°, 120° and 150° the rises add up to 0.2–0.5 k dx and the largest is
0.004–0.035 k dx.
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_drop_arguments(ap, dim=2, theta=30.0)
    ap.add_argument("--time", type=float, default=1.2, help="simulated time [s] (the tests' one advance)")
    ap.add_argument("--dt-max", type=float, default=2e-3, help="the largest step [s] (the tests' 2 ms)")
    ap.add_argument("--band", type=float, default=1.5, help="facets lower than this above the support [cells] "
                                                             "count as at the support")
    ap.add_argument("--largest", type=int, default=8, help="how many of the largest rises to list")
    a = ap.parse_args(argv)
    if not (a.time > 0 and a.band > 0 and a.dt_max > 0):
        ap.error("--time, --dt-max and --band must be positive")

    import numba

    from solver.errors import StepFailure
    from solver.integrators import driver
    from solver.surface import surface_step as ss
    from validation.caps import DX, K, contact_angle_from_contact_line

    model, p, floor, th0, switches = drop_from_arguments(ap, a, dt_max=a.dt_max)
    numba.set_num_threads(a.threads)
    lam = np.asarray([m.bulk for m in model.materials], np.float64)
    unit = K * DX ** (a.dim - 1)                    # k dx^(d-1): J per m of depth (2D), J (3D)
    band = a.band * DX
    rows: dict = {}     # t -> (free: band, at the support, above; wetted: at, above; kinetic, elastic)
    record = [True]
    made = ss.make_surfaces

    def split(s):
        """(the contact band beyond the support, at the support, above it) of Σ k dA."""
        if not s.n_surface:
            return 0.0, 0.0, 0.0
        e = s.k * s.dA
        z = s.s[:, -1]
        beyond = z < floor - 1e-9 * DX
        low = ~beyond & (z < floor + band)
        return float(e[beyond].sum()), float(e[low].sum()), float(e[~beyond & ~low].sum())

    def recording(model_, q, k, t, opts):
        free, wet = made(model_, q, k, t, opts)
        if record[0]:
            ke = 0.5 * float((q.mass * (q.v * q.v).sum(axis=1)).sum())
            el = float((q.vol0 * 0.5 * lam[q.material] * (q.J - 1.0) ** 2).sum())
            rows[float(t)] = split(free) + split(wet)[1:] + (ke, el)   # a retried step's start replaces its try
        return free, wet

    ss.make_surfaces = recording
    stage = ss.SurfaceStage(K, ss.SurfaceOptions(support=a.support))
    print(f"{a.dim}D drop, {p.n} particles, {'flat collider' if a.collider else 'box floor'} {a.theta:g} deg from "
          f"{th0:g} deg, eta {a.eta:g} Pa s, {a.threads} thread(s)" + (f", kernel support {a.support:g} dx" if a.support else "")
          + (", " + ", ".join(switches) if switches else ""), flush=True)
    c0 = time.perf_counter()
    try:
        driver.advance(model, p, 0.0, a.time, integrator="implicit", stages=[stage])
    except StepFailure as e:
        print(f"the advance failed after {len(rows)} steps ({e})")
        return 1
    finally:
        ss.make_surfaces = made
    record[0] = False
    t = np.asarray(sorted(rows))
    r = np.asarray([rows[x] for x in t]) / unit
    cols = ("band", "free at support", "free above", "wetted at support", "wetted above", "kinetic", "elastic")
    print(f"{t.size} steps in {time.perf_counter() - c0:.0f} s")
    for name, use in (("E", slice(None)), ("E without the band", slice(1, None))):
        e = r[:, use].sum(axis=1)
        de = np.diff(e)
        rise = de > 0
        low = np.diff(r[:, 1] + r[:, 3])            # the facets at the support: their share of each change
        print(f"{name}: {e[0]:.4f} -> {e[-1]:.4f} k dx^{a.dim - 1} ({e[-1] - e[0]:+.4f}); rises in {int(rise.sum())} "
              f"of {de.size} steps, their sum {de[rise].sum():+.4f} ({low[rise].sum():+.4f} from the facets within "
              f"{a.band:g} cells above the support), the falls' {de[~rise].sum():+.4f}; largest rise {de.max(initial=0.0):+.4f}")
    e = r[:, 1:].sum(axis=1)
    de = np.diff(e)
    print("largest rises of E without the band:")
    for i in np.argsort(-de)[:a.largest]:
        if de[i] <= 0:
            break
        parts = "  ".join(f"{c} {d:+.4f}" for c, d in zip(cols, r[i + 1] - r[i]) if abs(d) >= 5e-5)
        print(f"  t {t[i + 1]:.4f} s  dE {de[i]:+.4f}:  {parts}")
    print(f"after {a.time:g} s: contact line {contact_angle_from_contact_line(model, p, floor):.2f} deg, fastest "
          f"{np.linalg.norm(p.v, axis=1).max() * 1e3:.1f} mm/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
