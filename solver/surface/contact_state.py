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
from solver.surface.surface_step import TOUCH, _near_contact, _sdf_sample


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
    return (near & _liquid(model, p)).astype(np.int32)


def _liquid(model: Model, p: Particles) -> np.ndarray:
    """(N,) bool: the particles of a liquid material (not in the solid phase of a melting one)."""
    liquid = np.array([m.kind == "liquid" for m in model.materials])[p.material]
    if "phase" in p.fields:
        liquid &= p.fields["phase"] == 0
    return liquid


def hold_masks(model: Model, p: Particles, t: float, reach: float):
    """The wetted contact of the separating supports: (walls (2d, n_nodes) bool or None, colliders
    (n_nodes,) bool or None) over the grid's nodes (C order), or None when no separating support is
    touched. ``walls[f]`` marks the nodes in the quadratic B-spline stencils (3^d nodes) of the liquid
    particles within ``reach`` [m] of box wall face f (−x, +x, −y, …) and near a particle touching it
    (:func:`solver.surface.surface_step._near_contact`, :data:`solver.surface.surface_step.TOUCH`): the
    particles that :func:`solver.surface.surface_step.contact_ghosts` mirrors, when the walls separate
    (``model.walls == "separate"``); ``colliders`` those of the liquid particles within ``reach``
    outside a separating collider (``boundary = "separate"``) near one touching it.

    Why: a liquid wets what it touches, and opening a gap under a wetted contact costs the work of
    adhesion W_a = k (1 + cos θ) per unit area over a molecular distance; a liquid leaves a support only
    where its contact line recedes. The grid's separating condition lets any node move away, so the
    capillary dipoles of the facets at the contact line pulled the nodes under the liquid off the
    wall (2D, R = 10 cells: the zero-gravity drop peeled off the floor; with gravity the solve blew up,
    docs/validation/contact.md). The surface stage sees contact where it mirrors the liquid, so the
    grid holds there: the implicit solve (:class:`solver.terms.ContactHold`) and the explicit grid
    update hold the normal velocity of these nodes both ways, as a slip support does (held only at the
    touching particles' stencils, the tip of a 60° drop lifted 1–2 cells off the floor and the drop
    did not spread: a −9 % base under gravity)."""
    g = model.grid
    d = g.dim
    sep_walls = model.walls == "separate"
    sep_cols = [c for c in model.colliders if c.boundary == "separate"]
    if p.n == 0 or not (sep_walls or sep_cols):
        return None
    x = np.ascontiguousarray(p.x, np.float64)
    liquid = _liquid(model, p)
    band = TOUCH * g.dx
    shape = np.asarray(g.shape, np.int64)
    nn = int(np.prod(shape))

    def mark(dist):
        cand = liquid & (dist < reach)
        sel = np.flatnonzero(cand)[_near_contact(g, x, liquid & (dist < band), cand, reach)]
        m = np.zeros(nn, bool)
        if not sel.size:
            return m
        base = np.floor((x[sel] - np.asarray(g.origin, float)) / g.dx - 0.5).astype(np.int64)
        for off in np.ndindex(*(3,) * d):
            c = np.clip(base + np.asarray(off), 0, shape - 1)
            m[np.ravel_multi_index(tuple(c.T), tuple(shape))] = True
        return m

    walls = cols = None
    if sep_walls:
        lo, hi = g.walls_bounds()
        walls = np.zeros((2 * d, nn), bool)
        for a in range(d):
            walls[2 * a] = mark(x[:, a] - lo[a])
            walls[2 * a + 1] = mark(hi[a] - x[:, a])
        if not walls.any():
            walls = None
    if sep_cols:
        phi = np.full(p.n, np.inf)
        for c in sep_cols:
            phi = np.minimum(phi, _sdf_sample(c, x, t)[0])
        cols = mark(np.where(phi >= 0.0, phi, 0.0))
        if not cols.any():
            cols = None
    if walls is None and cols is None:
        return None
    return walls, cols
