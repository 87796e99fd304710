"""The implicit solve's velocity change split by energy term (:mod:`validation.kick`, used by
``tools/kick_trace.py``): at the solve's minimiser the terms' shares account for v̂ − v* on every
node without a support condition, up to the solve's residual."""
from __future__ import annotations

import numpy as np
import pytest

from solver.integrators import implicit
from solver.surface.surface_step import SurfaceStage
from solver.terms import material_terms
from validation.caps import DX, K, cap_scene
from validation.kick import REST, at_particle, stencil, velocity_change_by_term

pytestmark = pytest.mark.usefixtures("one_thread")


def _solved_step(theta=60.0, dt=1.0e-3):
    """A 2D drop of radius 6 cells from 90° on a θ slip floor, one implicit step of ``dt`` [s] with surface
    tension, solved 1000 times tighter than the default (so that the residual is small)."""
    import dataclasses
    model, p, floor = cap_scene(theta, 90.0, R=6)
    model = dataclasses.replace(model, newton_tol=1e-3 * model.newton_tol, newton_rtol=1e-3 * model.newton_rtol)
    ws = implicit.ImplicitWorkspace(model, p.n)
    ws.resize(p.n)
    stage = SurfaceStage(K)
    q, extra, _ = stage.before(model, p, dt, 0.0, ws, "implicit")
    prob = implicit.Problem(model, q, dt, 0.0, ws, material_terms(model) + list(extra))
    v, _ = implicit.solve(prob)
    return model, prob, v, floor


def test_the_terms_account_for_the_velocity_change_off_the_supports():
    """The drop of :func:`_solved_step` on a 60° floor: on the free nodes heavier than a tenth of the
    heaviest, the part no term accounts for is below 1e-4 of the largest velocity change there (measured
    1.3e-5: the solve's residual; 1e-2 at the default tolerance, 1.5e-8 a thousand times tighter still),
    while the surface, elastic and wetting shares are each larger than 1e-2 of it (measured 4.6–7.3 times
    it); on the floor's held nodes the rest is the support's normal reaction, its tangential part as small
    as off the support."""
    model, prob, v, floor = _solved_step()
    parts = velocity_change_by_term(prob, v)
    assert {"v - v*", "elastic", "surface", "wetting", REST} <= set(parts)
    held = np.zeros(prob.act.size, bool)
    held[np.unique(prob.cnode)] = True
    heavy = (prob.m > 0.1 * prob.m.max()) & ~held
    scale = np.abs(parts["v - v*"][heavy]).max()
    assert scale > 0
    assert np.abs(parts[REST][heavy]).max() < 1e-4 * scale
    for name in ("surface", "elastic", "wetting"):
        assert np.abs(parts[name][heavy]).max() > 1e-2 * scale
    on_floor = held & (prob.m > 0.1 * prob.m.max())
    assert on_floor.any()
    assert np.abs(parts[REST][on_floor, 0]).max() < 1e-4 * scale           # tangential: none
    assert np.abs(parts[REST][on_floor, 1]).max() > 1e-2 * scale           # normal: the reaction


def test_the_stencil_weights_sum_to_one_and_interpolate_linear_fields():
    """At a particle inside the liquid every stencil node is active, the weights sum to 1 and a field
    linear in the node positions is interpolated exactly (the quadratic B-spline's linear precision)."""
    model, prob, v, floor = _solved_step()
    g = model.grid
    x = prob.p.x[np.argmin(np.abs(prob.p.x[:, 1] - (floor + 2.1 * DX)))]
    nodes, w = stencil(prob, x)
    assert (nodes >= 0).all() and abs(w.sum() - 1.0) < 1e-12
    flat = prob.act
    ij = np.stack(np.unravel_index(flat, tuple(int(s) for s in prob.ws.shape)), axis=1)
    pos = prob.ws.origin + ij * g.dx
    lin = {"f": np.stack([2.0 * pos[:, 0] - 3.0 * pos[:, 1] + 0.5, pos[:, 1]], axis=1)}
    got = at_particle(prob, lin, x)["f"]
    assert np.allclose(got, [2.0 * x[0] - 3.0 * x[1] + 0.5, x[1]], atol=1e-12)
