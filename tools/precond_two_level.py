#!/usr/bin/env python3
"""Prototype (not used by the solver): a two-level preconditioner for the implicit liquid solve,
block-Jacobi smoothing plus a Galerkin coarse-grid correction — measured against the solver's
block-Jacobi CG on the stiff dam break of ``tools/bench_implicit.py``.

Usage: ``.venv/bin/python tools/precond_two_level.py [--res 177 354 708]`` prints, per size and
residual reduction (10×, 100×, 1000× from a cold start after two steps of the collapse), CG
iterations and wall time of both, and the setup cost. Findings (13 Dec 2026, see
``docs/benchmarks-implicit.md`` §4): 35 → 1 iterations at 10×, 83 → 4 at 100× (40k particles), but
the setup (coarse assembly ≈ 14 fine products, sparse LU, λ estimate) eats the gain at the 5–10×
reduction the solver's default benchmark tolerance asks for, and beyond ~1000× the iterations
plateau (41 at 10k particles: the point smoother leaves high-frequency modes near the free surface
that the coarse grid cannot see). Not adopted.

Why. With block-Jacobi alone, CG needs ~c dt/dx iterations (25–40 at the advection step of a stiff
liquid, c the sound speed): the smooth pressure (gradient) modes are stiff, and a point smoother moves
information one cell per iteration. A coarse grid of spacing f dx carries those modes in a few
iterations (measured on the stiff dam break, cold start, 40k particles: 39 → 1 iterations for a 10×
residual reduction, 81 → 2–3 for 100×; ``docs/benchmarks-implicit.md``).

Preconditioner (symmetric multiplicative two-level, one smoothing step each side):

    x₁ = ω D⁻¹ r,   x₂ = x₁ + P H_c⁻¹ Pᵀ (r − H x₁),   z = x₂ + ω D⁻¹ (r − H x₂),

with D⁻¹ the projected block-Jacobi inverse, ω = 1 / (1.2 λ̂), λ̂ ≈ λ_max(D⁻¹ H) (power iteration),
P (n_act d, n_c d) the multilinear prolongation from the coarse nodes (spacing f dx) to the fine
active nodes, and the Galerkin coarse operator H_c = Pᵀ H P of the *projected* fine Hessian
H = m I + P_b (Σ_p c_p g_p g_pᵀ) P_b (P_b the wall/collider projectors; on constrained nodes the mass
part of P_b H P_b + (I − P_b) m is m I again). It is SPD, so the preconditioner is SPD and plain CG
applies. H_c is assembled directly from the particles (:func:`coarse_operator`): per particle the
coarse divergence row r_p = Pᵀ P_b g_p (≤ 3^d coarse nodes) and c_p r_p r_pᵀ, stored as d×d blocks
per (coarse node, neighbour offset in [−2, 2]^d); the coarse system is factorised once per step
(SciPy sparse LU) — it is f^d times smaller than the fine one.

Inviscid liquids only (``Problem.liquid_only``: the liquid Hessian is c_p g_p g_pᵀ per particle);
other problems keep block-Jacobi.
"""
from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit

from solver.terms import energy_elastic as _el


@njit(cache=True)
def prolongation(act, shape, f):
    """Multilinear weights of the coarse nodes (spacing f cells) at each active fine node.

    act (n,) int64 flat fine node indices over ``shape`` (d,) int64. Returns (cflat (n, 2^d) int64
    flat indices on the coarse grid of shape (shape − 1) // f + 2, cw (n, 2^d) weights summing to 1,
    cshape (d,) int64).
    """
    d = shape.shape[0]
    n = act.shape[0]
    K = 1 << d
    cshape = np.empty(d, np.int64)
    for a in range(d):
        cshape[a] = (shape[a] - 1) // f + 2
    cflat = np.empty((n, K), np.int64)
    cw = np.empty((n, K))
    coord = np.empty(d, np.int64)
    for q in range(n):
        t = act[q]
        for a in range(d - 1, -1, -1):
            coord[a] = t % shape[a]
            t //= shape[a]
        for corner in range(K):
            w = 1.0
            flat = 0
            for a in range(d):
                base = coord[a] // f
                fr = (coord[a] - base * f) / f
                bit = (corner >> (d - 1 - a)) & 1
                w *= fr if bit == 1 else 1.0 - fr
                flat = flat * cshape[a] + base + bit
            cflat[q, corner] = flat
            cw[q, corner] = w
    return cflat, cw, cshape


@njit(cache=True)
def _offset_slot(ca, cb, d):
    """Slot of the neighbour offset cb − ca ∈ [−2, 2]^d (−1 if outside)."""
    s = 0
    for a in range(d):
        o = cb[a] - ca[a]
        if o < -2 or o > 2:
            return -1
        s = s * 5 + (o + 2)
    return s


@njit(cache=True)
def coarse_operator(m, cidx, cw, ccoord, cpos, cP, idx, gw, c, nc):
    """Galerkin coarse operator H_c = Pᵀ H P as neighbour blocks (nc, 5^d, d, d).

    m (n,) fine node masses; cidx, cw (n, 2^d) compact coarse node and weight of each fine node;
    ccoord (nc, d) int64 coarse node coordinates; cpos (n,) int64 index of a fine node's projector
    in cP (nc_b, d, d) or −1; idx (N, 3^d), gw (N, 3^d, d) the fine stencil table; c (N,) the liquid
    Hessian coefficients. Block [J, s] couples coarse node J with the node at offset s (base 5).
    """
    n, K = cidx.shape
    d = gw.shape[2]
    S = idx.shape[1]
    nslot = 5 ** d
    B = np.zeros((nc, nslot, d, d))
    # mass part: Σ_i m_i w_iJ w_iK I
    for i in range(n):
        for u in range(K):
            wu = cw[i, u]
            if wu == 0.0:
                continue
            J = cidx[i, u]
            for v in range(K):
                wv = cw[i, v]
                if wv == 0.0:
                    continue
                s = _offset_slot(ccoord[J], ccoord[cidx[i, v]], d)
                mw = m[i] * wu * wv
                for a in range(d):
                    B[J, s, a, a] += mw
    # liquid part: Σ_p c_p r_p r_pᵀ, r_p = Pᵀ P_b g_p
    rows = np.empty(S * K, np.int64)
    rv = np.zeros((S * K, d))
    gt = np.empty(d)
    for p in range(idx.shape[0]):
        nr = 0
        for s in range(S):
            i = idx[p, s]
            if i < 0:
                continue
            q = cpos[i]
            for a in range(d):
                if q >= 0:
                    acc = 0.0
                    for b in range(d):
                        acc += cP[q, a, b] * gw[p, s, b]
                    gt[a] = acc
                else:
                    gt[a] = gw[p, s, a]
            for u in range(K):
                w = cw[i, u]
                if w == 0.0:
                    continue
                J = cidx[i, u]
                k = -1
                for t in range(nr):
                    if rows[t] == J:
                        k = t
                        break
                if k < 0:
                    k = nr
                    rows[k] = J
                    for a in range(d):
                        rv[k, a] = 0.0
                    nr += 1
                for a in range(d):
                    rv[k, a] += w * gt[a]
        cp = c[p]
        for t in range(nr):
            J = rows[t]
            for t2 in range(nr):
                s = _offset_slot(ccoord[J], ccoord[rows[t2]], d)
                for a in range(d):
                    ca = cp * rv[t, a]
                    for b in range(d):
                        B[J, s, a, b] += ca * rv[t2, b]
    return B


@njit(cache=True)
def blocks_to_coo(B, ccoord, cmap, cshape):
    """COO triplets (rows, cols, vals) of the neighbour blocks B (nc, 5^d, d, d); cmap maps a flat
    coarse-grid index (C order over cshape) to the compact index or −1."""
    nc, nslot, d, _ = B.shape
    nnz = 0
    for J in range(nc):
        for s in range(nslot):
            for a in range(d):
                for b in range(d):
                    if B[J, s, a, b] != 0.0:
                        nnz += 1
    rows = np.empty(nnz, np.int64)
    cols = np.empty(nnz, np.int64)
    vals = np.empty(nnz)
    off = np.empty(d, np.int64)
    k = 0
    for J in range(nc):
        for s in range(nslot):
            t = s
            for a in range(d - 1, -1, -1):
                off[a] = t % 5 - 2
                t //= 5
            flat = 0
            inside = True
            for a in range(d):
                ca = ccoord[J, a] + off[a]
                if ca < 0 or ca >= cshape[a]:
                    inside = False
                flat = flat * cshape[a] + ca
            if not inside:
                continue
            K = cmap[flat]
            if K < 0:
                continue
            for a in range(d):
                for b in range(d):
                    if B[J, s, a, b] != 0.0:
                        rows[k] = J * d + a
                        cols[k] = K * d + b
                        vals[k] = B[J, s, a, b]
                        k += 1
    return rows[:k], cols[:k], vals[:k]


@njit(cache=True)
def restrict(r, cidx, cw, nc):
    """Pᵀ r: fine node field (n, d) to the coarse nodes (nc, d)."""
    n, d = r.shape
    out = np.zeros((nc, d))
    for i in range(n):
        for u in range(cidx.shape[1]):
            w = cw[i, u]
            if w != 0.0:
                J = cidx[i, u]
                for a in range(d):
                    out[J, a] += w * r[i, a]
    return out


@njit(cache=True)
def prolong_add(xc, cidx, cw, x):
    """x += P xc (coarse (nc, d) to fine (n, d), in place)."""
    n, d = x.shape
    for i in range(n):
        for u in range(cidx.shape[1]):
            w = cw[i, u]
            if w != 0.0:
                J = cidx[i, u]
                for a in range(d):
                    x[i, a] += w * xc[J, a]


@njit(cache=True)
def apply_liquid(m, v, xp, origin, dx, idx32, c, order, starts, blocks, color_ptr, cnode, cP, out):
    """out = H̃ v = m v + P_b (Σ_p c_p g_p g_pᵀ) P_b v: the SPD extension of the projected liquid
    Hessian to all directions (equal to P_b H v on feasible v, the operator CG sees; on the constrained
    directions the mass alone, as ``Problem.preconditioner`` assumes). v, out : (n_act, d)."""
    n, d = v.shape
    w = v.copy()
    tmp = np.empty(d)
    for q in range(cnode.shape[0]):
        i = cnode[q]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += cP[q, a, b] * v[i, b]
            tmp[a] = acc
        for a in range(d):
            w[i, a] = tmp[a]
    for i in range(n):
        for a in range(d):
            out[i, a] = 0.0
    _el.liquid_hvp(w, xp, origin, dx, idx32, c, order, starts, blocks, color_ptr, out)
    for q in range(cnode.shape[0]):
        i = cnode[q]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += cP[q, a, b] * out[i, b]
            tmp[a] = acc
        for a in range(d):
            out[i, a] = tmp[a]
    for i in range(n):
        for a in range(d):
            out[i, a] += m[i] * v[i, a]


class TwoLevel:
    """The two-level preconditioner of one Problem (module docstring). ``factor`` f: coarse spacing
    in cells (4: the coarse system is 16× (2D) / 64× (3D) smaller than the fine one)."""

    def __init__(self, prob, Minv, factor: int = 4, lam: float | None = None):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        self.prob, self.Minv = prob, Minv
        d = prob.d
        shape = np.asarray(prob.model.grid.shape, np.int64)
        cflat, cw, cshape = prolongation(prob.act, shape, int(factor))
        used = np.unique(cflat[cw > 0.0])
        cmap = np.full(int(np.prod(cshape)), -1, np.int64)
        cmap[used] = np.arange(used.size)
        cidx = np.where(cw > 0.0, cmap[cflat], 0)
        self.cidx, self.cw, self.nc = cidx, cw, int(used.size)
        ccoord = np.ascontiguousarray(np.array(np.unravel_index(used, tuple(cshape))).T.astype(np.int64))
        cpos = np.full(prob.m.size, -1, np.int64)
        cpos[prob.cnode] = np.arange(prob.cnode.size)
        B = coarse_operator(prob.m, cidx, cw, ccoord, cpos, prob.cP, prob.idx, prob.gw, prob.c, self.nc)
        rows, cols, vals = blocks_to_coo(B, ccoord, cmap, cshape)
        Hc = sp.csc_matrix((vals, (rows, cols)), shape=(self.nc * d, self.nc * d))
        self.Hc = Hc
        self.lu = spla.splu(Hc)
        self.lam = self.estimate_lambda() if lam is None else lam
        self.omega = 1.0 / (1.2 * self.lam)

    def H(self, v, out):
        pr, p = self.prob, self.prob.p
        apply_liquid(pr.m, v, p.x, pr.ws.origin, float(pr.model.grid.dx), pr.idx32, pr.c, *pr.sort, pr.cnode,
                     pr.cP, out)
        return out

    def jacobi(self, r):
        z = np.empty_like(r)
        from solver.grid.implicit_grid import apply_blocks
        apply_blocks(self.Minv, r, z)
        return z

    def estimate_lambda(self, its: int = 6) -> float:
        """λ_max(D⁻¹ H) by power iteration from a fixed vector (deterministic)."""
        n, d = self.prob.m.size, self.prob.d
        v = np.cos(np.arange(n * d, dtype=np.float64) * 0.7).reshape(n, d) + 1.5
        v = self.jacobi(self.prob.project(v))
        lam = 1.0
        Hv = np.empty_like(v)
        for _ in range(its):
            nv = math.sqrt(float((v * v).sum()))
            if nv == 0.0:
                return 1.0
            v /= nv
            w = self.jacobi(self.H(v, Hv))
            lam = float((v * w).sum())
            v = w
        return max(lam, 1e-12)

    def apply(self, r):
        """z = M⁻¹ r (n_act, d) (module docstring)."""
        d = self.prob.d
        x = self.omega * self.jacobi(r)
        Hx = self.H(x, np.empty_like(r))
        rc = restrict(r - Hx, self.cidx, self.cw, self.nc)
        xc = self.lu.solve(rc.reshape(-1)).reshape(self.nc, d)
        prolong_add(xc, self.cidx, self.cw, x)
        self.H(x, Hx)
        x += self.omega * self.jacobi(r - Hx)
        return self.prob.project(x)      # P_b M̃ P_b: symmetric, positive definite on the free space


def pcg_two_level(prob, g, Minv, tol, maxit, lam=None, factor=4):
    """(P H P) x = −g by CG with the two-level preconditioner; stopping test as
    :func:`solver.linalg.krylov.pcg` (mass-weighted RMS of D⁻¹ r ≤ tol [m/s]).
    Returns (x, iterations, error estimate, final residual r, the preconditioner)."""
    M = TwoLevel(prob, Minv, factor, lam)
    x = np.zeros_like(g)
    r = -g
    err = prob.velocity_norm(M.jacobi(r))
    it = 0
    if err <= tol or maxit <= 0:
        return x, 0, err, r, M
    z = M.apply(r)
    pdir = z.copy()
    rz = float((r * z).sum())
    Ap = np.empty_like(g)
    while it < maxit:
        M.H(pdir, Ap)
        pAp = float((pdir * Ap).sum())
        if not (pAp > 0.0 and math.isfinite(pAp)):
            break
        alpha = rz / pAp
        x += alpha * pdir
        r -= alpha * Ap
        it += 1
        err = prob.velocity_norm(M.jacobi(r))
        if err <= tol:
            break
        z = M.apply(r)
        rz_new = float((r * z).sum())
        pdir = z + (rz_new / rz) * pdir
        rz = rz_new
    return x, it, err, r, M


def main(argv=None) -> int:
    import argparse
    import dataclasses
    import time

    import numba

    from solver.integrators import implicit
    from validation import dam_break as B

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("--res", type=int, nargs="+", default=[177, 354, 708])
    args = ap.parse_args(argv)
    numba.set_num_threads(1)
    print("| particles | reduction | block-Jacobi CG its | ms | two-level CG its | ms (incl. setup) |")
    print("|---|---|---|---|---|---|")
    for res in args.res:
        grid, p, _ = B.column(res)
        model = dataclasses.replace(B.model_for(grid, newton_tol=1e-2, newton_rtol=0.2), warm_start=False)
        dt = model.cfl * grid.dx / 2.5
        ws = implicit.ImplicitWorkspace(model, p.n)
        for k in range(2):
            implicit.step(model, p, dt, k * dt, ws)
        prob = implicit.Problem(model, p, dt, 2 * dt, ws)
        v = prob.feasible(prob.vstar.copy())
        g = prob.project(prob.gradient(v, hessian=True))
        Minv = prob.preconditioner()
        e0 = prob.velocity_error(g, Minv)
        lam = TwoLevel(prob, Minv).lam      # compiled, and λ̂ outside the timings (it could be cached)
        for red in (10.0, 100.0, 1000.0):
            t = time.perf_counter()
            _, it, _ = prob.pcg(g, Minv, e0 / red, 5000)
            tj = time.perf_counter() - t
            t = time.perf_counter()
            _, it2, _, _, _ = pcg_two_level(prob, g, Minv, e0 / red, 5000, lam=lam)
            t2 = time.perf_counter() - t
            print(f"| {p.n} | {red:g}x | {it} | {1e3 * tj:.1f} | {it2} | {1e3 * t2:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
