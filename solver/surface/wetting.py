"""The wetted liquid–solid interface as surface particles: where the liquid touches a box wall or a
collider, facets on the support that carry the wetting coefficient k_w = −k cos θ (Young).

Young's law from the energy: the solid's wetted area A_w costs (γ_SL − γ_SG) per unit area, and
γ_SG − γ_SL = k cos θ, so

    E = k A_LG + k_w A_w,   k_w = γ_SL − γ_SG = −k cos θ                      [J]

(Chen et al. 2021: the wetted interface's surface particles take γ_SL − γ_SG). Moving a contact
line by δ along the support changes A_w by δ and the free surface by cos θ δ (per unit line length),
so δE = (k cos θ + k_w) δ = 0 exactly at θ.

**Which facets.** The ghosted particle level set φ (:func:`solver.surface.surface_step.contact_ghosts`:
the particles mirrored across the support) is symmetric about the support, so its zero set crosses it
where the free contour ends; the wetted interface is {x on the support : φ(x) < 0}. The free surface's
facets beyond the support are the liquid's *mirror image* (a hemisphere's mirrored cap has area
2πR², its wetted disc πR²; measured in ``docs/validation/contact.md``), so they are not used for it.

* Box walls (:func:`wall_facets`): the wall planes lie on level-set node rows (the level set is
  anchored at the grid origin, h = dx/2, walls at whole cells), so φ on the plane is the grid's slice
  there. Each level-set cell face of the plane (a segment of length h in 2D, a square h² in 3D, split
  into two triangles) is clipped by the linear interpolant of φ along it: the facet is the wetted part,
  its centroid and area exact for that interpolant, so the wetted region ends exactly where the free
  contour (marching squares / cubes, the same edge interpolation) meets the plane. Normal: the wall's
  outward normal (out of the liquid).
* Colliders (:func:`collider_facets`): the zero contour of the collider's SDF ψ sampled on the same
  level-set nodes (marching squares / cubes), each facet clipped by the linear interpolant of φ over
  it, as on a box wall: in 2D its wetted fraction f = clip(½ − φ(s)/(|∇_t φ| L), 0, 1) (L its length)
  and its centroid moved by (1 − f) L/2 towards the wet side; in 3D the wet part of each triangle
  from φ at its corners (:func:`wet_part_of_triangles`). Until session 21 the 3D facets took the 2D
  rule with L = √area: on a flat collider the contact line's cells got 20 fewer wetted facets than the
  box wall's (792 against 812 on a 60° drop of radius 10 cells, their centroids up to 0.14 dx apart),
  and the 3D 60° drop on a flat collider threw particles at 94 mm/s by 0.2 s, where the box floor's
  crept at 6–8 mm/s (docs/validation/contact.md).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def plane_wetting_2d(f, x0, h, out_u, out_l):
    """Wetted parts of the segments [x0 + i h, x0 + (i+1) h] of a line where the linear interpolant of
    f (m,) [m] (φ at the line's nodes) is negative: centres out_u (≤ m−1,) [m] and lengths out_l [m];
    returns the count (serial, in node order)."""
    c = 0
    for i in range(f.shape[0] - 1):
        a, b = f[i], f[i + 1]
        if a < 0.0 and b < 0.0:
            out_u[c] = x0 + (i + 0.5) * h
            out_l[c] = h
        elif a < 0.0:
            ln = h * a / (a - b)
            out_u[c] = x0 + i * h + 0.5 * ln
            out_l[c] = ln
        elif b < 0.0:
            ln = h * b / (b - a)
            out_u[c] = x0 + (i + 1) * h - 0.5 * ln
            out_l[c] = ln
        else:
            continue
        if out_l[c] > 1e-12 * h:
            c += 1
    return c


@njit(cache=True, inline="always")
def _tri_wet(f0, f1, f2, x0, y0, x1, y1, x2, y2):
    """(area, centroid x, centroid y) of the part of the triangle (x_k, y_k) where the linear
    interpolant of its vertex values f_k is negative."""
    A = 0.5 * abs((x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0))
    n_in = (1 if f0 < 0.0 else 0) + (1 if f1 < 0.0 else 0) + (1 if f2 < 0.0 else 0)
    if n_in == 0:
        return 0.0, 0.0, 0.0
    cx = (x0 + x1 + x2) / 3.0
    cy = (y0 + y1 + y2) / 3.0
    if n_in == 3:
        return A, cx, cy
    # rotate so that vertex 0 is the odd one (alone on its side)
    if (f1 < 0.0) != (f0 < 0.0) and (f1 < 0.0) != (f2 < 0.0):
        f0, f1, f2, x0, y0, x1, y1, x2, y2 = f1, f2, f0, x1, y1, x2, y2, x0, y0
    elif (f2 < 0.0) != (f0 < 0.0) and (f2 < 0.0) != (f1 < 0.0):
        f0, f1, f2, x0, y0, x1, y1, x2, y2 = f2, f0, f1, x2, y2, x0, y0, x1, y1
    t1 = f0 / (f0 - f1)
    t2 = f0 / (f0 - f2)
    # the corner triangle at vertex 0: its area is t1 t2 A
    a = t1 * t2 * A
    px = (x0 + (x0 + t1 * (x1 - x0)) + (x0 + t2 * (x2 - x0))) / 3.0
    py = (y0 + (y0 + t1 * (y1 - y0)) + (y0 + t2 * (y2 - y0))) / 3.0
    if f0 < 0.0:
        return a, px, py
    rest = A - a
    if rest <= 0.0:
        return 0.0, 0.0, 0.0
    return rest, (A * cx - a * px) / rest, (A * cy - a * py) / rest


@njit(cache=True)
def plane_wetting_3d(f, u0, v0, h, out_u, out_v, out_a):
    """Wetted parts of the h × h squares of a plane grid f (mu, mv) [m] (φ at the nodes
    (u0 + i h, v0 + j h)), each split into the triangles (00, 10, 11) and (00, 11, 01) and clipped by
    the linear interpolant of its corner values: centroids (out_u, out_v) [m] and areas out_a [m²], one
    per square with a wetted part; returns the count (serial, in node order)."""
    c = 0
    for i in range(f.shape[0] - 1):
        for j in range(f.shape[1] - 1):
            f00, f10, f01, f11 = f[i, j], f[i + 1, j], f[i, j + 1], f[i + 1, j + 1]
            if f00 >= 0.0 and f10 >= 0.0 and f01 >= 0.0 and f11 >= 0.0:
                continue
            a1, x1, y1 = _tri_wet(f00, f10, f11, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0)
            a2, x2, y2 = _tri_wet(f00, f11, f01, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0)
            a = a1 + a2
            if a <= 1e-12:
                continue
            out_u[c] = u0 + (i + (a1 * x1 + a2 * x2) / a) * h
            out_v[c] = v0 + (j + (a1 * y1 + a2 * y2) / a) * h
            out_a[c] = a * h * h
            c += 1
    return c


def wall_facets(phi, origin, h, axis: int, plane: float, outward: float, lo, hi):
    """The wetted facets of the box wall plane x[axis] = ``plane`` [m]: (s (R, d) [m], n (R, d) the
    wall's outward normal ``outward`` (±1) e_axis, dA (R,) [m or m²]) from the level set φ (nx, ...)
    [m] at ``origin + i h`` (module docstring). Only the part of the plane inside the other walls'
    bounds [lo, hi] (the images beyond them are ghosts); empty when the plane is not a node row of φ
    (no liquid near it)."""
    d = phi.ndim
    j = int(round((plane - origin[axis]) / h))
    if not (0 <= j < phi.shape[axis]) or abs(origin[axis] + j * h - plane) > 1e-6 * h:
        return np.zeros((0, d)), np.zeros((0, d)), np.zeros(0)
    f = np.ascontiguousarray(np.take(phi, j, axis=axis))
    other = [a for a in range(d) if a != axis]
    if d == 2:
        u = np.empty(f.shape[0])
        ln = np.empty(f.shape[0])
        m = plane_wetting_2d(f, float(origin[other[0]]), float(h), u, ln)
        cols = [u[:m]]
        dA = ln[:m]
    else:
        size = (f.shape[0] - 1) * (f.shape[1] - 1)
        u, v, ar = np.empty(size), np.empty(size), np.empty(size)
        m = plane_wetting_3d(f, float(origin[other[0]]), float(origin[other[1]]), float(h), u, v, ar)
        cols = [u[:m], v[:m]]
        dA = ar[:m]
    s = np.empty((m, d))
    s[:, axis] = plane
    for a, c in zip(other, cols):
        s[:, a] = c
    inside = ((s[:, other] >= np.asarray(lo)[other]) & (s[:, other] <= np.asarray(hi)[other])).all(axis=1)
    n = np.zeros((m, d))
    n[:, axis] = outward
    return (np.ascontiguousarray(s[inside]), np.ascontiguousarray(n[inside]),
            np.ascontiguousarray(dA[inside]))


def multilinear(grid, origin, spacing, x, shift=None):
    """Multilinear interpolation of the node values ``grid`` (n0, ..., n_{d−1}) at ``origin + i spacing``
    (moved by ``shift`` (d,) [m] when given) at the points x (M, d): (value (M,), gradient (M, d)
    [per m], inside (M,) bool); value and gradient are 0 outside the grid."""
    d = grid.ndim
    x = np.asarray(x, np.float64)
    if shift is not None:
        x = x - shift
    u = (x - np.asarray(origin, np.float64)) / float(spacing)
    shape = np.asarray(grid.shape)
    ok = ((u >= 0.0) & (u <= shape - 1)).all(axis=1)
    i = np.minimum(np.floor(np.where(ok[:, None], u, 0.0)).astype(np.int64), shape - 2)
    f = np.where(ok[:, None], u, 0.0) - i
    val = np.zeros(x.shape[0])
    grad = np.zeros((x.shape[0], d))
    for corner in range(1 << d):
        bits = [(corner >> a) & 1 for a in range(d)]
        g = grid[tuple(i[:, a] + bits[a] for a in range(d))]
        w = np.ones(x.shape[0])
        for a in range(d):
            w = w * (f[:, a] if bits[a] else 1.0 - f[:, a])
        val += w * g
        for a in range(d):
            wa = np.ones(x.shape[0]) / float(spacing) * (1.0 if bits[a] else -1.0)
            for b in range(d):
                if b != a:
                    wa = wa * (f[:, b] if bits[b] else 1.0 - f[:, b])
            grad[:, a] += wa * g
    val[~ok] = 0.0
    grad[~ok] = 0.0
    return val, grad, ok


def wet_part_of_triangles(tri: np.ndarray, f: np.ndarray) -> tuple:
    """The part of each triangle ``tri`` (R, 3, 3) [m] where the linear interpolant of the corner values
    f (R, 3) is negative: (its fraction of the triangle's area (R,), its centroid (R, 3) [m]; the
    triangle's centroid where none of it is). One corner negative: the corner's small triangle, of
    fraction t_j t_k with t = f_i / (f_i − f_j) along the two edges from it; two: the triangle less the
    third corner's small triangle. Exact for the interpolant (the box walls' rule, :func:`wall_facets`)."""
    neg = f < 0.0
    cnt = neg.sum(axis=1)
    frac = (cnt == 3).astype(np.float64)
    cen = tri.mean(axis=1)
    part = (cnt == 1) | (cnt == 2)
    if part.any():
        T, F, one = tri[part], f[part], cnt[part] == 1
        i = np.where(one, np.argmax(neg[part], axis=1), np.argmin(neg[part], axis=1))   # the lone corner
        r = np.arange(i.size)
        j, k = (i + 1) % 3, (i + 2) % 3
        fi = F[r, i]
        tj = fi / (fi - F[r, j])
        tk = fi / (fi - F[r, k])
        vi = T[r, i]
        small = tj * tk
        c_small = (3.0 * vi + tj[:, None] * (T[r, j] - vi) + tk[:, None] * (T[r, k] - vi)) / 3.0
        whole = T.mean(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c_rest = np.where((1.0 - small)[:, None] > 0.0,
                              (whole - small[:, None] * c_small) / (1.0 - small)[:, None], whole)
        frac[part] = np.where(one, small, 1.0 - small)
        cen[part] = np.where(one[:, None], c_small, c_rest)
    return frac, cen


def collider_facets(phi, origin, h, psi, per_cell: bool):
    """The wetted facets of a collider whose SDF ψ [m] is sampled at the level-set nodes of φ (same
    shape): the zero contour of ψ (normals out of the collider, into the liquid, flipped to point out
    of the liquid), each weighted by its wetted fraction (module docstring). Returns (s, n, dA)."""
    from solver.surface.surface_particles import isocontour, merge_facets_per_cell

    d = phi.ndim
    if psi.min() >= 0.0 or psi.max() <= 0.0:
        return np.zeros((0, d)), np.zeros((0, d)), np.zeros(0)
    if d == 3:
        s, n, dA, tri = isocontour(np.ascontiguousarray(psi, np.float64), origin, h, corners=True)
        if s.shape[0] == 0:
            return s, n, dA
        val, _, ok = multilinear(phi, origin, h, tri.reshape(-1, 3))
        frac, s = wet_part_of_triangles(tri, val.reshape(-1, 3))
        keep = ok.reshape(-1, 3).all(axis=1) & (frac > 1e-12)
    else:
        s, n, dA = isocontour(np.ascontiguousarray(psi, np.float64), origin, h)
        if s.shape[0] == 0:
            return s, n, dA
        val, grad, ok = multilinear(phi, origin, h, s)
        gt = grad - (grad * n).sum(axis=1)[:, None] * n
        G = np.linalg.norm(gt, axis=1)
        L = dA
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(G * L > 0.0, np.clip(0.5 - val / (G * L), 0.0, 1.0), (val < 0.0).astype(np.float64))
            shift = np.where(G[:, None] > 0.0, gt / G[:, None], 0.0) * ((1.0 - frac) * 0.5 * L)[:, None]
        s = s - shift
        keep = ok & (frac > 1e-12)
    s = s[keep]
    n = -n[keep]
    dA = dA[keep] * frac[keep]
    if per_cell and s.shape[0]:
        s, n, dA = merge_facets_per_cell(s, n, dA, origin, h)
    return np.ascontiguousarray(s), np.ascontiguousarray(n), np.ascontiguousarray(dA)


# ------------------------------------------------------------------------------------------------
# the contact line (contact angle hysteresis, solver.terms.WettingHysteresis)


def wall_contact_line(phi, origin, h, axis: int, plane: float, outward: float, lo, hi):
    """The contact line on the box wall plane x[axis] = ``plane``: where the linear interpolant of the
    level set φ on the plane crosses zero (the ends of :func:`wall_facets`' wetted region). Returns
    (s (C, d) points [m], m (C, d) unit in-plane normals of the line towards the dry side (φ > 0),
    n (C, d) the wall's outward normal, ell (C,) the line's length per point: 1 in 2D (a contact point
    per unit depth), the segment length [m] in 3D (marching squares on the plane's slice)). Only
    inside the other walls' bounds [lo, hi]."""
    d = phi.ndim
    j = int(round((plane - origin[axis]) / h))
    if not (0 <= j < phi.shape[axis]) or abs(origin[axis] + j * h - plane) > 1e-6 * h:
        return np.zeros((0, d)), np.zeros((0, d)), np.zeros((0, d)), np.zeros(0)
    f = np.ascontiguousarray(np.take(phi, j, axis=axis), np.float64)
    other = [a for a in range(d) if a != axis]
    if d == 2:
        a_, b_ = f[:-1], f[1:]
        i = np.flatnonzero((a_ < 0.0) != (b_ < 0.0))
        u = origin[other[0]] + (i + a_[i] / (a_[i] - b_[i])) * h
        cols = [u]
        mm = [np.where(a_[i] < 0.0, 1.0, -1.0)]
        ell = np.ones(i.size)
    else:
        from solver.surface.surface_particles import marching_squares
        s2, n2, l2 = marching_squares(f, np.asarray([origin[other[0]], origin[other[1]]], np.float64), float(h))
        cols = [s2[:, 0], s2[:, 1]]
        mm = [n2[:, 0], n2[:, 1]]
        ell = l2
    c = ell.size
    s = np.empty((c, d))
    m = np.zeros((c, d))
    s[:, axis] = plane
    for a, col, mc in zip(other, cols, mm):
        s[:, a] = col
        m[:, a] = mc
    inside = ((s[:, other] >= np.asarray(lo)[other]) & (s[:, other] <= np.asarray(hi)[other])).all(axis=1)
    n = np.zeros((c, d))
    n[:, axis] = outward
    return (np.ascontiguousarray(s[inside]), np.ascontiguousarray(m[inside]), np.ascontiguousarray(n[inside]),
            np.ascontiguousarray(ell[inside]))


def collider_contact_line(phi, origin, h, psi):
    """The contact line on a collider (SDF ψ on φ's nodes): on each facet of ψ's zero contour that
    the wetted region's edge crosses (wetted fraction strictly between 0 and 1 in
    :func:`collider_facets`), the point where φ, linear along the facet, is zero. Returns (s, m, n,
    ell) as :func:`wall_contact_line` (m along the facet up φ's gradient, n the facet's normal out of
    the liquid; ell 1 in 2D, √area of the facet in 3D: an estimate of the line's length across it)."""
    from solver.surface.surface_particles import isocontour

    d = phi.ndim
    empty = (np.zeros((0, d)), np.zeros((0, d)), np.zeros((0, d)), np.zeros(0))
    if psi.min() >= 0.0 or psi.max() <= 0.0:
        return empty
    s, n, dA = isocontour(np.ascontiguousarray(psi, np.float64), origin, h)
    if s.shape[0] == 0:
        return empty
    val, grad, ok = multilinear(phi, origin, h, s)
    gt = grad - (grad * n).sum(axis=1)[:, None] * n
    G = np.linalg.norm(gt, axis=1)
    L = dA if d == 2 else np.sqrt(dA)
    sel = ok & (G * L > 0.0)
    sel[sel] &= np.abs(val[sel]) < 0.5 * G[sel] * L[sel]
    e = gt[sel] / G[sel, None]
    sc = s[sel] - (val[sel] / G[sel])[:, None] * e
    ell = np.ones(e.shape[0]) if d == 2 else L[sel]
    return (np.ascontiguousarray(sc), np.ascontiguousarray(e), np.ascontiguousarray(-n[sel]),
            np.ascontiguousarray(ell))
