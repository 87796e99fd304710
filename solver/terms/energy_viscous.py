"""Implicit Newtonian viscosity term of the incremental potential.

Per particle (docs/architecture.md §2): e_p = dt η V_p |sym L_p|², with L_p = ∇v̂_p (N, d, d) [1/s], V_p = V_p⁰ J_p
the current volume [m³] and η the dynamic viscosity [Pa s] (material table column 4). Its gradient is
S_p = ∂e/∂L = 2 dt η V_p sym L_p, i.e. the viscous stress τ = η (∇v̂ + ∇v̂ᵀ) of the explicit path
(:func:`solver.terms.materials.liquid_stress`) applied at the end-of-step velocity, and e_p is quadratic and
convex, Hessian δS = 2 dt η V sym δL. Symmetric in L, so it exerts no torque (angular momentum).

Arrays: psi (N,) [J] overwritten; S, dS (N, d, d) accumulated into; diag (n_act, d, d) accumulated.
"""
import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def viscous_eval(L, J, vol0, material, table, dt, want, psi, S):
    """psi[p] = dt η V |sym L_p|²; with want ≥ 1 also S_p += 2 dt η V sym L_p."""
    n = L.shape[0]
    d = L.shape[1]
    for p in prange(n):
        k = dt * table[material[p], 4] * vol0[p] * J[p]
        if k == 0.0:
            psi[p] = 0.0
            continue
        e = 0.0
        for a in range(d):
            for b in range(d):
                sab = 0.5 * (L[p, a, b] + L[p, b, a])
                e += sab * sab
                if want >= 1:
                    S[p, a, b] += 2.0 * k * sab
        psi[p] = k * e


@njit(parallel=True, cache=True)
def viscous_hvp(dL, J, vol0, material, table, dt, dS):
    """dS_p += 2 dt η V sym dL_p."""
    n = dL.shape[0]
    d = dL.shape[1]
    for p in prange(n):
        k = dt * table[material[p], 4] * vol0[p] * J[p]
        if k == 0.0:
            continue
        for a in range(d):
            for b in range(d):
                dS[p, a, b] += k * (dL[p, a, b] + dL[p, b, a])


@njit(parallel=True, cache=True)
def viscous_diag(idx, gw, J, vol0, material, table, dt, order, starts, blocks, color_ptr, diag):
    """Node-diagonal blocks Σ_p dt η V (|∇w|² I + ∇w ∇wᵀ), race-free coloured scatter."""
    ns = idx.shape[1]
    d = diag.shape[1]
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            kb = blocks[bb]
            for j in range(starts[kb], starts[kb + 1]):
                p = order[j]
                k = dt * table[material[p], 4] * vol0[p] * J[p]
                if k == 0.0:
                    continue
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    g2 = 0.0
                    for a in range(d):
                        g2 += gw[p, s, a] * gw[p, s, a]
                    for a in range(d):
                        diag[i, a, a] += k * g2
                        for b in range(d):
                            diag[i, a, b] += k * gw[p, s, a] * gw[p, s, b]
