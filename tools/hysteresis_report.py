"""Contact angle hysteresis figures of docs/validation/contact.md (2D, one thread, a few s each).

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/hysteresis_report.py ramp 0.5 0.8 0.9 1.1
    NUMBA_NUM_THREADS=1 .venv/bin/python tools/hysteresis_report.py pin

``ramp F...``: the R = 6 cell drop of ``validation.caps.ramp_scene`` (θ_r = 60°,
θ_a = 120°) with gravity F × the 2D Furmidge value along the floor, 0.3 s: the centroid every 0.05 s,
its mean speed over 0.2–0.3 s and the acceleration over 0.05–0.1 s (a sliding drop reaches the
box's far wall by ~0.15 s). ``pin``: the R = 6 drop from the 90°
cap with the band [40°, 100°] and without hysteresis at 70°, 0.8 s: footprint and angle every 0.1 s.
"""
from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from solver.integrators import driver  # noqa: E402
from solver.surface.surface_step import SurfaceStage  # noqa: E402
from validation.caps import DX, K, cap_angle, cap_scene, centroid, footprint, ramp_scene  # noqa: E402


def ramp(fracs):
    for frac in fracs:
        t0 = time.process_time()
        model, p, g = ramp_scene(frac, 120.0, 60.0)
        xs, us = [], []
        for i in range(6):
            driver.advance(model, p, i * 0.05, (i + 1) * 0.05, integrator="implicit", stages=[SurfaceStage(K)])
            x, u = centroid(p)
            xs.append(x)
            us.append(u)
        print(f"g/g_c {frac}: centroid {[round(x / DX, 2) for x in xs]} cells; mean speed 0.2-0.3 s "
              f"{(xs[-1] - xs[-3]) / 0.1:.3g} m/s; acceleration 0.05-0.1 s {(us[1] - us[0]) / 0.05:.3g} m/s² "
              f"(g = {g:.3g}); cpu {time.process_time() - t0:.1f} s", flush=True)


def pin():
    for label, kw in (("band [40, 100]", dict(contact_angle_advancing=100.0, contact_angle_receding=40.0)),
                      ("none, 70", {})):
        model, p, floor = cap_scene(70.0, 90.0, R=6, **kw)
        print(f"{label}: footprint {footprint(model, p, floor) / DX:.2f} cells", flush=True)
        for i in range(8):
            driver.advance(model, p, i * 0.1, (i + 1) * 0.1, integrator="implicit", stages=[SurfaceStage(K)])
            print(f"  t {(i + 1) * 0.1:.1f} s: footprint {footprint(model, p, floor) / DX:.2f} cells, angle "
                  f"(h/a, fit) {[round(a, 1) for a in cap_angle(model, p, floor)]}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in ("ramp", "pin"):
        sys.exit(__doc__)
    ramp([float(f) for f in sys.argv[2:]] or [0.5, 0.8, 0.9, 1.1]) if sys.argv[1] == "ramp" else pin()
