"""3D backward Euler with surface tension at large steps (issue 4): the convex surrogate surface energy
ψ̃ = k dA ((σ1 + σ2)/2)² = k dA (|a1|² + |a2|² + 2 |a1 × a2|)/4 of :mod:`solver.terms.energy_surface`
(``surface_fix="convex"``).

Why: the exact area |a1 × a2| of the linear map F̂ = I + dt ∇v̂ loses area under in-plane shear
(1 − ε²), a negative curvature ≈ k dA dt² |∇N|² per node that outweighs the node mass ρ dx³ beyond
~2.5 × the capillary limit dt_c = sqrt(ρ dx³/(2π k)). Newton with clamped eigenvalues then slides
into folded surfaces (measured, cube of 8 dx, dx = 1/32, k = 1 N/m, first step: 7 / 24 Newton
iterations at 3 / 10 dt_c, iteration cap of 100 hit at 30 and 100 dt_c with the local area ratio
|cof(F̂) n| down to 6e-6); with the surrogate 4 / 4 / 4 / 5.

The fast tests check the surrogate itself (bounds the area from above, same value and force at
F̂ = I, convex: PSD Hessian, consistent derivatives); the slow one runs a perturbed ball at 100 dt_c.
"""
import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.terms.energy_surface import SurfaceEnergy, SurfaceTerm
from solver.errors import InputError
from solver.surface.surface_particles import sample_surface
from solver.surface.surface_step import capillary_dt


def _points(R=60, seed=3, scale=0.8):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(R, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    L = rng.normal(size=(R, 3, 3)) * scale     # [1/s], dt L = O(1): far from F̂ = I
    return n, rng.uniform(0.5, 1.5, R) * 1e-3, L, rng


def test_convex_surrogate_bounds_the_area_and_matches_it_at_rest():
    """ψ̃ ≥ ψ (AM–GM: (σ1 + σ2)²/4 ≥ σ1σ2) with equality for isotropic in-plane stretch; at F̂ = I
    (L = 0) value and gradient ∂ψ/∂L are those of the area (the capillary force is unchanged); an
    in-plane shear a1 = t1 + ε t2, a2 = t2 + ε t1, which the area sees as 1 − ε², costs (1 + 0) in ψ̃."""
    n, dA, L, rng = _points()
    dt, k = 0.7, 1.3
    cvx = SurfaceTerm(n, dA, k, dt, "convex")
    area = SurfaceTerm(n, dA, k, dt, "clamp")
    cvx.eval(L, 0)
    area.eval(L, 0)
    assert (cvx.psi >= area.psi).all() and (cvx.psi - area.psi).max() > 1e-3 * cvx.wk.max()
    Z = np.zeros_like(L)
    cvx.eval(Z, 1)
    area.eval(Z, 1)
    np.testing.assert_allclose(cvx.psi, cvx.wk, rtol=1e-14)
    np.testing.assert_allclose(cvx.S, area.S, rtol=0, atol=1e-14 * dt * cvx.wk.max())
    # isotropic in-plane stretch by (1 + e): ψ̃ = ψ = wk (1 + e)²
    e = 0.3
    Liso = np.einsum("ij,r->rij", np.eye(3), np.full(len(n), e / dt)) - np.einsum("ri,rj->rij", n, n) * (e / dt)
    cvx.eval(Liso, 0)
    area.eval(Liso, 0)
    np.testing.assert_allclose(cvx.psi, area.psi, rtol=1e-12)
    np.testing.assert_allclose(area.psi, cvx.wk * (1 + e) ** 2, rtol=1e-12)
    # in-plane shear: area 1 − ε², surrogate exactly 1 (no free area loss)
    eps = 0.2
    t1 = np.cross(n, rng.normal(size=n.shape))
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(n, t1)
    Lsh = (eps / dt) * (np.einsum("ri,rj->rij", t2, t1) + np.einsum("ri,rj->rij", t1, t2))
    cvx.eval(Lsh, 0)
    area.eval(Lsh, 0)
    np.testing.assert_allclose(area.psi, cvx.wk * (1 - eps ** 2), rtol=1e-12)
    np.testing.assert_allclose(cvx.psi, cvx.wk, rtol=1e-12)


def test_convex_surrogate_is_convex_with_consistent_derivatives():
    """The 6 × 6 blocks (exact Hessian of ψ̃, no eigenvalue fix) are PSD at random F̂ far from I
    (min eigenvalue ≥ −1e-12 wk, while the exact area's blocks reach −wk·O(1)); gradient and
    Hessian-vector product agree with central differences of ψ̃ and of the gradient."""
    n, dA, L, rng = _points(seed=5)
    dt = 0.7
    cvx = SurfaceTerm(n, dA, 1.0, dt, "convex")
    exact = SurfaceTerm(n, dA, 1.0, dt, "none")
    cvx.eval(L, 2)
    exact.eval(L, 2)
    lam = np.linalg.eigvalsh(cvx.H).min(axis=1) / cvx.wk
    lam_exact = np.linalg.eigvalsh(exact.H).min(axis=1) / exact.wk
    assert lam.min() > -1e-12 and lam_exact.min() < -0.3
    S0 = cvx.S.copy()
    dL = rng.normal(size=L.shape)
    h = 1e-6
    Ep = cvx.eval(L + h * dL, 1)
    Sp = cvx.S.copy()
    Em = cvx.eval(L - h * dL, 1)
    Sm = cvx.S.copy()
    assert (Ep - Em) / (2 * h) == pytest.approx(float((S0 * dL).sum()), rel=1e-7)
    cvx.eval(L, 2)
    hv = cvx.hvp(dL)
    np.testing.assert_allclose((Sp - Sm) / (2 * h), hv, rtol=0, atol=1e-7 * np.abs(hv).max())


def test_grid_form_refuses_the_convex_surrogate():
    """SurfaceEnergy is the area itself; asking it for the surrogate is an input error, not a silent
    Hessian/energy mismatch."""
    s = np.full((1, 3), 0.5)
    with pytest.raises(InputError):
        SurfaceEnergy(s, np.array([[0.0, 0.0, 1.0]]), 1e-3, 1.0, np.zeros(3), 0.1, (10, 10, 10), 0.1,
                      project="convex")


def _total_energy(q, dx, k, lam):
    """Kinetic (APIC, with the affine part) + k × area of a fresh level set + elastic λ/2 (J − 1)² V [J]."""
    ke = 0.5 * (q.mass * (q.v ** 2).sum(1)).sum() + 0.5 * (q.mass * (q.C ** 2).sum((1, 2))).sum() * dx * dx / 4
    area = sample_surface(q.x, dx, per_cell=True).total_area()
    return ke + k * area + (q.vol0 * lam / 2 * (q.J - 1) ** 2).sum()


@pytest.mark.slow
def test_perturbed_ball_at_a_hundred_times_the_capillary_limit_in_3d():
    """Ellipsoid of semi-axes (1.25, 1, 0.8) × 8 dx, dx = 1/32, k = 1 N/m (liquid-metal strength),
    λ = 1e4 Pa, η = 2 Pa s, zero gravity, dt = 100 × sqrt(ρ dx³/(2πk)) = 6.97 s, three steps: every
    Newton solve converges (cap 30), no NaN, the total energy (kinetic + surface + elastic) falls
    every step, linear momentum stays zero to round-off (the translation step of solver.integrators.implicit.solve) and the
    drop rounds without flinging particles. Measured: Newton 13 / 6 / 4, E 0.7978 → 0.7248 → 0.7166 →
    0.7146 J, aspect ratio 1.56 → 1.07, largest displacement 3.19 / 0.63 / 0.38 cells (step 1: the
    long-axis tips moving in coherently, median 1.7 cells). See the module docstring for the
    clamped-eigenvalue comparison."""
    from solver.integrators import implicit_surface

    dx, n, k, lam = 1.0 / 32, 28, 1.0, 1e4
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    c = np.full(3, n * dx / 2)
    R = 8 * dx
    x = lattice(c - 1.3 * R, c + 1.3 * R, dx / 2)
    ax = np.array([1.25, 1.0, 0.8]) * R
    p = Particles.create(x[(((x - c) / ax) ** 2).sum(1) < 1], 1000.0, vol0=(dx / 2) ** 3)
    model = Model(grid, materials=(Material(bulk=lam, viscosity=2.0),), gravity=(0.0,) * 3, walls=None,
                  newton_max_iter=30)
    dt = 100 * capillary_dt(1000.0, dx, k)

    def aspect(q):
        r = q.x - (q.mass[:, None] * q.x).sum(0) / q.mass.sum()
        ev = np.linalg.eigvalsh(np.einsum("p,pi,pj->ij", q.mass, r, r))
        return np.sqrt(ev[-1] / ev[0])

    E = [_total_energy(p, dx, k, lam)]
    a0 = aspect(p)
    newton, disp = [], []
    t = 0.0
    for i in range(3):
        x0 = p.x.copy()
        rep = {}
        p, info = implicit_surface.step(model, p, dt, t, k, report=rep, surface_fix="convex")
        t += dt
        assert np.isfinite(p.x).all() and np.isfinite(p.v).all() and np.isfinite(p.C).all()
        E.append(_total_energy(p, dx, k, lam))
        newton.append(rep["newton"])
        disp.append(np.abs(p.x - x0).max() / dx)
        P = np.abs((p.mass[:, None] * p.v).sum(0)).max()
        assert P < 1e-12 * p.mass.sum() * info["max_speed"], P
    E = np.array(E)
    print(f"100x ball: Newton {newton}, max displacement {np.round(disp, 2)} cells, E {np.round(E, 5)} J, "
          f"aspect {a0:.3f} -> {aspect(p):.3f}")
    assert (np.diff(E) < 0).all(), E
    assert max(disp) < 4.0               # half the radius: no particle is flung
    assert aspect(p) < 1.0 + 0.2 * (a0 - 1.0)


def _small_problem(factor, surface_fix, Rc=4.0):
    """The surface Problem (:func:`solver.integrators.implicit_surface.surface_problem`) of an off-centre ellipsoid of semi-axes (1.25, 1, 0.8) × Rc cells, dx = 1/32,
    k = 1 N/m, at dt = factor × the capillary limit."""
    from solver.integrators.implicit import ImplicitWorkspace
    from solver.integrators.implicit_surface import surface_problem
    from solver.surface.resample import split
    from solver.surface.surface_step import SurfaceOptions, make_surface

    dx, n = 1.0 / 32, 20
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    c = np.full(3, n * dx / 2) + np.array([0.3, 0.1, -0.2]) * dx
    R = Rc * dx
    x = lattice(c - 1.3 * R, c + 1.3 * R, dx / 2)
    p = Particles.create(x[(((x - c) / (np.array([1.25, 1.0, 0.8]) * R)) ** 2).sum(1) < 1], 1000.0,
                         vol0=(dx / 2) ** 3)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=2.0),), gravity=(0.0,) * 3, walls=None,
                  newton_max_iter=30)
    surf = make_surface(model, p, 1.0, 0.0, SurfaceOptions())
    q, _ = split(p, surf.s, surf.parent, dx)
    ws = ImplicitWorkspace(model, q.n)
    return surface_problem(model, q, factor * capillary_dt(1000.0, dx, 1.0), 0.0, ws, surf,
                           surface_fix=surface_fix)


def test_auto_picks_the_convex_surrogate_above_the_mass_dominated_range():
    """surface_fix="auto": the exact area with its exact Hessian blocks while k dt² < ρ dx³ (dt < √(2π)
    ≈ 2.5 × the capillary limit), the convex surrogate beyond; 2D always keeps the area."""
    from solver.integrators.implicit_surface import auto_surface_fix

    assert _small_problem(2.0, "auto", Rc=2.5).terms[-1].fix == "none"
    prob = _small_problem(3.0, "auto", Rc=2.5)
    surface, pressure = prob.terms[-1], prob.terms[-2]
    assert surface.name == "surface" and surface.fix == "convex" and surface.points.project == 4
    assert pressure.name == "pressure_geometric" and pressure.convex
    dx = 1.0 / 32
    assert auto_surface_fix(2, 100.0, dx, 1.0, 1000.0) == "clamp"
    assert auto_surface_fix(3, 0.99 * np.sqrt(1000.0 * dx ** 3), dx, 1.0, 1000.0) == "none"
    assert auto_surface_fix(3, 1.01 * np.sqrt(1000.0 * dx ** 3), dx, 1.0, 1000.0) == "convex"


def test_the_solve_conserves_momentum_where_the_newton_rule_cannot_see_it():
    """dt = 100 × the capillary limit, asymmetric drop, no walls: after Newton the net force Σ g =
    Σ m (v̂ − v*) exceeds tol × Σ m (the stopping rule weighs g by the Hessian diagonal, D/m ~ 1e5);
    the translation step of the solve (for terms that see ∇v̂ only), v̂ → v̂ − Σ g/Σ m, brings it to
    round-off and lowers E."""
    from solver.integrators.implicit import solve

    prob = _small_problem(100.0, "convex", Rc=3.0)
    trace = []
    v, rep = solve(prob, trace)
    M = prob.mass_total
    P0 = M * rep["translation"]           # |Σ g| before the translation step
    P = np.abs((prob.m[:, None] * (v - prob.vstar)).sum(0)).max()
    print(f"net momentum change: Newton {P0:.2e}, after translation {P:.2e} kg m/s (tol x M "
          f"{rep['tol'] * M:.2e}); Newton {rep['newton']}; dE {trace[-1] - trace[-2]:.2e} J")
    assert P0 > rep["tol"] * M
    assert P < 1e-12 * M * np.abs(v).max()
    assert trace[-1] <= trace[-2]
