"""The driver's band fallback (``solver.integrators.driver.band_fallback``): a failed implicit step is
redone once at the same dt with the contact band inside the colliders floored on light nodes
(``solver.terms.BAND_NODE_FLOOR``, :func:`solver.terms.energy_surface.surface_stencil_floor`)."""
import os

import numpy as np
import pytest

from pipeline import cli
from solver.terms.energy_surface import surface_stencil, surface_stencil_floor

pytestmark = pytest.mark.usefixtures("one_thread")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _stencils(d, seed=0):
    """Stencil tables of 40 random points in a 12^d grid whose nodes are all active."""
    rng = np.random.default_rng(seed)
    dx = 0.5
    shape = np.array([12] * d, np.int64)
    s = 2.0 + rng.random((40, d)) * 3.0
    node_idx = np.arange(int(np.prod(shape)), dtype=np.int64)
    idx = np.empty((40, 3 ** d), np.int64)
    gw = np.empty((40, 3 ** d, d))
    surface_stencil(s, np.zeros(d), dx, shape, node_idx, idx, gw)
    return s, dx, shape, idx, gw, rng


@pytest.mark.parametrize("d", [2, 3])
def test_floored_rows_sum_to_zero_and_other_rows_keep_their_bits(d):
    """Listed rows with light nodes: the gradients still sum to zero (the point's force conserves
    momentum), entries of zero-scale nodes are dropped and the light ones carry less; rows not listed
    are left bit for bit."""
    s, dx, shape, idx, gw, rng = _stencils(d)
    scale = np.ones(int(np.prod(shape)))
    light = rng.choice(scale.size, scale.size // 3, replace=False)
    scale[light] = rng.random(light.size) * 0.5
    scale[light[:20]] = 0.0
    rows = np.arange(0, 40, 2, dtype=np.int64)
    i2, g2 = idx.copy(), gw.copy()
    surface_stencil_floor(s, np.zeros(d), dx, scale, rows, i2, g2)
    others = np.setdiff1d(np.arange(40), rows)
    assert np.array_equal(i2[others], idx[others]) and np.array_equal(g2[others], gw[others])
    assert np.abs(g2[rows].sum(axis=1)).max() < 1e-12 * np.abs(gw).max()
    changed = 0
    for r in rows:
        zero = scale[idx[r]] == 0.0
        assert (i2[r][zero] == -1).all() and (g2[r][zero] == 0.0).all()
        lite = (scale[idx[r]] < 1.0) & ~zero
        if lite.any():
            changed += 1
            assert np.abs(g2[r][lite]).sum() < np.abs(gw[r][lite]).sum()
    assert changed > 0


@pytest.mark.parametrize("d", [2, 3])
def test_equal_scales_scale_a_linear_fields_gradient(d):
    """With every node of a row at the same scale c < 1 the row is c times the plain stencil (the
    correction Ñ c Σ∇N vanishes with Σ∇N = 0 for a full stencil): a linear velocity field's gradient
    comes out as c A, exactly."""
    s, dx, shape, idx, gw, rng = _stencils(d, seed=1)
    scale = np.full(int(np.prod(shape)), 0.3)
    i2, g2 = idx.copy(), gw.copy()
    surface_stencil_floor(s, np.zeros(d), dx, scale, np.arange(40, dtype=np.int64), i2, g2)
    A = rng.standard_normal((d, d))
    nodes = np.stack(np.meshgrid(*[np.arange(n) * dx for n in shape], indexing="ij"), -1).reshape(-1, d)
    v = nodes @ A.T
    for r in range(40):
        L = (v[i2[r]][:, :, None] * g2[r][:, None, :]).sum(axis=0)
        assert np.allclose(L, 0.3 * A, atol=1e-10)


def test_a_drop_landing_on_a_wetting_ramp_needs_no_halved_step(tmp_path, capsys):
    """Frame 1002 of ``assets/scenes/ramps.toml`` (two 2.8 mm water drops landing on 20° USD ramps at 60°
    and 120°, σ = 0.072 N/m, implicit): the band's facets inside the 60° ramp pushed nodes of 1e-7 of the
    heaviest node's mass under its upper end to 25–460 m/s and Newton cycled; 5 of the frame's steps were
    halved ('Newton converges too slowly'). With the band fallback each such step is redone at its own
    size and none is halved."""
    scene = os.path.join(REPO, "assets", "scenes", "ramps.toml")
    assert cli.main(["bake", scene, "--cache", str(tmp_path / "c"), "--frames", "1001-1002", "--threads", "1"]) == 0
    text = capsys.readouterr().err
    assert "simulate frame 1002" in text
    assert "kept off their nearly massless nodes" in text          # the fallback ran
    assert "retried with half the step" not in text
