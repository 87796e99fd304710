"""Prototype of faster explicit-step kernels (benchmark only; NOT used by the solver).

Proposed changes to :mod:`solver.transfer` / :mod:`solver.explicit`, measured by
``tools/bench_transfers.py --variants``:

1. **Precision-generic arithmetic.** The solver's kernels mix Python float literals (0.5, 1.5, ...),
   float64 ``dx``/``dt`` and loop integers (``a - fx``) into float32 data, which Numba types as float64,
   so "float32" runs do float64 arithmetic plus conversions. Here every constant is built with
   ``T = x.dtype.type`` (supported by Numba 0.68 in nopython mode) and the stencil offsets are typed.
2. **No per-node array views.** ``g = G[i, j, k]`` inside the 27-node loop builds a view per node;
   the prototype indexes ``G[i, j, k, c]`` directly.
3. **Fused stress.** V_p⁰ τ_p (λ J (J − 1) I + η J (C + Cᵀ)) is computed inside P2G from J, C and the
   material table instead of being written to and re-read from an (N, 3, 3) array.
4. **Fused particle epilogue.** G2P (here only for particles without F) computes only tr ∇v, and
   does the box-wall projection, the domain check and max |v|² in the same pass (the solver runs a
   NumPy ``GridSpec.outside`` check, ``boundary.project_box`` and ``speed2.max()`` as three more
   passes).
5. **Parallel sort keys.** The block keys of :func:`solver.transfer.sort_particles` are computed in a
   ``prange``; the counting sort stays serial (same order, same result as the solver's).
6. **Flat, unrolled stencil.** ``*_flat`` index a flat view of G from one base offset per particle
   (no per-index negative-index wraparound or multiplies); ``*_unrolled`` also write the 27-node
   stencil out in full (what Taichi's ``ti.static(ti.ndrange(3, 3, 3))`` does), so no tuple is
   indexed by a loop variable. They are compiled with ``fastmath={"contract"}`` only (fused
   multiply-add; no reassociation, NaN/inf semantics kept), deterministic for a given build.

Run ``.venv/bin/python tools/transfer_proto.py`` for a per-kernel CPU-time table of the solver's
kernels against these variants (1 thread).

Results are equal to the solver's step to round-off in float64 (checked by the benchmark).
"""
import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _w(xi, c05, c075, c1, c15, c2):
    """Typed quadratic B-spline stencil: base, offsets d_k = k − fx, weights, dw/dxi (per cell)."""
    fb = np.floor(xi - c05)  # same type as xi
    base = int(fb)
    fx = xi - fb
    t0 = c15 - fx
    t1 = fx - c1
    t2 = fx - c05
    return base, -fx, c1 - fx, c2 - fx, c05 * t0 * t0, c075 - t1 * t1, c05 * t2 * t2, -t0, -c2 * t1, t2


@njit(cache=True)
def sort_keys_parallel_driver(x, origin, inv_dx, shape, block):
    """Same outputs as :func:`solver.transfer.sort_particles`, with the key pass parallel."""
    n, d = x.shape
    half = np.empty(d, np.int64)
    for a in range(d):
        nb = (shape[a] - 1) // block + 1
        half[a] = (nb + 1) // 2
    per_color = 1
    for a in range(d):
        per_color *= half[a]
    ncol = 1 << d
    nkeys = ncol * per_color
    keys = _keys(x, origin, inv_dx, half, block, per_color)
    counts = np.zeros(nkeys + 1, np.int64)
    for p in range(n):
        counts[keys[p] + 1] += 1
    for k in range(nkeys):
        counts[k + 1] += counts[k]
    starts = counts.copy()
    fill = counts[:-1].copy()
    order = np.empty(n, np.int64)
    for p in range(n):
        k = keys[p]
        order[fill[k]] = p
        fill[k] += 1
    nonempty = 0
    for k in range(nkeys):
        if starts[k + 1] > starts[k]:
            nonempty += 1
    blocks = np.empty(nonempty, np.int64)
    color_ptr = np.zeros(ncol + 1, np.int64)
    j = 0
    for c in range(ncol):
        for k in range(c * per_color, (c + 1) * per_color):
            if starts[k + 1] > starts[k]:
                blocks[j] = k
                j += 1
        color_ptr[c + 1] = j
    return order, starts, blocks, color_ptr


@njit(parallel=True, cache=True)
def _keys(x, origin, inv_dx, half, block, per_color):
    n, d = x.shape
    keys = np.empty(n, np.int64)
    for p in prange(n):
        col = 0
        lin = 0
        for a in range(d):
            b = int(np.floor((x[p, a] - origin[a]) * inv_dx - 0.5)) // block
            col |= (b & 1) << a
            lin = lin * half[a] + (b >> 1)
        keys[p] = col * per_color + lin
    return keys


@njit(parallel=True, cache=True)
def p2g_3d_fast(x, v, C, mass, vol0, J, material, table, order, starts, blocks, color_ptr, origin,
                dx_, dt_, G):
    """As :func:`solver.transfer.p2g_3d` with the liquid stress fused in (table rows as
    ``Model.material_table()``, cast to the particle dtype) and typed arithmetic."""
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    dx = T(dx_)
    dt = T(dt_)
    inv_dx = c1 / dx
    o0 = origin[0]
    o1 = origin[1]
    o2 = origin[2]
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for jj in range(starts[k], starts[k + 1]):
                p = order[jj]
                bx, dx0, dx1, dx2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
                by, dy0, dy1, dy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
                bz, dz0, dz1, dz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                wz = (wz0, wz1, wz2)
                ox = (dx0, dx1, dx2)
                oy = (dy0, dy1, dy2)
                oz = (dz0, dz1, dz2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
                m = mass[p]
                mat = material[p]
                Jp = J[p]
                ps = dt * vol0[p] * table[mat, 1] * Jp * (Jp - c1)
                eta = dt * vol0[p] * table[mat, 4] * Jp
                s00 = eta * (C[p, 0, 0] + C[p, 0, 0]) + ps
                s01 = eta * (C[p, 0, 1] + C[p, 1, 0])
                s02 = eta * (C[p, 0, 2] + C[p, 2, 0])
                s11 = eta * (C[p, 1, 1] + C[p, 1, 1]) + ps
                s12 = eta * (C[p, 1, 2] + C[p, 2, 1])
                s22 = eta * (C[p, 2, 2] + C[p, 2, 2]) + ps
                mv0 = m * v[p, 0]
                mv1 = m * v[p, 1]
                mv2 = m * v[p, 2]
                md = m * dx
                a00 = md * C[p, 0, 0]
                a01 = md * C[p, 0, 1]
                a02 = md * C[p, 0, 2]
                a10 = md * C[p, 1, 0]
                a11 = md * C[p, 1, 1]
                a12 = md * C[p, 1, 2]
                a20 = md * C[p, 2, 0]
                a21 = md * C[p, 2, 1]
                a22 = md * C[p, 2, 2]
                for a in range(3):
                    d0 = ox[a]
                    for b in range(3):
                        d1 = oy[b]
                        wab = wx[a] * wy[b]
                        for cc in range(3):
                            d2 = oz[cc]
                            w = wab * wz[cc]
                            n0 = gx[a] * wy[b] * wz[cc]
                            n1 = wx[a] * gy[b] * wz[cc]
                            n2 = wab * gz[cc]
                            i = bx + a
                            j = by + b
                            kk = bz + cc
                            G[i, j, kk, 0] += w * m
                            G[i, j, kk, 1] += w * (mv0 + a00 * d0 + a01 * d1 + a02 * d2) - (s00 * n0 + s01 * n1 + s02 * n2)
                            G[i, j, kk, 2] += w * (mv1 + a10 * d0 + a11 * d1 + a12 * d2) - (s01 * n0 + s11 * n1 + s12 * n2)
                            G[i, j, kk, 3] += w * (mv2 + a20 * d0 + a21 * d1 + a22 * d2) - (s02 * n0 + s12 * n1 + s22 * n2)


@njit(parallel=True, cache=True)
def g2p_3d_fast(G, x, v, C, J, origin, dx_, dt_, wall_lo, wall_hi, wall_kind, dom_lo, dom_hi):
    """As :func:`solver.transfer.g2p_3d` without F (only tr ∇v), followed in the same pass by the
    box-wall projection (:func:`solver.boundary.project_box`, when wall_kind >= 0) and the domain
    check. Returns (max |v_p|² before the wall projection, number of particles outside
    [dom_lo, dom_hi] after it)."""
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    zero = T(0.0)
    dx = T(dx_)
    dt = T(dt_)
    inv_dx = c1 / dx
    cscale = T(4.0) * inv_dx
    o0 = origin[0]
    o1 = origin[1]
    o2 = origin[2]
    n = x.shape[0]
    vmax2 = zero
    outside = 0
    for p in prange(n):
        bx, dx0, dx1, dx2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
        by, dy0, dy1, dy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
        bz, dz0, dz1, dz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        ox = (dx0, dx1, dx2)
        oy = (dy0, dy1, dy2)
        oz = (dz0, dz1, dz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        v0 = zero
        v1 = zero
        v2 = zero
        b00 = zero
        b01 = zero
        b02 = zero
        b10 = zero
        b11 = zero
        b12 = zero
        b20 = zero
        b21 = zero
        b22 = zero
        div = zero
        for a in range(3):
            d0 = ox[a]
            for b in range(3):
                d1 = oy[b]
                wab = wx[a] * wy[b]
                for cc in range(3):
                    d2 = oz[cc]
                    w = wab * wz[cc]
                    i = bx + a
                    j = by + b
                    kk = bz + cc
                    u0 = G[i, j, kk, 1]
                    u1 = G[i, j, kk, 2]
                    u2 = G[i, j, kk, 3]
                    wu0 = w * u0
                    wu1 = w * u1
                    wu2 = w * u2
                    v0 += wu0
                    v1 += wu1
                    v2 += wu2
                    b00 += wu0 * d0
                    b01 += wu0 * d1
                    b02 += wu0 * d2
                    b10 += wu1 * d0
                    b11 += wu1 * d1
                    b12 += wu1 * d2
                    b20 += wu2 * d0
                    b21 += wu2 * d1
                    b22 += wu2 * d2
                    div += u0 * (gx[a] * wy[b] * wz[cc]) + u1 * (wx[a] * gy[b] * wz[cc]) + u2 * (wab * gz[cc])
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 0, 2] = cscale * b02
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        C[p, 1, 2] = cscale * b12
        C[p, 2, 0] = cscale * b20
        C[p, 2, 1] = cscale * b21
        C[p, 2, 2] = cscale * b22
        J[p] *= c1 + dt * div
        vmax2 = max(vmax2, v0 * v0 + v1 * v1 + v2 * v2)
        y0 = x[p, 0] + dt * v0
        y1 = x[p, 1] + dt * v1
        y2 = x[p, 2] + dt * v2
        if wall_kind >= 0:
            hit = False
            if y0 < wall_lo[0]:
                y0 = wall_lo[0]
                v0 = max(v0, zero)
                hit = True
            elif y0 > wall_hi[0]:
                y0 = wall_hi[0]
                v0 = min(v0, zero)
                hit = True
            if y1 < wall_lo[1]:
                y1 = wall_lo[1]
                v1 = max(v1, zero)
                hit = True
            elif y1 > wall_hi[1]:
                y1 = wall_hi[1]
                v1 = min(v1, zero)
                hit = True
            if y2 < wall_lo[2]:
                y2 = wall_lo[2]
                v2 = max(v2, zero)
                hit = True
            elif y2 > wall_hi[2]:
                y2 = wall_hi[2]
                v2 = min(v2, zero)
                hit = True
            if hit and wall_kind == 0:
                v0 = zero
                v1 = zero
                v2 = zero
        x[p, 0] = y0
        x[p, 1] = y1
        x[p, 2] = y2
        v[p, 0] = v0
        v[p, 1] = v1
        v[p, 2] = v2
        if (y0 < dom_lo[0] or y0 > dom_hi[0] or y1 < dom_lo[1] or y1 > dom_hi[1]
                or y2 < dom_lo[2] or y2 > dom_hi[2]):
            outside += 1
    return vmax2, outside


@njit(parallel=True, cache=True)
def p2g_3d_flat(x, v, C, mass, vol0, J, material, table, order, starts, blocks, color_ptr, origin,
                dx_, dt_, G):
    """As :func:`p2g_3d_fast` on a flat view of G (one base offset per particle, no per-index wraparound); as :func:`solver.transfer.p2g_3d` with the liquid stress fused in (table rows as
    ``Model.material_table()``, cast to the particle dtype) and typed arithmetic."""
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    dx = T(dx_)
    dt = T(dt_)
    inv_dx = c1 / dx
    o0 = origin[0]
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    o1 = origin[1]
    o2 = origin[2]
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for jj in range(starts[k], starts[k + 1]):
                p = order[jj]
                bx, dx0, dx1, dx2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
                by, dy0, dy1, dy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
                bz, dz0, dz1, dz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                wz = (wz0, wz1, wz2)
                ox = (dx0, dx1, dx2)
                oy = (dy0, dy1, dy2)
                oz = (dz0, dz1, dz2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
                m = mass[p]
                mat = material[p]
                Jp = J[p]
                ps = dt * vol0[p] * table[mat, 1] * Jp * (Jp - c1)
                eta = dt * vol0[p] * table[mat, 4] * Jp
                s00 = eta * (C[p, 0, 0] + C[p, 0, 0]) + ps
                s01 = eta * (C[p, 0, 1] + C[p, 1, 0])
                s02 = eta * (C[p, 0, 2] + C[p, 2, 0])
                s11 = eta * (C[p, 1, 1] + C[p, 1, 1]) + ps
                s12 = eta * (C[p, 1, 2] + C[p, 2, 1])
                s22 = eta * (C[p, 2, 2] + C[p, 2, 2]) + ps
                mv0 = m * v[p, 0]
                mv1 = m * v[p, 1]
                mv2 = m * v[p, 2]
                md = m * dx
                a00 = md * C[p, 0, 0]
                a01 = md * C[p, 0, 1]
                a02 = md * C[p, 0, 2]
                a10 = md * C[p, 1, 0]
                a11 = md * C[p, 1, 1]
                a12 = md * C[p, 1, 2]
                a20 = md * C[p, 2, 0]
                a21 = md * C[p, 2, 1]
                a22 = md * C[p, 2, 2]
                base = bx * sx + by * sy + bz * 4
                for a in range(3):
                    d0 = ox[a]
                    for b in range(3):
                        d1 = oy[b]
                        wab = wx[a] * wy[b]
                        for cc in range(3):
                            d2 = oz[cc]
                            w = wab * wz[cc]
                            n0 = gx[a] * wy[b] * wz[cc]
                            n1 = wx[a] * gy[b] * wz[cc]
                            n2 = wab * gz[cc]
                            q = base + a * sx + b * sy + cc * 4
                            Gf[q] += w * m
                            Gf[q + 1] += w * (mv0 + a00 * d0 + a01 * d1 + a02 * d2) - (s00 * n0 + s01 * n1 + s02 * n2)
                            Gf[q + 2] += w * (mv1 + a10 * d0 + a11 * d1 + a12 * d2) - (s01 * n0 + s11 * n1 + s12 * n2)
                            Gf[q + 3] += w * (mv2 + a20 * d0 + a21 * d1 + a22 * d2) - (s02 * n0 + s12 * n1 + s22 * n2)


@njit(parallel=True, cache=True)
def g2p_3d_flat(G, x, v, C, J, origin, dx_, dt_, wall_lo, wall_hi, wall_kind, dom_lo, dom_hi):
    """As :func:`g2p_3d_fast` on a flat view of G; as :func:`solver.transfer.g2p_3d` without F (only tr ∇v), followed in the same pass by the
    box-wall projection (:func:`solver.boundary.project_box`, when wall_kind >= 0) and the domain
    check. Returns (max |v_p|² before the wall projection, number of particles outside
    [dom_lo, dom_hi] after it)."""
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    zero = T(0.0)
    dx = T(dx_)
    dt = T(dt_)
    inv_dx = c1 / dx
    cscale = T(4.0) * inv_dx
    o0 = origin[0]
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    o1 = origin[1]
    o2 = origin[2]
    n = x.shape[0]
    vmax2 = zero
    outside = 0
    for p in prange(n):
        bx, dx0, dx1, dx2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
        by, dy0, dy1, dy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
        bz, dz0, dz1, dz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        ox = (dx0, dx1, dx2)
        oy = (dy0, dy1, dy2)
        oz = (dz0, dz1, dz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        v0 = zero
        v1 = zero
        v2 = zero
        b00 = zero
        b01 = zero
        b02 = zero
        b10 = zero
        b11 = zero
        b12 = zero
        b20 = zero
        b21 = zero
        b22 = zero
        div = zero
        base = bx * sx + by * sy + bz * 4
        for a in range(3):
            d0 = ox[a]
            for b in range(3):
                d1 = oy[b]
                wab = wx[a] * wy[b]
                for cc in range(3):
                    d2 = oz[cc]
                    w = wab * wz[cc]
                    q = base + a * sx + b * sy + cc * 4
                    u0 = Gf[q + 1]
                    u1 = Gf[q + 2]
                    u2 = Gf[q + 3]
                    wu0 = w * u0
                    wu1 = w * u1
                    wu2 = w * u2
                    v0 += wu0
                    v1 += wu1
                    v2 += wu2
                    b00 += wu0 * d0
                    b01 += wu0 * d1
                    b02 += wu0 * d2
                    b10 += wu1 * d0
                    b11 += wu1 * d1
                    b12 += wu1 * d2
                    b20 += wu2 * d0
                    b21 += wu2 * d1
                    b22 += wu2 * d2
                    div += u0 * (gx[a] * wy[b] * wz[cc]) + u1 * (wx[a] * gy[b] * wz[cc]) + u2 * (wab * gz[cc])
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 0, 2] = cscale * b02
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        C[p, 1, 2] = cscale * b12
        C[p, 2, 0] = cscale * b20
        C[p, 2, 1] = cscale * b21
        C[p, 2, 2] = cscale * b22
        J[p] *= c1 + dt * div
        vmax2 = max(vmax2, v0 * v0 + v1 * v1 + v2 * v2)
        y0 = x[p, 0] + dt * v0
        y1 = x[p, 1] + dt * v1
        y2 = x[p, 2] + dt * v2
        if wall_kind >= 0:
            hit = False
            if y0 < wall_lo[0]:
                y0 = wall_lo[0]
                v0 = max(v0, zero)
                hit = True
            elif y0 > wall_hi[0]:
                y0 = wall_hi[0]
                v0 = min(v0, zero)
                hit = True
            if y1 < wall_lo[1]:
                y1 = wall_lo[1]
                v1 = max(v1, zero)
                hit = True
            elif y1 > wall_hi[1]:
                y1 = wall_hi[1]
                v1 = min(v1, zero)
                hit = True
            if y2 < wall_lo[2]:
                y2 = wall_lo[2]
                v2 = max(v2, zero)
                hit = True
            elif y2 > wall_hi[2]:
                y2 = wall_hi[2]
                v2 = min(v2, zero)
                hit = True
            if hit and wall_kind == 0:
                v0 = zero
                v1 = zero
                v2 = zero
        x[p, 0] = y0
        x[p, 1] = y1
        x[p, 2] = y2
        v[p, 0] = v0
        v[p, 1] = v1
        v[p, 2] = v2
        if (y0 < dom_lo[0] or y0 > dom_hi[0] or y1 < dom_lo[1] or y1 > dom_hi[1]
                or y2 < dom_lo[2] or y2 > dom_hi[2]):
            outside += 1
    return vmax2, outside


# ---- fully unrolled variants (generated by a 60-line script; the stencil written out) ----

@njit(parallel=True, cache=True, fastmath={"contract"})
def p2g_3d_unrolled(x, v, C, mass, vol0, J, material, table, order, starts, blocks, color_ptr, origin, dx_, dt_, G):
    """Fully unrolled :func:`p2g_3d_flat` (27 stencil nodes written out; the affine term summed
    per axis; generated, see the module docstring, item 6)."""
    T = x.dtype.type
    c05 = T(0.5); c075 = T(0.75); c1 = T(1.0); c15 = T(1.5); c2 = T(2.0)
    dx = T(dx_); dt = T(dt_); inv_dx = c1 / dx
    o0 = origin[0]; o1 = origin[1]; o2 = origin[2]
    sy = G.shape[2] * 4; sx = G.shape[1] * sy; Gf = G.reshape(-1)
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for jj in range(starts[k], starts[k + 1]):
                p = order[jj]
                bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
                gx0 *= inv_dx; gx1 *= inv_dx; gx2 *= inv_dx
                by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
                gy0 *= inv_dx; gy1 *= inv_dx; gy2 *= inv_dx
                bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
                gz0 *= inv_dx; gz1 *= inv_dx; gz2 *= inv_dx
                m = mass[p]; mat = material[p]; Jp = J[p]
                ps = dt * vol0[p] * table[mat, 1] * Jp * (Jp - c1); eta = dt * vol0[p] * table[mat, 4] * Jp
                s00 = eta * (C[p, 0, 0] + C[p, 0, 0]) + ps; s01 = eta * (C[p, 0, 1] + C[p, 1, 0]); s02 = eta * (C[p, 0, 2] + C[p, 2, 0])
                s11 = eta * (C[p, 1, 1] + C[p, 1, 1]) + ps; s12 = eta * (C[p, 1, 2] + C[p, 2, 1]); s22 = eta * (C[p, 2, 2] + C[p, 2, 2]) + ps
                mv0 = m * v[p, 0]; mv1 = m * v[p, 1]; mv2 = m * v[p, 2]; md = m * dx
                a00 = md * C[p, 0, 0]; a01 = md * C[p, 0, 1]; a02 = md * C[p, 0, 2]
                a10 = md * C[p, 1, 0]; a11 = md * C[p, 1, 1]; a12 = md * C[p, 1, 2]
                a20 = md * C[p, 2, 0]; a21 = md * C[p, 2, 1]; a22 = md * C[p, 2, 2]
                base = bx * sx + by * sy + bz * 4
                e0 = mv0 + a00 * ox0; e1 = mv1 + a10 * ox0; e2 = mv2 + a20 * ox0
                f0 = e0 + a01 * oy0; f1 = e1 + a11 * oy0; f2 = e2 + a21 * oy0
                wab = wx0 * wy0; gab = gx0 * wy0; hab = wx0 * gy0
                q = base + 0 * sx + 0 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 0 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 0 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy1; f1 = e1 + a11 * oy1; f2 = e2 + a21 * oy1
                wab = wx0 * wy1; gab = gx0 * wy1; hab = wx0 * gy1
                q = base + 0 * sx + 1 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 1 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 1 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy2; f1 = e1 + a11 * oy2; f2 = e2 + a21 * oy2
                wab = wx0 * wy2; gab = gx0 * wy2; hab = wx0 * gy2
                q = base + 0 * sx + 2 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 2 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 0 * sx + 2 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                e0 = mv0 + a00 * ox1; e1 = mv1 + a10 * ox1; e2 = mv2 + a20 * ox1
                f0 = e0 + a01 * oy0; f1 = e1 + a11 * oy0; f2 = e2 + a21 * oy0
                wab = wx1 * wy0; gab = gx1 * wy0; hab = wx1 * gy0
                q = base + 1 * sx + 0 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 0 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 0 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy1; f1 = e1 + a11 * oy1; f2 = e2 + a21 * oy1
                wab = wx1 * wy1; gab = gx1 * wy1; hab = wx1 * gy1
                q = base + 1 * sx + 1 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 1 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 1 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy2; f1 = e1 + a11 * oy2; f2 = e2 + a21 * oy2
                wab = wx1 * wy2; gab = gx1 * wy2; hab = wx1 * gy2
                q = base + 1 * sx + 2 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 2 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 1 * sx + 2 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                e0 = mv0 + a00 * ox2; e1 = mv1 + a10 * ox2; e2 = mv2 + a20 * ox2
                f0 = e0 + a01 * oy0; f1 = e1 + a11 * oy0; f2 = e2 + a21 * oy0
                wab = wx2 * wy0; gab = gx2 * wy0; hab = wx2 * gy0
                q = base + 2 * sx + 0 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 0 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 0 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy1; f1 = e1 + a11 * oy1; f2 = e2 + a21 * oy1
                wab = wx2 * wy1; gab = gx2 * wy1; hab = wx2 * gy1
                q = base + 2 * sx + 1 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 1 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 1 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)
                f0 = e0 + a01 * oy2; f1 = e1 + a11 * oy2; f2 = e2 + a21 * oy2
                wab = wx2 * wy2; gab = gx2 * wy2; hab = wx2 * gy2
                q = base + 2 * sx + 2 * sy + 0
                w = wab * wz0; n0 = gab * wz0; n1 = hab * wz0; n2 = wab * gz0
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz0) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz0) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 2 * sy + 4
                w = wab * wz1; n0 = gab * wz1; n1 = hab * wz1; n2 = wab * gz1
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz1) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz1) - (s02 * n0 + s12 * n1 + s22 * n2)
                q = base + 2 * sx + 2 * sy + 8
                w = wab * wz2; n0 = gab * wz2; n1 = hab * wz2; n2 = wab * gz2
                Gf[q] += w * m
                Gf[q + 1] += w * (f0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                Gf[q + 2] += w * (f1 + a12 * oz2) - (s01 * n0 + s11 * n1 + s12 * n2)
                Gf[q + 3] += w * (f2 + a22 * oz2) - (s02 * n0 + s12 * n1 + s22 * n2)


@njit(parallel=True, cache=True, fastmath={"contract"})
def g2p_3d_unrolled(G, x, v, C, J, origin, dx_, dt_, wall_lo, wall_hi, wall_kind, dom_lo, dom_hi):
    """Fully unrolled :func:`g2p_3d_flat` (27 stencil nodes written out; generated, see the module
    docstring, item 6)."""
    T = x.dtype.type
    c05 = T(0.5); c075 = T(0.75); c1 = T(1.0); c15 = T(1.5); c2 = T(2.0); zero = T(0.0)
    dx = T(dx_); dt = T(dt_); inv_dx = c1 / dx; cscale = T(4.0) * inv_dx
    o0 = origin[0]; o1 = origin[1]; o2 = origin[2]
    sy = G.shape[2] * 4; sx = G.shape[1] * sy; Gf = G.reshape(-1)
    n = x.shape[0]; vmax2 = zero; outside = 0
    for p in prange(n):
        bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _w((x[p, 0] - o0) * inv_dx, c05, c075, c1, c15, c2)
        gx0 *= inv_dx; gx1 *= inv_dx; gx2 *= inv_dx
        by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _w((x[p, 1] - o1) * inv_dx, c05, c075, c1, c15, c2)
        gy0 *= inv_dx; gy1 *= inv_dx; gy2 *= inv_dx
        bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _w((x[p, 2] - o2) * inv_dx, c05, c075, c1, c15, c2)
        gz0 *= inv_dx; gz1 *= inv_dx; gz2 *= inv_dx
        base = bx * sx + by * sy + bz * 4
        v0 = zero; v1 = zero; v2 = zero; div = zero
        b00 = zero; b01 = zero; b02 = zero; b10 = zero; b11 = zero; b12 = zero; b20 = zero; b21 = zero; b22 = zero
        wab = wx0 * wy0; gab = gx0 * wy0; hab = wx0 * gy0
        q = base + 0 * sx + 0 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy0; b02 += wu0 * oz0
        b10 += wu1 * ox0; b11 += wu1 * oy0; b12 += wu1 * oz0
        b20 += wu2 * ox0; b21 += wu2 * oy0; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 0 * sx + 0 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy0; b02 += wu0 * oz1
        b10 += wu1 * ox0; b11 += wu1 * oy0; b12 += wu1 * oz1
        b20 += wu2 * ox0; b21 += wu2 * oy0; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 0 * sx + 0 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy0; b02 += wu0 * oz2
        b10 += wu1 * ox0; b11 += wu1 * oy0; b12 += wu1 * oz2
        b20 += wu2 * ox0; b21 += wu2 * oy0; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx0 * wy1; gab = gx0 * wy1; hab = wx0 * gy1
        q = base + 0 * sx + 1 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy1; b02 += wu0 * oz0
        b10 += wu1 * ox0; b11 += wu1 * oy1; b12 += wu1 * oz0
        b20 += wu2 * ox0; b21 += wu2 * oy1; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 0 * sx + 1 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy1; b02 += wu0 * oz1
        b10 += wu1 * ox0; b11 += wu1 * oy1; b12 += wu1 * oz1
        b20 += wu2 * ox0; b21 += wu2 * oy1; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 0 * sx + 1 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy1; b02 += wu0 * oz2
        b10 += wu1 * ox0; b11 += wu1 * oy1; b12 += wu1 * oz2
        b20 += wu2 * ox0; b21 += wu2 * oy1; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx0 * wy2; gab = gx0 * wy2; hab = wx0 * gy2
        q = base + 0 * sx + 2 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy2; b02 += wu0 * oz0
        b10 += wu1 * ox0; b11 += wu1 * oy2; b12 += wu1 * oz0
        b20 += wu2 * ox0; b21 += wu2 * oy2; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 0 * sx + 2 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy2; b02 += wu0 * oz1
        b10 += wu1 * ox0; b11 += wu1 * oy2; b12 += wu1 * oz1
        b20 += wu2 * ox0; b21 += wu2 * oy2; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 0 * sx + 2 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox0; b01 += wu0 * oy2; b02 += wu0 * oz2
        b10 += wu1 * ox0; b11 += wu1 * oy2; b12 += wu1 * oz2
        b20 += wu2 * ox0; b21 += wu2 * oy2; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx1 * wy0; gab = gx1 * wy0; hab = wx1 * gy0
        q = base + 1 * sx + 0 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy0; b02 += wu0 * oz0
        b10 += wu1 * ox1; b11 += wu1 * oy0; b12 += wu1 * oz0
        b20 += wu2 * ox1; b21 += wu2 * oy0; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 1 * sx + 0 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy0; b02 += wu0 * oz1
        b10 += wu1 * ox1; b11 += wu1 * oy0; b12 += wu1 * oz1
        b20 += wu2 * ox1; b21 += wu2 * oy0; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 1 * sx + 0 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy0; b02 += wu0 * oz2
        b10 += wu1 * ox1; b11 += wu1 * oy0; b12 += wu1 * oz2
        b20 += wu2 * ox1; b21 += wu2 * oy0; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx1 * wy1; gab = gx1 * wy1; hab = wx1 * gy1
        q = base + 1 * sx + 1 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy1; b02 += wu0 * oz0
        b10 += wu1 * ox1; b11 += wu1 * oy1; b12 += wu1 * oz0
        b20 += wu2 * ox1; b21 += wu2 * oy1; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 1 * sx + 1 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy1; b02 += wu0 * oz1
        b10 += wu1 * ox1; b11 += wu1 * oy1; b12 += wu1 * oz1
        b20 += wu2 * ox1; b21 += wu2 * oy1; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 1 * sx + 1 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy1; b02 += wu0 * oz2
        b10 += wu1 * ox1; b11 += wu1 * oy1; b12 += wu1 * oz2
        b20 += wu2 * ox1; b21 += wu2 * oy1; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx1 * wy2; gab = gx1 * wy2; hab = wx1 * gy2
        q = base + 1 * sx + 2 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy2; b02 += wu0 * oz0
        b10 += wu1 * ox1; b11 += wu1 * oy2; b12 += wu1 * oz0
        b20 += wu2 * ox1; b21 += wu2 * oy2; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 1 * sx + 2 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy2; b02 += wu0 * oz1
        b10 += wu1 * ox1; b11 += wu1 * oy2; b12 += wu1 * oz1
        b20 += wu2 * ox1; b21 += wu2 * oy2; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 1 * sx + 2 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox1; b01 += wu0 * oy2; b02 += wu0 * oz2
        b10 += wu1 * ox1; b11 += wu1 * oy2; b12 += wu1 * oz2
        b20 += wu2 * ox1; b21 += wu2 * oy2; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx2 * wy0; gab = gx2 * wy0; hab = wx2 * gy0
        q = base + 2 * sx + 0 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy0; b02 += wu0 * oz0
        b10 += wu1 * ox2; b11 += wu1 * oy0; b12 += wu1 * oz0
        b20 += wu2 * ox2; b21 += wu2 * oy0; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 2 * sx + 0 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy0; b02 += wu0 * oz1
        b10 += wu1 * ox2; b11 += wu1 * oy0; b12 += wu1 * oz1
        b20 += wu2 * ox2; b21 += wu2 * oy0; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 2 * sx + 0 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy0; b02 += wu0 * oz2
        b10 += wu1 * ox2; b11 += wu1 * oy0; b12 += wu1 * oz2
        b20 += wu2 * ox2; b21 += wu2 * oy0; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx2 * wy1; gab = gx2 * wy1; hab = wx2 * gy1
        q = base + 2 * sx + 1 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy1; b02 += wu0 * oz0
        b10 += wu1 * ox2; b11 += wu1 * oy1; b12 += wu1 * oz0
        b20 += wu2 * ox2; b21 += wu2 * oy1; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 2 * sx + 1 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy1; b02 += wu0 * oz1
        b10 += wu1 * ox2; b11 += wu1 * oy1; b12 += wu1 * oz1
        b20 += wu2 * ox2; b21 += wu2 * oy1; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 2 * sx + 1 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy1; b02 += wu0 * oz2
        b10 += wu1 * ox2; b11 += wu1 * oy1; b12 += wu1 * oz2
        b20 += wu2 * ox2; b21 += wu2 * oy1; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        wab = wx2 * wy2; gab = gx2 * wy2; hab = wx2 * gy2
        q = base + 2 * sx + 2 * sy + 0
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz0
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy2; b02 += wu0 * oz0
        b10 += wu1 * ox2; b11 += wu1 * oy2; b12 += wu1 * oz0
        b20 += wu2 * ox2; b21 += wu2 * oy2; b22 += wu2 * oz0
        div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
        q = base + 2 * sx + 2 * sy + 4
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz1
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy2; b02 += wu0 * oz1
        b10 += wu1 * ox2; b11 += wu1 * oy2; b12 += wu1 * oz1
        b20 += wu2 * ox2; b21 += wu2 * oy2; b22 += wu2 * oz1
        div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
        q = base + 2 * sx + 2 * sy + 8
        u0 = Gf[q + 1]; u1 = Gf[q + 2]; u2 = Gf[q + 3]
        w = wab * wz2
        wu0 = w * u0; wu1 = w * u1; wu2 = w * u2
        v0 += wu0; v1 += wu1; v2 += wu2
        b00 += wu0 * ox2; b01 += wu0 * oy2; b02 += wu0 * oz2
        b10 += wu1 * ox2; b11 += wu1 * oy2; b12 += wu1 * oz2
        b20 += wu2 * ox2; b21 += wu2 * oy2; b22 += wu2 * oz2
        div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 0, 2] = cscale * b02
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        C[p, 1, 2] = cscale * b12
        C[p, 2, 0] = cscale * b20
        C[p, 2, 1] = cscale * b21
        C[p, 2, 2] = cscale * b22
        J[p] *= c1 + dt * div
        vmax2 = max(vmax2, v0 * v0 + v1 * v1 + v2 * v2)
        y0 = x[p, 0] + dt * v0
        y1 = x[p, 1] + dt * v1
        y2 = x[p, 2] + dt * v2
        if wall_kind >= 0:
            hit = False
            if y0 < wall_lo[0]:
                y0 = wall_lo[0]
                v0 = max(v0, zero)
                hit = True
            elif y0 > wall_hi[0]:
                y0 = wall_hi[0]
                v0 = min(v0, zero)
                hit = True
            if y1 < wall_lo[1]:
                y1 = wall_lo[1]
                v1 = max(v1, zero)
                hit = True
            elif y1 > wall_hi[1]:
                y1 = wall_hi[1]
                v1 = min(v1, zero)
                hit = True
            if y2 < wall_lo[2]:
                y2 = wall_lo[2]
                v2 = max(v2, zero)
                hit = True
            elif y2 > wall_hi[2]:
                y2 = wall_hi[2]
                v2 = min(v2, zero)
                hit = True
            if hit and wall_kind == 0:
                v0 = zero
                v1 = zero
                v2 = zero
        x[p, 0] = y0
        x[p, 1] = y1
        x[p, 2] = y2
        v[p, 0] = v0
        v[p, 1] = v1
        v[p, 2] = v2
        if (y0 < dom_lo[0] or y0 > dom_hi[0] or y1 < dom_lo[1] or y1 > dom_hi[1]
                or y2 < dom_lo[2] or y2 > dom_hi[2]):
            outside += 1
    return vmax2, outside



class ProtoStep:
    """The explicit step of :func:`solver.explicit.step` (box walls, no colliders, no F) on the
    prototype kernels (the unrolled P2G/G2P, the parallel-key sort)."""

    def __init__(self, model, p, ws, fast_sort=True):
        from solver import boundary, transfer

        self.model, self.ws = model, ws
        g = model.grid
        self.dt_type = p.x.dtype.type
        self.table = model.material_table().astype(p.x.dtype)
        lo, hi = g.interior_bounds()
        self.dom_lo = lo.astype(p.x.dtype)
        self.dom_hi = hi.astype(p.x.dtype)
        self.sort = sort_keys_parallel_driver if fast_sort else transfer.sort_particles
        self.boundary = boundary
        self.transfer = transfer

    def __call__(self, p, dt, t=0.0):
        model, ws, g = self.model, self.ws, self.model.grid
        order, starts, blocks, color_ptr = self.sort(p.x, ws.origin, 1.0 / g.dx, ws.shape, self.transfer.BLOCK)
        ws.G.fill(0.0)
        p2g_3d_unrolled(p.x, p.v, p.C, p.mass, p.vol0, p.J, p.material, self.table, order, starts, blocks,
                        color_ptr, ws.origin, g.dx, dt, ws.G)
        self.boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                     ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        vmax2, outside = g2p_3d_unrolled(ws.G, p.x, p.v, p.C, p.J, ws.origin, g.dx, dt, ws.wall_lo, ws.wall_hi,
                                     ws.wall_kind, self.dom_lo, self.dom_hi)
        if outside:
            raise RuntimeError(f"{outside} particle(s) left the domain")
        return float(np.sqrt(vmax2))


# ---------------------------------------------------------------------------------------------
# per-kernel comparison (CPU time, robust on a shared machine)
# ---------------------------------------------------------------------------------------------

def kernel_table(precisions=("f32", "f64"), tries=12, threads=1):
    """Per-kernel CPU time [ms] of the solver's kernels and the prototype variants on the benchmark
    scene (after 5 steps), min of ``tries`` calls each, measured with ``time.process_time`` (the work
    done, not disturbed by other processes' load; valid for 1 thread)."""
    import os
    import sys
    import time

    import numba

    import solver  # noqa: F401  (threading layer before the first launch)
    from solver import boundary, explicit, materials, transfer

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_transfers as bt

    numba.set_num_threads(threads)

    def tmin(f):
        best = 1e9
        for _ in range(tries):
            t0 = time.process_time()
            f()
            best = min(best, time.process_time() - t0)
        return 1e3 * best

    table = {}
    for prec in precisions:
        model, p, ws, dt = bt.build_scene(prec)
        for _ in range(5):
            explicit.step(model, p, dt, 0.0, ws)
        g = model.grid
        st = ProtoStep(model, p, ws)
        srt = transfer.sort_particles(p.x, ws.origin, 1 / g.dx, ws.shape, transfer.BLOCK)
        F = np.zeros((0, 3, 3), p.x.dtype)
        x0, v0, C0, J0 = p.x.copy(), p.v.copy(), p.C.copy(), p.J.copy()

        def reset():
            p.x[:] = x0
            p.v[:] = v0
            p.C[:] = C0
            p.J[:] = J0

        def p2g(kern, fused):
            def f():
                ws.G.fill(0.0)
                if fused:
                    kern(p.x, p.v, p.C, p.mass, p.vol0, p.J, p.material, st.table, *srt, ws.origin, g.dx, dt, ws.G)
                else:
                    kern(p.x, p.v, p.C, p.mass, ws.stress, *srt, ws.origin, g.dx, dt, ws.G)
            return f

        def g2p(kern):
            def f():
                reset()
                if kern is transfer.g2p_3d:
                    kern(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, dt, ws.speed2)
                else:
                    kern(ws.G, p.x, p.v, p.C, p.J, ws.origin, g.dx, dt, ws.wall_lo, ws.wall_hi, ws.wall_kind,
                         st.dom_lo, st.dom_hi)
            return f

        r = {}
        r["GridSpec.outside (NumPy)"] = tmin(lambda: g.outside(p.x))
        r["sort_particles"] = tmin(lambda: transfer.sort_particles(p.x, ws.origin, 1 / g.dx, ws.shape, 4))
        r["liquid_stress"] = tmin(lambda: materials.liquid_stress(p.J, p.C, p.vol0, p.material, ws.table,
                                                                  ws.stress))
        r["project_box"] = tmin(lambda: boundary.project_box(p.x, p.v, ws.wall_lo, ws.wall_hi, ws.wall_kind))
        r["grid zero (G.fill)"] = tmin(lambda: ws.G.fill(0.0))
        variants = [("p2g_3d (solver)", p2g(transfer.p2g_3d, False)), ("p2g_3d_fast", p2g(p2g_3d_fast, True)),
                    ("p2g_3d_flat", p2g(p2g_3d_flat, True)), ("p2g_3d_unrolled", p2g(p2g_3d_unrolled, True))]
        for name, f in variants:
            f()
        for _ in range(2):  # two passes, interleaved, min kept
            for name, f in variants:
                r[name] = min(r.get(name, 1e9), tmin(f))
        p2g(transfer.p2g_3d, False)()
        boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, 0.0, ws.node_phi, ws.node_n,
                                ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
        variants = [("g2p_3d (solver)", g2p(transfer.g2p_3d)), ("g2p_3d_fast (+walls,check)", g2p(g2p_3d_fast)),
                    ("g2p_3d_flat (+walls,check)", g2p(g2p_3d_flat)),
                    ("g2p_3d_unrolled (+walls,check)", g2p(g2p_3d_unrolled))]
        for name, f in variants:
            f()
        for _ in range(2):
            for name, f in variants:
                r[name] = min(r.get(name, 1e9), tmin(f))
        r["reset (copies, included above)"] = tmin(reset)
        table[prec] = r
    return table


if __name__ == "__main__":
    import json
    import sys

    t = kernel_table(threads=int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    names = list(next(iter(t.values())).keys())
    print(f"{'kernel (CPU ms per call, 196608 particles, 1 thread)':<52}" + "".join(f"{k:>9}" for k in t))
    for n in names:
        print(f"{n:<52}" + "".join(f"{t[k][n]:>9.2f}" for k in t))
    print("JSON " + json.dumps(t))
