"""Surface energy Ψ_σ = Σ k dA |cof(F̂) n|: gradient and Hessian-vector product against central finite
differences, PSD projection in 3D, invariances (momentum conservation of the force), the explicit force
formula, the area of a sampled circle/sphere, and the Marangoni direction of a k gradient."""
import numpy as np
import pytest

from solver import GridSpec
from solver.grid import transfer
from solver.terms.energy_surface import SurfaceEnergy
from solver.surface.surface_particles import isocontour, sample_surface


def _random_energy(dim, project=True, seed=0, R=12):
    rng = np.random.default_rng(seed)
    dx = 0.1
    shape = (10,) * dim
    s = rng.uniform(0.3, 0.6, (R, dim))
    n = rng.normal(size=(R, dim))
    n /= np.linalg.norm(n, axis=1)[:, None]
    dA = rng.uniform(0.5, 1.0, R) * dx ** (dim - 1)
    k = rng.uniform(0.5, 2.0, R)
    E = SurfaceEnergy(s, n, dA, k, np.zeros(dim), dx, shape, dt=0.05, project=project)
    v = rng.normal(size=shape + (dim,))       # large enough that F̂ is far from I
    return E, v, rng


def test_gradient_matches_central_differences(dim):
    E, v, rng = _random_energy(dim)
    e, g = E.value_and_gradient(v)
    assert e == pytest.approx(E.value(v), rel=1e-14)
    h = 1e-6
    for trial in range(3):
        dv = rng.normal(size=v.shape)
        fd = (E.value(v + h * dv) - E.value(v - h * dv)) / (2 * h)
        assert (g * dv).sum() == pytest.approx(fd, rel=1e-7, abs=1e-12)
    # componentwise on the nodes that carry gradient
    idx = np.argwhere(np.abs(g) > 0)[:: max(1, len(np.argwhere(np.abs(g) > 0)) // 20)]
    for i in idx:
        e_i = np.zeros_like(v)
        e_i[tuple(i)] = 1.0
        fd = (E.value(v + h * e_i) - E.value(v - h * e_i)) / (2 * h)
        assert g[tuple(i)] == pytest.approx(fd, rel=1e-5, abs=1e-9 * np.abs(g).max())


def test_hessian_vector_product_matches_differences_of_the_gradient(dim):
    E, v, rng = _random_energy(dim, project=False)
    E.linearize(v)
    h = 1e-6
    for trial in range(3):
        dv = rng.normal(size=v.shape)
        Hv = E.hvp(dv)
        fd = (E.gradient(v + h * dv) - E.gradient(v - h * dv)) / (2 * h)
        assert np.abs(Hv - fd).max() <= 1e-6 * np.abs(fd).max()
    # symmetric: <a, H b> = <b, H a>
    a, b = rng.normal(size=v.shape), rng.normal(size=v.shape)
    assert (a * E.hvp(b)).sum() == pytest.approx((b * E.hvp(a)).sum(), rel=1e-12)


def test_2d_hessian_is_psd_and_3d_needs_and_gets_the_definiteness_fix(dim):
    E, v, rng = _random_energy(dim, project=False, seed=1, R=40)
    E.linearize(v)
    lam = np.linalg.eigvalsh(E.H)
    if dim == 2:
        assert lam.min() >= -1e-14 * lam.max()          # convex in 2D
    else:
        assert lam.min() < -1e-3 * lam.max()            # the 3D energy is not convex
    for fix in ("abs", "gauss-newton"):
        Ef, _, _ = _random_energy(dim, project=fix, seed=1, R=40)
        Ef.linearize(v)
        lam_f = np.linalg.eigvalsh(Ef.H)
        assert lam_f.min() >= -1e-12 * lam_f.max(), fix
    Ep, _, _ = _random_energy(dim, project=True, seed=1, R=40)
    Ep.linearize(v)
    lam_p = np.linalg.eigvalsh(Ep.H)
    assert lam_p.min() >= -1e-12 * lam_p.max()
    for trial in range(5):
        dv = rng.normal(size=v.shape)
        assert (dv * Ep.hvp(dv)).sum() >= 0.0
    if dim == 2:
        assert np.allclose(E.H, Ep.H)
    else:   # the fix only removes the negative part: H_proj − H is PSD
        diff = np.linalg.eigvalsh(Ep.H - E.H)
        assert diff.min() >= -1e-12 * lam_p.max()


def _nodes(shape, dx):
    return np.stack(np.meshgrid(*[np.arange(m) * dx for m in shape], indexing="ij"), -1)


def test_force_is_translation_and_rotation_invariant(dim):
    """Σ_i ∂Ψ/∂x̂_i = 0 and Σ_i x̂_i × ∂Ψ/∂x̂_i = 0 at any v̂: the surface force conserves linear and
    angular momentum on the grid."""
    E, v, rng = _random_energy(dim)
    g = E.gradient(v) / E.dt                              # ∂Ψ/∂x̂
    xh = _nodes(E.shape[:-1], E.dx) + E.dt * v
    scale = np.abs(g).sum()
    assert np.all(np.abs(g.reshape(-1, dim).sum(0)) <= 1e-13 * scale)
    if dim == 2:
        tau = (xh[..., 0] * g[..., 1] - xh[..., 1] * g[..., 0]).sum()
    else:
        tau = np.cross(xh, g).reshape(-1, 3).sum(0)
    assert np.all(np.abs(tau) <= 1e-13 * scale * np.abs(xh).max())


def test_explicit_force_is_the_surface_stress(dim):
    """f_i = −Σ_r k dA (I − n nᵀ) ∇N_i(s_r), checked against an independent NumPy evaluation."""
    E, v, rng = _random_energy(dim, R=3)
    f = E.explicit_force()
    assert np.allclose(f, -E.gradient(np.zeros_like(v)) / E.dt, rtol=1e-12, atol=1e-15)
    ref = np.zeros_like(f)
    for r in range(E.s.shape[0]):
        st = [transfer.bspline_weights(E.s[r, a] / E.dx) for a in range(dim)]
        P = np.eye(dim) - np.outer(E.n[r], E.n[r])
        for off in np.ndindex(*(3,) * dim):
            grad = np.array([np.prod([(st[b][2][off[b]] / E.dx if b == a else st[b][1][off[b]])
                                      for b in range(dim)]) for a in range(dim)])
            node = tuple(st[a][0] + off[a] for a in range(dim))
            ref[node] -= E.wk[r] * P @ grad
    assert np.allclose(f, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())


def test_dilation_work_is_the_laplace_pressure_work(dim):
    """Along a uniform dilation v̂_i = x_i − c (∇v = I), dΨ/dε = (d − 1) Ψ: a surface grows by
    (d − 1) dR / R, the virtual work of the Laplace pressure."""
    E, v, rng = _random_energy(dim)
    u = _nodes(E.shape[:-1], E.dx) - 0.45
    g0 = E.gradient(np.zeros_like(v))
    assert (g0 * u).sum() == pytest.approx((dim - 1) * E.dt * E.wk.sum(), rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3], ids=["2d", "3d"])
def test_energy_of_a_sampled_circle_or_sphere(dim):
    """Ψ_σ(v̂ = 0) of a circle / sphere of radius R = 10 dx, sampled from its signed distance on a
    level-set grid of spacing h = dx / 2, is 2πR k / 4πR² k within 1 % (measured: 0.02 % / 0.07 %)."""
    dx = 0.01
    R = 10 * dx
    h = dx / 2
    ax = np.arange(-int(0.14 / h), int(0.14 / h) + 1) * h
    X = np.stack(np.meshgrid(*[ax] * dim, indexing="ij"), -1)
    phi = np.linalg.norm(X, axis=-1) - R
    s, n, dA = isocontour(phi, np.full(dim, ax[0]), h)
    c = np.full(dim, 0.25)
    grid = GridSpec((0.0,) * dim, dx, (52,) * dim)
    k = 0.073
    E = SurfaceEnergy(s + c, n, dA, k, grid.origin, dx, grid.shape, dt=1e-3)
    exact = k * (2 * np.pi * R if dim == 2 else 4 * np.pi * R * R)
    assert E.value(np.zeros(grid.shape + (dim,))) == pytest.approx(exact, rel=1e-2)
    assert abs(E.value(np.zeros(grid.shape + (dim,))) / exact - 1) < 2e-3
    # outward normals
    assert (np.sum(n * s, axis=1) > 0).all()


def test_marangoni_force_points_to_higher_k():
    """A circle with k increasing along +x: on the top and bottom of the circle (tangent ≈ x) the
    tangential force points toward higher k, while the total force stays zero."""
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (64, 64))
    c = np.array([0.5, 0.5])
    R = 10 * dx
    ax = np.arange(-28, 29) * dx / 2
    X = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1)
    s, n, dA = isocontour(np.linalg.norm(X, axis=-1) - R, np.array([ax[0], ax[0]]), dx / 2)
    s = s + c
    k0 = 0.07
    k = k0 * (1 + 2.0 * (s[:, 0] - c[0]) / R)
    f = SurfaceEnergy(s, n, dA, k, grid.origin, dx, grid.shape, dt=1e-3).explicit_force()
    f_uniform = SurfaceEnergy(s, n, dA, k0, grid.origin, dx, grid.shape, dt=1e-3).explicit_force()
    X = _nodes(grid.shape, dx) - c
    caps = np.abs(X[..., 1]) > 0.7 * R
    fm = f - f_uniform                                    # the part due to the gradient of k
    assert fm[caps][:, 0].sum() > 0.2 * np.abs(fm[caps]).sum()
    assert np.abs(f.reshape(-1, 2).sum(0)).max() < 1e-13 * np.abs(f).sum()
    print('Marangoni share of cap force along +x:', fm[caps][:, 0].sum() / np.abs(fm[caps]).sum())


def test_per_point_form_matches_the_grid_form(dim):
    """SurfaceTerm (functions of L_r = ∇v̂(s_r)) composed with the compact-node stencil table, gather
    and scatter gives the same value, gradient and Hessian-vector product as SurfaceEnergy, and its
    block diagonal equals the Hessian's node-diagonal blocks."""
    from solver.terms.energy_surface import SurfaceTerm, surface_gather, surface_scatter, surface_stencil

    E, v, rng = _random_energy(dim, project=True)
    R = E.s.shape[0]
    shape = np.asarray(E.shape[:-1], np.int64)
    node_idx = np.arange(int(np.prod(shape)), dtype=np.int64)      # every node active
    S3 = 3 ** dim
    idx = np.empty((R, S3), np.int64)
    gw = np.empty((R, S3, dim))
    surface_stencil(E.s, E.origin, E.dx, shape, node_idx, idx, gw)
    term = SurfaceTerm(E.n, E.dA, E.k, E.dt, project=True)
    vc = np.ascontiguousarray(v.reshape(-1, dim))
    L = np.empty((R, dim, dim))
    surface_gather(vc, idx, gw, L)
    val = term.eval(L, want=2)
    assert val == pytest.approx(E.value(v), rel=1e-13)
    g = np.zeros_like(vc)
    surface_scatter(term.S, idx, gw, g)
    assert np.allclose(g, E.gradient(v).reshape(-1, dim), rtol=1e-12, atol=1e-15)
    E.linearize(v)
    dv = rng.normal(size=v.shape)
    dL = np.empty((R, dim, dim))
    surface_gather(np.ascontiguousarray(dv.reshape(-1, dim)), idx, gw, dL)
    hv = np.zeros_like(vc)
    surface_scatter(term.hvp(dL), idx, gw, hv)
    assert np.allclose(hv, E.hvp(dv).reshape(-1, dim), rtol=1e-10, atol=1e-14)
    D = term.diag(idx, gw, np.zeros((vc.shape[0], dim, dim)))
    for i in np.unique(idx[idx >= 0])[::7]:
        for a in range(dim):
            e = np.zeros_like(vc)
            e[i, a] = 1.0
            col = E.hvp(e.reshape(v.shape)).reshape(-1, dim)[i]
            assert np.allclose(D[i, :, a], col, rtol=1e-10, atol=1e-14 * np.abs(D).max())
    # the integrator's own gather (solver.grid.implicit_grid) gives the same L
    from solver.grid import implicit_grid as ig
    L2 = np.empty_like(L)
    ig.gather_grad(vc, idx, gw, L2)
    assert np.allclose(L2, L, rtol=1e-14, atol=1e-14)
