"""A free water disc in zero gravity (:mod:`validation.free_drop`: radius 10 cells, dx = 0.3 mm,
σ = 0.072 N/m, η = 1 mPa s) should stay at rest. With the shipped water's bulk modulus (2e4 Pa) it
does not: at 0.5 s its rms speed is 3.9 mm/s (the largest 14 mm/s), and its total energy has fallen
by 0.10 k dx since 0.1 s (``tools/free_drop.py``: 13.5 mm/s and 2.4 k dx by 1.5 s), the likely cause
of the fringe particles that leave 3D drops (docs/validation/contact.md, "A free water drop sheds
particles"), a strict xfail. With 2e5 Pa: 0.94 mm/s (2.8 mm/s the largest), −0.013 k dx.

In 3D (slow tier) the stiff ball's energy must not rise across steps, which it does with one surface
particle per level-set cell (the 3D default); one per facet keeps it falling."""
from __future__ import annotations

import pytest

from solver.integrators import driver
from solver.surface.surface_step import SurfaceOptions, SurfaceStage
from validation.free_drop import DX, SIGMA, free_drop, rest_measures

pytestmark = pytest.mark.usefixtures("one_thread")


def _after(bulk, T=0.5):
    model, p = free_drop(2, 10.0, bulk)
    driver.advance(model, p, 0.0, 0.1, integrator="implicit", stages=[SurfaceStage(SIGMA)])
    m0 = rest_measures(model, p, 0.1, bulk)
    driver.advance(model, p, 0.1, T, integrator="implicit", stages=[SurfaceStage(SIGMA)])
    m = rest_measures(model, p, T, bulk)
    return m, (m["energy"] - m0["energy"]) / (SIGMA * DX)


@pytest.mark.parametrize("bulk", [
    pytest.param(2.0e4, marks=pytest.mark.xfail(strict=True, reason=(
        "at the shipped water's 2e4 Pa the disc does not stay at rest: rms 3.9 mm/s at 0.5 s, energy -0.10 k dx"))),
    2.0e5])
def test_a_free_water_disc_stays_at_rest(bulk):
    m, dE = _after(bulk)
    print(f"bulk {bulk:g} Pa: rms {m['rms'] * 1e3:.2f} mm/s, max {m['max'] * 1e3:.1f} mm/s, E - E0 {dE:+.4f} k dx, "
          f"fringe {m['fringe']}")
    assert m["rms"] < 1.5e-3 and m["max"] < 5e-3
    assert abs(dE) < 0.05
    assert m["fringe"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("per_cell,cell", [
    pytest.param(None, False, marks=pytest.mark.xfail(strict=True, reason=(
        "one surface particle per level-set cell does work on the ball: E rises by 1.59 k dx² from 0.1 to "
        "0.3 s (docs/validation/contact.md, 'A free water drop sheds particles')"))),
    (None, True), (False, False)])
def test_a_free_water_ball_does_not_gain_energy(per_cell, cell):
    """The 3D ball of radius 5 cells (4224 particles) at 2e5 Pa, from 0.1 to 0.3 s: its total energy
    (kinetic, surface, elastic) must not rise, as a dissipative step's should not, and no particle
    leaves it. Measured with one surface particle per facet and its cell's normal
    (``SurfaceOptions(cell_normals=True)``): −0.049 k dx², rms 0.13 mm/s; with its own normal
    (``per_cell=False``) −0.051 k dx²; with the default one per level-set cell +1.59 k dx², a strict
    xfail (~2.5 min each)."""
    opts = SurfaceOptions(per_cell=per_cell, cell_normals=cell)
    model, p = free_drop(3, 5.0, 2.0e5)
    stage = [SurfaceStage(SIGMA, opts)]
    driver.advance(model, p, 0.0, 0.1, integrator="implicit", stages=stage)
    m0 = rest_measures(model, p, 0.1, 2.0e5, opts)
    driver.advance(model, p, 0.1, 0.3, integrator="implicit", stages=stage)
    m = rest_measures(model, p, 0.3, 2.0e5, opts)
    dE = (m["energy"] - m0["energy"]) / (SIGMA * DX * DX)
    print(f"per_cell {per_cell}, cell normals {cell}: E - E0 {dE:+.4f} k dx², rms {m['rms'] * 1e3:.2f} mm/s, "
          f"fringe {m['fringe']}")
    assert dE < 0.01
    assert m["fringe"] == 0
