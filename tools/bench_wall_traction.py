"""What the wall's traction, the band's k sin θ and the 3D band line cost (issue 11, session 14).

The 3D sessile drop of ``validation/caps.py`` (θ = 120°, radius 10 cells, from 105°, implicit,
dt ≤ 2 ms) advanced 0.02 s with the three switched on and off (``surface_step.WALL_TRACTION``,
``BAND_SIN``, ``BAND_LINE``), alternated ``--pairs`` times after one warm-up, CPU time of the process on
one Numba thread; and the time to make the traction points once. Usage:

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/bench_wall_traction.py --pairs 2
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=2)
    args = ap.parse_args()
    import validation.caps as tca
    from solver.integrators import driver
    from solver.surface import surface_step as ss

    def run(on):
        ss.WALL_TRACTION = ss.BAND_LINE = ss.BAND_SIN = on
        model, p, _ = tca.cap_scene(120.0, 105.0, dim=3, Rfinal=10)
        c0 = time.process_time()
        driver.advance(model, p, 0.0, 0.02, integrator="implicit", stages=[ss.SurfaceStage(tca.K)])
        cpu = time.process_time() - c0
        c0 = time.process_time()
        pts = ss.wall_traction_points(model, p, 0.02)
        return cpu, time.process_time() - c0, pts[0].shape[0], p.n

    run(True)                                   # compile and warm up
    for i in range(args.pairs):
        for on in (False, True):
            cpu, tp, npts, n = run(on)
            print(f"pair {i} {'with' if on else 'without'}: {cpu:.2f} s CPU for 0.02 s; {npts} traction points "
                  f"made in {tp * 1e3:.1f} ms; {n} particles", flush=True)


if __name__ == "__main__":
    main()
