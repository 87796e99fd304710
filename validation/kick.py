"""What kicks a particle: the implicit solve's velocity change split by energy term.

At the minimiser v̂ of the step's incremental potential E(v̂) = ½ Σ_i m_i |v̂_i − v*_i|² + Σ_terms Ψ(v̂)
the projected gradient vanishes, so on every node without a support condition

    v̂_i − v*_i = Σ_terms (−∂Ψ/∂v̂_i) / m_i          [m/s]

up to the solve's residual. :func:`velocity_change_by_term` returns each term's share of the right-hand
side at v̂, and the rest (the supports' reactions on the held components, plus the residual divided by
the node mass); :func:`at_particle` interpolates them at a particle with its B-spline weights. Take the
split right after the solve: G2P then moves the solve's particles and their J in place, and the
elastic share read afterwards is that of J_{n+1}. Used by ``tools/kick_trace.py``
(docs/validation/contact.md, "What kicks a loose particle (session 26)").
"""
from __future__ import annotations

import numpy as np

from solver.grid import implicit_grid as _ig

REST = "supports and residual"
"""The key of the part of v̂ − v* that no term accounts for."""


def velocity_change_by_term(prob, v: np.ndarray) -> dict:
    """{term name: (n_act, d) [m/s]}: −∂Ψ/∂v̂_i / m_i of every term of the implicit Problem ``prob`` at the
    velocities ``v`` (n_act, d) [m/s] (each bulk term's stress scattered on its own, then each point
    term's gradient), ``"v - v*"``: v − v*, and :data:`REST`: (v − v*) minus the sum of the terms."""
    parts = {"v - v*": v - prob.vstar}
    L = np.empty_like(prob._L)
    _ig.gather_grad(v, prob.idx, prob.gw, L)
    for term in prob.bulk:
        S = np.zeros_like(prob._S)
        term.add_stress(prob, L, 1, S)
        out = np.zeros_like(v)
        _ig.scatter_stress(S, prob.idx, prob.gw, *prob.sort, out)
        parts[term.name] = -out / prob.m[:, None]
    for term in prob.point_terms:
        out = np.zeros_like(v)
        term.add_gradient(prob, v, out, False)
        parts[term.name] = -out / prob.m[:, None]
    total = sum(val for k, val in parts.items() if k != "v - v*")
    parts[REST] = parts["v - v*"] - total
    return parts


def stencil(prob, x: np.ndarray) -> tuple:
    """(nodes (3^d,) int64 indices into the Problem's active nodes, −1 where inactive; weights (3^d,)):
    the quadratic B-spline stencil of the point x (d,) [m] on the Problem's grid (G2P's,
    :func:`solver.grid.implicit_grid.stencil_3d` / ``stencil_2d`` over the Problem's active nodes)."""
    g, ws, d = prob.model.grid, prob.ws, prob.d
    S = 3 ** d
    idx, gw, w = np.empty((1, S), np.int64), np.empty((1, S, d)), np.empty((1, S))
    ws.node_idx[prob.act] = np.arange(prob.act.size, dtype=np.int64)
    try:
        (_ig.stencil_3d if d == 3 else _ig.stencil_2d)(np.ascontiguousarray(np.reshape(x, (1, d)), np.float64),
                                                      ws.origin, g.dx, ws.shape, ws.node_idx, idx, gw, w)
    finally:
        ws.node_idx[prob.act] = -1                  # leave the map clean, as the Problem does
    return idx[0], w[0]


def at_particle(prob, parts: dict, x: np.ndarray) -> dict:
    """{name: (d,) [m/s]}: each entry of ``parts`` (:func:`velocity_change_by_term`) interpolated at the
    point x (d,) [m] with the B-spline weights of its active stencil nodes (G2P's weights)."""
    nodes, w = stencil(prob, x)
    ok = nodes >= 0
    return {k: (w[ok, None] * val[nodes[ok]]).sum(axis=0) for k, val in parts.items()}
