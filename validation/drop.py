"""3D oscillating drop, mode l = 2, zero gravity, inviscid (surface tension validation).

A ball of radius ``R_DROP`` started with the l = 2 potential flow v = A (−x, −y, 2z) (C = ∇v); the
second moment Q(t) = Σ m (2z² − x² − y²) / Σ m is fitted by a damped sinusoid (:func:`fit_frequency`)
and its angular frequency compared with ω₀² = l(l−1)(l+2) k / (ρ R³) (explicit) and the backward-Euler
value atan(ω₀ dt)/dt (implicit). :func:`drop3d` runs one case and times the resampling pieces
(:class:`Timers`).

Used by ``tools/report_surface_tension.py`` (docs/validation/surface_tension.md),
``tools/bench_surface_step.py`` and ``tests/test_validation_surface_3d.py``.
"""
from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from solver import GridSpec, Material, Model, Particles
from solver.integrators import implicit_surface
from solver.surface import surface_particles, surface_step
from solver.integrators.implicit import ImplicitWorkspace, solve_dt
from solver.surface.surface_step import capillary_dt

# ------------------------------------------------------------------------------------------------
# 3D drop parameters (SI)
RHO = 1000.0          # density [kg/m³]
K = 1.0               # surface tension [N/m]
R_DROP = 0.1          # nominal radius [m]
L_MODE = 2
KAPPA_R = 0.2         # acoustic parameter ω₀R/c: sets the bulk modulus λ = ρ (ω₀ R / KAPPA_R)²
EPS = 0.05            # initial velocity amplitude: z-displacement amplitude ≈ EPS R
PERIODS = 1.5         # simulated time in periods of the expected (discrete) frequency
# Newton stopping rule of the implicit runs: velocity error estimate below NEWTON_VFRAC × the initial
# velocity amplitude 2AR (solver.state.Model.newton_tol set to that in cells per step, newton_rtol = 0.5
# so the absolute bound governs). The estimate (solver.integrators.implicit.Problem.velocity_error) divides the
# residual by the block-Jacobi diagonal, which holds the pressure stiffness λ dt²/dx² ≈ (c dt/dx)² m
# (14–39 × the node mass at ω₀dt = 0.125, R = 6–10 cells); the l = 2 mode is divergence-free and
# mass-dominated, so its velocity error is underestimated by about that factor. Measured at R = 8 cells,
# ω₀dt = 0.125 (before the pressure geometric term): NEWTON_VFRAC 2e-3 −3.52 %, 2e-4 −3.03 %,
# 2e-5 −3.02 %: 2e-3 stopped early enough to bias the frequency low by 0.5 %, 2e-4 is converged.
# A run whose Newton solve hits the 100-iteration cap is retried with NEWTON_VFRAC_RETRY and flagged.
NEWTON_VFRAC = 2e-4
NEWTON_VFRAC_RETRY = 2e-3   # the earlier rule
OMEGA0 = math.sqrt(L_MODE * (L_MODE - 1) * (L_MODE + 2) * K / (RHO * R_DROP ** 3))
LAMBDA = RHO * (OMEGA0 * R_DROP / KAPPA_R) ** 2


def lattice(lo, hi, spacing, jitter=0.0, seed=0):
    """(N, d) points on a cell-centred lattice of ``spacing`` [m] filling the box [lo, hi] (d,) [m],
    optionally jittered by up to ``jitter`` spacings per axis (uniform, ``seed``)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    axes = [lo[a] + (np.arange(int(round((hi[a] - lo[a]) / spacing))) + 0.5) * spacing for a in range(len(lo))]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))
    if jitter:
        pts += np.random.default_rng(seed).uniform(-jitter, jitter, pts.shape) * spacing
    return pts


# ------------------------------------------------------------------------------------------------
# timers around the resampling pieces

class Timers:
    PIECES = ("level_set", "isocontour", "per_cell", "nearest", "split", "merge")

    def __init__(self):
        self.t = {k: 0.0 for k in self.PIECES}

    def wrap(self, name, f):
        def g(*a, **kw):
            t0 = time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                self.t[name] += time.perf_counter() - t0
        return g

    @contextlib.contextmanager
    def active(self):
        saved = []
        targets = [(surface_particles, "particle_level_set", "level_set"),
                   (surface_particles, "isocontour", "isocontour"),
                   (surface_particles, "merge_facets_per_cell", "per_cell"),
                   (surface_particles, "cell_normals", "per_cell"),
                   (surface_particles, "nearest_particle", "nearest"),
                   (surface_step, "split", "split"), (surface_step, "merge", "merge")]
        for mod, attr, name in targets:
            f = getattr(mod, attr)
            saved.append((mod, attr, f))
            setattr(mod, attr, self.wrap(name, f))
        try:
            yield self
        finally:
            for mod, attr, f in saved:
                setattr(mod, attr, f)

    def total(self):
        return sum(self.t.values())


# ------------------------------------------------------------------------------------------------
# frequency fit

def fit_frequency(ts, qs, om_guess):
    """Angular frequency of a damped sinusoid a e^{−γt} sin(ω t + φ) + c fitted to (ts, qs)."""
    from scipy.optimize import curve_fit

    def f(t, a, g, w, ph, c):
        return a * np.exp(-g * t) * np.sin(w * t + ph) + c

    if len(ts) < 8:
        return float("nan"), float("nan"), float("nan")
    amp = float(np.abs(qs).max())
    best = None
    for w0 in (0.8 * om_guess, om_guess, 1.2 * om_guess):
        try:
            par, _ = curve_fit(f, ts, qs, p0=(amp, 0.0, w0, 0.0, 0.0), maxfev=20000)
        except (RuntimeError, ValueError):
            continue
        res = float(((f(ts, *par) - qs) ** 2).sum())
        if best is None or res < best[0]:
            best = (res, par)
    if best is None:
        return float("nan"), float("nan"), float("nan")
    res, par = best
    rel_res = math.sqrt(res / max(float((qs ** 2).sum()), 1e-300))
    return float(abs(par[2])), float(par[1]), rel_res


# ------------------------------------------------------------------------------------------------
# 3D l = 2 drop

def drop3d(nc: int, integrator: str, dt: float, periods: float = PERIODS, log=None,
           vfrac: float = NEWTON_VFRAC, newton_tol: float | None = None, newton_rtol: float = 0.5,
           warm: bool = True, surface_fix: str | None = None):
    """One run: R = nc cells; returns a dict of results (ω measured / analytic / the integrator's own
    reference: backward Euler atan(ω₀dt)/dt, the implicit midpoint rule 2 atan(ω₀dt/2)/dt; errors, timings).
    integrator : "explicit", "implicit" (backward Euler) or "midpoint".

    surface_fix : the implicit runs' 3D surface Hessian treatment; None: the exact blocks ("none")
    while the node masses outweigh their negative curvature (k dt² ≤ ρ dx³, where the Newton system
    stays positive definite), clamped eigenvalues ("clamp") beyond; both minimise the exact area."""
    dx = R_DROP / nc
    hs = solve_dt(integrator, dt)                          # the implicit solve's step
    if surface_fix is None:
        surface_fix = "none" if K * hs * hs <= RHO * dx ** 3 else "clamp"
    elif surface_fix == "auto":                 # the solver's choice (exact, or convex at large steps)
        from solver.surface.surface_step import auto_surface_fix
        surface_fix = auto_surface_fix(3, hs, dx, K, RHO)
    n = 2 * nc + 8
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    c = np.full(3, n * dx / 2)
    x = lattice(c - R_DROP, c + R_DROP, dx / 2)
    x = x[np.linalg.norm(x - c, axis=1) < R_DROP]
    p = Particles.create(x, RHO, vol0=(dx / 2) ** 3)
    # radius from the particle volume (lattice counting), used for the analytic frequency
    R = (3.0 * float(p.vol0.sum()) / (4.0 * math.pi)) ** (1.0 / 3.0)
    om0 = math.sqrt(L_MODE * (L_MODE - 1) * (L_MODE + 2) * K / (RHO * R ** 3))
    A = EPS * om0 / 2.0
    v_amp = 2 * A * R
    if newton_tol is None:
        newton_tol = vfrac * v_amp * dt / dx
    rel = p.x - c
    p.v[:, 0], p.v[:, 1], p.v[:, 2] = -A * rel[:, 0], -A * rel[:, 1], 2 * A * rel[:, 2]
    p.C[:] = np.diag([-A, -A, 2 * A])
    model = Model(grid, materials=(Material(density=RHO, bulk=LAMBDA, viscosity=0.0),), gravity=(0.0,) * 3,
                  walls=None, newton_max_iter=100, newton_tol=newton_tol, newton_rtol=newton_rtol)
    if integrator == "implicit":
        om_ref = math.atan(om0 * dt) / dt
        stepf = implicit_surface.step
    elif integrator == "midpoint":
        om_ref = 2.0 * math.atan(0.5 * om0 * dt) / dt
        stepf = implicit_surface.step
    else:
        om_ref = om0
        stepf = surface_step.step
    steps = int(math.ceil(periods * 2 * math.pi / om_ref / dt))
    timers = Timers()
    newton = []
    ts, qs = [0.0], [0.0]
    t = 0.0
    t0 = time.perf_counter()
    c0 = time.process_time()
    # one workspace for the run, as solver.integrators.driver.advance keeps within a frame (warm starts)
    ws = ImplicitWorkspace(model, p.n) if (integrator != "explicit" and warm) else None
    with timers.active():
        for i in range(steps):
            if integrator != "explicit":
                rep = {}
                p, info = stepf(model, p, dt, t, K, ws=ws, report=rep, surface_fix=surface_fix, integrator=integrator)
                newton.append(rep.get("newton", 0))
            else:
                p, info = stepf(model, p, dt, t, K)
            t += dt
            r = p.x - (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
            ts.append(t)
            qs.append(float((p.mass * (2 * r[:, 2] ** 2 - r[:, 0] ** 2 - r[:, 1] ** 2)).sum() / p.mass.sum()))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0          # CPU time of this process (steadier than wall on a shared machine)
    ts, qs = np.array(ts), np.array(qs)
    om, gamma, fit_res = fit_frequency(ts, qs, om_ref)
    out = {"nc": nc, "integrator": integrator, "dt": dt, "dt_cap": capillary_dt(RHO, dx, K), "steps": steps,
           "particles": p.n, "surface": info["surface"].n_surface, "R": R, "omega0": om0, "omega_ref": om_ref,
           "omega": om, "gamma": gamma, "fit_res": fit_res, "err": om / om_ref - 1.0, "err_vs_omega0": om / om0 - 1.0,
           "wall": wall, "cpu": cpu, "surface_fix": surface_fix, "timers": dict(timers.t), "resample": timers.total(),
           "newton_mean": float(np.mean(newton)) if newton else 0.0, "ts": ts, "qs": qs,
           "newton_tol": newton_tol, "newton_rtol": newton_rtol, "newton_vtol": newton_tol * dx / dt,
           "v_amp": v_amp}
    if log:
        log(f"  3D {integrator:8s} R={nc} cells dt={dt:.4g} s ({dt / out['dt_cap']:.2f} x cap): "
            f"{steps} steps, omega {om:.4f} vs {om_ref:.4f} ({out['err']:+.2%}), wall {wall:.1f} s, CPU {cpu:.1f} s, "
            f"resampling {out['resample'] / wall:.0%}" + (f", Newton {out['newton_mean']:.1f}/step, surface forms "
            f"{surface_fix}" if newton else ""))
    return out


def explicit_dt(nc: int) -> float:
    """Largest explicit step of the drop: min(capillary limit, acoustic limit of stable_dt)."""
    dx = R_DROP / nc
    model = Model(GridSpec((0.0,) * 3, dx, (8,) * 3), materials=(Material(density=RHO, bulk=LAMBDA),),
                  gravity=(0.0,) * 3, walls=None)
    from solver.integrators.explicit import stable_dt
    return min(0.5 * capillary_dt(RHO, dx, K), stable_dt(model, 0.0))
