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
    the quadratic B-spline stencil of the point x (d,) [m] on the Problem's grid."""
    g = prob.model.grid
    d = g.dim
    u = (np.asarray(x, np.float64) - prob.ws.origin) / g.dx
    base = np.floor(u - 0.5).astype(np.int64)
    f = u - base
    W = np.stack([0.5 * (1.5 - f) ** 2, 0.75 - (f - 1.0) ** 2, 0.5 * (f - 0.5) ** 2], -1)   # (d, 3)
    shape = tuple(int(s) for s in prob.ws.shape)
    amap = -np.ones(int(np.prod(shape)), np.int64)
    amap[prob.act] = np.arange(prob.act.size)
    nodes, wts = [], []
    for o in np.ndindex(*(3,) * d):
        n = base + np.asarray(o)
        if np.any(n < 0) or np.any(n >= np.asarray(shape)):
            nodes.append(-1)
        else:
            nodes.append(int(amap[np.ravel_multi_index(tuple(n), shape)]))
        wts.append(float(np.prod([W[k, o[k]] for k in range(d)])))
    return np.asarray(nodes), np.asarray(wts)


def at_particle(prob, parts: dict, x: np.ndarray) -> dict:
    """{name: (d,) [m/s]}: each entry of ``parts`` (:func:`velocity_change_by_term`) interpolated at the
    point x (d,) [m] with the B-spline weights of its active stencil nodes (G2P's weights)."""
    nodes, w = stencil(prob, x)
    ok = nodes >= 0
    return {k: (w[ok, None] * val[nodes[ok]]).sum(axis=0) for k, val in parts.items()}
