"""The J relaxation (:mod:`solver.grid.j_relaxation`, ``Model.j_relax``, off by default): the liquid's
volume kept to round-off, its bulk energy never raised, a uniform J kept to round-off and a linear one
inside, a row pattern taken out, solids left alone; and
the 2D 30° sessile drop's frozen bottom-row tension, which holds it up without the relaxation
(docs/validation/contact.md, "The bottom row's frozen tension")."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.grid.j_relaxation import grid_average_J, relax_J

DX = 1e-3


def _block(dim, n=8, jitter=0.0, materials=(Material(),), material=None):
    grid = GridSpec.box((0.0,) * dim, (16 * DX,) * dim, DX)
    lo, hi = np.full(dim, 4 * DX), np.full(dim, (4 + n) * DX)
    x = lattice(lo, hi, DX / 2, jitter=jitter, seed=3)
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** dim, material=material(x) if material else 0)
    return Model(grid, materials=materials), p


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("alpha", [0.3, 1.0])
def test_the_volume_is_kept_and_the_bulk_energy_never_rises(dim, alpha):
    model, p = _block(dim, jitter=0.3)
    p.J[:] = 1.0 + np.random.default_rng(1).uniform(-0.01, 0.01, p.n)
    V, E = [(p.vol0 * p.J).sum()], [(p.vol0 * (p.J - 1.0) ** 2).sum()]
    for _ in range(4):
        relax_J(model, p, alpha)
        V.append((p.vol0 * p.J).sum())
        E.append((p.vol0 * (p.J - 1.0) ** 2).sum())
    assert np.allclose(V, V[0], rtol=1e-14, atol=0.0)
    assert all(b <= a * (1 + 1e-14) for a, b in zip(E, E[1:]))
    assert E[-1] < 0.5 * E[0]          # and it does relax


@pytest.mark.parametrize("dim", [2, 3])
def test_a_uniform_J_is_kept_and_a_linear_one_inside(dim):
    model, p = _block(dim, n=10)
    p.J[:] = 0.997
    relax_J(model, p, 1.0)
    assert np.max(np.abs(p.J - 0.997)) < 1e-14
    # a linear J: the interior's node averages are exact on the symmetric lattice and the B-splines read
    # a linear field back exactly; the outer two cells see the block's edge
    J = 1.0 + 0.01 * (p.x @ np.arange(1.0, dim + 1.0)) / DX
    Jbar = grid_average_J(p.x, J, p.vol0, model.grid.origin, DX)
    inner = np.all((p.x > 6.5 * DX) & (p.x < 11.5 * DX), axis=1)
    assert inner.sum() > 50
    assert np.max(np.abs(Jbar[inner] - J[inner])) < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_a_row_pattern_of_J_is_taken_out(dim):
    """Rows of particles (½ dx apart) alternating at J = 1 ± ε, the pattern a spreading drop leaves at
    a wall: one relaxation leaves less than a tenth of it inside the block."""
    model, p = _block(dim, n=10)
    row = np.round((p.x[:, -1] - 4 * DX) / (DX / 2) - 0.5).astype(int)
    eps = 1e-3
    p.J[:] = 1.0 + eps * np.where(row % 2 == 0, 1.0, -1.0)
    relax_J(model, p, 1.0)
    inner = np.all((p.x > 6.5 * DX) & (p.x < 11.5 * DX), axis=1)
    assert np.max(np.abs(p.J[inner] - 1.0)) < 0.1 * eps


def test_solids_are_left_alone_and_bad_alphas_refused():
    mats = (Material(name="water"), Material(name="ice", kind="solid", mu=1e5))
    model, p = _block(2, materials=mats, material=lambda x: (x[:, 0] > 8 * DX).astype(np.int32))
    p.J[:] = 1.0 + np.random.default_rng(2).uniform(-0.01, 0.01, p.n)
    J0 = p.J.copy()
    relax_J(model, p, 1.0)
    solid = p.material == 1
    assert np.array_equal(p.J[solid], J0[solid])
    assert not np.allclose(p.J[~solid], J0[~solid])
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="j_relax"):
            Model(model.grid, materials=mats, j_relax=bad)
    for bad in (-0.1, 1.5):
        with pytest.raises(InputError, match="alpha"):
            relax_J(model, p, bad)


@pytest.mark.usefixtures("one_thread")
def test_the_2d_30_degree_drop_is_held_up_by_its_bottom_rows_frozen_tension():
    """The 2D 30° drop of the contact-angle tests (radius 30 cells, from 45°), 0.6 s: without the
    relaxation (``Model.j_relax = 0``) its bottom row carries about −10 times the Laplace pressure p_L and the row above
    about +15 (measured: −10.0, +17.0), and that pressure field holds the drop up: the affine mode's
    power is −0.51 k dx with a uniform p_L (it should spread) but −0.02 with the particles' own J.
    With J relaxed to its grid average after every step (``j_relax = 1``) the rows read about p_L, the two powers
    agree, and the drop stands lower (30.9° against 34.9° by the contact line, measured)."""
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
    assert all(abs(m - 1.0) < 1.0 for _, m, _ in b1["rows"][:2])
    assert abs(b1["uniform"]["total"] - b1["own"]["total"]) < 0.05
    assert th1 < th0 - 2.0
