"""Surface particles: particle level set, its zero isocontour, one quadrature point per facet.

Chen et al. 2021 (TOG 40(4), Sec. 4 "Conservative resampling", after Hyde et al. 2020 Sec. 5), each step:

1. **Particle level set** on a narrow-band node grid of spacing h ≤ dx, either the union of spheres
   (docs/architecture.md §2)

       φ(y) = min_p |y − x_p| − r,       evaluated only within r + band of a particle,

   or (default, measured smoother: see :func:`sample_surface`) Zhu & Bridson 2005's smoothed particle
   level set φ(y) = |y − x̄(y)| − r with x̄ a kernel-weighted mean of nearby particles. Nodes far
   from every particle keep the background value +band (outside).
2. **Zero isocontour**: marching squares in 2D (saddle cells resolved by the cell-centre average); in
   3D scikit-image's marching cubes (Lewiner et al. 2003; :func:`marching_cubes_facets`, the default:
   measured 3–4× faster than our own kernel, ``tools/bench_isocontour.py``), or marching tetrahedra
   (:func:`marching_tetrahedra`: each cube split into the 6 Freudenthal tetrahedra sharing the main
   diagonal; conforming, φ linear per tetrahedron, so every facet is a plane piece with the exact
   normal of the interpolant), kept as the dependency-free option and the cross-check.
   ``tests/test_surface_particles.py`` compares them with each other, with the sphere and with
   scikit-image's ``find_contours`` in 2D.
3. **One surface particle per facet** (segment in 2D, triangle in 3D): position s_r = facet centroid,
   dA_r = facet length [m] (2D) or area [m²] (3D), n_r the unit outward normal (towards φ > 0).
4. For each surface particle the **nearest interior particle** p(r) (cell-list search), used by the
   conservative resampling in :mod:`solver.surface.resample`.

The kernels are ``@njit(cache=True, parallel=True)`` and deterministic: each parallel task owns its
outputs (node slabs, facet columns, queries, cells) and sums in the serial order, so the results are the
same bits for any thread count and the same as the former serial kernels
(``tests/test_surface_parallel.py`` against ``validation/surface_serial_reference.py``). scikit-image's
marching cubes (the 3D default) is serial C code holding the GIL. Shapes: ``d`` = 2 or 3, ``N`` particles, ``R`` surface particles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from solver.errors import InputError


# ----------------------------------------------------------------------------------------------
# particle level set
#
# Parallel and deterministic: the node grid is cut into slabs of SLAB node planes along x, one slab per
# parallel task; within its slab a task visits the particles in ascending index, so every node
# accumulates (or takes the minimum of) its particles' contributions in the same order as the serial
# loop over particles: the same bits for any thread count and the same as the serial kernels
# (validation/surface_serial_reference.py, tests/test_surface_parallel.py). (Skipping the box nodes outside
# a particle's kernel sphere, row by row, was measured 20 % slower than testing them.)

SLAB = 4


@njit(cache=True, parallel=True)
def _node_boxes(x, reach, origin, h, shape):
    """Per particle the node index box [lo, hi] (N, d) int64 within ``reach`` [m], clipped to the grid;
    lo > hi on an axis when the box misses the grid."""
    N, d = x.shape
    lo = np.empty((N, d), np.int64)
    hi = np.empty((N, d), np.int64)
    inv_h = 1.0 / h
    for p in prange(N):
        for a in range(d):
            lo[p, a] = max(0, int(math.ceil((x[p, a] - reach - origin[a]) * inv_h)))
            hi[p, a] = min(shape[a] - 1, int(math.floor((x[p, a] + reach - origin[a]) * inv_h)))
    return lo, hi


@njit(cache=True, parallel=True)
def particle_level_set_2d(x, radius, origin, h, nx, ny, band):
    """Union-of-discs level set φ (nx, ny) [m] at nodes ``origin + (i, j) h``.

    φ = min_p |y − x_p| − radius within radius + band of some particle, +band elsewhere.
    x : (N, 2) [m]; radius, h, band [m].
    """
    phi = np.full((nx, ny), band)
    reach = radius + band
    lo, hi = _node_boxes(x, reach, origin, h, np.array([nx, ny], np.int64))
    nslab = (nx + SLAB - 1) // SLAB
    for sl in prange(nslab):
        a = sl * SLAB
        b = min(nx, a + SLAB)
        for p in range(x.shape[0]):
            i0 = max(lo[p, 0], a)
            i1 = min(hi[p, 0], b - 1)
            for i in range(i0, i1 + 1):
                dx0 = origin[0] + i * h - x[p, 0]
                for j in range(lo[p, 1], hi[p, 1] + 1):
                    dx1 = origin[1] + j * h - x[p, 1]
                    dist = math.sqrt(dx0 * dx0 + dx1 * dx1) - radius
                    if dist < phi[i, j]:
                        phi[i, j] = dist
    return phi


@njit(cache=True, parallel=True)
def particle_level_set_3d(x, radius, origin, h, nx, ny, nz, band):
    """Union-of-spheres level set φ (nx, ny, nz) [m]; as :func:`particle_level_set_2d`."""
    phi = np.full((nx, ny, nz), band)
    reach = radius + band
    lo, hi = _node_boxes(x, reach, origin, h, np.array([nx, ny, nz], np.int64))
    nslab = (nx + SLAB - 1) // SLAB
    for sl in prange(nslab):
        a = sl * SLAB
        b = min(nx, a + SLAB)
        for p in range(x.shape[0]):
            i0 = max(lo[p, 0], a)
            i1 = min(hi[p, 0], b - 1)
            for i in range(i0, i1 + 1):
                dx0 = origin[0] + i * h - x[p, 0]
                for j in range(lo[p, 1], hi[p, 1] + 1):
                    dx1 = origin[1] + j * h - x[p, 1]
                    for k in range(lo[p, 2], hi[p, 2] + 1):
                        dx2 = origin[2] + k * h - x[p, 2]
                        dist = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2) - radius
                        if dist < phi[i, j, k]:
                            phi[i, j, k] = dist
    return phi


@njit(cache=True, parallel=True)
def smooth_level_set_2d(x, radius, support, origin, h, nx, ny, band):
    """Smoothed particle level set of Zhu & Bridson 2005 (Sec. 4.1) at nodes ``origin + (i, j) h``:

        φ(y) = |y − x̄(y)| − radius,   x̄ = Σ_p κ_p x_p / Σ_p κ_p,   κ_p = max(0, 1 − |y − x_p|²/support²)³,

    +band where no particle is within ``support``. x : (N, 2) [m]; returns φ (nx, ny) [m].
    """
    W = np.zeros((nx, ny))
    X = np.zeros((nx, ny, 2))
    inv_s2 = 1.0 / (support * support)
    lo, hi = _node_boxes(x, support, origin, h, np.array([nx, ny], np.int64))
    nslab = (nx + SLAB - 1) // SLAB
    for sl in prange(nslab):
        a = sl * SLAB
        b = min(nx, a + SLAB)
        for p in range(x.shape[0]):
            i0 = max(lo[p, 0], a)
            i1 = min(hi[p, 0], b - 1)
            for i in range(i0, i1 + 1):
                d0 = origin[0] + i * h - x[p, 0]
                for j in range(lo[p, 1], hi[p, 1] + 1):
                    d1 = origin[1] + j * h - x[p, 1]
                    q = (d0 * d0 + d1 * d1) * inv_s2
                    if q < 1.0:
                        w = (1.0 - q) ** 3
                        W[i, j] += w
                        X[i, j, 0] += w * x[p, 0]
                        X[i, j, 1] += w * x[p, 1]
    phi = np.full((nx, ny), band)
    for i in prange(nx):
        for j in range(ny):
            if W[i, j] > 0.0:
                e0 = origin[0] + i * h - X[i, j, 0] / W[i, j]
                e1 = origin[1] + j * h - X[i, j, 1] / W[i, j]
                phi[i, j] = math.sqrt(e0 * e0 + e1 * e1) - radius
    return phi


@njit(cache=True, parallel=True)
def smooth_level_set_3d(x, radius, support, origin, h, nx, ny, nz, band):
    """3D version of :func:`smooth_level_set_2d`; returns φ (nx, ny, nz) [m]."""
    W = np.zeros((nx, ny, nz))
    X = np.zeros((nx, ny, nz, 3))
    inv_s2 = 1.0 / (support * support)
    lo, hi = _node_boxes(x, support, origin, h, np.array([nx, ny, nz], np.int64))
    nslab = (nx + SLAB - 1) // SLAB
    for sl in prange(nslab):
        a = sl * SLAB
        b = min(nx, a + SLAB)
        for p in range(x.shape[0]):
            i0 = max(lo[p, 0], a)
            i1 = min(hi[p, 0], b - 1)
            for i in range(i0, i1 + 1):
                d0 = origin[0] + i * h - x[p, 0]
                for j in range(lo[p, 1], hi[p, 1] + 1):
                    d1 = origin[1] + j * h - x[p, 1]
                    for k in range(lo[p, 2], hi[p, 2] + 1):
                        d2 = origin[2] + k * h - x[p, 2]
                        q = (d0 * d0 + d1 * d1 + d2 * d2) * inv_s2
                        if q < 1.0:
                            w = (1.0 - q) ** 3
                            W[i, j, k] += w
                            X[i, j, k, 0] += w * x[p, 0]
                            X[i, j, k, 1] += w * x[p, 1]
                            X[i, j, k, 2] += w * x[p, 2]
    phi = np.full((nx, ny, nz), band)
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                if W[i, j, k] > 0.0:
                    e0 = origin[0] + i * h - X[i, j, k, 0] / W[i, j, k]
                    e1 = origin[1] + j * h - X[i, j, k, 1] / W[i, j, k]
                    e2 = origin[2] + k * h - X[i, j, k, 2] / W[i, j, k]
                    phi[i, j, k] = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - radius
    return phi


# ----------------------------------------------------------------------------------------------
# marching squares (2D)


@njit(cache=True, inline="always")
def _edge_point(fa, fb, ax, ay, bx, by):
    t = fa / (fa - fb)
    return ax + t * (bx - ax), ay + t * (by - ay)


@njit(cache=True)
def _ms_cell(phi, i, j, pts):
    """Segments of cell (i, j) in cell units, written to pts (2, 4) as (x0, y0, x1, y1); returns count."""
    f0 = phi[i, j]
    f1 = phi[i + 1, j]
    f2 = phi[i + 1, j + 1]
    f3 = phi[i, j + 1]
    c = (1 if f0 < 0.0 else 0) | (2 if f1 < 0.0 else 0) | (4 if f2 < 0.0 else 0) | (8 if f3 < 0.0 else 0)
    if c == 0 or c == 15:
        return 0
    # edge crossings: e0 c0-c1 (y=0), e1 c1-c2 (x=1), e2 c2-c3 (y=1), e3 c3-c0 (x=0)
    ex = np.zeros(4)
    ey = np.zeros(4)
    has = np.zeros(4, np.bool_)
    if (f0 < 0.0) != (f1 < 0.0):
        ex[0], ey[0] = _edge_point(f0, f1, 0.0, 0.0, 1.0, 0.0)
        has[0] = True
    if (f1 < 0.0) != (f2 < 0.0):
        ex[1], ey[1] = _edge_point(f1, f2, 1.0, 0.0, 1.0, 1.0)
        has[1] = True
    if (f2 < 0.0) != (f3 < 0.0):
        ex[2], ey[2] = _edge_point(f2, f3, 1.0, 1.0, 0.0, 1.0)
        has[2] = True
    if (f3 < 0.0) != (f0 < 0.0):
        ex[3], ey[3] = _edge_point(f3, f0, 0.0, 1.0, 0.0, 0.0)
        has[3] = True
    if c == 5 or c == 10:  # saddle: decide by the cell-centre average
        centre_in = 0.25 * (f0 + f1 + f2 + f3) < 0.0
        c0_in = f0 < 0.0
        if centre_in == c0_in:  # c0 and c2 connected: cut off c1 and c3
            pts[0, 0], pts[0, 1], pts[0, 2], pts[0, 3] = ex[0], ey[0], ex[1], ey[1]
            pts[1, 0], pts[1, 1], pts[1, 2], pts[1, 3] = ex[2], ey[2], ex[3], ey[3]
        else:  # cut off c0 and c2
            pts[0, 0], pts[0, 1], pts[0, 2], pts[0, 3] = ex[3], ey[3], ex[0], ey[0]
            pts[1, 0], pts[1, 1], pts[1, 2], pts[1, 3] = ex[1], ey[1], ex[2], ey[2]
        return 2
    k = 0
    for e in range(4):
        if has[e]:
            pts[0, 2 * k] = ex[e]
            pts[0, 2 * k + 1] = ey[e]
            k += 1
    return 1


@njit(cache=True, parallel=True)
def marching_squares(phi, origin, h):
    """Zero isocontour of φ (nx, ny) sampled at ``origin + (i, j) h`` as surface particles.

    Returns s (R, 2) segment midpoints [m], n (R, 2) unit outward normals (towards φ > 0, oriented by
    the bilinear gradient at the midpoint), dA (R,) segment lengths [m]. Segments shorter than
    1e-12 h (a contour through a node) are dropped. Parallel over cell columns i: segments counted per
    column, a serial prefix sum gives each column its rows, then filled and compacted in column order
    (the serial order: i, then j, then the cell's segments).
    """
    nx, ny = phi.shape
    ncol = max(nx - 1, 0)
    cnt = np.zeros(ncol + 1, np.int64)
    for i in prange(ncol):
        pts = np.zeros((2, 4))
        c = 0
        for j in range(ny - 1):
            c += _ms_cell(phi, i, j, pts)
        cnt[i + 1] = c
    start = np.zeros(ncol + 1, np.int64)
    for i in range(ncol):
        start[i + 1] = start[i] + cnt[i + 1]
    count = start[ncol]
    s = np.empty((count, 2))
    n = np.empty((count, 2))
    dA = np.empty(count)
    kept = np.zeros(ncol + 1, np.int64)
    for i in prange(ncol):
        pts = np.zeros((2, 4))
        r = start[i]
        for j in range(ny - 1):
            m = _ms_cell(phi, i, j, pts)
            f0 = phi[i, j]
            f1 = phi[i + 1, j]
            f2 = phi[i + 1, j + 1]
            f3 = phi[i, j + 1]
            for q in range(m):
                ax, ay, bx, by = pts[q, 0], pts[q, 1], pts[q, 2], pts[q, 3]
                tx = bx - ax
                ty = by - ay
                ln = math.sqrt(tx * tx + ty * ty)
                if ln < 1e-12:
                    continue
                u = 0.5 * (ax + bx)
                v = 0.5 * (ay + by)
                gu = (1.0 - v) * (f1 - f0) + v * (f2 - f3)
                gv = (1.0 - u) * (f3 - f0) + u * (f2 - f1)
                nx_ = ty / ln
                ny_ = -tx / ln
                if nx_ * gu + ny_ * gv < 0.0:
                    nx_ = -nx_
                    ny_ = -ny_
                s[r, 0] = origin[0] + (i + u) * h
                s[r, 1] = origin[1] + (j + v) * h
                n[r, 0] = nx_
                n[r, 1] = ny_
                dA[r] = ln * h
                r += 1
        kept[i + 1] = r - start[i]
    return _compact(start, kept, s, n, dA)


@njit(cache=True)
def _compact_offsets(start, kept):
    ncol = start.shape[0] - 1
    dst = np.zeros(ncol + 1, np.int64)
    for i in range(ncol):
        dst[i + 1] = dst[i] + kept[i + 1]
    return dst


@njit(cache=True, parallel=True)
def _compact(start, kept, s, n, dA):
    """Rows [start[i], start[i] + kept[i+1]) of each column i, in column order, as new arrays."""
    dst = _compact_offsets(start, kept)
    ncol = start.shape[0] - 1
    tot = dst[ncol]
    d = s.shape[1]
    s2 = np.empty((tot, d))
    n2 = np.empty((tot, d))
    dA2 = np.empty(tot)
    for i in prange(ncol):
        for q in range(kept[i + 1]):
            a = start[i] + q
            b = dst[i] + q
            for ax in range(d):
                s2[b, ax] = s[a, ax]
                n2[b, ax] = n[a, ax]
            dA2[b] = dA[a]
    return s2, n2, dA2


# ----------------------------------------------------------------------------------------------
# marching tetrahedra (3D)

# Freudenthal split of the unit cube: tetrahedron t has corners 0, e_a, e_a + e_b, 7 for the axis
# permutation (a, b, c); corners are numbered by bits (x = 1, y = 2, z = 4).
_TETS = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]],
                 np.int64)


@njit(cache=True)
def _mt_cell(phi, i, j, k, tets, out, write):
    """Triangles of cube (i, j, k) in cell units; when ``write`` fills out (8, 9) rows with
    (p0, p1, p2) already oriented outward (counter-clockwise seen from φ > 0). Returns count."""
    f = np.empty(8)
    for c in range(8):
        f[c] = phi[i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1)]
    allin = True
    allout = True
    for c in range(8):
        if f[c] < 0.0:
            allout = False
        else:
            allin = False
    if allin or allout:
        return 0
    cnt = 0
    ins = np.empty(4, np.int64)
    outs = np.empty(4, np.int64)
    P = np.empty((4, 3))
    for t in range(6):
        ni = 0
        no = 0
        for q in range(4):
            c = tets[t, q]
            if f[c] < 0.0:
                ins[ni] = c
                ni += 1
            else:
                outs[no] = c
                no += 1
        if ni == 0 or no == 0:
            continue
        ntri = 2 if ni == 2 else 1
        if not write:
            cnt += ntri
            continue
        # edge points (in, out) pairs forming the polygon in cyclic order
        npt = 0
        if ni == 1:
            for q in range(3):
                a = ins[0]
                b = outs[q]
                tt = f[a] / (f[a] - f[b])
                for ax in range(3):
                    pa = (a >> ax) & 1
                    pb = (b >> ax) & 1
                    P[npt, ax] = pa + tt * (pb - pa)
                npt += 1
        elif ni == 3:
            for q in range(3):
                a = ins[q]
                b = outs[0]
                tt = f[a] / (f[a] - f[b])
                for ax in range(3):
                    pa = (a >> ax) & 1
                    pb = (b >> ax) & 1
                    P[npt, ax] = pa + tt * (pb - pa)
                npt += 1
        else:
            pairs = ((ins[0], outs[0]), (ins[0], outs[1]), (ins[1], outs[1]), (ins[1], outs[0]))
            for pr in pairs:
                a = pr[0]
                b = pr[1]
                tt = f[a] / (f[a] - f[b])
                for ax in range(3):
                    pa = (a >> ax) & 1
                    pb = (b >> ax) & 1
                    P[npt, ax] = pa + tt * (pb - pa)
                npt += 1
        # outward direction: centroid of outside corners minus centroid of inside corners
        od0 = 0.0
        od1 = 0.0
        od2 = 0.0
        for q in range(no):
            od0 += (outs[q] & 1) / no
            od1 += ((outs[q] >> 1) & 1) / no
            od2 += ((outs[q] >> 2) & 1) / no
        for q in range(ni):
            od0 -= (ins[q] & 1) / ni
            od1 -= ((ins[q] >> 1) & 1) / ni
            od2 -= ((ins[q] >> 2) & 1) / ni
        for tri in range(ntri):
            ia = 0
            ib = 1 + tri
            ic = 2 + tri
            u0 = P[ib, 0] - P[ia, 0]
            u1 = P[ib, 1] - P[ia, 1]
            u2 = P[ib, 2] - P[ia, 2]
            w0 = P[ic, 0] - P[ia, 0]
            w1 = P[ic, 1] - P[ia, 1]
            w2 = P[ic, 2] - P[ia, 2]
            c0 = u1 * w2 - u2 * w1
            c1 = u2 * w0 - u0 * w2
            c2 = u0 * w1 - u1 * w0
            if c0 * od0 + c1 * od1 + c2 * od2 < 0.0:
                ib, ic = ic, ib
            for ax in range(3):
                out[cnt, ax] = P[ia, ax]
                out[cnt, 3 + ax] = P[ib, ax]
                out[cnt, 6 + ax] = P[ic, ax]
            cnt += 1
    return cnt


@njit(cache=True, parallel=True)
def marching_tetrahedra(phi, origin, h):
    """Zero isosurface of φ (nx, ny, nz) sampled at ``origin + (i, j, k) h`` as surface particles.

    Returns s (R, 3) triangle centroids [m], n (R, 3) unit outward normals, dA (R,) areas [m²], and
    tri (R, 3, 3) the triangle corners [m] (for tests and previews). Triangles with area below
    1e-14 h² are dropped. Parallel over cube slabs i: triangles counted per slab, a serial prefix sum
    gives each slab its rows, then filled and compacted in slab order (the serial order).
    """
    nx, ny, nz = phi.shape
    tets = _TETS
    ncol = max(nx - 1, 0)
    cnt = np.zeros(ncol + 1, np.int64)
    for i in prange(ncol):
        buf = np.zeros((12, 9))
        c = 0
        for j in range(ny - 1):
            for k in range(nz - 1):
                c += _mt_cell(phi, i, j, k, tets, buf, False)
        cnt[i + 1] = c
    start = np.zeros(ncol + 1, np.int64)
    for i in range(ncol):
        start[i + 1] = start[i] + cnt[i + 1]
    count = start[ncol]
    s = np.empty((count, 3))
    n = np.empty((count, 3))
    dA = np.empty(count)
    tri = np.empty((count, 3, 3))
    kept = np.zeros(ncol + 1, np.int64)
    for i in prange(ncol):
        buf = np.zeros((12, 9))
        r = start[i]
        for j in range(ny - 1):
            for k in range(nz - 1):
                m = _mt_cell(phi, i, j, k, tets, buf, True)
                for q in range(m):
                    u0 = buf[q, 3] - buf[q, 0]
                    u1 = buf[q, 4] - buf[q, 1]
                    u2 = buf[q, 5] - buf[q, 2]
                    w0 = buf[q, 6] - buf[q, 0]
                    w1 = buf[q, 7] - buf[q, 1]
                    w2 = buf[q, 8] - buf[q, 2]
                    c0 = u1 * w2 - u2 * w1
                    c1 = u2 * w0 - u0 * w2
                    c2 = u0 * w1 - u1 * w0
                    ln = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
                    if ln < 2e-14:
                        continue
                    for ax in range(3):
                        o = i if ax == 0 else (j if ax == 1 else k)
                        s[r, ax] = origin[ax] + (o + (buf[q, ax] + buf[q, 3 + ax] + buf[q, 6 + ax]) / 3.0) * h
                        for v in range(3):
                            tri[r, v, ax] = origin[ax] + (o + buf[q, 3 * v + ax]) * h
                    n[r, 0] = c0 / ln
                    n[r, 1] = c1 / ln
                    n[r, 2] = c2 / ln
                    dA[r] = 0.5 * ln * h * h
                    r += 1
        kept[i + 1] = r - start[i]
    s2, n2, dA2 = _compact(start, kept, s, n, dA)
    dst = _compact_offsets(start, kept)
    tri2 = np.empty((dst[ncol], 3, 3))
    for i in prange(ncol):
        for q in range(kept[i + 1]):
            tri2[dst[i] + q] = tri[start[i] + q]
    return s2, n2, dA2, tri2


# ----------------------------------------------------------------------------------------------
# nearest interior particle


@njit(cache=True, parallel=True)
def nearest_particle(x, s, cell):
    """Index (R,) int64 of the particle in x (N, d) nearest to each point of s (R, d) [m].

    Cell list of edge ``cell`` [m] over the particles' bounding box; the search grows cube shells
    around the query's cell until no unsearched cell can hold a closer particle. Ties go to the lower
    index, so the result is deterministic. Queries run in parallel (one output per query; the cell
    list is built in a fixed order).
    """
    n, d = x.shape
    R = s.shape[0]
    lo = np.empty(d)
    dims = np.empty(d, np.int64)
    for a in range(d):
        lo[a] = x[0, a]
        hi = x[0, a]
        for p in range(n):
            lo[a] = min(lo[a], x[p, a])
            hi = max(hi, x[p, a])
        dims[a] = int((hi - lo[a]) / cell) + 1
    ncell = 1
    for a in range(d):
        ncell *= dims[a]
    key = np.empty(n, np.int64)
    for p in prange(n):
        kk = 0
        for a in range(d):
            c = min(dims[a] - 1, int((x[p, a] - lo[a]) / cell))
            kk = kk * dims[a] + c
        key[p] = kk
    start = np.zeros(ncell + 1, np.int64)
    for p in range(n):
        start[key[p] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    idx = np.empty(n, np.int64)
    for p in range(n):
        idx[fill[key[p]]] = p
        fill[key[p]] += 1
    out = np.empty(R, np.int64)
    for r in prange(R):
        q0 = int(math.floor((s[r, 0] - lo[0]) / cell))
        q1 = int(math.floor((s[r, 1] - lo[1]) / cell))
        q2 = int(math.floor((s[r, 2] - lo[2]) / cell)) if d == 3 else 0
        far = max(q0, dims[0] - 1 - q0)
        far = max(far, max(q1, dims[1] - 1 - q1))
        if d == 3:
            far = max(far, max(q2, dims[2] - 1 - q2))
        best = np.inf
        bi = -1
        L = 0
        while True:
            # visit cells at Chebyshev distance exactly L from the query's cell
            if d == 2:
                for ci in range(q0 - L, q0 + L + 1):
                    if ci < 0 or ci >= dims[0]:
                        continue
                    for cj in range(q1 - L, q1 + L + 1):
                        if cj < 0 or cj >= dims[1]:
                            continue
                        if max(abs(ci - q0), abs(cj - q1)) != L:
                            continue
                        c = ci * dims[1] + cj
                        for jj in range(start[c], start[c + 1]):
                            p = idx[jj]
                            e0 = x[p, 0] - s[r, 0]
                            e1 = x[p, 1] - s[r, 1]
                            dd = e0 * e0 + e1 * e1
                            if dd < best or (dd == best and p < bi):
                                best = dd
                                bi = p
            else:
                for ci in range(q0 - L, q0 + L + 1):
                    if ci < 0 or ci >= dims[0]:
                        continue
                    for cj in range(q1 - L, q1 + L + 1):
                        if cj < 0 or cj >= dims[1]:
                            continue
                        for ck in range(q2 - L, q2 + L + 1):
                            if ck < 0 or ck >= dims[2]:
                                continue
                            if max(abs(ci - q0), abs(cj - q1), abs(ck - q2)) != L:
                                continue
                            c = (ci * dims[1] + cj) * dims[2] + ck
                            for jj in range(start[c], start[c + 1]):
                                p = idx[jj]
                                e0 = x[p, 0] - s[r, 0]
                                e1 = x[p, 1] - s[r, 1]
                                e2 = x[p, 2] - s[r, 2]
                                dd = e0 * e0 + e1 * e1 + e2 * e2
                                if dd < best or (dd == best and p < bi):
                                    best = dd
                                    bi = p
            # every unsearched particle is at least L * cell away
            if bi >= 0 and best <= (L * cell) * (L * cell):
                break
            L += 1
            if L > far + 1:
                break
        out[r] = bi
    return out


# ----------------------------------------------------------------------------------------------
# one surface particle per level-set cell


@njit(cache=True, parallel=True)
def _per_cell_sums(s, n, dA, origin, h):
    """Facets (F,) grouped by level-set cell: returns (A (m,), S (m, d), Nv (m, d)) with, per cell in
    ascending cell order, A = Σ dA_f, S = Σ s_f dA_f, Nv = Σ n_f dA_f summed in facet order (the order
    of ``np.add.at`` in the former NumPy version: the same bits). Cells in parallel."""
    F, d = s.shape
    cell = np.empty((F, d), np.int64)
    for f in prange(F):
        for a in range(d):
            cell[f, a] = int(math.floor((s[f, a] - origin[a]) / h))
    cmin = np.empty(d, np.int64)
    dims = np.empty(d, np.int64)
    for a in range(d):
        lo = cell[0, a]
        hi = cell[0, a]
        for f in range(F):
            lo = min(lo, cell[f, a])
            hi = max(hi, cell[f, a])
        cmin[a] = lo
        dims[a] = hi - lo + 1
    key = np.empty(F, np.int64)
    for f in prange(F):
        kk = 0
        for a in range(d):
            kk = kk * dims[a] + (cell[f, a] - cmin[a])
        key[f] = kk
    order = np.argsort(key, kind="mergesort")     # stable: facet order within a cell
    first = np.zeros(F + 1, np.int64)
    m = 0
    for q in range(F):
        if q == 0 or key[order[q]] != key[order[q - 1]]:
            first[m] = q
            m += 1
    first[m] = F
    A = np.zeros(m)
    S = np.zeros((m, d))
    Nv = np.zeros((m, d))
    for c in prange(m):
        for q in range(first[c], first[c + 1]):
            f = order[q]
            A[c] += dA[f]
            for a in range(d):
                S[c, a] += s[f, a] * dA[f]
                Nv[c, a] += n[f, a] * dA[f]
    return A, S, Nv


# ----------------------------------------------------------------------------------------------
# Python-facing API


@dataclass
class SurfaceParticles:
    """Quadrature points of the liquid surface for one step (SI units).

    Attributes
    ----------
    s : (R, d) positions s_r [m] (facet centroids)
    n : (R, d) unit outward normals n_r
    dA : (R,) facet length [m] (2D) or area [m²] (3D)
    parent : (R,) int64 index of the nearest interior particle p(r)
    k : (R,) surface tension coefficient k_r [N/m], see :func:`evaluate_k`
    k_adv, k_rec : None, or (R,) on a wetted interface with contact angle hysteresis: k_w = −k cos θ
        at the advancing and the receding angle [N/m] (:func:`solver.surface.surface_step.wetting_facets`,
        :class:`solver.terms.WettingHysteresis`)
    cl_s, cl_m, cl_n, cl_len, cl_half : None, or with hysteresis the contact line's points (C, d) [m],
        in-plane unit normals towards the dry side (C, d), support normals (C, d), lengths (C,) [m in 3D;
        1 per unit depth in 2D] and ½ k (cos θ_r − cos θ_a) (C,) [N/m]
    """

    s: np.ndarray
    n: np.ndarray
    dA: np.ndarray
    parent: np.ndarray
    k: np.ndarray
    k_adv: np.ndarray | None = None
    k_rec: np.ndarray | None = None
    cl_s: np.ndarray | None = None
    cl_m: np.ndarray | None = None
    cl_n: np.ndarray | None = None
    cl_len: np.ndarray | None = None
    cl_half: np.ndarray | None = None

    @property
    def n_surface(self) -> int:
        return self.s.shape[0]

    @property
    def dim(self) -> int:
        return self.s.shape[1]

    def total_area(self) -> float:
        """Σ_r dA_r: perimeter [m] (2D) or area [m²] (3D) of the sampled surface."""
        return float(self.dA.sum())


def level_set_grid(x: np.ndarray, radius: float, h: float, band: float, anchor=None):
    """Origin (d,) and node counts of a level-set grid of spacing h covering the particles x (N, d)
    with margin radius + band + h; nodes are aligned to ``anchor`` (default the coordinate origin)."""
    d = x.shape[1]
    anchor = np.zeros(d) if anchor is None else np.asarray(anchor, float)
    pad = radius + band + h
    lo = np.floor((x.min(axis=0) - pad - anchor) / h) * h + anchor
    hi = x.max(axis=0) + pad
    shape = tuple(int(v) for v in np.ceil((hi - lo) / h).astype(int) + 1)
    return lo, shape


LEVEL_SET_METHODS = ("smooth", "union")


def particle_level_set(x: np.ndarray, radius: float, h: float, band: float | None = None, anchor=None,
                       method: str = "smooth", support: float | None = None):
    """Particle level set of x (N, d) [m] on a narrow-band grid of spacing h [m].

    method "union": union of spheres of ``radius`` (:func:`particle_level_set_2d`); "smooth": Zhu &
    Bridson 2005 (:func:`smooth_level_set_2d`) with kernel ``support`` (default 4 radius). ``band``
    defaults to 2 h. Returns (phi, origin): phi (nx, ny[, nz]) [m], nodes at ``origin + i h``.
    """
    x = np.ascontiguousarray(x, np.float64)
    if method not in LEVEL_SET_METHODS:
        raise InputError(f"level-set method must be one of {LEVEL_SET_METHODS}, got {method!r}")
    if band is None:
        band = 2.0 * h
    if support is None:
        support = 4.0 * radius
    reach = radius if method == "union" else support
    origin, shape = level_set_grid(x, reach, h, band, anchor)
    d = x.shape[1]
    if method == "union":
        if d == 2:
            phi = particle_level_set_2d(x, float(radius), origin, float(h), shape[0], shape[1], float(band))
        else:
            phi = particle_level_set_3d(x, float(radius), origin, float(h), shape[0], shape[1], shape[2],
                                        float(band))
    elif d == 2:
        phi = smooth_level_set_2d(x, float(radius), float(support), origin, float(h), shape[0], shape[1],
                                  float(band))
    else:
        phi = smooth_level_set_3d(x, float(radius), float(support), origin, float(h), shape[0], shape[1],
                                  shape[2], float(band))
    return phi, origin


ISOSURFACE_METHODS = ("auto", "marching_cubes", "marching_tetrahedra")


def marching_cubes_facets(phi: np.ndarray, origin: np.ndarray, h: float, corners: bool = False):
    """Zero isosurface of φ (nx, ny, nz) by scikit-image's marching cubes (Lewiner et al. 2003,
    topologically consistent), as facets: (s (R, 3) centroids [m], n (R, 3) unit outward normals,
    dA (R,) areas [m²]), and with ``corners`` the triangles' corners (R, 3, 3) [m] as a fourth item.
    Degenerate triangles are dropped (``allow_degenerate=False``); the winding
    (b − a) × (c − a) points towards φ > 0 (checked on a sphere in the tests). About 3× faster than
    :func:`marching_tetrahedra` on level sets of 10⁵–5·10⁵ nodes (``tools/bench_isocontour.py``)."""
    from skimage import measure

    if phi.min() >= 0.0 or phi.max() <= 0.0:
        out = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        return out + (np.zeros((0, 3, 3)),) if corners else out
    v, f, _, _ = measure.marching_cubes(phi, 0.0, spacing=(h, h, h), allow_degenerate=False)
    v = v + np.asarray(origin, np.float64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cr = np.cross(b - a, c - a)
    ln = np.linalg.norm(cr, axis=1)
    keep = ln > 2e-14 * h * h
    out = (np.ascontiguousarray((a + b + c)[keep] / 3.0), np.ascontiguousarray(cr[keep] / ln[keep, None]),
           np.ascontiguousarray(0.5 * ln[keep]))
    return out + (np.ascontiguousarray(np.stack([a, b, c], axis=1)[keep]),) if corners else out


def isocontour(phi: np.ndarray, origin: np.ndarray, h: float, method: str = "auto", corners: bool = False):
    """Zero isocontour of φ as facets: (s (R, d), n (R, d), dA (R,)); in 3D with ``corners`` also the
    triangles' corners (R, 3, 3) [m].

    2D: :func:`marching_squares`. 3D: ``method`` "marching_cubes" (scikit-image,
    :func:`marching_cubes_facets`), "marching_tetrahedra" (the compiled :func:`marching_tetrahedra`,
    no dependency), or "auto": marching cubes when scikit-image is installed (the setup installs it).
    """
    origin = np.asarray(origin, np.float64)
    if method not in ISOSURFACE_METHODS:
        raise InputError(f"isosurface method must be one of {ISOSURFACE_METHODS}, got {method!r}")
    if phi.ndim == 2:
        return marching_squares(np.ascontiguousarray(phi, np.float64), origin, float(h))
    if method == "auto":
        try:
            import skimage.measure  # noqa: F401
            method = "marching_cubes"
        except ImportError:
            method = "marching_tetrahedra"
    if method == "marching_cubes":
        return marching_cubes_facets(np.ascontiguousarray(phi, np.float64), origin, float(h), corners)
    s, n, dA, tri = marching_tetrahedra(np.ascontiguousarray(phi, np.float64), origin, float(h))
    return (s, n, dA, tri) if corners else (s, n, dA)


def merge_facets_per_cell(s, n, dA, origin, h):
    """One surface particle per level-set cell instead of one per facet (fewer quadrature points:
    marching cubes makes ~2, marching tetrahedra ~6 triangles per cut cube). Per cell: dA = Σ dA_f, n = Σ n_f dA_f
    normalised, s = Σ s_f dA_f / dA (the facets' centroids lie in their cell). Exact total area at
    F̂ = I; the cell's facets are treated as one plane piece under deformation.
    Returns (s, n, dA) ordered by cell index."""
    s = np.asarray(s, np.float64)
    if s.shape[0] == 0:
        return s, n, dA
    A, S, Nv = _per_cell_sums(np.ascontiguousarray(s), np.ascontiguousarray(n, np.float64),
                              np.ascontiguousarray(dA, np.float64), np.asarray(origin, np.float64), float(h))
    ln = np.linalg.norm(Nv, axis=1)
    keep = ln > 1e-12 * A
    return (np.ascontiguousarray(S[keep] / A[keep, None]), np.ascontiguousarray(Nv[keep] / ln[keep, None]),
            np.ascontiguousarray(A[keep]))


def cell_normals(s, n, dA, origin, h):
    """Each facet's normal replaced by its level-set cell's area-weighted mean, n_f ← Σ_c n_g dA_g /
    |Σ_c n_g dA_g| over the facets g of the cell c that holds f's centroid (the normal of
    :func:`merge_facets_per_cell`), positions and areas kept: (R, d) unit normals in facet order.
    The per-cell merge's stress A (I − n nᵀ) at F̂ = I, spread over the facets' own positions."""
    s = np.asarray(s, np.float64)
    if s.shape[0] == 0:
        return np.asarray(n, np.float64)
    d = s.shape[1]
    cell = np.floor((s - np.asarray(origin, np.float64)) / h).astype(np.int64)
    cell -= cell.min(axis=0)
    key = np.ravel_multi_index(cell.T, tuple(cell.max(axis=0) + 1))
    _, inv = np.unique(key, return_inverse=True)
    nv = np.stack([np.bincount(inv, np.asarray(n)[:, a] * dA) for a in range(d)], axis=1)
    ln = np.linalg.norm(nv, axis=1)
    out = np.asarray(n, np.float64).copy()
    ok = (ln > 1e-12 * np.bincount(inv, dA))[inv]
    out[ok] = (nv / np.where(ln > 0, ln, 1.0)[:, None])[inv][ok]
    return np.ascontiguousarray(out)


def evaluate_k(k, s: np.ndarray, t: float = 0.0) -> np.ndarray:
    """Surface tension coefficient per surface particle, (R,) [N/m].

    ``k`` is a number or a callable ``k(s, t)`` of positions s (R, d) [m] and time t [s] returning a
    number or an (R,) array (evaluated in Python, once per step; temperature and concentration plug in
    the same way). A spatially varying k drives Marangoni flow through the energy gradient alone.
    """
    R = s.shape[0]
    val = k(s, t) if callable(k) else k
    out = np.ascontiguousarray(np.broadcast_to(np.asarray(val, np.float64), (R,))).copy()
    if not np.isfinite(out).all():
        raise InputError("surface tension coefficient k(s, t) returned NaN or inf")
    return out


def sample_surface(x: np.ndarray, dx: float, k=0.0, t: float = 0.0, radius: float | None = None,
                   h: float | None = None, method: str = "smooth", support: float | None = None,
                   anchor=None, per_cell: bool = False, cell_normal: bool = False) -> SurfaceParticles:
    """Surface particles of the particle cloud x (N, d) [m] for an MPM grid of spacing dx [m].

    Parameters (lengths in m): ``radius`` r of the particle level set (default dx/2, the particle
    spacing at 2 particles per cell per axis); ``h`` level-set spacing,
    ≤ dx (default dx/2); ``method`` "smooth" (Zhu & Bridson 2005, default) or "union" (union of spheres);
    ``support`` smoothing kernel radius (default 4 r = 2 dx); ``per_cell`` one surface particle per
    level-set cell (:func:`merge_facets_per_cell`) instead of one per facet; ``cell_normal`` one per
    facet with its cell's normal (:func:`cell_normals`; ignored with ``per_cell``); ``k`` number or
    callable k(s, t) [N/m], see :func:`evaluate_k`.

    Measured on a disc/ball of radius R = 10 dx filled at 2 particles per cell per axis
    (``tests/test_surface_particles.py``): "smooth" with the defaults gives a contour length/area within
    0.3 % of 2πR̄ / 4πR̄² (R̄ the mean contour radius) and R̄ within 1 % of R; the union of spheres is
    bumpy, +5 % (2D) and +26 % (3D) excess area at r = dx/2, so it is kept only as an option.
    """
    x = np.ascontiguousarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3) or x.shape[0] == 0:
        raise InputError(f"sample_surface needs particle positions of shape (N, 2|3), got {x.shape}")
    radius = 0.5 * dx if radius is None else float(radius)
    h = 0.5 * dx if h is None else float(h)
    if not (0 < h <= dx * (1 + 1e-12)):
        raise InputError(f"level-set spacing h = {h} must be in (0, dx = {dx}]")
    phi, origin = particle_level_set(x, radius, h, anchor=anchor, method=method, support=support)
    return surface_of_level_set(x, phi, origin, h, radius, k, t, per_cell, cell_normal)


def surface_of_level_set(x, phi, origin, h: float, radius: float, k=0.0, t: float = 0.0, per_cell: bool = False,
                         cell_normal: bool = False) -> SurfaceParticles:
    """The surface particles of the level set φ (``origin + i h``) of the particles x (N, d) [m]: its
    zero isocontour's facets (merged per cell with ``per_cell``, or given their cell's normal with
    ``cell_normal``), each parent the nearest of x within max(radius, h), k evaluated at the facets
    (:func:`sample_surface`; the surface stage's ghosted level set, whose ghosts are no parents)."""
    s, n, dA = isocontour(phi, origin, h)
    if per_cell:
        s, n, dA = merge_facets_per_cell(s, n, dA, origin, h)
    elif cell_normal:
        n = cell_normals(s, n, dA, origin, h)
    parent = nearest_particle(x, s, max(radius, h)) if s.shape[0] else np.zeros(0, np.int64)
    return SurfaceParticles(s=s, n=n, dA=dA, parent=parent, k=evaluate_k(k, s, t))
