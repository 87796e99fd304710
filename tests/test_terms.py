"""solver.terms / solver.integrators.driver: the incremental potential as a list of energy terms, one driver.

What could break when terms become a list: a term left out or doubled, a term without a compiled
product taking a different path, the surface stage's split/merge not conserving what it conserved as
its own integrator, bad names not named.
"""
import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, InputError, Material, Model, Particles, terms
from solver.integrators import driver, implicit
from solver.integrators.implicit import ImplicitWorkspace, Problem
from solver.integrators.implicit_surface import surface_problem
from solver.surface.resample import split
from solver.surface.surface_step import SurfaceOptions, SurfaceStage, capillary_dt, make_surface

pytestmark = pytest.mark.usefixtures("one_thread")


def _disc(viscosity=0.5, n=28, R_cells=6):
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    c = np.full(2, n * dx / 2) + np.array([0.3, -0.2]) * dx
    x = lattice(c - R_cells * dx, c + R_cells * dx, dx / 2)
    x = x[np.linalg.norm(x - c, axis=1) < R_cells * dx]
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 2)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=viscosity),), gravity=(0.0, 0.0), walls=None)
    return model, p, dx


def test_unknown_duplicate_and_missing_terms_are_named():
    model, p, _ = _disc()
    ws = ImplicitWorkspace(model, p.n)
    with pytest.raises(InputError, match=r"unknown energy term 'adhesion'; the terms are band_line, contact_hold, "
                                         r"elastic, pressure_geometric, surface, viscous, wall_traction, wetting, "
                                         r"wetting_hysteresis$"):
        terms.make("adhesion")
    with pytest.raises(InputError, match=r"needs the 'elastic' term"):
        Problem(model, p, 1e-3, 0.0, ws, [terms.Viscous()])
    with pytest.raises(InputError, match=r"'viscous' term exactly when a material has a viscosity"):
        Problem(model, p, 1e-3, 0.0, ws, [terms.Elastic()])
    with pytest.raises(InputError, match=r"appears twice"):
        Problem(model, p, 1e-3, 0.0, ws, [terms.Elastic(), terms.Viscous(), terms.make("pressure_geometric"),
                                          terms.make("pressure_geometric")])
    with pytest.raises(InputError, match=r"must be a solver.terms.Term"):
        Problem(model, p, 1e-3, 0.0, ws, [terms.Elastic(), terms.Viscous(), object()])
    assert [t.name for t in terms.material_terms(model)] == ["elastic", "viscous"]


class _SlowSurface(terms.SurfaceTension):
    """The surface term without its compiled product: the Problem must fall back to the NumPy CG."""

    name = "slow_surface"

    def surface_product(self):
        return None


def test_a_term_without_a_compiled_product_takes_the_numpy_cg_to_the_same_solution():
    model, p, dx = _disc()
    surf = make_surface(model, p, 1.0, 0.0, SurfaceOptions())
    q, _ = split(p, surf.s, surf.parent, dx)
    dt = 5 * capillary_dt(1000.0, dx, 1.0)
    fast = surface_problem(model, q, dt, 0.0, ImplicitWorkspace(model, q.n), surf)
    slow = Problem(model, q, dt, 0.0, ImplicitWorkspace(model, q.n),
                   terms.material_terms(model) + [terms.PressureGeometric(), _SlowSurface(surf)])
    v = fast.vstar.copy()
    g1 = fast.project(fast.gradient(v, hessian=True))
    g2 = slow.project(slow.gradient(v, hessian=True))
    np.testing.assert_allclose(g2, g1, rtol=1e-12, atol=1e-12 * np.abs(g1).max())
    x1, it1, _ = fast.pcg(g1, fast.preconditioner(), 1e-10, 2000)
    x2, it2, _ = slow.pcg(g2, slow.preconditioner(), 1e-10, 2000)
    assert it1 > 3 and abs(it1 - it2) <= max(1, 0.02 * it1)     # long solves: round-off order of sums
    np.testing.assert_allclose(x2, x1, rtol=1e-5, atol=1e-6 * np.abs(x1).max())
    v1, r1 = implicit.solve(fast)
    v2, r2 = implicit.solve(slow)
    assert r1["newton"] == r2["newton"]
    # the same solution to the solver's tolerance: each one is converged for the other problem too (the
    # velocity error estimate of its gradient; two Newton iterations since the forcing cap of 0.1 leave
    # 4e-5 relative between the two CG loops' iterates in the stiff directions that estimate discounts)
    for prob, v in ((fast, v2), (slow, v1)):
        g = prob.project(prob.gradient(v, hessian=True))
        assert prob.velocity_error(g, prob.preconditioner()) <= r1["tol"]
    np.testing.assert_allclose(v2, v1, rtol=1e-4, atol=1e-4 * np.abs(v1).max())
    parts = slow.energy_parts(v2)
    assert set(parts) == {"inertia", "elastic", "viscous", "pressure_geometric", "slow_surface"}


@pytest.mark.parametrize("integrator", ["explicit", "implicit", "midpoint"])
def test_the_driver_with_a_surface_stage_conserves_mass_momentum_and_ids(integrator):
    model, p, dx = _disc()
    p.v[:, 0] = 0.02                                   # a drifting drop: momentum must be kept exactly
    M0 = p.mass.sum()
    P0 = (p.mass[:, None] * p.v).sum(0)
    ids0 = np.sort(p.ids)
    st = driver.advance(model, p, 0.0, 0.02, integrator=integrator, stages=[SurfaceStage(1.0)])
    ev = [e for e in st.events if e["event"] == "surface_step"]
    assert len(ev) == st.steps >= 1 and all(e["surface_particles"] > 0 for e in ev)
    assert integrator == "explicit" or all("newton" in e for e in ev)
    assert p.mass.sum() == pytest.approx(M0, rel=1e-13)
    np.testing.assert_allclose((p.mass[:, None] * p.v).sum(0), P0, rtol=0, atol=1e-10 * M0 * 0.02)
    assert np.array_equal(np.sort(p.ids), ids0)


def test_the_driver_refuses_bad_integrators_and_surface_laws():
    model, p, _ = _disc()
    with pytest.raises(InputError, match=r"integrator must be one of explicit, implicit, midpoint, got 'rk4'"):
        driver.advance(model, p, 0.0, 0.01, integrator="rk4")
    with pytest.raises(InputError, match=r"surface tension k must be positive and finite \[N/m\], got -1.0"):
        SurfaceStage(-1.0)
    with pytest.raises(InputError, match=r"surface_fix must be"):
        SurfaceStage(1.0, surface_fix="exact-ish")
