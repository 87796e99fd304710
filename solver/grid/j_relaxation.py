"""Relaxation of the support rows' volume ratio J (``Model.j_relax`` = α, off (0) by default: a
measurement switch; :func:`solver.integrators.driver.step`; docs/validation/contact.md, "The bottom
row's frozen tension" and "The support rows' J relaxed"): after every step the liquid particles whose
B-spline stencil holds a held node of a slip or separating support (a box wall band's or a collider's
node, :func:`held_nodes`, :func:`touches`) move their J towards its moving-least-squares average over
those rows alone (:func:`rows_average_J`), J ← (1 − α) J + α J̄, and one uniform shift over the rows
restores their volume Σ V⁰ J to round-off.

Why. A liquid particle's J integrates its own velocity divergence, J ← J (1 + dt ∇·v(x_p)), read
through the quadratic B-spline gradients at x_p. On a support the held nodes discard the normal part
of the force f_i = −Σ_p V_p p_p ∇w_ip, so a pressure pattern whose force lands only there is invisible
to the grid: with rows at ¼ and ¾ dx above a wall plane, Δp₂ = −1.5 Δp₁ (0.75 Δp₁ + 0.5 Δp₂ = 0 at the
first free node). Nothing relaxes such a pattern, and a spreading drop builds one: the 2D 30° sessile
drop of the contact-angle tests (radius 30 cells, 1e5 Pa) stands at 34.6° with its bottom row at −9 to
−13 times its Laplace pressure and the next row at +13 to +18 times, and the pattern holds it up
through the rows' tangential forces (the affine mode's power −0.47 k dx per contact point with a
uniform pressure, −0.02 with its own J: :func:`validation.contact_mode.running_balance`).

Why this average. The moving least squares reproduce a J linear in x on every row, the wall's side
included, so a hydrostatic column is left as it is; the rows' pattern is not linear across three rows
and is cut. Averaging the rows on the grid instead (the B-spline node average of J over the rows read
back at them: volume-exact, never raising the bulk energy) is one-sided at the wall and flattens the
hydrostatic gradient there every step, which kicked an explicit column at about g dt per step (0.02–
0.04 m/s, not at rest); over the whole liquid (session 24) it was also biased at free surfaces; rows
averaged towards the whole liquid's grid J broke volume conservation and threw particles at the 2D 30°
drop's contact line.

Measured (``tools/contact_line_fringe.py --angles --relax-j 1``; docs/validation/contact.md): the
2D 30° drop's contact line 29.0–31.5° and fit 29.6–30.9° over 7.2 s in 1.2 s segments, 29.8–32.2° /
29.9–31.2° in every 0.2 s segment to 6 s, the fastest particle under 46 mm/s (off: 34.6–36.0°); the
hydrostatic columns come to rest (figures of a SciPy version of the same average). It costs 1.6
explicit steps of the same liquid (``tools/bench_j_relax.py``). Why it stays off: in 3D the loose
contact-line particles come back (the 60° drop at 1.2 s: a particle at 105 mm/s six cells out along
the floor, the fit 57.2°; off: 15.5 mm/s, 59.7°), and on by default it fails four tests of the default
tier: both hysteresis tests (a receding drop goes on past its receding angle, 119° against 108–115° at
0.4 s), a 60° drop on a collider throws particles, and the warm start saves less. Relaxing sticky
supports' rows too made the shallow heated layer's Marangoni flow read 8.1 % above lubrication theory,
so they are left out. Numba and NumPy: the same bits on any thread count. Solids are left alone.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from solver.errors import InputError

RIDGE = 1e-3    # the moving least squares' ridge on the slope moments, per unit fill (rows_average_J)


def _base(x: np.ndarray, origin: np.ndarray, dx: float) -> np.ndarray:
    """(N, d) int64: the first node of the quadratic B-spline stencil of the points x (N, d) [m] on nodes
    ``origin + i dx`` (:func:`solver.grid.transfer._weights`' base)."""
    return np.floor((x - origin) / dx - 0.5).astype(np.int64)


def held_nodes(model, ws) -> np.ndarray:
    """(grid shape) bool: the nodes of the slip and separating supports, those that get their condition
    this step: the box wall bands (nodes on and beyond a wall plane, ``GridSpec.wall_cells`` cells inside
    the grid's edge) and the colliders' nodes with φ ≤ 0 (``ws.node_phi`` / ``ws.node_id`` of
    :func:`solver.integrators.explicit.sample_colliders`), :mod:`solver.grid.boundary`'s rule. Sticky
    supports are left out: they hold no contact line, and relaxing their rows changed a no-slip layer's
    flow (the heated layer of ``tests/test_heat.py`` read +8.1 % over lubrication theory, +2.8 % without)."""
    g = model.grid
    held = np.zeros(g.shape, bool)
    if model.walls is not None and model.walls != "sticky":
        c = g.wall_cells
        for a, n in enumerate(g.shape):
            i = np.arange(n)
            band = (i <= c) | (i >= n - 1 - c)
            held |= band.reshape((-1,) + (1,) * (g.dim - 1 - a)) if a < g.dim - 1 else band
    if model.colliders and ws is not None and ws.node_phi.shape == held.shape:
        sticky = np.array([c.boundary == "sticky" for c in model.colliders])
        held |= (ws.node_id >= 0) & (ws.node_phi <= 0.0) & ~sticky[np.maximum(ws.node_id, 0)]
    return held


def touches(x: np.ndarray, origin, dx: float, held: np.ndarray) -> np.ndarray:
    """(N,) bool: whether the quadratic B-spline stencil (3^d nodes from its base node) of each point x
    (N, d) [m] holds a node of the bool node mask ``held`` (grid shape); nodes outside the mask count
    as not held. One gather per point from the mask dilated over the stencil (separable, per axis)."""
    n, d = x.shape
    base = _base(np.asarray(x, np.float64), np.asarray(origin, np.float64), float(dx))
    any3 = held.copy()
    for a in range(d):                     # any3[i] = any(held[i + o]) for o in {0, 1, 2}^d
        m = any3.copy()
        lead = [slice(None)] * d
        for o in (1, 2):
            lead[a] = slice(0, any3.shape[a] - o)
            src = [slice(None)] * d
            src[a] = slice(o, None)
            m[tuple(lead)] |= any3[tuple(src)]
        any3 = m
    shape = np.asarray(held.shape)
    out = np.zeros(n, bool)
    ok = np.all((base >= 0) & (base < shape), axis=1)
    out[ok] = any3[tuple(base[ok].T)]
    lo = ~ok & np.all(base + 2 >= 0, axis=1) & np.all(base < shape, axis=1)    # a stencil over the low edge
    for i in np.flatnonzero(lo):
        box = tuple(slice(max(b, 0), b + 3) for b in base[i])
        out[i] = bool(held[box].any())
    return out


@njit(cache=True)
def _cells(x, h):
    """(order (N,), starts (C + 1,), cell (N, d) int64, dims (d,) int64): the points x (N, d) binned
    into cubes of side h, sorted by cell (stable) with each cell's first index in ``order``."""
    n, d = x.shape
    lo = np.empty(d)
    for a in range(d):
        lo[a] = x[:, a].min()
    cell = np.empty((n, d), np.int64)
    dims = np.zeros(d, np.int64)
    for p in range(n):
        for a in range(d):
            c = int(np.floor((x[p, a] - lo[a]) / h))
            cell[p, a] = c
            if c + 1 > dims[a]:
                dims[a] = c + 1
    key = np.zeros(n, np.int64)
    for p in range(n):
        k = 0
        for a in range(d):
            k = k * dims[a] + cell[p, a]
        key[p] = k
    ncell = 1
    for a in range(d):
        ncell *= dims[a]
    counts = np.zeros(ncell + 1, np.int64)
    for p in range(n):
        counts[key[p] + 1] += 1
    for c in range(ncell):
        counts[c + 1] += counts[c]
    order = np.empty(n, np.int64)
    fillp = counts[:-1].copy()
    for p in range(n):                      # counting sort: stable, by the points' order
        order[fillp[key[p]]] = p
        fillp[key[p]] += 1
    return order, counts, cell, dims


@njit(parallel=True, cache=True)
def _mls_rows(x, J, vol0, dx, reach, ridge, out, fill):
    """The kernel of :func:`rows_average_J`: out (N,) J̄ and fill (N,) Σ_q w_pq [m^d], each point's sums
    over its neighbours in the fixed order of the cells (the 3^d around its own) and of the points within
    a cell: the same bits on any thread count."""
    n, d = x.shape
    h = reach * dx
    r2max = reach * reach
    order, starts, cell, dims = _cells(x, h)
    m = d + 1
    noff = 3 ** d
    for p in prange(n):
        M = np.zeros((m, m))
        b = np.zeros(m)
        r = np.empty(m)
        r[0] = 1.0
        for o in range(noff):
            k = 0
            ok = True
            t = o
            for a in range(d):
                c = cell[p, a] + (t % 3) - 1
                t //= 3
                if c < 0 or c >= dims[a]:
                    ok = False
                k = k * dims[a] + c
            if not ok:
                continue
            for s in range(starts[k], starts[k + 1]):
                q = order[s]
                r2 = 0.0
                for a in range(d):
                    r[a + 1] = (x[q, a] - x[p, a]) / dx
                    r2 += r[a + 1] * r[a + 1]
                if r2 >= r2max:
                    continue
                u = 1.0 - r2 / r2max
                w = vol0[q] * u * u
                for a in range(m):
                    b[a] += w * J[q] * r[a]
                    for c in range(a, m):
                        M[a, c] += w * r[a] * r[c]
        fill[p] = M[0, 0]
        for a in range(1, m):
            M[a, a] += ridge * M[0, 0]
        for a in range(m):                 # symmetric: fill the lower triangle
            for c in range(a):
                M[a, c] = M[c, a]
        # Gaussian elimination (M is symmetric positive definite: no pivoting)
        for a in range(m):
            piv = M[a, a]
            for c in range(a + 1, m):
                f = M[c, a] / piv
                for e in range(a, m):
                    M[c, e] -= f * M[a, e]
                b[c] -= f * b[a]
        for a in range(m - 1, -1, -1):
            s_ = b[a]
            for c in range(a + 1, m):
                s_ -= M[a, c] * b[c]
            b[a] = s_ / M[a, a]
        out[p] = b[0]


def rows_average_J(x: np.ndarray, J: np.ndarray, vol0: np.ndarray, dx: float, reach: float = 1.5):
    """((N,) J̄, (N,) fill): the moving-least-squares average of J over the points x (N, d) [m] with
    volume ratios J (N,) and rest volumes vol0 (N,) [m^d]. At each point p the weighted linear fit
    J ≈ a + b · (x_q − x_p) over the points q within h = ``reach`` dx [m], weights
    w_pq = V⁰_q (1 − |x_q − x_p|² / h²)², gives J̄_p = a: exact for a J linear in x (a hydrostatic
    column's), whatever side the neighbours lie on; a direction without spread (one row) gets the
    slope 0 through a ridge of :data:`RIDGE` Σ_q w_pq on the moments. ``fill`` is Σ_q w_pq [m^d].
    Numba (:func:`_mls_rows`: neighbours from cubes of side h, one (d+1)² system per point)."""
    x = np.ascontiguousarray(x, np.float64)
    n = x.shape[0]
    out = np.empty(n)
    fill = np.empty(n)
    if n:
        _mls_rows(x, np.ascontiguousarray(J, np.float64), np.ascontiguousarray(vol0, np.float64), float(dx),
                  float(reach), RIDGE, out, fill)
    return out, fill


def relax_J(model, p, alpha: float, held: np.ndarray) -> None:
    """Blend in place the J of the liquid particles of ``p`` whose stencil holds a held node (``held``,
    :func:`held_nodes`: the support rows) towards their moving-least-squares average over the same rows
    (:func:`rows_average_J`): J ← (1 − α) J + α J̄, α in [0, 1], then one uniform shift over the rows
    restores their volume Σ V⁰ J to round-off (module docstring)."""
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"the J relaxation's alpha must lie in [0, 1], got {alpha!r}")
    if alpha == 0.0 or p.n == 0:
        return
    liquid = np.array([m.kind == "liquid" for m in model.materials])[p.material]
    if not liquid.any():
        return
    g = model.grid
    rows = np.flatnonzero(liquid)
    rows = rows[touches(p.x[rows], g.origin, g.dx, held)]
    if rows.size < 2:
        return
    J0, V = p.J[rows], p.vol0[rows]
    Jbar, _ = rows_average_J(p.x[rows], J0, V, g.dx)
    J1 = (1.0 - alpha) * J0 + alpha * Jbar
    J1 += ((V * J0).sum() - (V * J1).sum()) / V.sum()
    p.J[rows] = J1
