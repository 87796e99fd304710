"""Grid operators of the implicit solve over the compact list of active nodes.

The unknowns of backward Euler are the new velocities v̂_i of the *active* grid nodes (m_i > 0), stored
compactly as an (n_active, d) array; memory therefore follows the liquid, not the box. Once per step
:func:`stencil_2d` / :func:`stencil_3d` record for every particle p the compact index of each of its
S = 3^d stencil nodes and the weight gradient ∇w_ip [1/m] (both at the start-of-step positions). With
that table every operator below is dimension-generic:

* :func:`gather_grad`   — ∇v̂_p = Σ_i v̂_i ∇w_ipᵀ  (N, d, d), a parallel gather over particles;
* :func:`scatter_stress` — f_i = Σ_p S_p ∇w_ip  (n_active, d), the race-free coloured block scatter of
  :func:`solver.grid.transfer.sort_particles` (blocks of one colour touch disjoint nodes), so the result is
  bit-identical on any thread count.

An energy Σ_p e_p(∇v̂_p) then has gradient ∂E/∂v̂_i = Σ_p (∂e_p/∂∇v̂_p) ∇w_ip = scatter(S = ∂e/∂L), and
its Hessian-vector product is scatter(δS) with δS = ∂²e/∂L² : gather(δv̂). The stencil uses the
quadratic B-spline of :mod:`solver.grid.transfer` (helper copied here: Numba's cache does not see changes
in other modules).
"""
import numpy as np
from numba import njit, prange

from solver.grid.transfer import _weights  # the one quadratic B-spline (Numba's cache is keyed by the solver's sources)


@njit(parallel=True, cache=True)
def stencil_3d(x, origin, dx, shape, node_idx, idx, gw, w):
    """Per-particle stencil table in 3D.

    x : (N, 3) [m]; origin : (3,) [m]; shape : (3,) int64 node counts; node_idx : (nx*ny*nz,) int64
    compact index of each grid node or −1 (inactive). Fills idx : (N, 27) int64 (−1 where the node is
    inactive, which happens only where the weight and its gradient vanish), gw : (N, 27, 3) ∇w_ip
    [1/m] and w : (N, 27) w_ip; stencil slot s = 9 a + 3 b + c for offsets (a, b, c).
    """
    inv_dx = 1.0 / dx
    ny = shape[1]
    nz = shape[2]
    for p in prange(x.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((x[p, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((x[p, 1] - origin[1]) * inv_dx)
        bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((x[p, 2] - origin[2]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        s = 0
        for a in range(3):
            for b in range(3):
                for c in range(3):
                    flat = ((bx + a) * ny + (by + b)) * nz + (bz + c)
                    idx[p, s] = node_idx[flat]
                    gw[p, s, 0] = gx[a] * wy[b] * wz[c]
                    gw[p, s, 1] = wx[a] * gy[b] * wz[c]
                    gw[p, s, 2] = wx[a] * wy[b] * gz[c]
                    w[p, s] = wx[a] * wy[b] * wz[c]
                    s += 1


@njit(parallel=True, cache=True)
def stencil_2d(x, origin, dx, shape, node_idx, idx, gw, w):
    """2D version of :func:`stencil_3d`: idx (N, 9), gw (N, 9, 2), w (N, 9), slot s = 3 a + b."""
    inv_dx = 1.0 / dx
    ny = shape[1]
    for p in prange(x.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((x[p, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((x[p, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        s = 0
        for a in range(3):
            for b in range(3):
                flat = (bx + a) * ny + (by + b)
                idx[p, s] = node_idx[flat]
                gw[p, s, 0] = gx[a] * wy[b]
                gw[p, s, 1] = wx[a] * gy[b]
                w[p, s] = wx[a] * wy[b]
                s += 1


@njit(parallel=True, cache=True)
def gather_grad(v, idx, gw, L):
    """L_p = Σ_s v[idx[p, s]] ⊗ gw[p, s]  ((N, d, d) [1/s]) from compact node velocities v (n_act, d)."""
    n, S = idx.shape
    d = v.shape[1]
    for p in prange(n):
        if d == 3:     # the sums written out (same order, same bits)
            l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0
            for s in range(S):
                i = idx[p, s]
                if i < 0:
                    continue
                g0 = gw[p, s, 0]
                g1 = gw[p, s, 1]
                g2 = gw[p, s, 2]
                v0 = v[i, 0]
                v1 = v[i, 1]
                v2 = v[i, 2]
                l00 += v0 * g0
                l01 += v0 * g1
                l02 += v0 * g2
                l10 += v1 * g0
                l11 += v1 * g1
                l12 += v1 * g2
                l20 += v2 * g0
                l21 += v2 * g1
                l22 += v2 * g2
            L[p, 0, 0] = l00
            L[p, 0, 1] = l01
            L[p, 0, 2] = l02
            L[p, 1, 0] = l10
            L[p, 1, 1] = l11
            L[p, 1, 2] = l12
            L[p, 2, 0] = l20
            L[p, 2, 1] = l21
            L[p, 2, 2] = l22
            continue
        for a in range(d):
            for b in range(d):
                L[p, a, b] = 0.0
        for s in range(S):
            i = idx[p, s]
            if i < 0:
                continue
            for a in range(d):
                va = v[i, a]
                for b in range(d):
                    L[p, a, b] += va * gw[p, s, b]


@njit(parallel=True, cache=True)
def scatter_stress(S, idx, gw, order, starts, blocks, color_ptr, out):
    """out[i] += Σ_p S_p ∇w_ip over the compact nodes, race-free by coloured blocks.

    S : (N, d, d) [J]; idx, gw from the stencil table; order/starts/blocks/color_ptr from
    :func:`solver.grid.transfer.sort_particles` of the same positions; out : (n_act, d), accumulated into.
    """
    ns = idx.shape[1]
    d = out.shape[1]
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    for a in range(d):
                        acc = 0.0
                        for b in range(d):
                            acc += S[p, a, b] * gw[p, s, b]
                        out[i, a] += acc


@njit(parallel=True, cache=True)
def interp_nodes(v, idx, w, out):
    """out_p = Σ_s w[p, s] v[idx[p, s]]: node field (n_act, d) interpolated to the particles (N, d)."""
    n, S = idx.shape
    d = v.shape[1]
    for p in prange(n):
        for a in range(d):
            out[p, a] = 0.0
        for s in range(S):
            i = idx[p, s]
            if i < 0:
                continue
            for a in range(d):
                out[p, a] += w[p, s] * v[i, a]


@njit(parallel=True, cache=True)
def scatter_weighted(mass, f, idx, w, order, starts, blocks, color_ptr, out):
    """out[i] += Σ_p w_ip m_p f_p (P2G of a particle field f (N, d) as momentum), coloured blocks."""
    ns = idx.shape[1]
    d = out.shape[1]
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    ww = w[p, s] * mass[p]
                    for a in range(d):
                        out[i, a] += ww * f[p, a]


@njit(cache=True)
def apply_blocks(A, r, out):
    """out_i = A_i r_i for node blocks A (n, d, d) and a node field r (n, d) (e.g. the preconditioner)."""
    n, d = r.shape
    for i in range(n):
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += A[i, a, b] * r[i, b]
            out[i, a] = acc
