"""Implicit energies: value, gradient and Hessian-vector product against central finite differences.

Each energy (J-based liquid, fixed-corotated solid, Newtonian viscosity) is isolated by the material
table, evaluated through :class:`solver.integrators.implicit.Problem` on a random particle state (random v, C, J,
F) at random grid velocities, in 2D and 3D, float64.
"""
import numpy as np
import pytest

from solver import GridSpec, Material, Model, Particles
from solver.integrators.implicit import ImplicitWorkspace, Problem


pytestmark = pytest.mark.usefixtures("one_thread")

ENERGIES = {
    "liquid": (Material(bulk=2e4),),
    "solid": (Material(kind="solid", bulk=1.5e4, mu=1e4),),
    "viscous": (Material(bulk=1e-9, viscosity=5.0),),
    "mixed": (Material(bulk=2e4, viscosity=2.0), Material(kind="solid", bulk=1e4, mu=2e4, viscosity=1.0)),
}


def _problem(dim, mats, seed=0, F_scale=0.3, project=False, n=150, dt=0.01):
    rng = np.random.default_rng(seed)
    dx = 0.1
    grid = GridSpec((0.0,) * dim, dx, (12,) * dim)
    x = rng.uniform(0.4, 0.8, (n, dim))
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** dim, with_F=True)
    p.material[:] = rng.integers(0, len(mats), n)
    p.F[:] = np.eye(dim) + F_scale * rng.normal(size=(n, dim, dim))
    p.J[:] = rng.uniform(0.8, 1.2, n)
    p.v[:] = rng.normal(size=(n, dim))
    p.C[:] = rng.normal(size=(n, dim, dim))
    model = Model(grid, materials=mats, gravity=(0.0,) * dim, walls=None)
    prob = Problem(model, p, dt, 0.0, ImplicitWorkspace(model, p.n), project=project)
    v = prob.vstar + rng.normal(size=prob.vstar.shape)
    return prob, v, rng


@pytest.mark.parametrize("name", list(ENERGIES))
def test_gradient_matches_central_differences(dim, name):
    prob, v, rng = _problem(dim, ENERGIES[name])
    g = prob.gradient(v)
    parts = prob.energy_parts(v)
    assert parts["elastic" if name != "viscous" else "viscous"] > 0
    for trial in range(3):
        dv = rng.normal(size=v.shape)
        h = 1e-6
        fd = (prob.energy(v + h * dv) - prob.energy(v - h * dv)) / (2 * h)
        an = float((g * dv).sum())
        assert abs(fd - an) <= 1e-7 * (abs(an) + np.abs(g).sum() * np.abs(dv).max()), (fd, an)


@pytest.mark.parametrize("name", list(ENERGIES))
def test_hessian_vector_product_matches_central_differences(dim, name):
    prob, v, rng = _problem(dim, ENERGIES[name], seed=1)
    prob.gradient(v, hessian=True)
    dv = rng.normal(size=v.shape)
    Hd = prob.hessp(dv)
    h = 1e-6
    fd = (prob.gradient(v + h * dv) - prob.gradient(v - h * dv)) / (2 * h)
    assert np.abs(fd - Hd).max() <= 1e-6 * np.abs(Hd).max()
    # the fused kernel used by CG equals the separate gather / per-energy / scatter kernels
    np.testing.assert_allclose(Hd, prob.hessp_unfused(dv), rtol=1e-12, atol=1e-12 * np.abs(Hd).max())


def test_block_diagonal_is_the_diagonal_of_the_hessian(dim):
    prob, v, rng = _problem(dim, ENERGIES["mixed"], seed=2, project=True)
    prob.gradient(v, hessian=True)
    D = prob.block_diag()
    for i in range(0, prob.m.size, 5):
        for b in range(dim):
            e = np.zeros_like(v)
            e[i, b] = 1.0
            np.testing.assert_allclose(prob.hessp(e)[i], D[i, :, b], rtol=1e-12, atol=1e-12 * np.abs(D[i]).max())


def test_definiteness_fix_gives_a_symmetric_psd_hessian_equal_to_the_exact_one_where_that_is_spd(dim):
    # strongly deformed, partly inverted solids: the exact Hessian is indefinite, the fixed one is not
    prob, v, rng = _problem(dim, ENERGIES["solid"], seed=3, F_scale=0.8, project=True)
    prob.gradient(v, hessian=True)
    curv = []
    for trial in range(20):
        a = rng.normal(size=v.shape)
        b = rng.normal(size=v.shape)
        Ha = prob.hessp(a)
        assert abs((b * Ha).sum() - (a * prob.hessp(b)).sum()) <= 1e-10 * np.abs(Ha).sum()
        # remove the (positive) inertia to look at the elastic part alone
        curv.append(float((a * Ha).sum() - (prob.m[:, None] * a * a).sum()))
    assert min(curv) >= -1e-9 * max(abs(c) for c in curv)
    # in a mildly stretched state (σ > 1, small λ) the exact Hessian is already PSD: the fix is a no-op
    rot = np.linalg.qr(np.random.default_rng(4).normal(size=(dim, dim)))[0]
    mild, v2, _ = _problem(dim, (Material(kind="solid", bulk=1e3, mu=1e4),), seed=5, F_scale=0.0, project=True)
    mild_exact, _, _ = _problem(dim, (Material(kind="solid", bulk=1e3, mu=1e4),), seed=5, F_scale=0.0)
    stretch = rot @ np.diag(np.linspace(1.1, 1.3, dim)) @ rot.T
    for pr in (mild, mild_exact):
        pr.p.F[:] = stretch
        pr.F = pr.p.F
        pr.gradient(np.zeros_like(v2), hessian=True)   # at v̂ = 0 the state is F itself
    a = np.random.default_rng(6).normal(size=v2.shape)
    np.testing.assert_allclose(mild.hessp(a), mild_exact.hessp(a), rtol=1e-10, atol=1e-10 * np.abs(mild.hessp(a)).max())


def test_compiled_pcg_matches_the_reference_python_pcg(dim):
    from solver.integrators.implicit import _pcg
    prob, v, rng = _problem(dim, ENERGIES["mixed"], seed=7, project=True)
    g = prob.project(prob.gradient(v, hessian=True))
    Minv = prob.preconditioner()
    x_ref, it_ref = _pcg(prob, g, Minv, 1e-8, 200)[:2]
    x, it, _ = prob.pcg(g, Minv, 1e-8, 200)
    assert abs(it - it_ref) <= 1
    np.testing.assert_allclose(x, x_ref, rtol=1e-6, atol=1e-8 * np.abs(x_ref).max())
    # and it solved the (SPD) Newton system
    assert np.abs(prob.hessp(x) + g).max() <= 1e-4 * np.abs(g).max()


def test_implicit_gradient_at_rest_is_dt_times_the_explicit_stress(dim):
    """The implicit energy's gradient at ∇v̂ = 0 is the explicit force impulse: S = dt V⁰ τ(F, J)
    (liquid and fixed-corotated rows; viscosity contributes nothing at ∇v̂ = 0)."""
    from solver.terms.materials import material_stress
    prob, v, rng = _problem(dim, ENERGIES["mixed"], seed=8)
    p = prob.p
    L = np.zeros((p.n, dim, dim))
    S = np.zeros_like(L)
    from solver.terms import energy_elastic as el
    el.elastic_eval(L, p.J, prob.F, p.vol0, p.material, prob.table, prob.dt, 1, 0, np.empty(p.n), S,
                    prob.U, prob.V, prob.Hs, prob.pair, prob.c)
    tau = np.empty_like(S)
    material_stress(p.J, p.F, np.zeros_like(p.C), p.vol0, p.material, prob.table, tau)
    solid = prob.table[p.material, 3] > 0.5
    # solids use det F, liquids the tracked J: the same when J = det F
    np.testing.assert_allclose(S[~solid], prob.dt * tau[~solid], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(S[solid], prob.dt * tau[solid], rtol=1e-10, atol=1e-12 * np.abs(tau).max())
