"""The compiled conjugate-gradient solve of every implicit step, for any combination of energy terms.

:func:`pcg` solves (P H P) x = −P g with block-Jacobi preconditioning, compiled end to end (no Python
per iteration). H v = m v + the bulk terms' fused product (:func:`solver.terms.energy_elastic.hessp_fused`:
elasticity, viscosity and the pressure geometric coefficient ``geo``; or
:func:`solver.terms.energy_elastic.liquid_hvp` for a plain inviscid liquid) + the surface-point terms'
product, Σ_r ∇N(s_r) (∂²ψ_r/∂L²: Σ_j dv_j ∇N_j(s_r)ᵀ), through their stencils (gather
:func:`solver.grid.implicit_grid.gather_grad`, blocks :func:`solver.terms.energy_surface.surface_hvp`, scatter
:func:`solver.terms.energy_surface.surface_scatter`).

With surface-point terms the solves are long and ill-conditioned (hundreds of iterations at 100 × the
capillary limit), and sequential dot products drift from the exact recurrence; there the sums are
compensated (Neumaier) and the residual is recomputed from x every :data:`REPLACE_EVERY` iterations
(residual replacement), so the returned residual is the true one. Without them the arithmetic is the
plain sequential one (the bits of scenes without surface tension do not change).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from solver.terms.energy_elastic import hessp_fused, liquid_hvp
from solver.terms.energy_surface import surface_hvp, surface_scatter
from solver.grid.implicit_grid import gather_grad

REPLACE_EVERY = 50
"""Iterations between residual replacements r = −P g − P H P x when surface-point terms are present."""


def stack_surface_products(products: list, d: int) -> tuple:
    """One (idx, gw, n, H) table from the ``surface_product()`` tuples (idx, gw, n, dt, H) of the
    surface-point terms (concatenated in list order; empty arrays when there are none)."""
    ns, m = 3 ** d, (2 if d == 2 else 6)
    if not products:
        return (np.zeros((0, ns), np.int64), np.zeros((0, ns, d)), np.zeros((0, d)), np.zeros((0, m, m)))
    if len(products) == 1:
        idx, gw, n, _, H = products[0]
        return idx, gw, n, H
    return tuple(np.ascontiguousarray(np.concatenate([q[j] for q in products])) for j in (0, 1, 2, 4))


@njit(cache=True, inline="always")
def _acc(s, c, x, comp):
    """s + x, with the Neumaier compensation c updated when ``comp`` (returns (s, c))."""
    t = s + x
    if comp:
        if abs(s) >= abs(x):
            c += (s - t) + x
        else:
            c += (x - t) + s
    return t, c


@njit(cache=True)
def _dot(a, b, comp):
    """Σ_ia a[i, a] b[i, a] in row order (compensated when ``comp``)."""
    s = 0.0
    c = 0.0
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            s, c = _acc(s, c, a[i, k] * b[i, k], comp)
    return s + c


@njit(cache=True)
def _mnorm2(z, m, comp):
    """Σ_i m_i |z_i|² (compensated across rows when ``comp``)."""
    s = 0.0
    c = 0.0
    for i in range(z.shape[0]):
        q = 0.0
        for k in range(z.shape[1]):
            q += z[i, k] * z[i, k]
        s, c = _acc(s, c, m[i] * q, comp)
    return s + c


@njit(cache=True)
def _precondition(Minv, r, z):
    n, d = r.shape
    for i in range(n):
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += Minv[i, a, b] * r[i, b]
            z[i, a] = acc


@njit(cache=True)
def _apply(p, m, cnode, cP, idx, gw, F, vol0, J, material, table, dt, U, V, Hs, pair, c, order, starts,
           blocks, color_ptr, liquid_only, xp, origin, dx, idx32, geo, geo_exact, s_idx, s_gw, s_n, s_H, Ls, dS, tmp, Ap):
    """Ap = P H P p (module docstring)."""
    n, d = p.shape
    for i in range(n):
        for a in range(d):
            Ap[i, a] = m[i] * p[i, a]
    if liquid_only and geo.shape[0] == 0:
        liquid_hvp(p, xp, origin, dx, idx32, c, order, starts, blocks, color_ptr, Ap)
    else:
        hessp_fused(p, idx, gw, F, vol0, J, material, table, dt, U, V, Hs, pair, c, order, starts,
                    blocks, color_ptr, geo, geo_exact, Ap)
    if s_idx.shape[0] > 0:
        gather_grad(p, s_idx, s_gw, Ls)
        dS[:] = 0.0
        surface_hvp(Ls, s_n, dt, s_H, dS)
        surface_scatter(dS, s_idx, s_gw, Ap)
    for q in range(cnode.shape[0]):
        i = cnode[q]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += cP[q, a, b] * Ap[i, b]
            tmp[a] = acc
        for a in range(d):
            Ap[i, a] = tmp[a]


@njit(cache=True)
def pcg(g, m, Minv, cnode, cP, tol, maxit, mass_total, idx, gw, F, vol0, J, material, table, dt,
        U, V, Hs, pair, c, order, starts, blocks, color_ptr, liquid_only, xp, origin, dx, idx32, geo,
        geo_exact, s_idx, s_gw, s_n, s_H):
    """Block-Jacobi preconditioned CG for (P H P) x = −P g, compiled end to end.

    g : (n_act, d) projected gradient [kg m/s]; m : (n_act,) node masses [kg]; Minv : (n_act, d, d) the
    projected block-Jacobi inverse; cnode (nc,) int64 / cP (nc, d, d) the constrained nodes and their
    projectors. Bulk product: the particle stencil idx/gw, deformation and material arrays, the solid
    Hessian cache U, V, Hs, pair, the liquid coefficient c (N,), the coloured block sort, ``geo`` (N,)
    [J s²] (shape (0,): no pressure geometric term) and ``geo_exact`` its form (:func:`hessp_fused`);
    ``liquid_only`` with the positions xp (N, d) [m], grid ``origin``/``dx`` and the int32 table
    ``idx32`` selects :func:`liquid_hvp`. Surface-point
    product: s_idx (R, 3^d), s_gw (R, 3^d, d), normals s_n (R, d), Hessian blocks s_H (R, m, m)
    (R = 0: none). Stops when the mass-weighted RMS of the preconditioned residual,
    sqrt(Σ m_i |z_i|² / Σ m) [m/s], is ≤ tol, after ``maxit`` iterations, or on a non-positive
    curvature. Returns (x, iterations, final preconditioned residual norm [m/s], final residual
    r = −P g − P H P x (n_act, d) [kg m/s]).
    """
    n, d = g.shape
    R = s_idx.shape[0]
    comp = R > 0
    Ls = np.empty((R, d, d))
    dS = np.empty((R, d, d))
    tmp = np.empty(d)
    x = np.zeros((n, d))
    r = -g
    z = np.zeros((n, d))
    _precondition(Minv, r, z)
    p = z.copy()
    rz = _dot(r, z, comp)
    Ap = np.zeros((n, d))
    it = 0
    znorm = 0.0
    while True:
        znorm = np.sqrt(_mnorm2(z, m, comp) / mass_total)
        if znorm <= tol or it >= maxit:
            break
        _apply(p, m, cnode, cP, idx, gw, F, vol0, J, material, table, dt, U, V, Hs, pair, c, order, starts,
               blocks, color_ptr, liquid_only, xp, origin, dx, idx32, geo, geo_exact, s_idx, s_gw, s_n, s_H, Ls, dS, tmp, Ap)
        pAp = _dot(p, Ap, comp)
        if not (pAp > 0.0 and np.isfinite(pAp)):
            break
        alpha = rz / pAp
        for i in range(n):
            for a in range(d):
                x[i, a] += alpha * p[i, a]
                r[i, a] -= alpha * Ap[i, a]
        it += 1
        if comp and it % REPLACE_EVERY == 0:
            # residual replacement: the recurrence's r drifts from −P g − P H P x on long solves
            _apply(x, m, cnode, cP, idx, gw, F, vol0, J, material, table, dt, U, V, Hs, pair, c, order, starts,
                   blocks, color_ptr, liquid_only, xp, origin, dx, idx32, geo, geo_exact, s_idx, s_gw, s_n, s_H, Ls,
                   dS, tmp, Ap)
            for i in range(n):
                for a in range(d):
                    r[i, a] = -g[i, a] - Ap[i, a]
        _precondition(Minv, r, z)
        rz_new = _dot(r, z, comp)
        beta = rz_new / rz
        for i in range(n):
            for a in range(d):
                p[i, a] = z[i, a] + beta * p[i, a]
        rz = rz_new
    return x, it, znorm, r
