"""Smoke run of tools/bench_surface.py (its scene: validation/capillary_cube.py) (cube -> ball, explicit against implicit surface tension): the
scene is capillary-bounded as the benchmark claims, and both integrators run it and round the cube."""
import math

import pytest

from solver.integrators.explicit import stable_dt
from validation import capillary_cube as bs

pytestmark = pytest.mark.usefixtures("one_thread")


def test_cube_to_ball_scene_is_capillary_bounded_and_both_integrators_round_it():
    sc = bs.scene(4.0, settle=bs.SETTLE / 10)       # R = 4 cells, 1/10 of the settling time
    dt_exp = 0.5 * sc.dt_cap
    assert stable_dt(sc.model, 0.0) == pytest.approx(bs.MARGIN * dt_exp, rel=1e-9)   # acoustic/viscous above
    e0 = bs.isoperimetric_excess(sc.p.x, bs.DX)[0]
    ex = bs.run(sc, "explicit", 1)
    im = bs.run(sc, "implicit", 1, mult=8.0, newton_tol=1e-3)
    for r in (ex, im):
        assert r["failed"] is None and r["steps"] >= 1 and math.isfinite(r["e"])
        assert r["e"] < e0
    assert ex["steps"] >= math.ceil(sc.T / dt_exp) and im["steps"] < ex["steps"]
