"""Relaxation of the liquid particles' volume ratio J towards the grid's version of it, after every
step (``Model.j_relax``, off by default: for measurement; :func:`solver.integrators.driver.step`;
session 24, docs/validation/contact.md, "The bottom row's frozen tension").

A liquid particle's J integrates its own velocity divergence, J ← J (1 + dt ∇·v(x_p)), with ∇·v read
through the quadratic B-spline gradients at x_p. Where the stencil is truncated (the rows within a
cell of a held wall: the nodes on and beyond it carry no normal velocity), neighbouring particle rows
read different divergences in the same flow, and a spreading drop ends with its rows at different J:
the 2D 30° sessile drop of the contact-angle tests (radius 30 cells, 1e5 Pa) stands at 34.6° with its
bottom row at −9 to −13 times its Laplace pressure and the row above at +13 to +18 times. The grid
does not see most of that pattern (one cell holds both rows), nothing relaxes it, and through the
truncated stencil at the wall it holds the drop up: the affine mode's power of the running drop is
−0.47 k dx per contact point with a uniform pressure (it should spread), −0.02 with its own J.

The grid's J here is :func:`grid_average_J`, the volume-weighted average at each particle's stencil,
J_i = Σ_p w_ip V⁰_p J_p / Σ_p w_ip V⁰_p and J̄_p = Σ_i w_ip J_i (w_ip the quadratic B-spline weights of
:mod:`solver.grid.transfer`). Since Σ_i w_ip = 1 it keeps the liquid's volume Σ_p V⁰_p J_p and a
uniform J to round-off and a linear J inside the liquid, and never raises Σ_p V⁰_p λ/2 (J_p − 1)²
(Jensen's inequality twice). Near a free surface it is biased (the edge's nodes see the interior), and
applied every step the bias adds up: with ``j_relax = 1`` an explicit hydrostatic column came to rest
with its mid-depth pressure 33 % high (``tests/test_solver_explicit.py``). An L2 projection onto the
B-splines would be exact there (a session script, Jacobi-CG on Wᵀ V W: the column passed) but cost 43
times as much (1.04 s against 0.024 s for 39 304 particles in 3D) and did not converge on jittered
edges in 3D; it is not here.

Measured (``tools/contact_line_fringe.py --relax-j 1``): the 2D 30° drop's fit holds within 0.6° of
30° for 6 s in 1.2 s segments (contact line 28.0–31.6°), but its loose particles run along the floor
at 0.1–0.35 m/s, the fit reads 40° by 7.2 s, and the 2D 60° drop grows a foot after 3.6 s; the session
script's projection gave 29.9–32.6° without the spikes. In 3D the 60° drop read 59.88° / 59.42° at
1.2 s with 19 fringe particles, the fastest at 18.7 mm/s (shipped: 59.60° / 59.73°, 12.5 mm/s), and the
30° drop still threw particles (by 0.9 s). So it stays off. Solids are left alone. NumPy: the
same bits on any thread count.
"""
from __future__ import annotations

import itertools

import numpy as np

from solver.errors import InputError


def _stencil(x: np.ndarray, origin: np.ndarray, dx: float):
    """(base (N, d) int64, w (N, d, 3)): the quadratic B-spline stencil of the points x (N, d) [m] on
    nodes ``origin + i dx`` (the weights of :mod:`solver.grid.transfer`)."""
    u = (x - origin) / dx
    base = np.floor(u - 0.5).astype(np.int64)
    fx = u - base
    w = np.stack([0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2], axis=-1)
    return base, w


def grid_average_J(x: np.ndarray, J: np.ndarray, vol0: np.ndarray, origin, dx: float) -> np.ndarray:
    """(N,) Σ_i w_ip J_i with J_i = Σ_q w_iq V⁰_q J_q / Σ_q w_iq V⁰_q over the points x (N, d) [m], their
    volume ratios J (N,) and rest volumes vol0 (N,) [m^d]: the grid's volume-weighted average of J
    read back at each point (module docstring). The node sums are ``np.bincount`` over the points in
    their order: the same bits for the same input."""
    x = np.asarray(x, np.float64)
    n, d = x.shape
    if n == 0:
        return np.zeros(0)
    base, w = _stencil(x, np.asarray(origin, np.float64), float(dx))
    lo = base.min(axis=0)
    shape = base.max(axis=0) - lo + 3
    strides = np.cumprod(np.r_[1, shape[::-1][:-1]])[::-1]          # C order over the node box
    first = (base - lo) @ strides
    size = int(np.prod(shape))
    num = np.zeros(size)
    den = np.zeros(size)
    cols = []
    for o in itertools.product(range(3), repeat=d):
        wo = w[:, 0, o[0]].copy()
        for a in range(1, d):
            wo *= w[:, a, o[a]]
        node = first + int(np.dot(o, strides))
        num += np.bincount(node, wo * vol0 * J, minlength=size)
        den += np.bincount(node, wo * vol0, minlength=size)
        cols.append((wo, node))
    Ji = np.divide(num, den, out=np.ones_like(num), where=den > 0.0)
    out = np.zeros(n)
    for wo, node in cols:
        out += wo * Ji[node]
    return out


def relax_J(model, p, alpha: float) -> None:
    """Blend the liquid particles' J of ``p`` in place towards its grid average over the liquid
    particles on ``model.grid`` (:func:`grid_average_J`): J ← (1 − α) J + α J̄, α in [0, 1]."""
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"the J relaxation's alpha must lie in [0, 1], got {alpha!r}")
    if alpha == 0.0 or p.n == 0:
        return
    liquid = np.array([m.kind == "liquid" for m in model.materials])[p.material]
    if not liquid.any():
        return
    g = model.grid
    Jbar = grid_average_J(p.x[liquid], p.J[liquid], p.vol0[liquid], g.origin, g.dx)
    p.J[liquid] = (1.0 - alpha) * p.J[liquid] + alpha * Jbar
