"""Surface-tension validation report: writes docs/validation/surface_tension.md (and a PNG plot).

    .venv/bin/python tools/report_surface_tension.py [--quick | --big]

1. 3D oscillating drop, mode l = 2, zero gravity, inviscid: a ball of radius R started with the l = 2
   potential flow v = A (−x, −y, 2z) (C = ∇v). The second moment Q(t) = Σ m (2z² − x² − y²) / Σ m is
   fitted by a damped sinusoid; its angular frequency is compared with
   ω₀² = l(l−1)(l+2) k / (ρ R³) (explicit), with the backward-Euler value atan(ω₀ dt)/dt
   (implicit) and with the implicit midpoint rule's 2 atan(ω₀dt/2)/dt (midpoint). Sweep: three
   resolutions (R in cells) × three time steps, implicit and explicit (midpoint at ω₀dt = 0.25), with
   wall times (speed against error). ``--big`` (the slow tier of the report, about 40 minutes on one
   free core) runs R = 8, 12 and 16 cells instead, implicit at ω₀dt = 0.125 and 0.5, midpoint at
   0.0625, 0.125 and 0.25 and explicit at its largest stable step, into
   ``docs/validation/surface_tension_big.md``: where the implicit integrators overtake the
   acoustic-limited explicit one at equal error (``--integrators`` / ``--midpoint-omega-dt`` split the
   runs over processes, ``--from-dump`` merges them).
2. Cost of resampling (level set, isocontour, nearest particle, split, merge) as a share of the step,
   timed by wrapping those functions (the step functions' ``info`` carries no timings).
3. The fast 2D validations (Laplace pressure, n = 2 oscillation, square → circle radius).
4. Last line printed: ``worst_relative_error: X`` over the validation checks (section "Validation
   checks" of the markdown says which runs count).

One Numba thread (small scenes on a shared 2-core machine), float64.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np

from solver import GridSpec, Material, Model, Particles
from solver.integrators import implicit_surface
from solver.surface import surface_particles, surface_step
from solver.errors import StepFailure
from solver.surface.surface_step import capillary_dt
# the 3D drop (scene, run, frequency fit) is shared with the tests: validation/drop.py
from validation.drop import (EPS, K, KAPPA_R, LAMBDA, NEWTON_VFRAC, NEWTON_VFRAC_RETRY, OMEGA0, PERIODS, R_DROP,
                             RHO, Timers, drop3d, explicit_dt, fit_frequency, lattice)

ROOT = Path(__file__).resolve().parents[1]

# ------------------------------------------------------------------------------------------------
# 2D validations (the fast versions of tests/test_surface_step.py)

def laplace_2d(steps=8, after=2):
    """2D static drop as in tests/test_surface_step.py: the drop's volume-mean pressure Σ V p / Σ V
    (V = V⁰J, p = −λ(J − 1); fixed by the discrete virtual work 2 Σ V p = k × perimeter, whereas the
    per-particle pressure's spread lies in the MPM null space) against k/R, R the contour's mean radius;
    the worst step after the first ``after`` steps (start-up transient)."""
    dx = 1.0 / 64
    n = 32
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    R = 10 * dx
    c = np.full(2, n * dx / 2)
    x = lattice(c - R, c + R, dx / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(dx / 2) ** 2)
    lam, k = 1e4, 1.0
    model = Model(grid, materials=(Material(bulk=lam, viscosity=1.0),), gravity=(0.0, 0.0), walls=None)
    dt = 10 * capillary_dt(1000.0, dx, k)
    t = 0.0
    wall = 0.0
    rows = []
    for i in range(steps):
        t0 = time.perf_counter()
        p, info = implicit_surface.step(model, p, dt, t, k)
        wall += time.perf_counter() - t0
        t += dt
        com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
        S = surface_particles.sample_surface(p.x, dx, anchor=np.zeros(2))
        Rs = float(np.average(np.linalg.norm(S.s - com, axis=1), weights=S.dA))
        V = p.vol0 * p.J
        dp = float(np.average(-lam * (p.J - 1.0), weights=V))
        inner = np.linalg.norm(p.x - com, axis=1) < 0.5 * Rs
        dpi = float(np.mean(-lam * (p.J[inner] - 1.0)))
        rows.append((dp, Rs, dp * Rs / k - 1.0, dp * math.sqrt(V.sum() / math.pi) / k - 1.0, dpi * Rs / k - 1.0))
    late = rows[after:]
    worst = max(late, key=lambda r: abs(r[2]))
    v_cap = math.sqrt(k / (1000.0 * R))
    return {"name": "2D static drop, Laplace pressure Δp = k/R",
            "setup": f"R = 10 dx, implicit dt = 10 × capillary limit, steps {after + 1}–{steps}, worst step",
            "measured": f"{worst[0]:.4f} Pa", "reference": f"{k / worst[1]:.4f} Pa", "err": worst[2], "wall": wall,
            "note": (f"volume-mean pressure; against the volume radius sqrt(V/π): "
                     f"{min(r[3] for r in late):+.2%} … {max(r[3] for r in late):+.2%}; the inner-particle "
                     f"mean (r < R/2, not a valid measure: null-space noise) {min(r[4] for r in late):+.2%} … "
                     f"{max(r[4] for r in late):+.2%}; parasitic max speed {info['max_speed'] / v_cap:.2%} "
                     "of sqrt(k/(ρR))")}


def oscillation_2d(T_end=10.5, dt=0.1):
    from validation import oscillation_2d as osc

    model, p = osc.disc()
    dx = osc.DX
    k = 1.0
    om0 = math.sqrt(6 * k / (1000.0 * osc.R ** 3))
    om_be = math.atan(om0 * dt) / dt
    ts, ds = [0.0], [0.0]
    t = 0.0
    t0 = time.perf_counter()
    for i in range(int(round(T_end / dt))):
        p, info = implicit_surface.step(model, p, dt, t, k)
        t += dt
        ts.append(t)
        ds.append(osc.moment(p))
    wall = time.perf_counter() - t0
    om, gamma, fit_res = fit_frequency(np.array(ts), np.array(ds), om_be)
    return {"name": "2D oscillating drop n = 2, ω vs atan(ω₀dt)/dt",
            "setup": f"R = 10 dx, implicit dt = {dt} s = {dt / capillary_dt(1000.0, dx, k):.1f} × capillary limit, {T_end} s",
            "measured": f"{om:.4f} rad/s", "reference": f"{om_be:.4f} rad/s", "err": om / om_be - 1.0, "wall": wall,
            "note": f"ω₀ = {om0:.4f} rad/s (damped-sinusoid fit; the slow test uses zero crossings)"}


def square_to_circle():
    dx = 1.0 / 64
    n = 40
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    L = 16 * dx
    c = np.full(2, n * dx / 2)
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    eta, k = 5.0, 1.0
    model = Model(grid, materials=(Material(density=1000.0, bulk=1e3, viscosity=eta),), gravity=(0.0, 0.0),
                  walls=None)
    dt = min(0.5 * capillary_dt(1000.0, dx, k), 0.8 * 1000.0 * dx * dx / (8 * eta), 0.5 * dx / model.max_sound_speed)
    t = 0.0
    t0 = time.perf_counter()
    for i in range(int(math.ceil(1.5 / dt))):
        p, info = surface_step.step(model, p, dt, t, k)
        t += dt
    wall = time.perf_counter() - t0
    S = surface_particles.sample_surface(p.x, dx)
    A = float(np.sum(np.sum(S.s * S.n, axis=1) * S.dA)) / 2.0
    R1 = math.sqrt(A / math.pi)
    J = float(np.average(p.J, weights=p.vol0))
    R_inc = R1 / math.sqrt(J)
    ref = L / math.sqrt(math.pi)
    return {"name": "2D square → circle, final radius L/√π",
            "setup": "L = 16 dx, explicit dt = half the capillary limit, 1.5 s, η = 5 Pa s",
            "measured": f"{R_inc:.5f} m (J-corrected; contour {R1:.5f} m)", "reference": f"{ref:.5f} m",
            "err": R_inc / ref - 1.0, "wall": wall, "note": f"mean J = {J:.4f}"}


# ------------------------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two resolutions, one dt each (smoke run)")
    ap.add_argument("--big", action="store_true", help=f"R = {', '.join(map(str, BIG_RESOLUTIONS))} cells "
                    "instead (about 40 minutes), into docs/validation/surface_tension_big.md")
    ap.add_argument("--resolutions", type=int, nargs="+", default=None,
                    help="drop radii in cells to run instead of the sweep's (e.g. --big --resolutions 8 12)")
    ap.add_argument("--integrators", default="explicit,implicit,midpoint",
                    help="comma-separated subset of the integrators to run (e.g. to split --big over processes)")
    ap.add_argument("--midpoint-omega-dt", type=float, nargs="+", default=None,
                    help="ω₀dt of the midpoint runs instead of the sweep's (e.g. to add one to an earlier --big run)")
    ap.add_argument("--out", default=None, help="markdown to write (default docs/validation/surface_tension.md, "
                    "with --big surface_tension_big.md)")
    ap.add_argument("--from-dump", nargs="+", help="rewrite the markdown and plot from the REPORT_DUMP pickles of "
                    "earlier runs (several: their runs merged, e.g. R = 8 and 12 in one process and 16 in another)")
    args = ap.parse_args()
    if args.out is None:
        args.out = str(ROOT / "docs" / "validation" / ("surface_tension_big.md" if args.big else "surface_tension.md"))
    if args.from_dump:
        import pickle
        runs, v2, total, resolutions, failures, extra = [], None, 0.0, set(), [], []
        for name in args.from_dump:
            with open(name, "rb") as fh:
                r, v, tot, res, fail, ex = pickle.load(fh)
            runs += r
            v2 = v if v2 is None else v2
            total += tot
            resolutions |= set(res)
            failures += fail
            extra += ex
        resolutions = tuple(sorted(resolutions))
        worst, checks = write_report(Path(args.out), runs, v2, total, resolutions, failures, extra)
        print(f"worst_relative_error: {worst:.4g}")
        return
    numba.set_num_threads(1)
    T_START = time.perf_counter()
    log = lambda s: print(s, flush=True)  # noqa: E731

    # warm-up compile of every kernel on a tiny drop (not timed)
    drop3d(3, "implicit", 0.2, periods=0.1)
    drop3d(3, "midpoint", 0.2, periods=0.1)
    drop3d(3, "explicit", explicit_dt(3), periods=0.01)

    resolutions = (4, 6) if args.quick else BIG_RESOLUTIONS if args.big else RESOLUTIONS
    if args.resolutions:
        resolutions = tuple(args.resolutions)
    runs = []
    failures = []
    log(f"3D l=2 drop: R = {R_DROP} m, k = {K} N/m, rho = {RHO}, lambda = {LAMBDA:.1f} Pa, omega0 = {OMEGA0:.4f} rad/s")

    def attempt(*a, retry=True, **kw):
        try:
            return drop3d(*a, log=log, **kw)
        except StepFailure as e:
            log(f"  FAILED {a}: {e}")
            failures.append({"nc": a[0], "integrator": a[1], "dt": a[2], "omega_dt": a[2] * OMEGA0,
                             "why": str(e), "kw": kw})
            if retry and a[1] != "explicit" and "newton_tol" not in kw:
                r = attempt(*a, retry=False, vfrac=NEWTON_VFRAC_RETRY, **kw)
                if r:
                    r["retried"] = True
                return r
            return None

    # --big: the solver's own choice of surface forms (what a bake uses), exact below 2.5 × the capillary
    # limit and convex above; the sweep keeps its exact / clamped rule (validation.drop.drop3d)
    fix = {"surface_fix": "auto"} if args.big else {}
    which = set(args.integrators.split(","))
    for nc in resolutions:
        omdts = (0.5,) if args.quick else IMPLICIT_OMEGA_DT_BIG if args.big else IMPLICIT_OMEGA_DT
        for w in (omdts if "implicit" in which else ()):
            r = attempt(nc, "implicit", w / OMEGA0, **fix)
            if r:
                runs.append(r)
        mids = args.midpoint_omega_dt or (MIDPOINT_OMEGA_DT_BIG if args.big else MIDPOINT_OMEGA_DT)
        for w in (mids if "midpoint" in which else ()):
            r = attempt(nc, "midpoint", w / OMEGA0, **fix)
            if r:
                runs.append(r)
        for f in ((1.0,) if args.quick or args.big else EXPLICIT_FRACTIONS[nc]) if "explicit" in which else ():
            r = attempt(nc, "explicit", f * explicit_dt(nc), periods=EXPLICIT_PERIODS)
            if r:
                runs.append(r)
    extra = []
    if not (args.quick or args.big):
        log("Newton stopping rule: model defaults and a loose rule vs the sweep's rule")
        nc, w = TOL_CHECK
        for tol, rtol in ((1e-5, 1e-3), (1e-2, 0.05)):
            r = attempt(nc, "implicit", w / OMEGA0, retry=False, newton_tol=tol, newton_rtol=rtol)
            if r:
                extra.append(r)
    log("2D validations")
    v2 = []
    for fn in (laplace_2d, oscillation_2d, square_to_circle):
        r = fn()
        log(f"  {r['name']}: {r['measured']} vs {r['reference']} ({r['err']:+.2%}), wall {r['wall']:.1f} s")
        v2.append(r)
    total = time.perf_counter() - T_START
    if os.environ.get("REPORT_DUMP"):
        import pickle
        with open(os.environ["REPORT_DUMP"], "wb") as fh:
            pickle.dump((runs, v2, total, resolutions, failures, extra), fh)
    worst, checks = write_report(Path(args.out), runs, v2, total, resolutions, failures, extra)
    log(f"total wall time {total:.0f} s")
    print(f"worst_relative_error: {worst:.4g}")


RESOLUTIONS = (4, 6, 8)
BIG_RESOLUTIONS = (8, 12, 16)            # --big
IMPLICIT_OMEGA_DT = (0.125, 0.25, 0.5)   # ω₀ dt of the implicit runs (0.75 and 1.0 fail at R = 8 cells)
IMPLICIT_OMEGA_DT_BIG = (0.125, 0.5)     # --big (R = 16: 137k particles, 75 steps at 0.125)
MIDPOINT_OMEGA_DT = (0.25,)              # the implicit midpoint rule (solver.integrators.implicit.core)
MIDPOINT_OMEGA_DT_BIG = (0.0625, 0.125, 0.25)   # --big (at R = 16 the half step of 0.125 is 3.5 × the
# capillary limit, beyond the exact surface forms' 2.5 ×: the convex surrogate's floor; 0.0625 keeps them)
# fractions of the explicit stable step per resolution (explicit is acoustic-limited: ~700 steps per
# period at R = 8 cells, 63 ms per step there, so the smaller fractions run at the coarse resolutions)
EXPLICIT_FRACTIONS = {4: (1.0, 0.5, 0.25), 6: (1.0, 0.5), 8: (1.0,), 12: (1.0,), 16: (1.0,)}
TOL_CHECK = (4, 0.25)                    # reruns with other Newton rules
EXPLICIT_PERIODS = 1.0                  # explicit: no numerical damping, one period is enough for the fit


def plot(path, runs):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        return False
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    markers = {4: "o", 5: "v", 6: "s", 8: "^", 10: "D", 12: "P", 16: "*"}
    tkey = "cpu" if all("cpu" in r for r in runs) else "wall"      # CPU time: steadier on a shared machine
    for integ, col in (("implicit", "tab:blue"), ("midpoint", "tab:green"), ("explicit", "tab:red")):
        for nc in sorted({r["nc"] for r in runs}):
            rr = [r for r in runs if r["integrator"] == integ and r["nc"] == nc]
            if not rr:
                continue
            ax[0].loglog([r[tkey] for r in rr], [max(abs(r["err"]), 1e-5) for r in rr], "-" + markers.get(nc, "x"),
                         color=col, label=f"{integ}, R = {nc} dx")
            ax[1].loglog([r[tkey] for r in rr], [max(abs(r["err_vs_omega0"]), 1e-5) for r in rr],
                         "-" + markers.get(nc, "x"), color=col, label=f"{integ}, R = {nc} dx")
    law = explicit_law(runs)
    if law is not None:   # explicit's cost against error across resolutions: left of it, implicit wins
        errs = np.geomspace(0.004, 0.03, 40)
        ax[1].loglog([law(e) for e in errs], errs, "--", color="tab:red", lw=1,
                     label="explicit over R (fitted): equal-error frontier")
        ax[1].legend(fontsize=6, loc="lower left")
    ax[0].set_title("error against the integrator's own reference\n(implicit: atan(ω₀dt)/dt, midpoint: "
                    "2 atan(ω₀dt/2)/dt, explicit: ω₀)", fontsize=9)
    ax[1].set_title("error against the continuum ω₀ (no BE correction)")
    for a in ax:
        a.set_xlabel(("CPU" if tkey == "cpu" else "wall") + " time [s] (1 Numba thread)")
        a.set_ylabel("|relative frequency error|")
        a.axhline(0.02, color="gray", ls=":", lw=1)
        a.grid(True, which="both", alpha=0.3)
        a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax[0].legend(fontsize=7)
    fig.suptitle("3D oscillating drop l = 2: speed against error")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def explicit_law(runs):
    """The explicit CPU time [s] at a target |error| against ω₀ (a fraction), from power laws
    |error| = e (R/8)^b and CPU = c (R/8)^a fitted to the explicit runs at their largest stable step (one
    per resolution, at least two resolutions), or None."""
    ex = {}
    for r in runs:
        if r["integrator"] == "explicit" and r["cpu"] > 0:
            if r["nc"] not in ex or r["dt"] > ex[r["nc"]]["dt"]:
                ex[r["nc"]] = r
    if len(ex) < 2:
        return None
    import importlib.util

    spec = importlib.util.spec_from_file_location("equal_error", Path(__file__).with_name("equal_error.py"))
    ee = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ee)
    fit = ee.fit
    Rs = sorted(ex)
    b, e8 = fit(Rs, [abs(ex[R]["err_vs_omega0"]) for R in Rs])
    a, c8 = fit(Rs, [ex[R]["cpu"] for R in Rs])
    return lambda eps: c8 * ((eps / e8) ** (1.0 / b)) ** a


def write_report(path: Path, runs, v2, total, resolutions, failures=(), extra=()):
    order = {"implicit": 0, "midpoint": 1, "explicit": 2}
    runs = sorted(runs, key=lambda r: (r["nc"], order.get(r["integrator"], 3), r["dt"]))   # merged dumps too
    path.parent.mkdir(parents=True, exist_ok=True)
    png = path.with_suffix(".png")
    have_plot = plot(png, runs)
    best = max(resolutions)
    checks = [(f"3D l=2 drop, {r['integrator']}, R = {r['nc']} dx, dt = {r['dt']:.4g} s", r["err"])
              for r in runs if r["nc"] == best]
    checks += [(r["name"], r["err"]) for r in v2]
    worst = max(abs(e) if math.isfinite(e) else math.inf for _, e in checks)
    L = []
    w = L.append
    w("# Surface tension: validation report")
    w("")
    w(f"Generated by `.venv/bin/python tools/report_surface_tension.py` on "
      f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, total wall time **{total:.0f} s**; "
      f"{platform.machine()} machine with {os.cpu_count()} cores shared with other jobs (wall times vary, "
      f"up to 2× between identical runs), one Numba thread, float64.")
    w("")
    w("## 1. 3D oscillating drop, mode l = 2, zero gravity")
    w("")
    w(f"Ball of nominal radius R = {R_DROP} m filled at 2 × 2 × 2 particles per cell, ρ = {RHO:g} kg/m³, "
      f"k = {K:g} N/m, inviscid (η = 0), bulk modulus λ = {LAMBDA:.0f} Pa "
      f"(sound speed c = {math.sqrt(LAMBDA / RHO):.3f} m/s, ω₀R/c = {KAPPA_R}: the compressible l = 2 "
      f"frequency is lower by (ω₀R/c)²/28 = {KAPPA_R ** 2 / 28:.2%}, neglected; the static Laplace "
      f"compression 2k/(Rλ) = {2 * K / (R_DROP * LAMBDA):.1%} leaves ρR³ and so ω₀ unchanged), 4 empty cells "
      "around the drop, no walls. "
      f"Start: the l = 2 potential flow v = A (−x, −y, 2z), C = ∇v, A = {EPS} ω₀/2 (z-displacement amplitude "
      f"≈ {EPS:.0%} of R). Measured: the second moment Q(t) = Σ m (2z² − x² − y²)/Σ m after every step, "
      "fitted (least squares, Q(0) = 0 included) by a e^(−γt) sin(ωt + φ) + c. "
      f"Analytic: ω₀² = l(l−1)(l+2) k/(ρR³) with R from the particle volume (ω₀ = {OMEGA0:.4f} rad/s "
      f"at R = {R_DROP} m, period {2 * math.pi / OMEGA0:.3f} s); the implicit integrator is compared "
      "with the backward-Euler value ω_BE = atan(ω₀ dt)/dt (the discrete frequency of backward Euler on a "
      "harmonic oscillator), the implicit midpoint rule (`integrator=\"midpoint\"`: the backward-Euler solve "
      "of the half step, second order, no numerical damping) with 2 atan(ω₀dt/2)/dt, the explicit one with "
      "ω₀. Implicit: "
      f"{PERIODS} periods of ω_BE at ω₀dt = "
      f"{', '.join(str(v) for v in sorted({round(OMEGA0 * r['dt'], 6) for r in runs if r['integrator'] == 'implicit'}))}"
      ", midpoint at ω₀dt = "
      f"{', '.join(str(v) for v in sorted({round(OMEGA0 * r['dt'], 6) for r in runs if r['integrator'] == 'midpoint'}))}"
      ", Newton stopping "
      f"rule: velocity error estimate below {NEWTON_VFRAC:g} × the initial velocity amplitude 2AR "
      "(newton_tol set to that in cells per step, newton_rtol = 0.5); a run whose Newton solve hits the "
      f"100-iteration cap is retried at {NEWTON_VFRAC_RETRY:g} × 2AR and marked *retried*; explicit "
      "(symplectic Euler): "
      f"{EXPLICIT_PERIODS} period at "
      + "; ".join(f"R = {nc}: " + ", ".join(f"{r['dt'] / explicit_dt(nc):.3g}" for r in runs
                                          if r["nc"] == nc and r["integrator"] == "explicit")
                  for nc in resolutions)
      + " × its largest stable step min(½ capillary limit sqrt(ρdx³/(2πk)), acoustic limit 0.6 dx/(c√3)) "
      "(explicit is acoustic-limited here; the smaller fractions only at the coarser resolutions to keep "
      "the report within ~10 minutes). Wall time: the stepping loop only (kernels compiled beforehand).")
    w("")
    w("| integrator | R [cells] | particles | surface particles | dt [s] | dt / capillary limit | ω₀dt | steps "
      "| Newton / step | Newton tol [m/s] | ω measured [rad/s] | reference [rad/s] | error vs reference | error vs ω₀ "
      "| decay rate γ [1/s] (BE: ln(1+ω₀²dt²)/(2dt)) | fit residual | wall [s] | resampling share |")
    w("|" + "---|" * 18)
    for r in runs:
        w(f"| {r['integrator']} | {r['nc']} | {r['particles']} | {r['surface']} | {r['dt']:.4g} | "
          f"{r['dt'] / r['dt_cap']:.2f} | {r['omega0'] * r['dt']:.3f} | {r['steps']} | "
          f"{r['newton_mean']:.1f} | "
          + (f"{r['newton_vtol']:.1e}" + (" *retried*" if r.get("retried") else "") if r["integrator"] != "explicit" else "–")
          + f" | {r['omega']:.4f} | {r['omega_ref']:.4f} | {r['err']:+.2%} | "
          f"{r['err_vs_omega0']:+.2%} | {r['gamma']:+.3f}"
          + (f" ({math.log(1 + (r['omega0'] * r['dt']) ** 2) / (2 * r['dt']):.3f})" if r["integrator"] == "implicit"
             else " (0)" if r["integrator"] == "midpoint" else "")
          + f" | {r['fit_res']:.1e} | {r['wall']:.1f} | {r['resample'] / r['wall']:.0%} |"
          .replace("| 0.0 |", "| – |"))
    w("")
    w("**Where implicit overtakes explicit.** Per resolution, the explicit run at its largest stable step "
      "against the implicit run at ω₀dt = 0.125 (backward Euler) and the midpoint runs, all against the "
      "continuum ω₀ (the error a user sees), and their wall and CPU times; the last columns price equal "
      "error: the CPU time explicit needs for the midpoint run's |error|, from the power laws fitted to "
      "the explicit rows (|error| and CPU against R, `tools/equal_error.py`), over the midpoint run's:")
    w("")
    mids = sorted({round(OMEGA0 * r["dt"], 6) for r in runs if r["integrator"] == "midpoint"})
    w("| R [cells] | explicit: error vs ω₀, wall [s], CPU [s] | implicit ω₀dt = 0.125: error vs ω₀, wall [s], CPU [s] "
      "| explicit wall / implicit wall | explicit CPU / implicit CPU | "
      + " | ".join(f"midpoint ω₀dt = {m:g}: error vs ω₀, wall [s], CPU [s] | explicit CPU at equal error / midpoint CPU"
                   for m in mids) + " |")
    w("|---|---|---|---|---|" + "---|---|" * len(mids))
    law = explicit_law(runs)
    for nc in resolutions:
        ex = [r for r in runs if r["nc"] == nc and r["integrator"] == "explicit"]
        im = [r for r in runs if r["nc"] == nc and r["integrator"] == "implicit" and abs(OMEGA0 * r["dt"] - 0.125) < 1e-6]
        if ex and im:
            e = min(ex, key=lambda r: r["wall"])
            i = im[0]
            ec, ic = e.get("cpu", math.nan), i.get("cpu", math.nan)
            row = (f"| {nc} | {e['err_vs_omega0']:+.2%}, {e['wall']:.1f}, {ec:.1f} | {i['err_vs_omega0']:+.2%}, "
                   f"{i['wall']:.1f}, {ic:.1f} | {e['wall'] / i['wall']:.2f} | {ec / ic:.2f} |")
            for m in mids:
                mm = [r for r in runs if r["nc"] == nc and r["integrator"] == "midpoint" and abs(OMEGA0 * r["dt"] - m) < 1e-6]
                if not mm:
                    row += " – | – |"
                    continue
                q = mm[0]
                eq = law(abs(q["err_vs_omega0"])) if law else math.nan
                row += (f" {q['err_vs_omega0']:+.2%}, {q['wall']:.1f}, {q['cpu']:.1f} | "
                        + (f"{eq / q['cpu']:.2f}" if math.isfinite(eq) else "–") + " |")
            w(row)
    w("")
    for r in extra:
        same = [q for q in runs if q["integrator"] == r["integrator"] and q["nc"] == r["nc"]
                and abs(q["dt"] - r["dt"]) < 1e-12]
        cmp = (f" (sweep's rule: {same[0]['err']:+.2%}, {same[0]['newton_mean']:.1f} Newton iterations per step, "
               f"{same[0]['wall']:.1f} s)") if same else ""
        w(f"Newton stopping rule check: R = {r['nc']} cells, ω₀dt = {r['omega0'] * r['dt']:.3f}, "
          f"newton_tol = {r['newton_tol']:g}, newton_rtol = {r['newton_rtol']:g}: error {r['err']:+.2%}, "
          f"{r['newton_mean']:.1f} Newton iterations per step, {r['wall']:.1f} s{cmp}.")
        w("")
    for f in failures:
        w(f"Failed run: {f['integrator']}, R = {f['nc']} cells, ω₀dt = {f['omega_dt']:.3f} "
          f"(dt = {f['dt']:.4g} s = {f['dt'] / capillary_dt(RHO, R_DROP / f['nc'], K):.1f} × capillary limit): {f['why']}. "
          "Backward Euler itself is unconditionally stable here; the implicit solve (Newton with the clamped "
          "3D surface Hessian, 100-iteration cap) is what limits the step in 3D."
          + (" Retried with the looser rule (table)." if f["integrator"] == "implicit" and "newton_tol" not in f["kw"] else ""))
        w("")
    if have_plot:
        w(f"![speed against error]({png.name})")
        w("")
        w(f"`{png.name}`: left, |error| against the integrator's own reference; right, against the continuum "
          "ω₀ (what a user sees: backward Euler's numerical frequency lag grows with ω₀dt, the midpoint rule's "
          "a quarter as fast). Blue backward Euler, green the midpoint rule, red explicit. The dotted line "
          "is 2 %.")
    else:
        w("(no plot: matplotlib is not installed)")
    w("")
    w("Finer resolution (not rerun here, it takes ~8 minutes): the slow test "
      "`tests/test_validation_surface_3d.py` runs the implicit drop at R = 10 cells, ω₀dt = 0.125 "
      "(33.5k particles) and asserts the issue's 2 %; measured 13 Dec 2026 with the marching-cubes "
      "isosurface: −1.55 % against atan(ω₀dt)/dt (−2.05 % against ω₀), decay rate +0.190 /s (backward Euler "
      "0.175), 10.7 Newton iterations per step, 308 s (with marching tetrahedra: −1.57 %, 0.183 /s).")
    w("")
    w("What the implicit error was, and what is left (measured 13 Dec 2026, one Numba thread):")
    w("")
    w("1. **Missing pressure geometric term (fixed).** The integrator linearises the liquid's volume "
      "ratio, Ĵ = J (1 + dt tr ∇v̂), which drops the second-order part of det(I + dt ∇v̂). Under surface "
      "tension that part carries the Laplace pressure and cancels the surface energy's own second-order "
      "area loss under the linear map I + dt ∇v̂ (for the l = 2 mode −(8π/5) R² h² of area against the "
      "pressure's 8π k R² h², h = dt a): without it the step's incremental capillary stiffness was −¼ of "
      "the mode's (2D, n = 2: ⅓; `tests/test_surface_step.py::test_pressure_geometric_term_gives_the_mode_its_incremental_stiffness` "
      "measures 0.98 → 3.00 × πkR against 3), a θ = −¼ scheme: at R = 6 cells, ω₀dt = 0.125 the fitted "
      "decay rate was −0.039 /s (the oscillation grew; backward Euler gives +0.176) and the frequency "
      "−4.00 % against atan(ω₀dt)/dt (−3.59 % at ω₀dt = 0.0625: the extra first-order dt dependence); "
      "with the term (`solver/integrators/implicit_surface.py`) +0.180 /s and −3.39 %, the explicit step at the "
      "same resolution −3.26 %. R = 8 cells: −3.03 % → −2.18 %.")
    w("2. **Newton rule too loose (fixed).** The stopping rule's velocity-error estimate divides the "
      "residual by the Hessian's block diagonal, which holds the pressure stiffness ≈ (c dt/dx)² m "
      "(14–39 × the node mass here); the l = 2 mode is divergence-free and mass-dominated, so its error "
      "reads that much too small. At R = 8 cells, ω₀dt = 0.125 (before fix 1): 2e-3 × 2AR −3.52 %, "
      "2e-4 × 2AR −3.03 %, 2e-5 × 2AR −3.02 %; the sweep now uses 2e-4.")
    w("3. **Spatial error (left, shared with the explicit step).** APIC's affine inertia: with quadratic "
      "B-splines the lumped grid mass adds D = dx²/4 per axis to every particle's second moment, so the "
      "mode's inertia Σ m (x² + y² + 4z²) grows by 6 D M, i.e. by 1.25 (dx/R)² (3.5 %, 1.9 %, 1.2 % at R = "
      "6, 8, 10 cells; ω lower by half that), and the level-set contour sits 0.04–0.07 dx inside the "
      "particle volume (mean contour radius −1.18 %, −0.65 %, −0.41 %; the capillary stiffness scales with "
      "R_contour²). Together ≈ −2.9 %, −1.6 %, −1.0 % against the measured explicit −3.26 %, −1.90 % (R = 6, "
      "8). The Q-moment fit itself is unbiased to +0.07 % (a synthetic exact l = 2 signal with the same "
      "amplitude and sampling).")
    w("## 2. Cost of resampling")
    w("")
    w("Seconds spent in the pieces of the surface work, summed over each run's steps, as a share of the "
      "stepping wall time (timed by wrapping `surface_particles.particle_level_set`, `isocontour`, "
      "`merge_facets_per_cell`, `nearest_particle` and `resample.split` / `merge`; the rest of the step is "
      "P2G, the surface force or Newton solve, G2P).")
    w("")
    w("| integrator | R [cells] | dt [s] | level set | isocontour | per-cell merge | nearest particle | split | "
      "merge | resampling total | share of the step |")
    w("|" + "---|" * 11)
    for r in runs:
        tt = r["timers"]
        w(f"| {r['integrator']} | {r['nc']} | {r['dt']:.4g} | " + " | ".join(f"{tt[k]:.2f}" for k in Timers.PIECES)
          + f" | {r['resample']:.2f} | {r['resample'] / r['wall']:.0%} |")
    w("")
    w("## 3. 2D validations (fast versions, as in `tests/test_surface_step.py`)")
    w("")
    w("| validation | setup | measured | reference | relative error | wall [s] | note |")
    w("|---|---|---|---|---|---|---|")
    for r in v2:
        w(f"| {r['name']} | {r['setup']} | {r['measured']} | {r['reference']} | {r['err']:+.2%} | {r['wall']:.1f} | {r['note']} |")
    w("")
    w("## Validation checks")
    w("")
    w(f"`worst_relative_error` is the largest |relative error| over these checks: the 3D drop at the finest "
      f"resolution of the sweep (R = {best} cells, every time step, both integrators) and the 2D validations. "
      "The coarser 3D resolutions are convergence data and do not count.")
    w("")
    for name, e in checks:
        w(f"- {name}: {e:+.2%}")
    w("")
    w(f"worst_relative_error: {worst:.4g}")
    w("")
    path.write_text("\n".join(L))
    return worst, checks


if __name__ == "__main__":
    main()
