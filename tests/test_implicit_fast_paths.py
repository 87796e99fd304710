"""The implicit integrator's fast paths against its general code.

* inviscid liquids: the fused gradient + Hessian-diagonal pass and the d-unrolled Hessian-vector
  product inside the compiled CG equal the general per-energy kernels;
* quadratic energies: the decrease ½ (g·x − r·x) predicted from the CG residual equals the
  energy difference E(v + x) − E(v), and −r is the new projected gradient;
* constraints: the compiled projectors are orthogonal projectors onto the complement of the node's
  wall and collider normals, with the wall velocity imposed in the constrained directions.
"""
import numpy as np
import pytest

from solver import GridSpec, Material, Model, Particles
from solver.integrators import implicit_constraints as ic
from solver.integrators.implicit import STICKY, SLIP, ImplicitWorkspace, Problem, _pcg


pytestmark = pytest.mark.usefixtures("one_thread")


def _liquid_problem(dim, seed=0, n=200, walls="sticky"):
    rng = np.random.default_rng(seed)
    dx = 0.1
    grid = GridSpec((0.0,) * dim, dx, (10,) * dim)
    x = rng.uniform(0.2, 0.8, (n, dim))          # reaches into the wall band: constrained nodes
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** dim)
    p.J[:] = rng.uniform(0.9, 1.1, n)
    p.v[:] = rng.normal(size=(n, dim))
    p.C[:] = rng.normal(size=(n, dim, dim))
    model = Model(grid, materials=(Material(bulk=3e4),), walls=walls)
    prob = Problem(model, p, 0.01, 0.0, ImplicitWorkspace(model, p.n))
    v = prob.feasible(prob.vstar + rng.normal(size=prob.vstar.shape))
    return prob, v, rng


def test_fused_liquid_gradient_and_diagonal_equal_the_general_kernels(dim):
    prob, v, _ = _liquid_problem(dim)
    assert prob.liquid_only and prob.cnode.size > 0
    g_fast = prob.gradient(v, hessian=True)
    D_fast = prob.block_diag()
    c_fast = prob.c.copy()
    g_gen = prob.gradient(v)                       # per-energy evaluation + scatter
    prob.liquid_only = False
    prob.gradient(v, hessian=True)
    D_gen = prob.block_diag()                      # the general elastic_diag kernel
    np.testing.assert_allclose(g_fast, g_gen, rtol=1e-12, atol=1e-12 * np.abs(g_gen).max())
    np.testing.assert_allclose(D_fast, D_gen, rtol=1e-12, atol=1e-12 * np.abs(D_gen).max())
    np.testing.assert_allclose(c_fast, prob.c, rtol=1e-14)


def test_liquid_cg_equals_the_reference_pcg_through_the_general_hessian_product(dim):
    prob, v, _ = _liquid_problem(dim, seed=1)
    g = prob.project(prob.gradient(v, hessian=True))
    Minv = prob.preconditioner()
    x, it, _ = prob.pcg(g, Minv, 1e-9, 300)        # liquid_hvp inside the compiled loop
    x_ref, it_ref = _pcg(prob, g, Minv, 1e-9, 300)[:2]  # NumPy loop over the general hessp_fused
    assert it > 3 and abs(it - it_ref) <= 1
    np.testing.assert_allclose(x, x_ref, rtol=1e-6, atol=1e-8 * np.abs(x_ref).max())


def test_quadratic_decrease_from_the_cg_residual_is_the_energy_difference(dim):
    prob, v, _ = _liquid_problem(dim, seed=2)
    assert prob.quadratic
    g = prob.project(prob.gradient(v, hessian=True))
    Minv = prob.preconditioner()
    for maxit in (2, 6, 50):                       # also for a CG stopped early
        x, it, _ = prob.pcg(g, Minv, 0.0, maxit)
        r = prob.cg_residual
        predicted = 0.5 * float((g * x).sum() - (r * x).sum())
        actual = prob.energy(v + x) - prob.energy(v)
        assert predicted < 0.0
        assert predicted == pytest.approx(actual, rel=1e-8, abs=1e-12 * prob.energy(v))
        g_new = prob.project(prob.gradient(v + x))
        np.testing.assert_allclose(-r, g_new, rtol=1e-7, atol=1e-9 * np.abs(g).max())


def test_projectors_remove_every_active_normal_and_impose_the_wall_velocity():
    rng = np.random.default_rng(3)
    d = 3
    # node 0: floor (slip) + a tilted moving collider (slip); node 1: separating wall switched off;
    # node 2: two walls, one sticky; node 4: three faces of a corner (slip)
    n_floor = np.array([0.0, 0.0, 1.0])
    n_tilt = np.array([0.6, 0.0, 0.8])
    k_node = np.array([0, 0, 1, 2, 2, 4, 4, 4])
    k_n = np.array([n_floor, n_tilt, [1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0], [0, 1.0, 0],
                    [0, 0, 1.0]])
    k_kind = np.array([SLIP, SLIP, 2, SLIP, STICKY, SLIP, SLIP, SLIP])
    k_mu = np.array([0.3, 0.5, 0.1, 0.2, 0.9, 0.0, 0.0, 0.0])
    k_vel = np.zeros((8, d))
    k_vel[1] = [0.0, 2.0, 0.0]                     # the collider moves along y
    k_on = np.array([True, True, False, True, True, True, True, True])
    cnode, P, cfix, cvel, cmu, csticky = ic.assemble_projectors(k_node, k_n, k_kind, k_mu, k_vel, k_on, STICKY)
    assert cnode.tolist() == [0, 2, 4]            # node 1's only constraint is off
    for q in range(3):
        np.testing.assert_allclose(P[q], P[q].T, atol=1e-15)
        np.testing.assert_allclose(P[q] @ P[q], P[q], atol=1e-14)
    # node 0: both normals removed, the free direction is y (perpendicular to both)
    np.testing.assert_allclose(P[0] @ n_floor, 0.0, atol=1e-14)
    np.testing.assert_allclose(P[0] @ n_tilt, 0.0, atol=1e-14)
    assert np.trace(P[0]) == pytest.approx(1.0)
    np.testing.assert_allclose(cvel[0], [0.0, 2.0, 0.0])
    np.testing.assert_allclose(cfix[0], cvel[0] - P[0] @ cvel[0], atol=1e-15)
    assert cmu[0] == 0.5 and not csticky[0]
    # node 2: sticky wins (everything fixed, no friction); node 4: corner, nothing free
    assert csticky[1] and cmu[1] == 0.0 and np.abs(P[1]).max() == 0.0
    np.testing.assert_allclose(P[2], 0.0, atol=1e-15)
    # feasibility and projection of node fields
    v = rng.normal(size=(5, d))
    ic.feasible_rows(cnode, P, cfix, v)
    assert abs(float((v[0] - cvel[0]) @ n_floor)) < 1e-14 and abs(float((v[0] - cvel[0]) @ n_tilt)) < 1e-14
    r = rng.normal(size=(5, d))
    r1 = r.copy()
    ic.project_rows(cnode, P, r1)
    np.testing.assert_allclose(r1[[1, 3]], r[[1, 3]])
    np.testing.assert_allclose(r1[0], P[0] @ r[0])


def test_box_wall_constraints_list_every_band_node_and_face():
    shape = np.array([6, 5, 7], np.int64)
    act = np.arange(int(np.prod(shape)), dtype=np.int64)[::3]
    kn, ka, ks = ic.box_wall_constraints(act, shape, 1)
    coords = np.array(np.unravel_index(act, tuple(shape))).T
    expect = []
    for q, c in enumerate(coords):
        for a in range(3):
            if c[a] <= 1:
                expect.append((q, a, 1.0))
            if c[a] >= shape[a] - 2:
                expect.append((q, a, -1.0))
    assert list(zip(kn.tolist(), ka.tolist(), ks.tolist())) == expect


def test_block_jacobi_inverse_inverts_the_projected_blocks(dim):
    rng = np.random.default_rng(4)
    n = 7
    A = rng.normal(size=(n, dim, dim))
    D = A @ A.transpose(0, 2, 1) + dim * np.eye(dim)
    nrm = rng.normal(size=dim)
    nrm /= np.linalg.norm(nrm)
    cnode = np.array([2, 5], np.int64)
    P = np.broadcast_to(np.eye(dim) - np.outer(nrm, nrm), (2, dim, dim)).copy()
    Minv, n_bad, first = ic.block_jacobi_inverse(D.copy(), cnode, P)
    assert n_bad == 0 and first == -1
    free = [i for i in range(n) if i not in cnode]
    np.testing.assert_allclose(Minv[free], np.linalg.inv(D[free]), rtol=1e-12)
    for q, i in enumerate(cnode):
        ref = P[q] @ np.linalg.inv(P[q] @ D[i] @ P[q] + np.eye(dim) - P[q]) @ P[q]
        np.testing.assert_allclose(Minv[i], ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Minv[i] @ nrm, 0.0, atol=1e-14)


def test_block_jacobi_inverse_of_a_tiny_mass_node_at_a_tilted_collider(dim):
    """The cause of the crash of a surface-tension drop landing on a mesh collider: a node of mass
    ~1e-22 kg (a particle at the edge of its B-spline support) constrained by a tilted slip normal.
    With the old (I − P) fill of unit scale its P D P was lost in the round-off of n nᵀ (det = 0,
    ZeroDivisionError); with the block's own scale the result is the pseudo-inverse (P D P)⁺."""
    rng = np.random.default_rng(9)
    nrm = np.array([0.0159, 0.627, 0.779])[:dim]
    nrm /= np.linalg.norm(nrm)
    P = (np.eye(dim) - np.outer(nrm, nrm))[None].copy()
    A = rng.normal(size=(dim, dim))
    for m in (1e-22, 4e-7, 1.0):
        D = (m * (np.eye(dim) + 0.01 * A @ A.T))[None].copy()
        # the old fill, for the record: its determinant is round-off for the tiny mass (exactly 0 in
        # the crash), while the free block's true determinant is m^(d-1) × O(1)
        old = P[0] @ D[0] @ P[0] + np.eye(dim) - P[0]
        lam = np.linalg.eigvalsh(P[0] @ (D[0] / m) @ P[0])[1:] * m
        if m == 1e-22:
            assert abs(np.linalg.det(old) / lam.prod() - 1.0) > 0.5
        else:
            assert abs(np.linalg.det(old) / lam.prod() - 1.0) < 1e-6
        Minv, n_bad, _ = ic.block_jacobi_inverse(D.copy(), np.array([0], np.int64), P)
        assert n_bad == 0
        PDP = P[0] @ D[0] @ P[0]
        np.testing.assert_allclose(Minv[0] @ PDP, P[0], atol=1e-9)
        np.testing.assert_allclose(Minv[0], np.linalg.pinv(PDP, rcond=1e-10), rtol=1e-8)


def test_block_jacobi_inverse_reports_singular_blocks(dim):
    D = np.stack([np.eye(dim), np.zeros((dim, dim)), np.full((dim, dim), np.nan)])
    Minv, n_bad, first = ic.block_jacobi_inverse(D, np.zeros(0, np.int64), np.zeros((0, dim, dim)))
    assert n_bad == 2 and first == 1
    np.testing.assert_array_equal(Minv[0], np.eye(dim))


def test_liquid_product_recomputing_the_weights_equals_the_stored_table_bit_for_bit(dim):
    from solver.terms.energy_elastic import hessp_fused, liquid_hvp
    prob, v, rng = _liquid_problem(dim, seed=5)
    prob.gradient(v, hessian=True)
    dv = rng.normal(size=v.shape)
    p = prob.p
    a = np.zeros_like(dv)
    hessp_fused(dv, prob.idx, prob.gw, prob.F, p.vol0, p.J, p.material, prob.table, prob.dt, prob.U, prob.V,
                prob.Hs, prob.pair, prob.c, *prob.sort, np.zeros(0), False, a)
    b = np.zeros_like(dv)
    liquid_hvp(dv, p.x, prob.ws.origin, prob.model.grid.dx, prob.idx32, prob.c, *prob.sort, b)
    np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-13 * np.abs(a).max())


def test_fused_product_adds_the_deviatoric_term_of_geo(dim):
    """hessp_fused with per-particle ``geo``: + Σ_p geo_p (dev sym δL_p) ∇w_ip, the PSD Hessian of the
    surface step's pressure term (solver.integrators.implicit_surface), equal to gather / dev sym / scatter;
    with ``geo_exact`` the exact Hessian at L̂ = 0, + Σ_p geo_p (δL_pᵀ − tr δL_p I) ∇w_ip (geo signed)."""
    from solver.grid.implicit_grid import gather_grad, scatter_stress
    for viscous, exact in ((False, False), (True, False), (False, True), (True, True)):
        rng = np.random.default_rng(6)
        prob, v, rng = _liquid_problem(dim, seed=6)
        if viscous:
            prob.table[:, 4] = 0.7
        prob.gradient(v, hessian=True)
        dv = rng.normal(size=v.shape)
        base = prob.hessp(dv)
        prob.geo = rng.uniform(-1.0 if exact else 0.0, 2.0, prob.p.n) * np.abs(base).max() / np.abs(dv).max()
        prob.geo[::3] = 0.0                     # particles without the term keep the fast path
        prob.geo_exact = exact
        L = np.empty((prob.p.n, dim, dim))
        gather_grad(dv, prob.idx, prob.gw, L)
        if exact:
            form = L.transpose(0, 2, 1) - np.trace(L, axis1=1, axis2=2)[:, None, None] * np.eye(dim)
        else:
            form = 0.5 * (L + L.transpose(0, 2, 1))
            form -= np.trace(form, axis1=1, axis2=2)[:, None, None] / dim * np.eye(dim)
        ref = base.copy()
        scatter_stress(np.ascontiguousarray(prob.geo[:, None, None] * form), prob.idx, prob.gw, *prob.sort, ref)
        got = prob.hessp(dv)
        assert np.abs(got - base).max() > 1e-3 * np.abs(base).max()
        np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())
