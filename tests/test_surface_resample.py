"""Conservative resampling (Chen et al. 2021): split and merge conserve mass, linear and APIC angular
momentum to round-off; Hyde 2020's massless surface particles lose momentum through the surface force
on massless grid nodes."""
import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.surface import resample
from solver.terms.energy_surface import SurfaceEnergy
from solver.surface.surface_step import SurfaceOptions, step
from test_solver_transfer import angular_momentum_particles


def _totals(p, dx):
    m = p.mass.sum()
    P = (p.mass[:, None] * p.v).sum(axis=0)
    L = np.atleast_1d(angular_momentum_particles(p, dx))
    return m, P, L


def _scales(p, dx):
    pscale = (p.mass * np.linalg.norm(p.v, axis=1)).sum()
    B = np.abs(p.C).sum(axis=(1, 2)) * dx * dx / 4.0
    lscale = (p.mass * (np.linalg.norm(p.x, axis=1) * np.linalg.norm(p.v, axis=1) + B)).sum()
    return pscale, lscale


def _random(dim, n=300, R=500, seed=3):
    rng = np.random.default_rng(seed)
    dx = 0.05
    x = rng.uniform(0.2, 0.8, (n, dim))
    p = Particles.create(x, 1000.0, vol0=rng.uniform(0.5, 1.5, n) * (dx / 2) ** dim)
    p.v[:] = rng.normal(size=(n, dim))
    p.C[:] = rng.normal(size=(n, dim, dim)) * 10.0
    p.J[:] = rng.uniform(0.9, 1.1, n)
    parent = rng.integers(0, n // 3, R)                    # many parents with several children
    s = p.x[parent] + rng.normal(size=(R, dim)) * 0.5 * dx
    return dx, p, s, parent, rng


def _assert_conserved(a, b, dx, tol=1e-12):
    m0, P0, L0 = _totals(a, dx)
    m1, P1, L1 = _totals(b, dx)
    pscale, lscale = _scales(a, dx)
    assert abs(m1 - m0) <= tol * m0
    assert np.all(np.abs(P1 - P0) <= tol * pscale), (P1 - P0) / pscale
    assert np.all(np.abs(L1 - L0) <= tol * lscale), (L1 - L0) / lscale


def test_split_conserves_mass_and_both_momenta(dim):
    dx, p, s, parent, _ = _random(dim)
    q, smap = resample.split(p, s, parent, dx)
    assert q.n == p.n + 2 * s.shape[0]
    _assert_conserved(p, q, dx)
    # every child of parent j has m_j / (2|Π_j| + 1); balance particles mirror s through x_p
    cnt = smap.children_count()
    assert np.allclose(q.mass[:p.n], p.mass / cnt, rtol=1e-15)
    R = s.shape[0]
    assert np.allclose(q.x[p.n + R:], 2 * p.x[parent] - s)
    assert np.array_equal(q.v[p.n:p.n + R], p.v[parent]) and np.array_equal(q.C[p.n + R:], p.C[parent])
    assert abs(q.vol0.sum() - p.vol0.sum()) <= 1e-12 * p.vol0.sum()


def test_merge_conserves_mass_and_both_momenta_for_random_children(dim):
    dx, p, s, parent, rng = _random(dim)
    q, smap = resample.split(p, s, parent, dx)
    # what G2P + advection might do: every child gets its own velocity, affine matrix and position
    q.v += rng.normal(size=q.v.shape)
    q.C += rng.normal(size=q.C.shape) * 10.0
    q.x += rng.normal(size=q.x.shape) * 0.1 * dx
    q.J += rng.normal(size=q.J.shape) * 0.01
    r = resample.merge(q, smap)
    assert r.n == p.n
    _assert_conserved(q, r, dx)
    assert np.array_equal(r.ids, p.ids) and np.array_equal(r.material, p.material)
    # merged position is the children's centre of mass
    com = np.zeros_like(r.x)
    np.add.at(com, np.r_[np.arange(p.n), parent, parent], q.mass[:, None] * q.x)
    assert np.allclose(r.x, com / r.mass[:, None], rtol=0, atol=1e-14)


def test_split_then_merge_is_the_identity(dim):
    dx, p, s, parent, _ = _random(dim)
    q, smap = resample.split(p, s, parent, dx, extra=None)
    r = resample.merge(q, smap)
    for k in ("x", "v", "J", "mass", "vol0"):
        assert np.allclose(getattr(r, k), getattr(p, k), rtol=1e-13, atol=1e-13), k
    # C picks up the round-off of Σ m_k v (x_k − x*)ᵀ · 4/dx² (|v| ~ 1, 4/dx² = 1600 /m²)
    assert np.allclose(r.C, p.C, rtol=1e-13, atol=1e-11)


def test_extra_intensive_fields_are_copied_and_mass_averaged(dim):
    dx, p, s, parent, rng = _random(dim)
    T = rng.uniform(280, 320, p.n)
    q, smap, ex = resample.split(p, s, parent, dx, extra={"T": T})
    assert np.array_equal(ex["T"][p.n:p.n + s.shape[0]], T[parent])
    ex["T"] = ex["T"] + rng.normal(size=q.n)
    r, mex = resample.merge(q, smap, extra=ex)
    heat0 = (q.mass * ex["T"]).sum()
    assert abs((r.mass * mex["T"]).sum() - heat0) <= 1e-12 * heat0


def test_massless_baseline_adds_no_mass():
    dx, p, s, parent, _ = _random(2)
    q, smap = resample.split(p, s, parent, dx, mode="massless")
    assert q.n == p.n + s.shape[0] and (q.mass[p.n:] == 0).all()
    _assert_conserved(p, q, dx)
    r = resample.merge(q, smap)
    assert r.n == p.n


def _blob(dim, dx):
    """A non-symmetric blob (a square with a bump) at 2 particles per cell per axis, off the grid
    lattice by 0.3 dx and jittered, as particles are after a few steps."""
    c = np.full(dim, 0.5 + 0.3 * dx)
    L = 8 * dx
    x = lattice(c - L / 2, c + L / 2, dx / 2)
    bump = lattice(c + np.r_[L / 2, 0.0, 0.0][:dim] - dx, c + np.r_[L / 2 + 3 * dx, 2 * dx, 2 * dx][:dim], dx / 2)
    x = np.concatenate([x, bump])
    return x + np.random.default_rng(1).uniform(-0.1, 0.1, x.shape) * dx


@pytest.mark.parametrize("method", ["smooth", "union"])
@pytest.mark.parametrize("dim", [2, 3], ids=["2d", "3d"])
def test_surface_tension_step_conserves_momenta_only_with_conservative_resampling(dim, method):
    """One explicit step with surface tension (a spatially varying k), no gravity, no walls: with the
    conservative split every node that receives surface force has mass, and the whole step (split,
    P2G, force, G2P, merge) conserves linear and angular momentum to round-off. With Hyde 2020's
    massless surface particles the force on massless nodes is dropped: momentum changes."""
    dx = 1.0 / 32
    grid = GridSpec((0.0,) * dim, dx, (32,) * dim)
    model = Model(grid, materials=(Material(bulk=1e3),), gravity=(0.0,) * dim, walls=None)
    x = _blob(dim, dx)
    rng = np.random.default_rng(0)
    p0 = Particles.create(x, 1000.0, vol0=(dx / 2) ** dim)
    p0.v[:] = rng.normal(size=p0.v.shape) * 0.01
    k = lambda s, t: 0.5 + 5.0 * (s[:, 0] - 0.5)          # noqa: E731  Marangoni-type gradient
    dt = 1e-3
    err = {}
    m0, P0, L0 = _totals(p0, dx)
    for mode in ("conservative", "massless"):
        r, info = step(model, p0.copy(), dt, 0.0, k, opts=SurfaceOptions(method=method, resampling=mode))
        m1, P1, L1 = _totals(r, dx)
        # scales: the momentum dt Σ|f_i| and angular momentum dt Σ|x_i||f_i| the surface force delivers
        f = SurfaceEnergy.from_surface(info["surface"], grid, dt).explicit_force()
        xn = np.linalg.norm(np.stack(np.meshgrid(*[np.arange(32) * dx] * dim, indexing="ij"), -1), axis=-1)
        fn = np.linalg.norm(f, axis=-1)
        assert m1 == pytest.approx(m0, rel=1e-14)
        err[mode] = (np.abs(P1 - P0).max() / (dt * fn.sum()), np.abs(L1 - L0).max() / (dt * (xn * fn).sum()))
    print(f"{dim}D {method}: momentum change / surface impulse (linear, angular): conservative "
          f"{err['conservative'][0]:.1e}, {err['conservative'][1]:.1e}; massless "
          f"{err['massless'][0]:.1e}, {err['massless'][1]:.1e}")
    assert err["conservative"][0] < 1e-12 and err["conservative"][1] < 1e-12, err
    assert err["massless"][0] > 1e-8 and err["massless"][1] > 1e-8, err
    assert min(err["massless"]) > 1e4 * max(err["conservative"]), err
