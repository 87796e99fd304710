"""Explicit stepping with surface tension (solver.surface.surface_step): a 2D square drop rounds to a circle of
radius L/√π and stays stable; a drop with a k gradient in zero gravity keeps its centre of mass while
its surface flows toward higher k (Marangoni)."""
import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.surface.surface_particles import sample_surface
from solver.surface.surface_step import capillary_dt, step


def _enclosed(S):
    """Area (2D) enclosed by the surface particles: A = (1/d) Σ_r (s_r · n_r) dA_r (divergence theorem,
    exact for a closed polygon), and the radius of the circle with that area."""
    A = float(np.sum(np.sum(S.s * S.n, axis=1) * S.dA)) / 2.0
    return A, np.sqrt(A / np.pi)


def _roundness(p, dx):
    S = sample_surface(p.x, dx)
    com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    r = np.linalg.norm(S.s - com, axis=1)
    return S, float(r.std() / r.mean())


def _square_to_circle(dx, n, L_cells, T, eta, k=1.0, rho=1000.0, bulk=1e3):
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    L = L_cells * dx
    c = np.full(2, n * dx / 2)
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), rho, vol0=(dx / 2) ** 2)
    model = Model(grid, materials=(Material(density=rho, bulk=bulk, viscosity=eta),), gravity=(0.0, 0.0),
                  walls=None)
    dt = min(0.5 * capillary_dt(rho, dx, k), 0.8 * rho * dx * dx / (8 * eta), 0.5 * dx / model.max_sound_speed)
    steps = int(np.ceil(T / dt))
    S0, round0 = _roundness(p, dx)
    A0, _ = _enclosed(S0)
    vmax = []
    t = 0.0
    for i in range(steps):
        p, info = step(model, p, dt, t, k)
        t += dt
        vmax.append(info["max_speed"])
    S1, round1 = _roundness(p, dx)
    return p, L, A0, S1, round0, round1, np.array(vmax)


def test_square_drop_rounds_to_a_circle_and_stays_stable():
    """L = 16 dx square, k = 1 N/m, explicit steps at half the capillary limit, 1.5 capillary-viscous
    times: the contour becomes round (radius spread 10 % → < 1 %), its radius is L/√π within 2 %
    (the level set sits ~0.5 % inside the particle boundary and the Laplace pressure compresses the
    drop by k/(Rλ) ≈ 0.7 %), and the motion decays."""
    dx = 1.0 / 64
    p, L, A0, S1, round0, round1, vmax = _square_to_circle(dx, 40, 16, 1.5, eta=5.0)
    assert np.isfinite(p.x).all() and np.isfinite(p.v).all()
    A1, R1 = _enclosed(S1)
    print(f"roundness {round0:.3f} -> {round1:.4f}; R = {R1:.5f} m vs L/sqrt(pi) = {L / np.sqrt(np.pi):.5f} m; "
          f"vmax peak {vmax.max():.3g}, final {vmax[-1]:.3g} m/s")
    assert round0 > 0.08 and round1 < 0.01
    assert R1 == pytest.approx(L / np.sqrt(np.pi), rel=0.02)
    assert vmax[-1] < 0.2 * vmax.max()
    P = (p.mass[:, None] * p.v).sum(0)
    assert np.abs(P).max() < 1e-12 * p.mass.sum() * vmax.max()


@pytest.mark.slow
def test_square_drop_radius_within_one_percent_at_higher_resolution():
    """Full version: L = 32 dx; the final radius (of the contour, corrected by the mean J of the
    compressed drop) is within 1 % of L/√π."""
    dx = 1.0 / 128
    p, L, A0, S1, round0, round1, vmax = _square_to_circle(dx, 64, 32, 2.5, eta=5.0)
    A1, R1 = _enclosed(S1)
    J = np.average(p.J, weights=p.vol0)
    R_incompressible = R1 / np.sqrt(J)
    print(f"roundness {round0:.3f} -> {round1:.4f}; R = {R1:.5f} (J-corrected {R_incompressible:.5f}) vs "
          f"L/sqrt(pi) = {L / np.sqrt(np.pi):.5f}")
    assert round1 < 0.005
    assert R_incompressible == pytest.approx(L / np.sqrt(np.pi), rel=0.01)


def test_marangoni_drop_keeps_its_centroid_and_flows_toward_higher_k():
    """Zero gravity, k = k0 (1 + 0.5 (x − c_x)/R): the net force is zero, so the centre of mass stays
    put (to round-off), while the surface (top and bottom caps) moves toward +x (higher k) and the
    middle returns toward −x."""
    dx = 1.0 / 64
    n = 40
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    R = 10 * dx
    c = np.full(2, n * dx / 2)
    x = lattice(c - R, c + R, dx / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(dx / 2) ** 2)
    eta = 2.0
    model = Model(grid, materials=(Material(bulk=1e3, viscosity=eta),), gravity=(0.0, 0.0), walls=None)
    k = lambda s, t: 1.0 * (1 + 0.5 * (s[:, 0] - c[0]) / R)   # noqa: E731
    dt = min(0.5 * capillary_dt(1000.0, dx, 1.5), 0.8 * 1000 * dx * dx / (8 * eta))
    com0 = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    t = 0.0
    for i in range(40):
        p, info = step(model, p, dt, t, k)
        t += dt
    com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    rel = p.x - com
    caps = np.abs(rel[:, 1]) > 0.6 * R
    mid = np.abs(rel[:, 1]) < 0.3 * R
    vcap, vmid = p.v[caps, 0].mean(), p.v[mid, 0].mean()
    print(f"centroid shift {np.abs(com - com0).max() / dx:.1e} dx; surface v_x {vcap:.3e}, middle {vmid:.3e} m/s")
    assert np.abs(com - com0).max() < 1e-10 * dx
    assert vcap > 0.05 * info["max_speed"] and vmid < -0.05 * info["max_speed"]
    assert np.abs((p.mass[:, None] * p.v).sum(0)).max() < 1e-12 * p.mass.sum() * info["max_speed"]


def test_cube_drop_starts_rounding_in_3d_with_momentum_conserved():
    """3D, L = 8 dx cube, k = 1 N/m, one surface particle per cut cell: 30 explicit steps round it
    (radius spread 0.109 → < 0.05) with linear momentum zero to round-off."""
    dx = 1.0 / 32
    n = 24
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    L = 8 * dx
    c = np.full(3, n * dx / 2)
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), 1000.0, vol0=(dx / 2) ** 3)
    eta, k = 2.0, 1.0
    model = Model(grid, materials=(Material(bulk=1e3, viscosity=eta),), gravity=(0.0,) * 3, walls=None)
    dt = min(0.5 * capillary_dt(1000.0, dx, k), 0.8 * 1000 * dx * dx / (12 * eta), 0.5 * dx)
    com0 = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()

    def spread(q):
        S = sample_surface(q.x, dx, per_cell=True)
        r = np.linalg.norm(S.s - (q.mass[:, None] * q.x).sum(0) / q.mass.sum(), axis=1)
        return r.std() / r.mean()

    s0 = spread(p)
    t = 0.0
    for i in range(30):
        p, info = step(model, p, dt, t, k)
        t += dt
    s1 = spread(p)
    print(f"3D cube radius spread {s0:.3f} -> {s1:.3f}")
    assert np.isfinite(p.v).all() and s0 > 0.1 and s1 < 0.05
    com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    assert np.abs(com - com0).max() < 1e-10 * dx
    assert np.abs((p.mass[:, None] * p.v).sum(0)).max() < 1e-12 * p.mass.sum() * info["max_speed"]


def _implicit_square(dt_factor, T, eta=5.0, k=1.0, newton_max_iter=30):
    from solver.integrators import implicit_surface

    dx = 1.0 / 64
    n = 40
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    L = 16 * dx
    c = np.full(2, n * dx / 2)
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=eta),), gravity=(0.0, 0.0), walls=None,
                  newton_max_iter=newton_max_iter)
    dt = dt_factor * capillary_dt(1000.0, dx, k)
    P0 = 0.0
    t = 0.0
    lam = model.materials[0].bulk

    def total_energy(q):
        """Kinetic (APIC, with the affine part) + surface (k Σ dA of a fresh level set) + elastic [J]."""
        ke = 0.5 * (q.mass * (q.v ** 2).sum(1)).sum() + 0.5 * (q.mass * (q.C ** 2).sum((1, 2))).sum() * dx * dx / 4
        return ke + k * sample_surface(q.x, dx).total_area() + (q.vol0 * lam / 2 * (q.J - 1) ** 2).sum()

    surf_energy = [total_energy(p)]
    for i in range(int(np.ceil(T / dt))):
        rep = {}
        p, info = implicit_surface.step(model, p, dt, t, k, report=rep)
        t += dt
        surf_energy.append(total_energy(p))
    S1, round1 = _roundness(p, dx)
    P = np.abs((p.mass[:, None] * p.v).sum(0)).max()
    return p, L, S1, round1, P - P0, np.array(surf_energy), info


def test_implicit_square_drop_at_ten_times_the_capillary_limit():
    """Backward Euler with Ψ_σ in the incremental potential (solver.integrators.implicit_surface), dt = 10 × the
    explicit capillary limit sqrt(ρ dx³/(2πk)), k = 1 N/m: stable, round (spread < 1 %), the radius of
    the explicit run (L/√π within 2 %), momentum zero to the Newton tolerance."""
    p, L, S1, round1, P, Es, info = _implicit_square(10.0, 1.5)
    A1, R1 = _enclosed(S1)
    print(f"implicit 10x: roundness {round1:.4f}, R {R1:.5f} vs {L / np.sqrt(np.pi):.5f}, |P| {P:.1e}")
    assert np.isfinite(p.v).all() and round1 < 0.01
    assert R1 == pytest.approx(L / np.sqrt(np.pi), rel=0.02)
    assert P < 1e-6 * p.mass.sum() * 0.05
    # the total energy falls step by step; at rest it jitters by ~4e-5 of E (the surface is re-sampled
    # from a fresh level set every step, measured rise 3.5e-5 J of 0.87 J on the last step)
    assert Es[-1] < 0.92 * Es[0] and (np.diff(Es) <= 1e-4 * Es[0]).all(), Es


def test_implicit_square_drop_at_a_hundred_times_the_capillary_limit_is_stable():
    """dt = 100 × the capillary limit (two steps of 2.5 s), k = 1 N/m: no blow-up, no NaN, round, and
    the total energy (kinetic + surface + elastic) never rises (measured 0.9655, 0.8409, 0.8379, 0.8378 J
    over three steps).
    The radius is 5 % low: particles move ~2 dx per step along curved paths (advection volume loss).
    Newton needs 5 / 5 / 4 iterations for the three steps (measured)."""
    p, L, S1, round1, P, Es, info = _implicit_square(100.0, 4.0, newton_max_iter=100)
    A1, R1 = _enclosed(S1)
    print(f"implicit 100x: roundness {round1:.4f}, R {R1:.5f} vs {L / np.sqrt(np.pi):.5f}, vmax {info['max_speed']:.2e}")
    assert np.isfinite(p.v).all() and round1 < 0.01 and info["max_speed"] < 2e-2
    assert R1 == pytest.approx(L / np.sqrt(np.pi), rel=0.07)
    assert (np.diff(Es) <= 0.0).all(), Es
    assert Es[-1] < 0.9 * Es[0]


@pytest.mark.slow
@pytest.mark.parametrize("fix,factor,steps", [("clamp", 3.0, 4), ("gauss-newton", 10.0, 1), ("convex", 10.0, 2),
                                              ("convex", 100.0, 2)])
def test_implicit_cube_drop_in_3d(fix, factor, steps):
    """3D backward Euler with a definiteness-fixed surface Hessian: the cube rounds (spread 0.109 →
    < 0.02) with momentum zero to the Newton tolerance. Newton iterations of the first step
    (measured): clamped eigenvalues 7 at dt = 3 × the capillary limit, 24 at 10 ×, the cap of 100 at
    30 × and 100 × (the surface folds, see :mod:`solver.terms.energy_surface`); Gauss-Newton (X dropped)
    6 / 13; flipped eigenvalues (|λ|) 11 / 46; the convex surrogate energy ("convex") 4 / 4, 4 at
    30 ×, 5 at 100 ×."""
    from solver.integrators import implicit_surface

    dx = 1.0 / 32
    n = 24
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    L = 8 * dx
    c = np.full(3, n * dx / 2)
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), 1000.0, vol0=(dx / 2) ** 3)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=2.0),), gravity=(0.0,) * 3, walls=None,
                  newton_max_iter=100)
    dt = factor * capillary_dt(1000.0, dx, 1.0)
    t = 0.0
    for i in range(steps):
        p, info = implicit_surface.step(model, p, dt, t, 1.0, surface_fix=fix)
        t += dt
    S = sample_surface(p.x, dx, per_cell=True)
    r = np.linalg.norm(S.s - (p.mass[:, None] * p.x).sum(0) / p.mass.sum(), axis=1)
    assert np.isfinite(p.v).all() and r.std() / r.mean() < 0.02
    assert np.abs((p.mass[:, None] * p.v).sum(0)).max() < 1e-6 * p.mass.sum() * 0.1


def test_static_drop_laplace_pressure_2d():
    """A disc of radius R = 10 dx in zero gravity, backward Euler at 10 × the capillary limit: the
    drop's mean pressure p̄ = Σ V p / Σ V (V = V⁰J the particle volumes, p = −λ (J − 1)) is the Laplace
    jump k/R (R the contour's mean radius) within 2 % on every step after the start-up transient
    (steps 3–8), and the parasitic velocity stays below 2 % of the capillary velocity sqrt(k/(ρR)).

    Why the mean over the whole drop and not over the inner particles: the per-particle pressure is
    not a well-defined field in MPM. Its spread is as large as k/R itself (measured std 1.08 k/R at
    r < 7 dx after 8 steps) and sits almost entirely in the null space of the grid force
    f_i = Σ_p V_p p_p ∇N_i(x_p) (4 particles per cell, 2 force components per node): the RMS interior
    nodal force of the actual pressure is 2.3e-4 N against 9.4e-2 N for the same deviations shuffled
    over the particles. Nothing restores that pattern, so a sub-region mean (the earlier r < R/2: +2.0 %
    on step 5, drifting to +2.4 % by step 20) measures the noise. The level of the pressure is fixed
    only by the discrete virtual work of a uniform dilation v = εx (represented exactly by the
    quadratic B-splines): 2 Σ V p = k Σ_r dA_r, i.e. p̄ = k P/(2V), which is the 2D Laplace law for
    the drop as a whole. Measured (steps 3–8): p̄ R/k − 1 = −1.22 … −1.29 % against the contour radius
    (−0.57 … −0.63 % against the volume radius sqrt(V/π)); this is p̄ = k R_c/R_V² with the contour
    0.067 dx inside the particle volume (R_c = 0.9933 R_V, the level-set offset); step 1 −2.0 %,
    step 2 −0.7 % (start-up transient); parasitic speed 0.97 %. The inner-particle mean is printed for
    comparison only (+1.9 … +2.3 % on steps 3–8).
    """
    from solver.integrators import implicit_surface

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
    errs, errs_vol, errs_inner = [], [], []
    for i in range(8):
        p, info = implicit_surface.step(model, p, dt, t, k)
        t += dt
        com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
        S = sample_surface(p.x, dx, anchor=np.zeros(2))
        Rs = np.average(np.linalg.norm(S.s - com, axis=1), weights=S.dA)
        V = p.vol0 * p.J
        pr = -lam * (p.J - 1.0)
        dp = float(np.average(pr, weights=V))
        errs.append(dp * Rs / k - 1.0)
        errs_vol.append(dp * np.sqrt(V.sum() / np.pi) / k - 1.0)
        inner = np.linalg.norm(p.x - com, axis=1) < 0.5 * Rs
        errs_inner.append(float(pr[inner].mean()) * Rs / k - 1.0)
    v_cap = np.sqrt(k / (1000.0 * R))
    print(f"Laplace 2D, mean pressure vs k/R per step: contour R {np.round(errs, 4)}, volume R "
          f"{np.round(errs_vol, 4)}; inner-particle mean (not asserted) {np.round(errs_inner, 4)}; "
          f"parasitic max speed {info['max_speed'] / v_cap:.2%} of sqrt(k/(rho R))")
    assert np.abs(errs[2:]).max() < 0.02
    assert info["max_speed"] < 0.02 * v_cap


def test_no_surface_tension_skips_the_surface_work():
    """k == 0: the surface steps are exactly the plain explicit / implicit steps (no level set)."""
    from solver.integrators import explicit, implicit, implicit_surface

    dx = 1.0 / 32
    grid = GridSpec((0.0, 0.0), dx, (24, 24))
    c = np.full(2, 12 * dx)
    p = Particles.create(lattice(c - 4 * dx, c + 4 * dx, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    p.v[:] = np.random.default_rng(0).normal(size=p.v.shape) * 0.01
    model = Model(grid, materials=(Material(bulk=1e3),), gravity=(0.0, -9.81), walls=None)
    q, info = step(model, p, 1e-3, 0.0, 0.0)
    ref = p.copy()
    explicit.step(model, ref, 1e-3, 0.0)
    assert info["surface"] is None and np.array_equal(q.x, ref.x) and np.array_equal(q.v, ref.v)
    q, info = implicit_surface.step(model, p, 1e-2, 0.0, 0.0)
    ref = p.copy()
    implicit.step(model, ref, 1e-2, 0.0)
    assert info["surface"] is None and np.array_equal(q.x, ref.x) and np.array_equal(q.v, ref.v)


@pytest.mark.slow
def test_oscillating_drop_2d_frequency():
    """2D drop R = 10 dx, k = 1 N/m, η = 0, started with the n = 2 potential flow v = A (x, −y):
    the oscillation of Σ m (x² − y²) has ω within 2 % of the backward-Euler value atan(ω₀ dt)/dt,
    ω₀² = (n³ − n) k/(ρR³) (measured −1.51 % at dt = 0.1 s = 4 × the capillary limit, 24 Dec 2026; −1.6 % before
    the pressure geometric term of solver.integrators.implicit_surface)."""
    from solver.integrators import implicit_surface
    from validation import oscillation_2d as osc

    model, p = osc.disc()
    k, dt = 1.0, 0.1
    om0 = np.sqrt(6 * k / (1000.0 * osc.R ** 3))
    om_be = np.arctan(om0 * dt) / dt
    ts, ds = [], []
    t = 0.0
    for i in range(int(round(10.5 / dt))):
        p, info = implicit_surface.step(model, p, dt, t, k)
        t += dt
        ts.append(t)
        ds.append(osc.moment(p))
    ts, ds = np.array(ts), np.array(ds)
    i = np.flatnonzero(ds[:-1] * ds[1:] < 0)
    zc = ts[i] - ds[i] * (ts[i + 1] - ts[i]) / (ds[i + 1] - ds[i])
    om = np.pi / np.diff(zc).mean()
    print(f"oscillating drop: omega {om:.4f} vs analytic {om0:.4f} ({om / om0 - 1:+.2%}), "
          f"backward-Euler corrected {om_be:.4f} ({om / om_be - 1:+.2%})")
    assert len(zc) >= 3
    assert om == pytest.approx(om_be, rel=0.02)


def test_surface_problem_cg_uses_the_surface_hessian():
    """The compiled CG (solver.linalg.krylov.pcg) solves (P H P) x = −P g with H including the surface term,
    and takes the iterates of the NumPy reference loop through Problem.hessp."""
    from solver.integrators import implicit_surface
    from solver.integrators.implicit import ImplicitWorkspace, _pcg
    from solver.surface.resample import split

    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (32, 32))
    c = np.full(2, 16 * dx)
    p = Particles.create(lattice(c - 6 * dx, c + 6 * dx, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=1.0),), gravity=(0.0, 0.0), walls=None)
    surf = sample_surface(p.x, dx, k=1.0, anchor=np.zeros(2))
    q, _ = split(p, surf.s, surf.parent, dx)
    ws = ImplicitWorkspace(model, q.n)
    dt = 10 * capillary_dt(1000.0, dx, 1.0)
    prob = implicit_surface.surface_problem(model, q, dt, 0.0, ws, surf)
    v = prob.vstar.copy()
    g = prob.project(prob.gradient(v, hessian=True))
    Minv = prob.preconditioner()
    x, its, err = prob.pcg(g, Minv, 1e-14, 5000)
    res = prob.project(prob.hessp(x)) + g
    assert np.linalg.norm(res) < 1e-6 * np.linalg.norm(g)
    assert np.allclose(prob.cg_residual, -res, rtol=0, atol=1e-6 * np.linalg.norm(g))
    # the same iterates as the NumPy loop (to the CG's round-off, on a short solve)
    x_ref, it_ref, _, _ = _pcg(prob, g, Minv, 1e-10, 5000)
    x10, it10, _ = prob.pcg(g, Minv, 1e-10, 5000)
    assert abs(it10 - it_ref) <= 1
    np.testing.assert_allclose(x10, x_ref, rtol=1e-5, atol=1e-6 * np.abs(x_ref).max())
    # and the surface part matters: without it the same x does not solve the system
    surface = next(term for term in prob.terms if term.name == "surface")
    part = np.zeros_like(x)
    surface.add_hessp(prob, x, part)
    res0 = prob.project(prob.hessp(x) - part) + g
    assert np.linalg.norm(res0) > 1e-2 * np.linalg.norm(g)


@pytest.mark.slow
def test_static_drop_laplace_pressure_3d():
    """3D ball R = 10 dx, k = 1 N/m, backward Euler at 5 × the capillary limit: the mean inner
    pressure is 2k/R within 2 % once the start-up transient has passed (measured −0.24 … +0.22 % over
    steps 4–8, −2.2 % / +2.7 % on steps 1–2); the parasitic velocity (measured 7.1e-3 → 2.0e-3 m/s,
    2.5 % of sqrt(k/(ρR)) at the end) decays."""
    from solver.integrators import implicit_surface

    dx = 1.0 / 64
    n = 32
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    R = 10 * dx
    c = np.full(3, n * dx / 2)
    x = lattice(c - R, c + R, dx / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(dx / 2) ** 3)
    lam, k = 1e4, 1.0
    model = Model(grid, materials=(Material(bulk=lam, viscosity=1.0),), gravity=(0.0,) * 3, walls=None,
                  newton_max_iter=100)
    dt = 5 * capillary_dt(1000.0, dx, k)
    t = 0.0
    errs, speeds = [], []
    for i in range(8):
        p, info = implicit_surface.step(model, p, dt, t, k)
        t += dt
        com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
        S = info["surface"]
        Rs = np.average(np.linalg.norm(S.s - com, axis=1), weights=S.dA)
        inner = np.linalg.norm(p.x - com, axis=1) < 0.5 * Rs
        errs.append(float(np.mean(-lam * (p.J[inner] - 1.0))) * Rs / (2 * k) - 1)
        speeds.append(info["max_speed"])
    print(f"3D Laplace relative errors per step {np.round(errs, 4)}; parasitic speeds {np.array(speeds)}")
    assert np.abs(errs[3:]).max() < 0.02
    assert speeds[-1] < speeds[0] and speeds[-1] < 0.05 * np.sqrt(k / (1000.0 * R))


def _pressurised_disc_problem(pressure_geometric, R_cells=10, lam=1e4, k=1.0):
    """The surface Problem of a disc of R = R_cells dx at its Laplace compression J = 1 − k/(Rλ), at rest."""
    from solver.integrators import implicit_surface
    from solver.integrators.implicit import ImplicitWorkspace
    from solver.surface.resample import split

    dx = 1.0 / 64
    n = 2 * R_cells + 12
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    R = R_cells * dx
    c = np.full(2, n * dx / 2)
    x = lattice(c - R, c + R, dx / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(dx / 2) ** 2)
    p.J[:] = 1.0 - k / (R * lam)
    model = Model(grid, materials=(Material(bulk=lam, viscosity=0.0),), gravity=(0.0, 0.0), walls=None)
    surf = sample_surface(p.x, dx, k=k, anchor=np.zeros(2))
    q, _ = split(p, surf.s, surf.parent, dx)
    ws = ImplicitWorkspace(model, q.n)
    dt = 4 * capillary_dt(1000.0, dx, k)
    prob = implicit_surface.surface_problem(model, q, dt, 0.0, ws, surf, pressure_geometric=pressure_geometric)
    nodes = np.stack(np.unravel_index(prob.act, tuple(ws.shape)), 1) * dx + np.asarray(ws.origin)
    Rs = np.average(np.linalg.norm(surf.s - c, axis=1), weights=surf.dA)
    return prob, nodes - c, Rs, dt, k


def test_pressure_geometric_term_gives_the_mode_its_incremental_stiffness():
    """The step's incremental stiffness of the n = 2 mode v̂ = a G x, G = diag(1, −1), of a disc at its
    Laplace pressure. The linear map I + dt a G loses area (det = 1 − h², h = dt a), so the contour's
    length grows only by π R h²/2, a third of the area-preserving ellipse's 3π R h²/2; the pressure's
    second-order volume term (solver.integrators.implicit_surface, Ψ_p = −Σ V p (det F̂ − 1 − tr(F̂ − I))) adds the
    missing π k R h². Checked: d²(Ψ_σ + Ψ_p)/dh² = 3π k R within 3 % with the term, ≈ π k R (within
    10 %) without; and the gradient of the full E matches its finite difference."""
    out = {}
    for geo in (True, False):
        prob, xn, Rs, dt, k = _pressurised_disc_problem(geo)
        G = np.diag([1.0, -1.0])
        mode = xn @ G.T

        def E(h):
            v = prob.vstar + (h / dt) * mode
            e = prob.energy_parts(v)
            return e["surface"] + e.get("pressure_geometric", 0.0)

        hh = 2e-3
        out[geo] = (E(hh) - 2 * E(0.0) + E(-hh)) / hh ** 2 / (np.pi * k * Rs)
        if geo:
            rng = np.random.default_rng(1)
            v = prob.vstar + 0.01 * rng.normal(size=prob.vstar.shape)
            dv = rng.normal(size=v.shape) * 1e-3
            g = prob.gradient(v)
            eps = 1e-3
            fd = (prob.energy(v + eps * dv) - prob.energy(v - eps * dv)) / (2 * eps)
            assert float((g * dv).sum()) == pytest.approx(fd, rel=1e-5)
    print(f"n = 2 incremental stiffness / (pi k R): with the pressure term {out[True]:.4f}, without {out[False]:.4f}")
    assert out[True] == pytest.approx(3.0, rel=0.03)
    assert out[False] == pytest.approx(1.0, rel=0.1)


@pytest.mark.parametrize("d", [2, 3])
def test_pressure_geometric_exact_hessian_is_the_finite_difference_of_its_gradient(d):
    """PressureGeometric(exact_hessian=True): the Hessian product of the compiled CG's bulk kernel at
    L̂ = 0 (v̂ a uniform translation) equals the central difference of the gradient to round-off (Ψ_p
    is a cubic in v̂, its gradient a quadratic: the central difference has no truncation error), and
    the default PSD form differs from it (the rotational and volumetric parts it drops)."""
    from solver.integrators.implicit import ImplicitWorkspace, Problem
    from solver import terms

    dx, R, lam = 1.0 / 32, 5.0 / 32, 1e4
    n = 20
    grid = GridSpec((0.0,) * d, dx, (n,) * d)
    c = np.full(d, n * dx / 2)
    x = lattice(c - R, c + R, dx / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(dx / 2) ** d)
    rng = np.random.default_rng(4)
    p.J[:] = 1.0 - rng.uniform(0.5e-3, 2e-3, p.n)          # positive pressures of varied size
    model = Model(grid, materials=(Material(bulk=lam, viscosity=0.0),), gravity=(0.0,) * d, walls=None)
    dt = 0.02
    out = {}
    for exact in (True, False):
        ws = ImplicitWorkspace(model, p.n)
        prob = Problem(model, p, dt, 0.0, ws,
                       terms.material_terms(model) + [terms.PressureGeometric(exact_hessian=exact)])
        v0 = np.zeros_like(prob.vstar) + rng.normal(size=d)[None, :]     # L̂ = 0
        prob.gradient(v0, hessian=True)
        dv = rng.normal(size=v0.shape)
        Hdv = prob.hessp(dv)
        eps = 1e-2
        fd = (prob.gradient(v0 + eps * dv) - prob.gradient(v0 - eps * dv)) / (2 * eps)
        geo_part = Hdv - prob.m[:, None] * dv
        out[exact] = np.abs(Hdv - fd).max() / np.abs(geo_part).max()
    print(f"d = {d}: |H dv − FD| / |H dv − m dv|: exact {out[True]:.2e}, PSD {out[False]:.2e}")
    assert out[True] < 1e-9
    assert out[False] > 1e-6


@pytest.mark.parametrize("d", [2, 3])
def test_pressure_geometric_kernel_equals_the_determinant_formula(d):
    """Ψ_p and its stress from the compiled kernel against NumPy's det and cofactor (adjugate)."""
    from solver.terms import pressure_geometric_eval
    rng = np.random.default_rng(3)
    n, dt = 50, 0.01
    L = rng.normal(size=(n, d, d)) * 10.0
    w = rng.uniform(-1.0, 1.0, n)
    S = np.empty((n, d, d))
    e = pressure_geometric_eval(L, w, dt, True, S)
    F = np.eye(d)[None] + dt * L
    det = np.linalg.det(F)
    assert e == pytest.approx(-float((w * (det - 1.0 - dt * np.trace(L, axis1=1, axis2=2))).sum()), rel=1e-12)
    cof = det[:, None, None] * np.linalg.inv(F).transpose(0, 2, 1)
    np.testing.assert_allclose(S, -(w * dt)[:, None, None] * (cof - np.eye(d)[None]), rtol=1e-9, atol=1e-14)
