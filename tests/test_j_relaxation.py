"""The J relaxation of the support rows (:mod:`solver.grid.j_relaxation`, ``Model.j_relax``, off by
default): the rows whose stencil holds a wall's or a collider's node, their volume kept to round-off,
a uniform J kept to round-off and a linear one (a hydrostatic column's) to 2 % of its change per
cell, their spread of J relaxed, the bottom rows' frozen pattern cut, every other particle and every
solid left alone; and the 2D 30° sessile drop, which its bottom rows' frozen tension holds up without
the relaxation (docs/validation/contact.md, "The bottom row's frozen tension" and "The support rows'
J relaxed")."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from solver import Collider, GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.grid.j_relaxation import held_nodes, relax_J, rows_average_J, touches
from validation.drop import lattice

DX = 1e-3


def _block(dim, n=6, jitter=0.0, materials=(Material(),), material=None):
    """A block of n cells (2 particles per cell and axis) standing on the box floor's plane (2 cells
    above the grid's edge), 5 cells in from the side walls of a 16-cell box."""
    grid = GridSpec.box((0.0,) * dim, (16 * DX,) * dim, DX)
    lo = np.full(dim, 5 * DX)
    lo[-1] = 2 * DX
    x = lattice(lo, lo + n * DX, DX / 2, jitter=jitter, seed=3)
    x[:, -1] = np.maximum(x[:, -1], 2 * DX + 0.05 * DX)          # jitter keeps them above the floor
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** dim, material=material(x) if material else 0)
    return Model(grid, materials=materials), p


def _rows(p):
    """(N,) int: each particle's row above the floor plane (0 the lowest, ½ dx apart)."""
    return np.round((p.x[:, -1] - 2 * DX) / (DX / 2) - 0.5).astype(int)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_support_rows_are_the_particles_whose_stencil_holds_a_held_node(dim):
    model, p = _block(dim)
    held = held_nodes(model, None)
    g = model.grid
    # the box wall bands: the nodes on and beyond each wall plane, wall_cells in from the grid's edge
    assert held[(slice(None),) * (dim - 1) + (g.wall_cells,)].all()
    assert not held[(slice(g.wall_cells + 1, -g.wall_cells - 1),) * dim].any()
    rows = touches(p.x, g.origin, DX, held)
    # within 1.5 cells of the floor plane: the three lowest rows (z = 0.25, 0.75, 1.25 dx)
    assert np.array_equal(rows, _rows(p) <= 2)
    assert not touches(p.x, g.origin, DX, held_nodes(Model(g, walls=None), None)).any()
    assert not held_nodes(Model(g, walls="sticky"), None).any()        # no contact line on a sticky wall
    # against the stencil's nodes one by one, on random points and a random mask
    rng = np.random.default_rng(4)
    mask = rng.random(g.shape) < 0.02
    x = rng.uniform(0.0, (np.asarray(g.shape) - 1) * DX, (400, dim))
    base = np.floor(x / DX - 0.5).astype(int)
    brute = [any(mask[tuple(i)] for i in itertools.product(*[range(max(b, 0), min(b + 3, n))
                                                            for b, n in zip(bp, g.shape)])) for bp in base]
    assert np.array_equal(touches(x, g.origin, DX, mask), brute)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("alpha", [0.3, 1.0])
def test_the_volume_is_kept_and_the_rows_spread_of_J_relaxes(dim, alpha):
    """Random J on a jittered block: four relaxations keep Σ V⁰ J to 1e-14, leave the particles off the
    rows alone and take the rows' Σ V⁰ (J − 1)² below 0.3 (α = 1) and 0.5 (α = 0.3) of where it started
    (measured 0.19 in 2D, 0.04 in 3D at α = 1; the moving least squares keeps a linear part, so the
    fall is not monotone step by step)."""
    model, p = _block(dim, jitter=0.3)
    p.J[:] = 1.0 + np.random.default_rng(1).uniform(-0.01, 0.01, p.n)
    held = held_nodes(model, None)
    rows = touches(p.x, model.grid.origin, DX, held)
    J0 = p.J.copy()
    V = [(p.vol0 * p.J).sum()]
    for _ in range(4):
        relax_J(model, p, alpha, held)
        V.append((p.vol0 * p.J).sum())
    assert np.allclose(V, V[0], rtol=1e-14, atol=0.0)
    assert np.array_equal(p.J[~rows], J0[~rows])                  # off the rows: untouched
    rows_E = lambda J: (p.vol0[rows] * (J[rows] - 1.0) ** 2).sum()  # noqa: E731
    assert rows_E(p.J) < (0.3 if alpha == 1.0 else 0.5) * rows_E(J0)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_uniform_J_is_kept_and_a_linear_one(dim):
    """A uniform J is kept to 1e-14; a linear one, the hydrostatic column's profile, to 2 % of its change
    per cell everywhere on the jittered rows, the wall's side and the block's edges included (the
    slope's ridge, :data:`RIDGE`; measured 0.4 % in 2D and 1.3 % in 3D): what the grid average over the rows did not
    (one-sided next to the wall, it left an explicit hydrostatic column moving at 0.02–0.04 m/s)."""
    model, p = _block(dim, n=8, jitter=0.3)
    held = held_nodes(model, None)
    p.J[:] = 0.997
    relax_J(model, p, 1.0, held)
    assert np.max(np.abs(p.J - 0.997)) < 1e-14
    slope = 0.01 * np.arange(1.0, dim + 1.0)
    J = 1.0 + (p.x @ slope) / DX
    rows = touches(p.x, model.grid.origin, DX, held)
    Jbar, _ = rows_average_J(p.x[rows], J[rows], p.vol0[rows], DX)
    assert rows.sum() > 50
    assert np.max(np.abs(Jbar - J[rows])) < 0.02 * np.linalg.norm(slope)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_moving_least_squares_are_the_weighted_linear_fit_at_each_point(dim):
    """:func:`rows_average_J` (Numba, neighbours from cells) against the fit written out over all pairs
    in NumPy on jittered points: J̄ and the fill to 1e-12; and the same bits on one and two threads."""
    import numba

    from solver.grid.j_relaxation import RIDGE

    rng = np.random.default_rng(5)
    x = lattice(np.zeros(dim), np.r_[np.full(dim - 1, 4 * DX), 1.5 * DX], DX / 2, jitter=0.3, seed=5)
    J = 1.0 + rng.uniform(-1e-3, 1e-3, len(x))
    V = (DX / 2) ** dim * rng.uniform(0.5, 1.5, len(x))
    r = (x[None, :, :] - x[:, None, :]) / DX                     # r[p, q] = (x_q − x_p) / dx
    u = 1.0 - (r * r).sum(-1) / 1.5 ** 2
    w = np.where(u > 0.0, V[None, :] * u * u, 0.0)
    basis = np.concatenate([np.ones(r.shape[:2] + (1,)), r], axis=-1)
    M = np.einsum("pq,pqa,pqb->pab", w, basis, basis)
    fill = M[:, 0, 0].copy()
    M[:, 1:, 1:] += RIDGE * fill[:, None, None] * np.eye(dim)
    ref = np.linalg.solve(M, np.einsum("pq,q,pqa->pa", w, J, basis)[..., None])[:, 0, 0]
    out, f = rows_average_J(x, J, V, DX)
    assert np.max(np.abs(out - ref)) < 1e-12 and np.max(np.abs(f - fill)) < 1e-12 * fill.max()
    if numba.config.NUMBA_NUM_THREADS >= 2:
        n0 = numba.get_num_threads()
        try:
            numba.set_num_threads(1)
            one = rows_average_J(x, J, V, DX)[0]
            numba.set_num_threads(2)
            two = rows_average_J(x, J, V, DX)[0]
        finally:
            numba.set_num_threads(n0)
        assert np.array_equal(one, two)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_bottom_rows_frozen_pattern_is_taken_out(dim):
    """The pattern a spreading drop leaves on its support (the lowest row at J = 1 − ε, the next at
    1 + 1.5 ε: the one the grid cannot see through the wall's held nodes, measured −10 and +15 times the
    Laplace pressure on the 2D 30° drop): one relaxation cuts the two rows' difference from 2.5 ε to
    below 1.1 ε (measured 0.92 ε in 2D, 1.00 ε in 3D: the moving least squares keeps the pattern's
    linear part, and the next relaxations take the rest) and leaves the fourth row, off the support
    rows, as it was (away from the side walls' rows)."""
    model, p = _block(dim, n=8)
    row = _rows(p)
    eps = 1e-3
    p.J[:] = 1.0 + eps * np.select([row == 0, row == 1], [-1.0, 1.5], 0.0)
    relax_J(model, p, 1.0, held_nodes(model, None))
    inner = np.all((p.x[:, :-1] > 7.5 * DX) & (p.x[:, :-1] < 10.5 * DX), axis=1)
    J0, J1 = p.J[inner & (row == 0)], p.J[inner & (row == 1)]
    assert np.ptp(J0) < 1e-12 and np.ptp(J1) < 1e-12
    assert abs(J1.mean() - J0.mean()) < 0.44 * 2.5 * eps
    off_sides = np.all(p.x[:, :-1] < 12.5 * DX, axis=1)          # the +x side wall's rows reach 12.5 dx
    assert np.all(p.J[(row == 3) & off_sides] == 1.0)


def test_a_collider_holds_support_rows_too():
    """A block resting on a flat slip collider 3 cells above the box floor: the rows within 1.5 cells
    of the collider's held nodes (φ ≤ 0) are relaxed like a wall's; a sticky collider holds none."""
    import dataclasses

    from solver.integrators.explicit import Workspace, sample_colliders

    dim = 2
    h = DX / 2
    axes = [np.arange(0.0, 16 * DX + h / 2, h)] * dim
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    top = 5 * DX                                                    # the collider's surface: a node plane
    col = Collider(X[..., -1] - top, (0.0,) * dim, h, boundary="slip", name="slab")
    model, p = _block(dim, n=6)
    model = Model(model.grid, colliders=(col,))
    keep = p.x[:, -1] > top
    p = Particles.create(p.x[keep], 1000.0, vol0=(DX / 2) ** dim)
    ws = Workspace(model, p.n)
    sample_colliders(model, ws, 0.0)
    held = held_nodes(model, ws)
    z = (p.x[:, -1] - top) / DX
    assert np.array_equal(touches(p.x, model.grid.origin, DX, held), z < 1.5)
    p.J[:] = 1.0 + 1e-3 * np.where(z < 0.5, -1.0, np.where(z < 1.0, 1.5, 0.0))
    J0 = p.J.copy()
    relax_J(model, p, 1.0, held)
    assert np.allclose((p.vol0 * p.J).sum(), (p.vol0 * J0).sum(), rtol=1e-14, atol=0.0)
    assert np.array_equal(p.J[z > 1.5], J0[z > 1.5])
    assert np.ptp(p.J[z < 1.0]) < 0.5 * np.ptp(J0[z < 1.0])
    sticky = Model(model.grid, colliders=(dataclasses.replace(col, boundary="sticky"),))
    ws = Workspace(sticky, p.n)
    sample_colliders(sticky, ws, 0.0)
    assert np.array_equal(held_nodes(sticky, ws), held_nodes(Model(model.grid), None))   # the walls only


def test_solids_are_left_alone_and_bad_alphas_refused():
    mats = (Material(name="water"), Material(name="ice", kind="solid", mu=1e5))
    model, p = _block(2, materials=mats, material=lambda x: (x[:, 0] > 8 * DX).astype(np.int32))
    held = held_nodes(model, None)
    p.J[:] = 1.0 + np.random.default_rng(2).uniform(-0.01, 0.01, p.n)
    J0 = p.J.copy()
    relax_J(model, p, 1.0, held)
    solid = p.material == 1
    rows = touches(p.x, model.grid.origin, DX, held)
    assert np.array_equal(p.J[solid], J0[solid])
    assert not np.allclose(p.J[~solid & rows], J0[~solid & rows])
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="j_relax"):
            Model(model.grid, materials=mats, j_relax=bad)
    for bad in (-0.1, 1.5):
        with pytest.raises(InputError, match="alpha"):
            relax_J(model, p, bad, held)


@pytest.mark.usefixtures("one_thread")
def test_the_2d_30_degree_drop_is_held_up_by_its_bottom_rows_frozen_tension():
    """The 2D 30° drop of the contact-angle tests (radius 30 cells, from 45°), 0.6 s: without the
    relaxation (``Model.j_relax = 0``) its bottom row carries about −10 times the Laplace pressure p_L and the row above
    about +15 (measured: −10.0, +17.0), and that pressure field holds the drop up: the affine mode's
    power is −0.51 k dx with a uniform p_L (it should spread) but −0.02 with the particles' own J.
    With the support rows' J relaxed after every step (``j_relax = 1``) the rows read −1.9 and +3.0 p_L
    (the linear part the moving least squares keep), the pressure no longer cancels the drive (own J
    −0.068 against −0.158 with p_L) and the drop stands lower (32.0° against 34.9° by the contact line,
    measured)."""
    import dataclasses

    from solver.integrators import driver
    from solver.surface.surface_step import SurfaceStage
    from validation.caps import K, cap_scene, contact_angle_from_contact_line
    from validation.contact_mode import running_balance

    out = {}
    for alpha in (0.0, 1.0):
        model, p, floor = cap_scene(30.0, 45.0, eta=1.0, dim=2, Rfinal=30.0)
        model = dataclasses.replace(model, j_relax=alpha)
        driver.advance(model, p, 0.0, 0.6, integrator="implicit", stages=[SurfaceStage(K)])
        b = running_balance(model, p, floor, K, 30.0 * DX)
        out[alpha] = (contact_angle_from_contact_line(model, p, floor), b)
        print(f"alpha {alpha}: contact line {out[alpha][0]:.2f} deg, rows' p / p_L "
              f"{b['rows'][0][1]:+.2f} / {b['rows'][1][1]:+.2f}, mode power uniform {b['uniform']['total']:+.4f}, "
              f"own J {b['own']['total']:+.4f}")
    th0, b0 = out[0.0]
    th1, b1 = out[1.0]
    assert b0["rows"][0][1] < -5.0 and b0["rows"][1][1] > 5.0
    assert b0["uniform"]["total"] < -0.3 and abs(b0["own"]["total"]) < 0.1
    assert all(abs(m1) < 0.25 * abs(m0) for (_, m0, _), (_, m1, _) in zip(b0["rows"][:2], b1["rows"][:2]))
    assert b0["own"]["total"] / b0["uniform"]["total"] < 0.1 < 0.2 < b1["own"]["total"] / b1["uniform"]["total"]
    assert th1 < th0 - 2.0
