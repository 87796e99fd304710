"""The wall's normal traction on the liquid next to it: the boundary term of the weak form that the
node constraints of a wall leave out (the MPM boundary layer).

MPM's internal force f_i = −Σ_p V_p σ_p ∇N_i(x_p) is the weak form of ∇·σ with a traction-free
boundary. A wall is imposed only on the nodes on or beyond its plane (their normal velocity is
removed, so they take the wall's reaction); the first node row inside the liquid is free, and its
quadratic B-spline N_1 still reaches the plane (N_1 = 1/8 there). A uniform pressure p then does not
balance on that row: the particles above it push it towards the wall, nothing pushes back where the
liquid's mirror image would, a net p N_1(wall) per unit of wall area (the missing boundary integral
∮ p N_i n dA). In equilibrium the particles of the bottom layer carry the difference: they are
compressed above the interior pressure (measured on a 2D sessile drop at 150°, radius 10 cells: about
1.56 p over its half-cell height), and that compressed layer is a strut along the support. Its force
per unit of contact line, (p_b − p) × its height, is a spreading force the Laplace pressure sets: it
adds Δ ≈ 0.03 k to the horizontal balance of the drop (Young's cos θ' = cos θ + Δ/k), the bias towards
wetting measured on every contact angle and present at 90° with no wetting term at all
(docs/validation/contact.md, "The wall's traction", session 14).

The term gives the nodes the wall's traction on the liquid, distributed with the B-spline weights of
the boundary points, over the points b of the wall under the liquid, on the nodes that do not carry the
support's condition (:func:`held_nodes`; on those the constraint already supplies the reaction, and
with it the Coulomb friction it derives from the normal velocity it removes):

    Ψ_t(v̂) = Σ_b w_b [1 + dt m_b · v̂(s_b)],   w_b = −p_b A_b                                   [J]

s_b the point on the wall plane under a particle near it, m_b the wall's unit normal into the liquid,
p_b = −λ (J − 1) the particle's pressure [Pa] (:func:`solver.terms.materials.liquid_pressure`; it carries
row patterns that the nodes do not see, and a pressure sampled from the grid instead was tried in
session 15, docs/validation/contact.md), A_b its
share of the wall area [m²; m in 2D]: V_p ω(z_p)/h with z_p the particle's distance to the plane,
h = dx/2 the particle spacing and ω(z) = max(0, 1 − z/(2h)) a tent that makes Σ_p V_p ω/h the wall
area under a lattice block (rows at h/2 and 3h/2: ω = ¾ and ¼). Its force on a free node i is p_b A_b N_i(s_b) m_b:
the first free row gets the push that balances the uniform pressure (p/8 per node cell of a flat wall
on a node plane). p_b is frozen at the start of the step (explicit in the pressure, like the surface
coefficients), so Ψ_t is linear in v̂: gradient w_b dt N_i(s_b) m_b, zero Hessian, no definiteness
question; its explicit force is the same push (both through the wetting term's stencil and scatter,
:class:`solver.terms.WallTraction`). Only the wall-normal velocity at the wall enters, so
it does no work on a velocity field that meets the wall tangentially, and in the continuum limit
(v̂ · m = 0 on the wall) none at all.

It changes nothing away from walls (no point), and only the liquid particles within one cell of a box
wall plane or of a held collider's surface give points (on a collider: at x − φ∇φ, m = ∇φ, the tent
over φ; exact for a flat one), and only on supports without Coulomb friction: friction is derived from
the normal velocity a support's constraint removes, and the traction takes part of the reaction off
the constrained nodes (the drops of ``ramps.toml``, μ 0.25, slid twice as far with it; counting the
traction's part in the friction made the friction exact on a block, 0.997 of μ p A dt against 0.872,
but on the ramps the 60° drop threw particles at up to 0.64 m/s, sessions 15 and 21). Friction pins a
sessile drop's contact line by more than the strut biases it (2D 90° from 105°, μ 0.25: 95.4°;
docs/validation/contact.md). It is added by the surface stage (:class:`solver.surface.surface_step.SurfaceStage`),
the physics whose equilibrium the strut biased (the contact angle, from the balance of the capillary
pressure against the surface's ends); a scene without surface tension keeps its pressure boundary layer
at the walls (a few tenths of the pressure in the bottom half cell).
"""
from __future__ import annotations

import numpy as np


def held_nodes(model, ws) -> np.ndarray:
    """(*grid.shape) bool: the nodes that carry a support's condition, the box walls' bands (``wall_cells``
    nodes from each face, the face's node included) and the nodes inside a collider (φ ≤ its
    ``node_band``; the colliders sampled at the nodes, ``ws.node_phi``). The traction skips them: their
    normal part goes to the support's constraint, which supplies the reaction there (and with it
    Coulomb friction, from the normal velocity it removes)."""
    g = model.grid
    shape = tuple(int(c) for c in g.shape)
    held = np.zeros(shape, bool)
    if model.walls is not None:
        w = int(g.wall_cells) + 1
        for a in range(g.dim):
            lo = [slice(None)] * g.dim
            hi = [slice(None)] * g.dim
            lo[a], hi[a] = slice(0, w), slice(shape[a] - w, shape[a])
            held[tuple(lo)] = True
            held[tuple(hi)] = True
    if model.colliders and ws.node_phi.shape == shape:
        held |= (ws.node_id >= 0) & (ws.node_phi <= 0.0)
    return held


TENT = 2.0
"""The tent's reach ω(z) = max(0, 1 − z / (TENT h)) in particle spacings h = dx/2 (one cell). The
points are made by :func:`solver.surface.surface_step.wall_traction_points`."""
