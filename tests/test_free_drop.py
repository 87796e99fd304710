"""A free water disc in zero gravity (:mod:`validation.free_drop`: radius 10 cells, dx = 0.3 mm,
σ = 0.072 N/m, η = 1 mPa s) should stay at rest. With the shipped water's bulk modulus (2e4 Pa) it
does not: at 0.5 s its rms speed is 3.9 mm/s (the largest 14 mm/s), and its total energy has fallen
by 0.10 k dx since 0.1 s (``tools/free_drop.py``: 13.5 mm/s and 2.4 k dx by 1.5 s), the likely cause
of the fringe particles that leave 3D drops (docs/validation/contact.md, "A free water drop sheds
particles"), a strict xfail. With 2e5 Pa: 0.94 mm/s (2.8 mm/s the largest), −0.013 k dx."""
from __future__ import annotations

import pytest

from solver.integrators import driver
from solver.surface.surface_step import SurfaceStage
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
