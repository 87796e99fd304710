"""B-spline weights and APIC transfers: partition of unity, linear reproduction, exact conservation."""
import numpy as np
import pytest

from solver import GridSpec, Particles
from solver.grid import transfer


@pytest.mark.parametrize("xi", np.linspace(3.0, 4.0, 11))
def test_bspline_partition_of_unity_and_linear_reproduction(xi):
    base, w, g = transfer.bspline_weights(xi)
    nodes = base + np.arange(3)
    assert abs(w.sum() - 1.0) < 1e-14
    assert abs((w * nodes).sum() - xi) < 1e-13          # reproduces linear functions
    assert abs(g.sum()) < 1e-14                           # gradient of a constant is zero
    assert abs((g * nodes).sum() - 1.0) < 1e-13           # gradient of x is one
    assert (w >= 0).all()
    # the gradient is the derivative of the weights (central differences)
    h = 1e-6
    wp = transfer.bspline_weights(xi + h)[1]
    wm = transfer.bspline_weights(xi - h)[1]
    if transfer.bspline_weights(xi + h)[0] == base == transfer.bspline_weights(xi - h)[0]:
        assert np.allclose((wp - wm) / (2 * h), g, atol=1e-7)


def _random_state(dim, n=400, seed=1):
    rng = np.random.default_rng(seed)
    dx = 0.1
    grid = GridSpec((0.0,) * dim, dx, (16,) * dim)
    x = rng.uniform(0.4, 1.1, (n, dim))
    p = Particles.create(x, 1000.0, vol0=rng.uniform(0.5, 1.5, n) * (dx / 2) ** dim)
    p.v[:] = rng.normal(size=(n, dim))
    p.C[:] = rng.normal(size=(n, dim, dim)) * 5.0
    return grid, p


def _p2g(grid, p, dt=0.0, stress=None):
    d = grid.dim
    G = np.zeros(grid.shape + (d + 1,))
    origin = np.asarray(grid.origin)
    order, starts, blocks, cptr = transfer.sort_particles(p.x, origin, 1.0 / grid.dx,
                                                          np.asarray(grid.shape, np.int64), transfer.BLOCK)
    st = np.zeros((p.n, d, d)) if stress is None else stress
    kern = transfer.p2g_3d if d == 3 else transfer.p2g_2d
    kern(p.x, p.v, p.C, p.mass, st, order, starts, blocks, cptr, origin, grid.dx, dt, G)
    return G


def _node_positions(grid):
    axes = [grid.origin[a] + grid.dx * np.arange(grid.shape[a]) for a in range(grid.dim)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1)


def angular_momentum_particles(p, dx):
    """Σ_p m_p (x_p × v_p + ε : (C_p D_p)ᵀ), D_p = dx²/4 I (APIC's angular momentum)."""
    m = p.mass
    B = p.C * dx * dx / 4.0
    if p.dim == 2:
        return float(np.sum(m * (p.x[:, 0] * p.v[:, 1] - p.x[:, 1] * p.v[:, 0] + B[:, 1, 0] - B[:, 0, 1])))
    L = np.cross(p.x, p.v)
    L[:, 0] += B[:, 2, 1] - B[:, 1, 2]
    L[:, 1] += B[:, 0, 2] - B[:, 2, 0]
    L[:, 2] += B[:, 1, 0] - B[:, 0, 1]
    return (m[:, None] * L).sum(axis=0)


def angular_momentum_grid(grid, G):
    X = _node_positions(grid)
    mv = G[..., 1:1 + grid.dim]
    if grid.dim == 2:
        return float(np.sum(X[..., 0] * mv[..., 1] - X[..., 1] * mv[..., 0]))
    return np.cross(X, mv).reshape(-1, 3).sum(axis=0)


def test_p2g_conserves_mass_momenta_and_reproduces_linear_fields(dim):
    grid, p = _random_state(dim)
    G = _p2g(grid, p)
    assert abs(G[..., 0].sum() - p.mass.sum()) <= 1e-12 * p.mass.sum()
    P = (p.mass[:, None] * p.v).sum(axis=0)
    scale = np.abs(p.mass[:, None] * p.v).sum()
    assert np.all(np.abs(G[..., 1:1 + dim].reshape(-1, dim).sum(axis=0) - P) <= 1e-12 * scale)
    Lp = angular_momentum_particles(p, grid.dx)
    Lg = angular_momentum_grid(grid, G)
    lscale = np.sum(p.mass * np.linalg.norm(p.x, axis=1) * np.linalg.norm(p.v, axis=1))
    assert np.all(np.abs(np.asarray(Lg) - np.asarray(Lp)) <= 1e-12 * lscale)
    # mass-weighted centre of grid mass equals the particles' centre of mass (linear reproduction)
    X = _node_positions(grid)
    cg = (G[..., 0:1] * X).reshape(-1, dim).sum(axis=0) / G[..., 0].sum()
    cp = (p.mass[:, None] * p.x).sum(axis=0) / p.mass.sum()
    assert np.allclose(cg, cp, rtol=0, atol=1e-13)


def test_round_trip_conserves_mass_and_both_momenta(dim):
    grid, p = _random_state(dim, seed=7)
    m0 = p.mass.sum()
    P0 = (p.mass[:, None] * p.v).sum(axis=0)
    L0 = angular_momentum_particles(p, grid.dx)
    G = _p2g(grid, p)
    m = G[..., 0]
    G[..., 1:] = np.where(m[..., None] > 0, G[..., 1:] / np.where(m > 0, m, 1.0)[..., None], 0.0)
    F = np.zeros((0, dim, dim))
    kern = transfer.g2p_3d if dim == 3 else transfer.g2p_2d
    kern(G, p.x, p.v, p.C, p.J, F, np.asarray(grid.origin), grid.dx, 0.0, np.zeros(p.n))
    scale = np.abs(p.mass[:, None] * p.v).sum()
    assert abs(p.mass.sum() - m0) == 0.0
    assert np.all(np.abs((p.mass[:, None] * p.v).sum(axis=0) - P0) <= 1e-12 * scale)
    L1 = angular_momentum_particles(p, grid.dx)
    lscale = np.sum(p.mass * np.linalg.norm(p.x, axis=1) * np.linalg.norm(p.v, axis=1))
    assert np.all(np.abs(np.asarray(L1) - np.asarray(L0)) <= 1e-12 * lscale)


def test_force_impulse_conserves_momenta_for_symmetric_stress(dim):
    """Σ_i f_i = 0 and Σ_i x_i × f_i = 0 for any symmetric particle stress (Σ_i x_i ∇w_ipᵀ = I)."""
    grid, p = _random_state(dim, seed=3)
    rng = np.random.default_rng(5)
    S = rng.normal(size=(p.n, dim, dim))
    S = S + S.transpose(0, 2, 1)
    p.v[:] = 0
    p.C[:] = 0
    G = _p2g(grid, p, dt=1.0, stress=S)
    f = G[..., 1:1 + dim].reshape(-1, dim)
    fscale = np.abs(S).sum() / grid.dx
    assert np.all(np.abs(f.sum(axis=0)) <= 1e-12 * fscale)
    L = np.asarray(angular_momentum_grid(grid, G))
    assert np.all(np.abs(L) <= 1e-12 * fscale * 2.0)


def test_sort_groups_particles_by_colour_without_shared_nodes(dim):
    grid, p = _random_state(dim, n=2000, seed=11)
    origin = np.asarray(grid.origin)
    order, starts, blocks, cptr = transfer.sort_particles(p.x, origin, 1.0 / grid.dx,
                                                          np.asarray(grid.shape, np.int64), transfer.BLOCK)
    assert sorted(order.tolist()) == list(range(p.n))
    assert cptr[-1] == len(blocks)
    base = np.floor((p.x - origin) / grid.dx - 0.5).astype(int)
    for c in range(len(cptr) - 1):
        touched = {}
        for k in blocks[cptr[c]:cptr[c + 1]]:
            nodes = set()
            for j in range(starts[k], starts[k + 1]):
                b = base[order[j]]
                for off in np.ndindex(*(3,) * dim):
                    nodes.add(tuple(b + np.array(off)))
            for nd in nodes:
                assert touched.setdefault(nd, k) == k, "two blocks of one colour write the same node"


def test_liquid_g2p_matches_the_general_g2p_and_conserves_momenta():
    grid, p = _random_state(3, seed=13)
    G = _p2g(grid, p)
    m = G[..., 0]
    G[..., 1:] = np.where(m[..., None] > 0, G[..., 1:] / np.where(m > 0, m, 1.0)[..., None], 0.0)
    q = p.copy()
    origin = np.asarray(grid.origin)
    transfer.g2p_3d(G, p.x, p.v, p.C, p.J, np.zeros((0, 3, 3)), origin, grid.dx, 1e-3, np.zeros(p.n))
    transfer.g2p_liquid_3d(G, q.x, q.v, q.C, q.J, origin, grid.dx, 1e-3, np.zeros(q.n))
    for k in ("x", "v", "C"):
        np.testing.assert_array_equal(getattr(p, k), getattr(q, k), err_msg=k)
    np.testing.assert_allclose(q.J, p.J, rtol=1e-14)
    # with dt = 0 the liquid kernel is an exact APIC round trip too
    r = q.copy()
    G2 = _p2g(grid, r)
    m2 = G2[..., 0]
    G2[..., 1:] = np.where(m2[..., None] > 0, G2[..., 1:] / np.where(m2 > 0, m2, 1.0)[..., None], 0.0)
    La = angular_momentum_particles(r, grid.dx)
    transfer.g2p_liquid_3d(G2, r.x, r.v, r.C, r.J, origin, grid.dx, 0.0, np.zeros(r.n))
    lscale = np.sum(r.mass * np.linalg.norm(r.x, axis=1) * np.linalg.norm(r.v, axis=1))
    assert np.all(np.abs(np.asarray(angular_momentum_particles(r, grid.dx)) - np.asarray(La)) <= 1e-12 * lscale)


def test_fused_liquid_p2g_matches_stress_then_p2g():
    from solver import Material, Model
    from solver.terms.materials import liquid_stress
    grid, p = _random_state(3, seed=17)
    p.J[:] = 1.0 + 0.05 * np.random.default_rng(2).normal(size=p.n)
    table = Model(grid, materials=(Material(bulk=3e4, viscosity=0.5),)).material_table()
    S = np.zeros((p.n, 3, 3))
    liquid_stress(p.J, p.C, p.vol0, p.material, table, S)
    G1 = _p2g(grid, p, dt=1e-3, stress=S)
    G2 = np.zeros_like(G1)
    origin = np.asarray(grid.origin)
    order, starts, blocks, cptr = transfer.sort_particles(p.x, origin, 1.0 / grid.dx,
                                                          np.asarray(grid.shape, np.int64), transfer.BLOCK)
    transfer.p2g_liquid_3d(p.x, p.v, p.C, p.mass, p.J, p.vol0, p.material, table, order, starts, blocks,
                           cptr, origin, grid.dx, 1e-3, G2)
    np.testing.assert_allclose(G2, G1, rtol=0, atol=1e-13 * np.abs(G1).max())
