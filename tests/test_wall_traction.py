"""The wall's normal traction on the liquid next to it (solver.terms.WallTraction, solver/terms/energy_wall.py):
the boundary term that the wall's node constraints leave out, and its contact-line consequences."""
import numpy as np
import pytest

from conftest import flat_collider, lattice
from solver import GridSpec, Material, Model, Particles
from solver import terms as T
from solver.integrators.implicit import ImplicitWorkspace, Problem
from solver.surface.surface_step import wall_traction_points

DX = 1.0e-3
LAM = 1.0e5


def _block(dim, J=0.999, walls="slip", collider=False):
    """A liquid block 10 cells wide (16 in 2D) and 6 high on the floor of a slip box, 2 cells from its
    side walls (or on a flat slip collider 3 cells above the floor, the walls off), on the particle
    lattice (h = dx/2, the lowest row ¼ dx above the support), at rest with a uniform J: pressure
    p = −λ (J − 1) [Pa]."""
    n = 25 if dim == 2 else 19          # wall planes at 2 and n − 3 cells: the block 2 cells from both
    grid = GridSpec((0.0,) * dim, DX, (n,) * (dim - 1) + (16,))
    floor = grid.walls_bounds()[0][-1] + (3 * DX if collider else 0.0)
    lo = np.r_[[4 * DX] * (dim - 1), floor]
    hi = np.r_[[(n - 5) * DX] * (dim - 1), floor + 6 * DX]
    x = lattice(lo, hi, DX / 2)
    cols = (flat_collider(grid, floor, DX / 2, name="table"),) if collider else ()
    model = Model(grid, materials=(Material(bulk=LAM, viscosity=0.0),), gravity=(0.0,) * dim,
                  walls=None if collider else walls, colliders=cols)
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** dim)
    p.J[:] = J
    return model, p, floor


def _node_forces(model, p, extra):
    """(node positions (n_act, d) [m], force on the active nodes −∂E/∂v̂ / dt at v̂ = 0 (n_act, d) [N])."""
    dt = 1e-3
    ws = ImplicitWorkspace(model, p.n)
    prob = Problem(model, p, dt, 0.0, ws, T.material_terms(model) + extra)
    idx = np.array(np.unravel_index(prob.act, ws.shape)).T
    return np.asarray(ws.origin) + idx * DX, -prob.gradient(np.zeros_like(prob.vstar)) / dt


@pytest.mark.parametrize("dim,collider", [(2, False), (3, False), (2, True), (3, True)])
def test_a_uniform_pressure_balances_on_the_nodes_above_the_wall(dim, collider):
    """A block at a uniform pressure p on a slip floor (or a flat slip collider): without the wall's
    traction the first free node row (one cell above the support) is pushed towards it by
    p N_1(wall) = p/8 per node cell of wall (the boundary integral the constraints leave out); with it
    the row is in balance, like every row above it (interior columns, 3 cells from the block's sides)."""
    model, p, floor = _block(dim, collider=collider)
    pr = LAM * 1e-3 * 0.999            # p V / V0: the particles' force is V0 τ = V0 J λ (J − 1)
    xn, f0 = _node_forces(model, p, [])
    xn, f1 = _node_forces(model, p, [T.WallTraction(wall_traction_points(model, p, 0.0))])
    inner = np.all(np.abs(xn[:, :-1] - xn[:, :-1].mean(0)) < (4 if dim == 2 else 2) * DX, axis=1)
    row = np.round((xn[:, -1] - floor) / DX).astype(int)
    cell = DX ** (dim - 1)
    r1 = inner & (row == 1)
    assert r1.sum() >= 3
    np.testing.assert_allclose(f0[r1, -1], -pr * cell / 8, rtol=1e-9)
    assert np.abs(f1[r1]).max() < 1e-9 * pr * cell
    for r in (-1, 0):   # the wall's rows: the same push with it (the constraint takes it and gives the reaction)
        sel = inner & (row == r)
        assert np.abs(f0[sel, -1]).min() > 0.1 * pr * cell
        np.testing.assert_array_equal(f1[sel], f0[sel])
    for r in (2, 3):
        sel = inner & (row == r)
        assert np.abs(f0[sel]).max() < 1e-9 * pr * cell and np.abs(f1[sel]).max() < 1e-9 * pr * cell


@pytest.mark.parametrize("dim", [2, 3])
def test_the_traction_is_linear_and_its_explicit_force_is_its_gradient(dim):
    """Ψ_t is linear in v̂ (central differences of its gradient vanish, its Hessian product is zero), its
    gradient matches central differences of its value, and its explicit force is −∂Ψ_t/∂v̂ / dt on the
    same nodes; on the free nodes only (the first row above the floor): p/8 × the wall's area (2D: per
    unit depth), the share N_1 = 1/8 of the boundary integral that no constraint supplies."""
    model, p, floor = _block(dim)
    pts = wall_traction_points(model, p, 0.0)
    term = T.WallTraction(pts)
    dt = 1e-3
    ws = ImplicitWorkspace(model, p.n)
    prob = Problem(model, p, dt, 0.0, ws, T.material_terms(model) + [term])
    rng = np.random.default_rng(1)
    v = 0.01 * rng.normal(size=prob.vstar.shape)
    g = np.zeros_like(v)
    term.add_gradient(prob, v, g)
    dv = rng.normal(size=v.shape)
    fd = (term.value(prob, v + 1e-4 * dv) - term.value(prob, v - 1e-4 * dv)) / 2e-4
    assert fd == pytest.approx(float((g * dv).sum()), rel=1e-6)    # (the value holds the constant Σ w)
    g2 = np.zeros_like(v)
    term.add_gradient(prob, v + dv, g2)
    np.testing.assert_array_equal(g, g2)
    F = term.explicit_force(model, ws, dt)
    idx = np.array(np.unravel_index(prob.act, ws.shape)).T
    np.testing.assert_allclose(F[tuple(idx.T)], -g / dt, rtol=1e-12, atol=1e-15 * np.abs(g).max() / dt)
    assert F.sum() == pytest.approx(float(F[tuple(idx.T)].sum()))         # nothing off the active nodes
    width = 16 * DX if dim == 2 else (10 * DX) ** 2
    assert F[..., -1].sum() == pytest.approx(LAM * 1e-3 * 0.999 * width / 8, rel=1e-9)
    assert abs(F[..., 0].sum()) < 1e-12 * F[..., -1].sum()


def test_nothing_changes_away_from_walls_and_on_a_free_liquid():
    """No walls, or a liquid more than a cell from every wall: no point."""
    model, p, floor = _block(2)
    p.x[:, -1] += 1.2 * DX
    assert wall_traction_points(model, p, 0.0)[0].shape[0] == 0
    model2, p2, _ = _block(2, walls=None)
    assert wall_traction_points(model2, p2, 0.0)[0].shape[0] == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_a_pressurised_block_accelerates_only_at_its_free_faces(dim):
    """validation.contact_mode.particle_accelerations (the instrument of ``rim_balance``): the block at a
    uniform pressure on a slip floor, with the wall's traction, is in balance inside, so its particles
    two cells or more from its free faces get no acceleration (bottom layer included: the floor's
    reaction, the normal part on the held nodes, is the constraint's), while the particles of its side
    and top faces are pushed outwards."""
    from validation.contact_mode import particle_accelerations

    model, p, floor = _block(dim)
    dt = 1e-3
    ws = ImplicitWorkspace(model, p.n)
    term = T.WallTraction(wall_traction_points(model, p, 0.0))
    prob = Problem(model, p, dt, 0.0, ws, T.material_terms(model) + [term])
    grads = {"total": prob.gradient(np.zeros_like(prob.vstar))}
    a = particle_accelerations(model, prob, ws, grads, p.x)["total"]
    lo, hi = p.x.min(axis=0), p.x.max(axis=0)
    inner = np.all((p.x[:, :-1] > lo[:-1] + 2 * DX) & (p.x[:, :-1] < hi[:-1] - 2 * DX), axis=1) & (
        p.x[:, -1] < hi[-1] - 2 * DX)
    scale = LAM * 1e-3 / (1000.0 * DX)          # p / (ρ dx): the order of a face particle's acceleration
    assert inner.sum() > 20 and (p.x[inner, -1] < floor + DX / 2).any()
    assert np.abs(a[inner]).max() < 1e-9 * scale
    top = p.x[:, -1] > hi[-1] - 1e-9
    side = p.x[:, 0] > hi[0] - 1e-9
    assert a[top, -1].min() > 0.01 * scale and a[side & ~top, 0].min() > 0.01 * scale
