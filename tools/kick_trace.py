"""What kicks a particle: step a drop and, at every step where some particle's speed jumps by more than
``--jump``, print that particle's state and the implicit solve's velocity change at it split by energy
term (:mod:`validation.kick`), in that step and the one before, with its stencil nodes' masses and
velocity changes.

    NUMBA_NUM_THREADS=1 .venv/bin/python tools/kick_trace.py --dim 3 --theta 60 --relax-j 1 \\
        --from 0.6 --to 0.9 [--jump 0.02] [--all] [--checkpoint /tmp/drop.npz]
    NUMBA_NUM_THREADS=1 .venv/bin/python tools/kick_trace.py --free --dim 3 --radius 5 --from 0.25 --to 0.3

The drop: the contact-angle tests' (``validation.caps``, the options of ``add_drop_arguments``) or, with
``--free``, the free water drop of ``validation.free_drop`` (``--radius`` its radius in cells, ``--bulk``
its bulk modulus). It is advanced to ``--from`` first (saved to ``--checkpoint`` when given, and read
back from it when the file exists), then in 0.01 s advances to ``--to``, stopping after the first kick
unless ``--all``. The tool keeps the last solve's Problem by wrapping ``implicit.solve`` and checks the
speeds after every step by wrapping ``explicit.finish`` (the driver's last call of a step). The split
is taken right after each solve, before G2P moves the solve's particles (and their J) in place; the
particle is located after the step (a shift of at most dt |v|, here well under 0.01 dx).
docs/validation/contact.md, "What kicks a loose particle (session 26)".
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    from validation.caps import add_drop_arguments

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_drop_arguments(ap, dim=3, theta=60.0)
    ap.add_argument("--free", action="store_true", help="the free water drop (validation.free_drop) instead")
    ap.add_argument("--bulk", type=float, default=2.0e4, help="--free: the bulk modulus [Pa] (the shipped water's 2e4)")
    ap.add_argument("--per-cell", choices=("auto", "on", "off"), default="auto",
                    help="surface particles: one per level-set cell (auto: on in 3D) or one per facet (off)")
    ap.add_argument("--from", dest="t0", type=float, default=0.6, help="start tracing at this time [s]")
    ap.add_argument("--to", dest="t1", type=float, default=0.9, help="stop at this time [s]")
    ap.add_argument("--jump", type=float, default=0.02, help="a kick: a speed rise above this in one step [m/s]")
    ap.add_argument("--all", action="store_true", help="report every kick, not only the first")
    ap.add_argument("--tol-factor", type=float, default=1.0,
                    help="scale the Newton tolerances (Model.newton_tol, newton_rtol) by this from --from on")
    ap.add_argument("--max-norm", action="store_true",
                    help="judge the Newton solve's convergence by the largest node velocity error instead of "
                         "the mass-weighted RMS (Problem.velocity_norm), from --from on")
    ap.add_argument("--checkpoint", default=None,
                    help="an .npz of the state at --from: written if missing, read back if it exists (it must "
                         "come from the same drop options)")
    a = ap.parse_args(argv)
    if not (0.0 <= a.t0 < a.t1 and a.jump > 0 and a.tol_factor > 0):
        ap.error("need 0 <= --from < --to and a positive --jump and --tol-factor")

    import numba
    import numpy as np
    from scipy.spatial import cKDTree

    from solver import Particles
    from solver.errors import StepFailure
    from solver.integrators import driver, explicit, implicit
    from solver.surface.surface_step import SurfaceOptions, SurfaceStage
    from validation.kick import REST, at_particle, stencil, velocity_change_by_term

    numba.set_num_threads(a.threads)
    if a.free:
        from validation.free_drop import SIGMA, free_drop
        model, p = free_drop(a.dim, a.radius or 5.0, a.bulk)
        k, R = SIGMA, (a.radius or 5.0)
    else:
        from validation.caps import K, drop_from_arguments, drop_radius
        model, p, _floor, _th0, _sw = drop_from_arguments(ap, a)
        k, R = K, drop_radius(a)
    stage = SurfaceStage(k, SurfaceOptions(per_cell={"auto": None, "on": True, "off": False}[a.per_cell],
                                           support=a.support))
    dx = model.grid.dx
    pL = (a.dim - 1) * k / (R * dx)           # the drop's Laplace pressure [Pa]
    lam = model.materials[0].bulk
    if a.checkpoint and os.path.exists(a.checkpoint):
        p = Particles.from_arrays(dict(np.load(a.checkpoint)))
    elif a.t0 > 0:
        driver.advance(model, p, 0.0, a.t0, integrator="implicit", stages=[stage])
        if a.checkpoint:                          # written whole, then renamed into place
            tmp = a.checkpoint + ".part.npz"
            np.savez(tmp, **p.arrays())
            os.replace(tmp, a.checkpoint)
    if a.tol_factor != 1.0:
        import dataclasses
        model = dataclasses.replace(model, newton_tol=model.newton_tol * a.tol_factor,
                                    newton_rtol=model.newton_rtol * a.tol_factor)
    print(f"{'free' if a.free else 'sessile'} {a.dim}D drop, {p.n} particles at {a.t0:g} s; Laplace pressure "
          f"{pL:.4g} Pa; a kick: +{a.jump * 1e3:g} mm/s in one step", flush=True)

    last = {}
    solve0, finish0 = implicit.solve, explicit.finish

    def solve(prob, *args, **kw):
        v, rep = solve0(prob, *args, **kw)
        # split now: G2P then updates the solve's particles (their J) in place
        last["prob"], last["parts"] = prob, velocity_change_by_term(prob, v)
        return v, rep

    prev, kicks = {}, []

    def report(q, i, t, dt, before):
        prob, parts = last["prob"], last["parts"]
        x = q.x[i]
        tree = cKDTree(q.x)
        n1 = len(tree.query_ball_point(x, dx)) - 1
        n2 = len(tree.query_ball_point(x, 2 * dx)) - 1
        speed = float(np.linalg.norm(q.v[i]))
        u = q.v[i] / max(speed, 1e-300)
        print(f"the step to t {t:.5f} s (dt {dt:.3g} s): id {int(q.ids[i])} {before * 1e3:.1f} -> {speed * 1e3:.1f} mm/s, at "
              f"{np.round((x - model.grid.origin) / dx, 2).tolist()} cells; J {q.J[i]:.5f} "
              f"(p {-lam * (q.J[i] - 1) / pL:+.2f} p_L), {n1} others within 1 dx, {n2} within 2 dx", flush=True)
        shares = at_particle(prob, parts, x)
        earlier = None
        if "step" in last:                         # the same particle in the step before
            prob0, parts0, ids0, x0 = last["step"]
            j0 = np.flatnonzero(ids0 == q.ids[i])
            if j0.size:
                earlier = at_particle(prob0, parts0, x0[j0[0]])
        print(f"    {'share':22s} {'this step':>10s} {'the step before':>16s}  (along its motion now, mm/s)")
        for name, dv in shares.items():
            was = f"{earlier[name] @ u * 1e3:+16.2f}" if earlier is not None and name in earlier else f"{'-':>16s}"
            print(f"    {name:22s} {dv @ u * 1e3:+10.2f} {was}  (|dv| {np.linalg.norm(dv) * 1e3:.2f})")
        nodes, w = stencil(prob, x)
        for j in np.argsort(-w):
            if nodes[j] >= 0 and w[j] > 0.02:
                n = nodes[j]
                print(f"      node weight {w[j]:.3f}  mass {prob.m[n]:.3g} kg  |v - v*| "
                      f"{np.linalg.norm(parts['v - v*'][n]) * 1e3:8.1f} mm/s  elastic "
                      f"{np.linalg.norm(parts['elastic'][n]) * 1e3:9.1f}  surface "
                      f"{np.linalg.norm(parts['surface'][n]) * 1e3 if 'surface' in parts else 0.0:9.1f}  {REST} "
                      f"{np.linalg.norm(parts[REST][n]) * 1e3:9.1f}", flush=True)

    def finish(model_, q, dt, t, ws, *args, **kw):
        out = finish0(model_, q, dt, t, ws, *args, **kw)
        speed = np.linalg.norm(q.v, axis=1)
        if prev and (a.all or not kicks):
            before = np.array([prev.get(int(i), np.nan) for i in q.ids])
            rise = speed - before
            if np.isfinite(rise).any():
                i = int(np.nanargmax(rise))
                if rise[i] > a.jump:
                    kicks.append(t)
                    report(q, i, t + dt, dt, before[i])
        prev.clear()
        prev.update(zip(q.ids.tolist(), speed.tolist()))
        if "prob" in last:
            last["step"] = (last["prob"], last["parts"], q.ids.copy(), q.x.copy())
        return out

    implicit.solve, explicit.finish = solve, finish
    norm0 = implicit.Problem.velocity_norm
    if a.max_norm:
        implicit.Problem.velocity_norm = lambda self, z: float(np.sqrt((z * z).sum(axis=1).max(initial=0.0)))
    t = a.t0
    ends = [min(a.t1, a.t0 + 0.01 * (j + 1)) for j in range(int(np.ceil((a.t1 - a.t0) / 0.01 - 1e-9)))]
    try:
        for t_end in ends:                       # 0.01 s advances; stop after the first kick unless --all
            if kicks and not a.all:
                break
            driver.advance(model, p, t, t_end, integrator="implicit", stages=[stage])
            t = t_end
    except StepFailure as e:
        print(f"after {t:.3f} s: the step failed ({e})")
        return 1
    finally:
        implicit.solve, explicit.finish = solve0, finish0
        implicit.Problem.velocity_norm = norm0
    print(f"{len(kicks)} kick(s) up to {t:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
