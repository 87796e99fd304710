"""Contact state of the particles: which liquid particles touch a support (the ``wetted`` field).

A liquid particle is *wetted* (1) when it lies within :data:`solver.surface.surface_step.TOUCH` grid
cells (0.6 dx) of a box wall plane or of a collider's surface (its SDF φ < 0.6 dx), else 0: the
particles of the liquid–solid interface, the ones whose surface particles
:func:`solver.surface.surface_step.wetting_facets` makes the wetted facets (a resting liquid's
lowest layer sits ¼ dx above the plane, the next one ¾ dx). Solid particles (a solid material, or
the solid phase of a melting one) are never wetted. The pipeline writes it at each frame's end for a
scene with surface tension, as the particle field ``wetted`` (int32 label), exported as the USD
points primvar ``wetted`` for shading wet patches; the solver itself does not read it.
"""
from __future__ import annotations

import numpy as np

from solver.state import Model, Particles
from solver.surface.surface_step import TOUCH, _sdf_sample


def wetted(model: Model, p: Particles, t: float) -> np.ndarray:
    """(N,) int32: 1 for the liquid particles of ``p`` within ``TOUCH`` · dx of a box wall plane (any
    wall condition) or of a collider at time t [s] (any boundary), else 0."""
    x = np.ascontiguousarray(p.x, np.float64)
    near = np.zeros(p.n, bool)
    band = TOUCH * model.grid.dx
    if p.n == 0:
        return near.astype(np.int32)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        near |= (np.minimum(x - lo, hi - x) < band).any(axis=1)
    for c in model.colliders:
        near |= _sdf_sample(c, x, t)[0] < band
    liquid = np.array([m.kind == "liquid" for m in model.materials])[p.material]
    if "phase" in p.fields:
        liquid &= p.fields["phase"] == 0
    return (near & liquid).astype(np.int32)
