"""A free water drop in zero gravity, away from every wall: does it stay at rest?

A lattice disc (2D) or ball (3D) of radius R cells (dx = 0.3 mm, 2 particles per cell per axis,
ρ = 1000 kg/m³, σ = 0.072 N/m, η and bulk modulus λ as given) advanced with the implicit step and
surface tension only. Every ``--every`` seconds it prints the total energy's change since the first
print, E − E₀ = Δ(KE + k A + ½ λ Σ (J − 1)² V⁰) in units of k dx^(d−1) (A the free surface's area,
:func:`solver.surface.surface_step.make_surface`), the rms and largest speeds, and the particles with
fewer than three others within 2 spacings (fringe). A drop at rest in a minimum of the discrete
energy would keep E and the speeds flat (docs/validation/contact.md, "A free water drop sheds
particles").

    .venv/bin/python tools/free_drop.py --dim 2 --radius 10 --time 1.5 [--bulk 2e4] [--eta 1e-3]
        [--dt-max 2e-3] [--h 0.5] [--per-cell auto|on|off|normals] [--threads 1]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dim", type=int, choices=(2, 3), default=2)
    ap.add_argument("--radius", type=float, default=10.0, help="the drop's radius [cells]")
    ap.add_argument("--time", type=float, default=1.5, help="simulated time [s]")
    ap.add_argument("--every", type=float, default=0.1, help="print interval [s]")
    ap.add_argument("--bulk", type=float, default=2.0e4, help="bulk modulus λ [Pa] (the shipped water's 2e4)")
    ap.add_argument("--eta", type=float, default=1.0e-3, help="viscosity [Pa s]")
    ap.add_argument("--dt-max", type=float, default=2.0e-3, help="largest step [s]")
    ap.add_argument("--h", type=float, default=0.5, help="level-set spacing [dx]")
    ap.add_argument("--per-cell", choices=("auto", "on", "off", "normals"), default="auto",
                    help="one surface particle per level-set cell (auto: on in 3D); normals: one per facet "
                         "with its cell's normal (SurfaceOptions(cell_normals=True))")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)

    import numba

    from solver.errors import StepFailure
    from solver.integrators import driver
    from solver.surface.surface_step import SurfaceOptions, SurfaceStage
    from validation.free_drop import DX, SIGMA, free_drop, rest_measures

    numba.set_num_threads(a.threads)
    d = a.dim
    model, p = free_drop(d, a.radius, a.bulk, a.eta, a.dt_max)
    opts = SurfaceOptions(h=a.h, per_cell={"auto": None, "on": True, "off": False, "normals": None}[a.per_cell],
                          cell_normals=a.per_cell == "normals")
    unit = SIGMA * DX ** (d - 1)
    print(f"{d}D free drop, radius {a.radius:g} cells, {p.n} particles, bulk {a.bulk:g} Pa, eta {a.eta:g} Pa s, "
          f"dt <= {a.dt_max:g} s, h {a.h:g} dx, {a.threads} thread(s)")
    t, E0, c0 = 0.0, None, time.perf_counter()
    while t < a.time - 1e-12:
        t1 = min(a.time, t + a.every)
        try:
            driver.advance(model, p, t, t1, integrator="implicit", stages=[SurfaceStage(SIGMA, opts)])
        except StepFailure as e:
            print(f"t {t:.3f} .. {t1:.3f} s: the drop's step failed ({e}); fringe particles flying out of the "
                  "grid read so (the grid is 6 cells wider than the drop on each side)")
            return 1
        t = t1
        m = rest_measures(model, p, t, a.bulk, opts)
        E0 = m["energy"] if E0 is None else E0
        print(f"t {t:.3f} s  E - E0 {(m['energy'] - E0) / unit:+.4f} k dx^(d-1)  KE {m['ke'] / unit:.2e}  rms speed "
              f"{m['rms'] * 1e3:.2f} mm/s  max {m['max'] * 1e3:.1f} mm/s  fringe {m['fringe']}  "
              f"wall {time.perf_counter() - c0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
