"""APIC particle<->grid transfers with quadratic B-splines (Jiang et al. 2015), 2D and 3D.

Grid layout: one dense array ``G`` of shape ``(nx, ny[, nz], d + 1)`` per step holding, per node,
``[mass, momentum_x, momentum_y(, momentum_z)]`` after P2G and ``[mass, velocity...]`` after the grid
update. Nodes sit at ``origin + i * dx``.

Weights (per axis, fx = x/dx − base in [0.5, 1.5), base = floor(x/dx − 0.5)):

    w0 = ½ (1.5 − fx)²,   w1 = ¾ − (fx − 1)²,   w2 = ½ (fx − 0.5)²,

a partition of unity that reproduces linear functions; D_p = dx²/4 I, so the APIC affine matrix is
C_p = B_p D_p⁻¹ = 4/dx² Σ_i w_ip v_i (x_i − x_p)ᵀ.

P2G (with the explicit stress force fused in, f_i = −Σ_p V_p⁰ τ_p ∇w_ip):

    m_i = Σ_p w_ip m_p,   (m v)_i = Σ_p w_ip m_p (v_p + C_p (x_i − x_p)) − dt Σ_p V_p⁰ τ_p ∇w_ip.

Race-free, deterministic scatter: particles are binned by the block (``BLOCK`` cells per axis) of
their stencil base node with a stable counting sort; blocks get 2^d colours by the parity of their
block coordinates; blocks of one colour write disjoint node sets (a block's stencil spans
BLOCK + 2 < 2 BLOCK nodes), so each colour is a race-free ``prange`` over its blocks. Every node
therefore receives its contributions in an order fixed by the sort, whatever the thread count: the
same input gives the same bits on 1 or N threads.

All kernels take plain arrays and scalars (float64 by default; float32 arrays compile a second
specialisation, used only by the benchmark).
"""
import numpy as np
from numba import njit, prange

BLOCK = 4
"""Block edge in cells for the coloured scatter (must be >= 2 for quadratic B-splines)."""


@njit(cache=True, inline="always")
def _weights(xi):
    """Quadratic B-spline stencil along one axis.

    Parameters: xi = (x − origin)/dx in cells. Returns (base, fx, w0, w1, w2, g0, g1, g2) where base is
    the first stencil node, fx = xi − base, w the weights and g = dw/dxi (multiply by 1/dx for d/dx).
    """
    base = int(np.floor(xi - 0.5))
    fx = xi - base
    t0 = 1.5 - fx
    t1 = fx - 1.0
    t2 = fx - 0.5
    return base, fx, 0.5 * t0 * t0, 0.75 - t1 * t1, 0.5 * t2 * t2, -t0, -2.0 * t1, t2


def bspline_weights(xi):
    """NumPy-facing wrapper of the stencil weights for tests: (base, w (3,), dw/dxi (3,))."""
    base, fx, w0, w1, w2, g0, g1, g2 = _weights(float(xi))
    return base, np.array([w0, w1, w2]), np.array([g0, g1, g2])


@njit(parallel=True, cache=True)
def _count_outside(x, origin, inv_dx, shape):
    n, d = x.shape
    bad = 0
    for p in prange(n):
        ok = True
        for a in range(d):
            xi = (x[p, a] - origin[a]) * inv_dx - 0.5
            if not (xi >= 0.0 and xi < shape[a] - 2):
                ok = False
        if not ok:
            bad += 1
    return bad


@njit(cache=True)
def first_outside(x, origin, inv_dx, shape):
    """Index of the first particle whose B-spline stencil leaves the grid (or NaN position), else −1.

    Valid particles have base node 0 <= floor(x/dx − 0.5) <= shape − 3 on every axis. The common case
    (none outside) is one parallel pass.
    """
    if _count_outside(x, origin, inv_dx, shape) == 0:
        return -1
    n, d = x.shape
    for p in range(n):
        for a in range(d):
            xi = (x[p, a] - origin[a]) * inv_dx - 0.5
            if not (xi >= 0.0 and xi < shape[a] - 2):
                return p
    return -1


@njit(parallel=True, cache=True)
def _block_keys(x, origin, inv_dx, half, block, per_color):
    """Sort key per particle: colour * per_color + index of its block within the colour."""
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


@njit(cache=True)
def sort_particles(x, origin, inv_dx, shape, block):
    """Stable counting sort of particles by coloured block of their stencil base node.

    Parameters
    ----------
    x : (N, d) positions [m]; origin : (d,) [m]; inv_dx : 1/dx [1/m]
    shape : (d,) int64 grid node counts; block : block edge in cells

    Returns
    -------
    order : (N,) int64 particle indices grouped by block
    starts : (n_keys + 1,) int64, particles of key k are order[starts[k]:starts[k+1]]
    blocks : (n_nonempty,) int64 non-empty keys, grouped by colour
    color_ptr : (2^d + 1,) int64, colour c owns blocks[color_ptr[c]:color_ptr[c+1]]
    """
    n, d = x.shape
    half = np.empty(d, np.int64)  # blocks per axis per colour (upper bound)
    for a in range(d):
        nb = (shape[a] - 1) // block + 1
        half[a] = (nb + 1) // 2
    per_color = 1
    for a in range(d):
        per_color *= half[a]
    ncol = 1 << d
    nkeys = ncol * per_color
    keys = _block_keys(x, origin, inv_dx, half, block, per_color)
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


@njit(cache=True, inline="always")
def _weights_t(xi, c05, c075, c1, c15, c2):
    """:func:`_weights` in the precision of ``xi`` (typed constants, so float32 stays float32).

    Returns (base, o0, o1, o2, w0, w1, w2, g0, g1, g2) with o_k = k − fx the node offsets in cells.
    """
    fb = np.floor(xi - c05)
    base = int(fb)
    fx = xi - fb
    t0 = c15 - fx
    t1 = fx - c1
    t2 = fx - c05
    return base, -fx, c1 - fx, c2 - fx, c05 * t0 * t0, c075 - t1 * t1, c05 * t2 * t2, -t0, -c2 * t1, t2


@njit(parallel=True, cache=True)
def p2g_3d(x, v, C, mass, stress, order, starts, blocks, color_ptr, origin, dx, dt, G):
    """3D APIC P2G of mass and momentum, with the explicit stress force fused in.

    x, v : (N, 3); C : (N, 3, 3); mass : (N,); stress : (N, 3, 3) V_p⁰ τ_p [J] (Kirchhoff stress times
    rest volume; zeros for no force); G : (nx, ny, nz, 4) C-contiguous, zeroed on entry, filled with
    [m_i, (m v)_i] (momentum after the force impulse dt f_i). Arithmetic follows the dtype of x.
    """
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    h = T(dx)
    tdt = T(dt)
    inv_dx = c1 / h
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _weights_t(
                    (x[p, 0] - origin[0]) * inv_dx, c05, c075, c1, c15, c2)
                by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _weights_t(
                    (x[p, 1] - origin[1]) * inv_dx, c05, c075, c1, c15, c2)
                bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _weights_t(
                    (x[p, 2] - origin[2]) * inv_dx, c05, c075, c1, c15, c2)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                ox = (ox0, ox1, ox2)
                oy = (oy0, oy1, oy2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                gz0 *= inv_dx
                gz1 *= inv_dx
                gz2 *= inv_dx
                m = mass[p]
                mv0 = m * v[p, 0]
                mv1 = m * v[p, 1]
                mv2 = m * v[p, 2]
                a00 = m * C[p, 0, 0] * h
                a01 = m * C[p, 0, 1] * h
                a02 = m * C[p, 0, 2] * h
                a10 = m * C[p, 1, 0] * h
                a11 = m * C[p, 1, 1] * h
                a12 = m * C[p, 1, 2] * h
                a20 = m * C[p, 2, 0] * h
                a21 = m * C[p, 2, 1] * h
                a22 = m * C[p, 2, 2] * h
                s00 = tdt * stress[p, 0, 0]
                s01 = tdt * stress[p, 0, 1]
                s02 = tdt * stress[p, 0, 2]
                s10 = tdt * stress[p, 1, 0]
                s11 = tdt * stress[p, 1, 1]
                s12 = tdt * stress[p, 1, 2]
                s20 = tdt * stress[p, 2, 0]
                s21 = tdt * stress[p, 2, 1]
                s22 = tdt * stress[p, 2, 2]
                base = bx * sx + by * sy + bz * 4
                for a in range(3):
                    d0 = ox[a]
                    for b in range(3):
                        d1 = oy[b]
                        wab = wx[a] * wy[b]
                        gab = gx[a] * wy[b]
                        hab = wx[a] * gy[b]
                        e0 = mv0 + a00 * d0 + a01 * d1
                        e1 = mv1 + a10 * d0 + a11 * d1
                        e2 = mv2 + a20 * d0 + a21 * d1
                        q = base + a * sx + b * sy
                        # the three z nodes written out (no tuple indexed by a loop variable here)
                        w = wab * wz0
                        n0 = gab * wz0
                        n1 = hab * wz0
                        n2 = wab * gz0
                        Gf[q] += w * m
                        Gf[q + 1] += w * (e0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 2] += w * (e1 + a12 * oz0) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 3] += w * (e2 + a22 * oz0) - (s20 * n0 + s21 * n1 + s22 * n2)
                        w = wab * wz1
                        n0 = gab * wz1
                        n1 = hab * wz1
                        n2 = wab * gz1
                        Gf[q + 4] += w * m
                        Gf[q + 5] += w * (e0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 6] += w * (e1 + a12 * oz1) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 7] += w * (e2 + a22 * oz1) - (s20 * n0 + s21 * n1 + s22 * n2)
                        w = wab * wz2
                        n0 = gab * wz2
                        n1 = hab * wz2
                        n2 = wab * gz2
                        Gf[q + 8] += w * m
                        Gf[q + 9] += w * (e0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 10] += w * (e1 + a12 * oz2) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 11] += w * (e2 + a22 * oz2) - (s20 * n0 + s21 * n1 + s22 * n2)


@njit(parallel=True, cache=True)
def p2g_liquid_3d(x, v, C, mass, J, vol0, material, table, order, starts, blocks, color_ptr, origin, dx, dt, G):
    """:func:`p2g_3d` for liquid-only scenes with the stress of
    :func:`solver.terms.materials.liquid_stress` formed in place (J, vol0 : (N,); material : (N,) int32;
    table : (n_mat, 5) as ``Model.material_table()``), saving the (N, 3, 3) stress pass."""
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    h = T(dx)
    tdt = T(dt)
    inv_dx = c1 / h
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _weights_t(
                    (x[p, 0] - origin[0]) * inv_dx, c05, c075, c1, c15, c2)
                by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _weights_t(
                    (x[p, 1] - origin[1]) * inv_dx, c05, c075, c1, c15, c2)
                bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _weights_t(
                    (x[p, 2] - origin[2]) * inv_dx, c05, c075, c1, c15, c2)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                ox = (ox0, ox1, ox2)
                oy = (oy0, oy1, oy2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                gz0 *= inv_dx
                gz1 *= inv_dx
                gz2 *= inv_dx
                m = mass[p]
                mv0 = m * v[p, 0]
                mv1 = m * v[p, 1]
                mv2 = m * v[p, 2]
                a00 = m * C[p, 0, 0] * h
                a01 = m * C[p, 0, 1] * h
                a02 = m * C[p, 0, 2] * h
                a10 = m * C[p, 1, 0] * h
                a11 = m * C[p, 1, 1] * h
                a12 = m * C[p, 1, 2] * h
                a20 = m * C[p, 2, 0] * h
                a21 = m * C[p, 2, 1] * h
                a22 = m * C[p, 2, 2] * h
                mat = material[p]
                Jp = J[p]
                ps = tdt * vol0[p] * table[mat, 1] * Jp * (Jp - c1)
                eta = tdt * vol0[p] * table[mat, 4] * Jp
                s00 = eta * (C[p, 0, 0] + C[p, 0, 0]) + ps
                s01 = eta * (C[p, 0, 1] + C[p, 1, 0])
                s02 = eta * (C[p, 0, 2] + C[p, 2, 0])
                s10 = s01
                s11 = eta * (C[p, 1, 1] + C[p, 1, 1]) + ps
                s12 = eta * (C[p, 1, 2] + C[p, 2, 1])
                s20 = s02
                s21 = s12
                s22 = eta * (C[p, 2, 2] + C[p, 2, 2]) + ps
                base = bx * sx + by * sy + bz * 4
                for a in range(3):
                    d0 = ox[a]
                    for b in range(3):
                        d1 = oy[b]
                        wab = wx[a] * wy[b]
                        gab = gx[a] * wy[b]
                        hab = wx[a] * gy[b]
                        e0 = mv0 + a00 * d0 + a01 * d1
                        e1 = mv1 + a10 * d0 + a11 * d1
                        e2 = mv2 + a20 * d0 + a21 * d1
                        q = base + a * sx + b * sy
                        # the three z nodes written out (no tuple indexed by a loop variable here)
                        w = wab * wz0
                        n0 = gab * wz0
                        n1 = hab * wz0
                        n2 = wab * gz0
                        Gf[q] += w * m
                        Gf[q + 1] += w * (e0 + a02 * oz0) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 2] += w * (e1 + a12 * oz0) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 3] += w * (e2 + a22 * oz0) - (s20 * n0 + s21 * n1 + s22 * n2)
                        w = wab * wz1
                        n0 = gab * wz1
                        n1 = hab * wz1
                        n2 = wab * gz1
                        Gf[q + 4] += w * m
                        Gf[q + 5] += w * (e0 + a02 * oz1) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 6] += w * (e1 + a12 * oz1) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 7] += w * (e2 + a22 * oz1) - (s20 * n0 + s21 * n1 + s22 * n2)
                        w = wab * wz2
                        n0 = gab * wz2
                        n1 = hab * wz2
                        n2 = wab * gz2
                        Gf[q + 8] += w * m
                        Gf[q + 9] += w * (e0 + a02 * oz2) - (s00 * n0 + s01 * n1 + s02 * n2)
                        Gf[q + 10] += w * (e1 + a12 * oz2) - (s10 * n0 + s11 * n1 + s12 * n2)
                        Gf[q + 11] += w * (e2 + a22 * oz2) - (s20 * n0 + s21 * n1 + s22 * n2)


@njit(parallel=True, cache=True)
def p2g_2d(x, v, C, mass, stress, order, starts, blocks, color_ptr, origin, dx, dt, G):
    """2D APIC P2G; as :func:`p2g_3d` with G of shape (nx, ny, 3) = [m_i, (m v)_i]."""
    inv_dx = 1.0 / dx
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((x[p, 0] - origin[0]) * inv_dx)
                by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((x[p, 1] - origin[1]) * inv_dx)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                m = mass[p]
                mv0 = m * v[p, 0]
                mv1 = m * v[p, 1]
                a00 = m * C[p, 0, 0] * dx
                a01 = m * C[p, 0, 1] * dx
                a10 = m * C[p, 1, 0] * dx
                a11 = m * C[p, 1, 1] * dx
                s00 = dt * stress[p, 0, 0]
                s01 = dt * stress[p, 0, 1]
                s10 = dt * stress[p, 1, 0]
                s11 = dt * stress[p, 1, 1]
                for a in range(3):
                    d0 = a - fx
                    for b in range(3):
                        d1 = b - fy
                        w = wx[a] * wy[b]
                        n0 = gx[a] * wy[b]
                        n1 = wx[a] * gy[b]
                        g = G[bx + a, by + b]
                        g[0] += w * m
                        g[1] += w * (mv0 + a00 * d0 + a01 * d1) - (s00 * n0 + s01 * n1)
                        g[2] += w * (mv1 + a10 * d0 + a11 * d1) - (s10 * n0 + s11 * n1)


@njit(parallel=True, cache=True)
def g2p_3d(G, x, v, C, J, F, origin, dx, dt, speed2):
    """3D APIC G2P and particle update (symplectic Euler).

    G : (nx, ny, nz, 4) C-contiguous, with the new grid velocities in G[..., 1:]. Updates in place:
    v_p = Σ w v_i;  C_p = 4/dx² Σ w v_i (x_i − x_p)ᵀ;  ∇v_p = Σ v_i ∇w_ipᵀ;
    J_p ← J_p (1 + dt tr ∇v_p);  F_p ← (I + dt ∇v_p) F_p when F has N rows (pass shape (0, 3, 3)
    when no material needs F; then only tr ∇v is formed);  x_p ← x_p + dt v_p.
    speed2 : (N,) receives |v_p|². Arithmetic follows the dtype of x.
    """
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    zero = T(0.0)
    h = T(dx)
    tdt = T(dt)
    inv_dx = c1 / h
    n = x.shape[0]
    has_F = F.shape[0] == n
    cscale = T(4.0) * inv_dx  # 4/dx² times the dx of the cell-unit offsets
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    for p in prange(n):
        bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _weights_t(
            (x[p, 0] - origin[0]) * inv_dx, c05, c075, c1, c15, c2)
        by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _weights_t(
            (x[p, 1] - origin[1]) * inv_dx, c05, c075, c1, c15, c2)
        bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _weights_t(
            (x[p, 2] - origin[2]) * inv_dx, c05, c075, c1, c15, c2)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        ox = (ox0, ox1, ox2)
        oy = (oy0, oy1, oy2)
        oz = (oz0, oz1, oz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        v0 = zero
        v1 = zero
        v2 = zero
        b00 = b01 = b02 = b10 = b11 = b12 = b20 = b21 = b22 = zero
        l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = zero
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
                    n0 = gx[a] * wy[b] * wz[cc]
                    n1 = wx[a] * gy[b] * wz[cc]
                    n2 = wab * gz[cc]
                    l00 += u0 * n0
                    l11 += u1 * n1
                    l22 += u2 * n2
                    if has_F:
                        l01 += u0 * n1
                        l02 += u0 * n2
                        l10 += u1 * n0
                        l12 += u1 * n2
                        l20 += u2 * n0
                        l21 += u2 * n1
        v[p, 0] = v0
        v[p, 1] = v1
        v[p, 2] = v2
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 0, 2] = cscale * b02
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        C[p, 1, 2] = cscale * b12
        C[p, 2, 0] = cscale * b20
        C[p, 2, 1] = cscale * b21
        C[p, 2, 2] = cscale * b22
        J[p] *= c1 + tdt * (l00 + l11 + l22)
        if has_F:
            f = F[p].copy()
            for r in range(3):
                lr0 = l00 if r == 0 else (l10 if r == 1 else l20)
                lr1 = l01 if r == 0 else (l11 if r == 1 else l21)
                lr2 = l02 if r == 0 else (l12 if r == 1 else l22)
                for s in range(3):
                    F[p, r, s] = f[r, s] + tdt * (lr0 * f[0, s] + lr1 * f[1, s] + lr2 * f[2, s])
        x[p, 0] += tdt * v0
        x[p, 1] += tdt * v1
        x[p, 2] += tdt * v2
        speed2[p] = v0 * v0 + v1 * v1 + v2 * v2


@njit(parallel=True, cache=True)
def g2p_liquid_3d(G, x, v, C, J, origin, dx, dt, speed2):
    """:func:`g2p_3d` for particles without F (liquids): forms only tr ∇v for the J update.

    Same arguments and results as :func:`g2p_3d` less F
    the innermost stencil loop is written out,
    which measured 25 ms against 35 ms for :func:`g2p_3d` on 197k float32 particles, 2 threads
    (/tmp A/B of 13 Dec 2026
    tools/bench_transfers.py has the step-level figures).
    """
    T = x.dtype.type
    c05 = T(0.5)
    c075 = T(0.75)
    c1 = T(1.0)
    c15 = T(1.5)
    c2 = T(2.0)
    zero = T(0.0)
    h = T(dx)
    tdt = T(dt)
    inv_dx = c1 / h
    n = x.shape[0]
    cscale = T(4.0) * inv_dx
    sy = G.shape[2] * 4
    sx = G.shape[1] * sy
    Gf = G.reshape(-1)
    for p in prange(n):
        bx, ox0, ox1, ox2, wx0, wx1, wx2, gx0, gx1, gx2 = _weights_t(
            (x[p, 0] - origin[0]) * inv_dx, c05, c075, c1, c15, c2)
        by, oy0, oy1, oy2, wy0, wy1, wy2, gy0, gy1, gy2 = _weights_t(
            (x[p, 1] - origin[1]) * inv_dx, c05, c075, c1, c15, c2)
        bz, oz0, oz1, oz2, wz0, wz1, wz2, gz0, gz1, gz2 = _weights_t(
            (x[p, 2] - origin[2]) * inv_dx, c05, c075, c1, c15, c2)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        ox = (ox0, ox1, ox2)
        oy = (oy0, oy1, oy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz0 *= inv_dx
        gz1 *= inv_dx
        gz2 *= inv_dx
        v0 = zero
        v1 = zero
        v2 = zero
        div = zero
        b00 = b01 = b02 = b10 = b11 = b12 = b20 = b21 = b22 = zero
        base = bx * sx + by * sy + bz * 4
        for a in range(3):
            d0 = ox[a]
            for b in range(3):
                d1 = oy[b]
                wab = wx[a] * wy[b]
                gab = gx[a] * wy[b]
                hab = wx[a] * gy[b]
                q = base + a * sx + b * sy
                # cc = 0, 1, 2 written out (no tuple indexed by a loop variable in the innermost body)
                u0 = Gf[q + 1]
                u1 = Gf[q + 2]
                u2 = Gf[q + 3]
                w = wab * wz0
                wu0 = w * u0
                wu1 = w * u1
                wu2 = w * u2
                v0 += wu0
                v1 += wu1
                v2 += wu2
                b00 += wu0 * d0
                b01 += wu0 * d1
                b02 += wu0 * oz0
                b10 += wu1 * d0
                b11 += wu1 * d1
                b12 += wu1 * oz0
                b20 += wu2 * d0
                b21 += wu2 * d1
                b22 += wu2 * oz0
                div += u0 * (gab * wz0) + u1 * (hab * wz0) + u2 * (wab * gz0)
                u0 = Gf[q + 5]
                u1 = Gf[q + 6]
                u2 = Gf[q + 7]
                w = wab * wz1
                wu0 = w * u0
                wu1 = w * u1
                wu2 = w * u2
                v0 += wu0
                v1 += wu1
                v2 += wu2
                b00 += wu0 * d0
                b01 += wu0 * d1
                b02 += wu0 * oz1
                b10 += wu1 * d0
                b11 += wu1 * d1
                b12 += wu1 * oz1
                b20 += wu2 * d0
                b21 += wu2 * d1
                b22 += wu2 * oz1
                div += u0 * (gab * wz1) + u1 * (hab * wz1) + u2 * (wab * gz1)
                u0 = Gf[q + 9]
                u1 = Gf[q + 10]
                u2 = Gf[q + 11]
                w = wab * wz2
                wu0 = w * u0
                wu1 = w * u1
                wu2 = w * u2
                v0 += wu0
                v1 += wu1
                v2 += wu2
                b00 += wu0 * d0
                b01 += wu0 * d1
                b02 += wu0 * oz2
                b10 += wu1 * d0
                b11 += wu1 * d1
                b12 += wu1 * oz2
                b20 += wu2 * d0
                b21 += wu2 * d1
                b22 += wu2 * oz2
                div += u0 * (gab * wz2) + u1 * (hab * wz2) + u2 * (wab * gz2)
        v[p, 0] = v0
        v[p, 1] = v1
        v[p, 2] = v2
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 0, 2] = cscale * b02
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        C[p, 1, 2] = cscale * b12
        C[p, 2, 0] = cscale * b20
        C[p, 2, 1] = cscale * b21
        C[p, 2, 2] = cscale * b22
        J[p] *= c1 + tdt * div
        x[p, 0] += tdt * v0
        x[p, 1] += tdt * v1
        x[p, 2] += tdt * v2
        speed2[p] = v0 * v0 + v1 * v1 + v2 * v2


@njit(parallel=True, cache=True)
def g2p_2d(G, x, v, C, J, F, origin, dx, dt, speed2):
    """2D APIC G2P and particle update; as :func:`g2p_3d` with G of shape (nx, ny, 3)."""
    inv_dx = 1.0 / dx
    n = x.shape[0]
    has_F = F.shape[0] == n
    cscale = 4.0 * inv_dx
    for p in prange(n):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((x[p, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((x[p, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        v0 = 0.0
        v1 = 0.0
        b00 = b01 = b10 = b11 = 0.0
        l00 = l01 = l10 = l11 = 0.0
        for a in range(3):
            d0 = a - fx
            for b in range(3):
                d1 = b - fy
                w = wx[a] * wy[b]
                n0 = gx[a] * wy[b]
                n1 = wx[a] * gy[b]
                g = G[bx + a, by + b]
                u0 = g[1]
                u1 = g[2]
                v0 += w * u0
                v1 += w * u1
                b00 += w * u0 * d0
                b01 += w * u0 * d1
                b10 += w * u1 * d0
                b11 += w * u1 * d1
                l00 += u0 * n0
                l01 += u0 * n1
                l10 += u1 * n0
                l11 += u1 * n1
        v[p, 0] = v0
        v[p, 1] = v1
        C[p, 0, 0] = cscale * b00
        C[p, 0, 1] = cscale * b01
        C[p, 1, 0] = cscale * b10
        C[p, 1, 1] = cscale * b11
        J[p] *= 1.0 + dt * (l00 + l11)
        if has_F:
            f00 = F[p, 0, 0]
            f01 = F[p, 0, 1]
            f10 = F[p, 1, 0]
            f11 = F[p, 1, 1]
            F[p, 0, 0] = f00 + dt * (l00 * f00 + l01 * f10)
            F[p, 0, 1] = f01 + dt * (l00 * f01 + l01 * f11)
            F[p, 1, 0] = f10 + dt * (l10 * f00 + l11 * f10)
            F[p, 1, 1] = f11 + dt * (l10 * f01 + l11 * f11)
        x[p, 0] += dt * v0
        x[p, 1] += dt * v1
        speed2[p] = v0 * v0 + v1 * v1
