"""Elastic potential of the backward-Euler incremental potential: J-based liquid and fixed-corotated solid.

Per particle p, with the grid velocity gradient L_p = ∇v̂_p = Σ_i v̂_i ∇w_ipᵀ (N, d, d) [1/s] and the
step dt [s] (docs/architecture.md §2, "Backward Euler as a minimisation"; Hyde et al. 2020 §4):

* liquid (kind 0): Ĵ = J_p (1 + dt tr L_p) — the volume ratio linearised in v̂, exactly the update
  G2P applies afterwards — and e_p = V_p⁰ λ/2 (Ĵ − 1)². e_p is quadratic and convex in v̂, so its
  Hessian V⁰ λ J² dt² (tr δL) I is symmetric positive semi-definite without any fix.
* solid (kind 1): F̂ = (I + dt L_p) F_p and the fixed-corotated energy (Stomakhin et al. 2012)
  e_p = V⁰ [μ Σ_α (σ_α − 1)² + λ/2 (J − 1)²], σ the signed singular values of F̂ (F̂ = U Σ Vᵀ with
  U, V rotations), J = Π σ_α. First Piola stress P = U diag(∂ψ/∂σ) Vᵀ. The Hessian ∂²ψ/∂F² is applied
  in the rotated frame: the σ-block ∂²ψ/∂σ∂σ acts on the diagonal of Uᵀ δF V, and each pair (α, β)
  acts on (δF̃_αβ, δF̃_βα) with eigenvalues λ_s = (ψ_α − ψ_β)/(σ_α − σ_β) on the symmetric and
  λ_a = (ψ_α + ψ_β)/(σ_α + σ_β) on the antisymmetric part (Smith et al. 2019 closed forms, here
  λ_s = 2μ − λ (J − 1) Π_{γ≠α,β} σ_γ and λ_a = 2μ (1 − 2/(σ_α + σ_β)) + λ (J − 1) Π_{γ≠α,β} σ_γ).
  The per-particle definiteness fix (``project=1``) clamps the σ-block's eigenvalues and λ_s, λ_a at
  zero, which makes every particle's Hessian SPD; ``project=0`` gives the exact Hessian (tests).

The gradient with respect to v̂_i is S_p ∇w_ip with S_p = ∂e_p/∂L_p, i.e. V⁰ λ (Ĵ − 1) J dt I (liquid)
and dt V⁰ P(F̂) F_pᵀ (solid); the Hessian-vector product is δS_p ∇w_ip. Grid sums are done by
:mod:`solver.grid.implicit_grid`. Material table rows are [density, λ, μ, kind, η] (``Model.material_table``).

Arrays: psi (N,) [J]; S, dS (N, d, d) [J] *accumulated into*; Hessian cache U, V, Hs (N, d, d),
pair (N, 3, 2), c (N,) filled by :func:`elastic_eval` with ``want = 2`` (U, V, Hs, pair may have 0 rows
when the scene has no solid).
"""
import numpy as np
from numba import njit, prange

from solver.grid.transfer import _weights  # the one quadratic B-spline (Numba's cache is keyed by the solver's sources)
from solver.linalg.svd_small import jacobi_sym, svd_signed_into


@njit(cache=True)
def _others(s, i, j):
    """Π of the singular values other than s[i] and s[j] (j = −1: other than s[i] only)."""
    out = 1.0
    for k in range(s.shape[0]):
        if k != i and k != j:
            out *= s[k]
    return out


@njit(cache=True)
def _fcr_derivs(s, mu, lam, project, Hs, pair):
    """ψ, ∂ψ/∂σ (d,), and the Hessian pieces of the fixed-corotated energy in the singular frame.

    Fills Hs (d, d) = ∂²ψ/∂σ² and pair (3, 2) = (λ_s, λ_a) per pair (0,1), (0,2), (1,2) (2D: first
    only); with project = 1 both are clamped to their positive semi-definite part.
    """
    d = s.shape[0]
    J = 1.0
    for k in range(d):
        J *= s[k]
    psi = 0.5 * lam * (J - 1.0) ** 2
    ds = np.empty(d)
    for i in range(d):
        psi += mu * (s[i] - 1.0) ** 2
        ds[i] = 2.0 * mu * (s[i] - 1.0) + lam * (J - 1.0) * _others(s, i, -1)
    for i in range(d):
        for j in range(d):
            if i == j:
                oi = _others(s, i, -1)
                Hs[i, j] = 2.0 * mu + lam * oi * oi
            else:
                Hs[i, j] = lam * (_others(s, i, -1) * _others(s, j, -1) + (J - 1.0) * _others(s, i, j))
    if project == 1:
        W = Hs.copy()
        Q = np.empty((d, d))
        jacobi_sym(W, Q)                   # Hs = Q diag(W) Qᵀ (no LAPACK call per particle)
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for k in range(d):
                    acc += Q[i, k] * max(W[k, k], 0.0) * Q[j, k]
                Hs[i, j] = acc
    q = 0
    for i in range(d):
        for j in range(i + 1, d):
            rest = _others(s, i, j)
            ls = 2.0 * mu - lam * (J - 1.0) * rest
            den = s[i] + s[j]
            if den < 1e-8:
                den = 1e-8
            la = 2.0 * mu * (1.0 - 2.0 / den) + lam * (J - 1.0) * rest
            if project == 1:
                ls = max(ls, 0.0)
                la = max(la, 0.0)
            pair[q, 0] = ls
            pair[q, 1] = la
            q += 1
    return psi, ds


@njit(cache=True)
def _frame_dP(E, Hs, pair, dPt):
    """dPt (d, d) = ∂²ψ/∂σ-frame applied to E = Uᵀ δF V (d, d): the σ-block Hs on E's diagonal and the
    pair eigenvalues (λ_s, λ_a) on each (E_αβ, E_βα) (module docstring). dPt is written, not accumulated."""
    d = E.shape[0]
    for i in range(d):
        acc = 0.0
        for j in range(d):
            acc += Hs[i, j] * E[j, j]
        dPt[i, i] = acc
    q = 0
    for i in range(d):
        for j in range(i + 1, d):
            a = 0.5 * (E[i, j] + E[j, i])
            b = 0.5 * (E[i, j] - E[j, i])
            dPt[i, j] = pair[q, 0] * a + pair[q, 1] * b
            dPt[j, i] = pair[q, 0] * a - pair[q, 1] * b
            q += 1


@njit(cache=True)
def _solid_dP_into(dF, U, V, Hs, pair, E, dPt, out):
    """out (d, d) = δP = ∂²ψ/∂F² : δF = U [frame Hessian (Uᵀ δF V)] Vᵀ, with E, dPt (d, d) scratch.

    No allocation (the kernels call it per particle and per stencil node); out is written.
    """
    d = dF.shape[0]
    for a in range(d):                      # out ← δF V
        for j in range(d):
            acc = 0.0
            for b in range(d):
                acc += dF[a, b] * V[b, j]
            out[a, j] = acc
    for i in range(d):                      # E ← Uᵀ (δF V)
        for j in range(d):
            acc = 0.0
            for a in range(d):
                acc += U[a, i] * out[a, j]
            E[i, j] = acc
    _frame_dP(E, Hs, pair, dPt)
    for a in range(d):                      # E ← U dPt
        for n in range(d):
            acc = 0.0
            for m in range(d):
                acc += U[a, m] * dPt[m, n]
            E[a, n] = acc
    for a in range(d):                      # out ← (U dPt) Vᵀ
        for b in range(d):
            acc = 0.0
            for n in range(d):
                acc += E[a, n] * V[b, n]
            out[a, b] = acc


@njit(cache=True)
def _solid_dP(dF, U, V, Hs, pair):
    """δP = ∂²ψ/∂F² : δF from the cached singular frame (U, V), σ-block Hs and pair eigenvalues."""
    d = dF.shape[0]
    out = np.empty((d, d))
    _solid_dP_into(dF, U, V, Hs, pair, np.empty((d, d)), np.empty((d, d)), out)
    return out


@njit(parallel=True, cache=True)
def elastic_eval(L, J, F, vol0, material, table, dt, want, project, psi, S, U, V, Hs, pair, c):
    """Elastic energy per particle (want ≥ 0), its stress S = ∂e/∂L accumulated (want ≥ 1) and the
    Hessian cache (want ≥ 2). See the module docstring for the formulas and array shapes.

    F : (N, d, d) deformation gradients at the start of the step, or shape (0, d, d) when no particle
    is solid. Returns nothing; psi[p] = e_p [J].
    """
    n = L.shape[0]
    d = L.shape[1]
    for p in prange(n):
        mat = material[p]
        lam = table[mat, 1]
        v0 = vol0[p]
        if table[mat, 3] < 0.5:
            tr = 0.0
            for a in range(d):
                tr += L[p, a, a]
            Jp = J[p]
            Jh = Jp * (1.0 + dt * tr)
            psi[p] = 0.5 * v0 * lam * (Jh - 1.0) ** 2
            if want >= 1:
                sc = v0 * lam * (Jh - 1.0) * Jp * dt
                for a in range(d):
                    S[p, a, a] += sc
            if want >= 2:
                c[p] = v0 * lam * Jp * Jp * dt * dt
        else:
            mu = table[mat, 2]
            Fh = np.empty((d, d))
            for a in range(d):
                for b in range(d):
                    acc = F[p, a, b]
                    for k in range(d):
                        acc += dt * L[p, a, k] * F[p, k, b]
                    Fh[a, b] = acc
            Up = np.empty((d, d))
            s = np.empty(d)
            Vp = np.empty((d, d))
            svd_signed_into(Fh, Up, s, Vp, np.empty((d, d)))   # Jacobi, no LAPACK (svd_small docstring)
            Hp = np.empty((d, d))
            pp = np.empty((3, 2))
            e, ds = _fcr_derivs(s, mu, lam, project, Hp, pp)
            psi[p] = v0 * e
            if want >= 1:
                P = np.empty((d, d))
                for a in range(d):
                    for b in range(d):
                        acc = 0.0
                        for k in range(d):
                            acc += Up[a, k] * ds[k] * Vp[b, k]
                        P[a, b] = acc
                for a in range(d):
                    for b in range(d):
                        acc = 0.0
                        for k in range(d):
                            acc += P[a, k] * F[p, b, k]
                        S[p, a, b] += dt * v0 * acc
            if want >= 2:
                c[p] = 0.0
                for a in range(d):
                    for b in range(d):
                        U[p, a, b] = Up[a, b]
                        V[p, a, b] = Vp[a, b]
                        Hs[p, a, b] = Hp[a, b]
                for q in range(3):
                    pair[p, q, 0] = pp[q, 0]
                    pair[p, q, 1] = pp[q, 1]


@njit(parallel=True, cache=True)
def elastic_hvp(dL, F, vol0, material, table, dt, U, V, Hs, pair, c, dS):
    """dS_p += ∂²e_p/∂L² : dL_p (N, d, d), from the cache of :func:`elastic_eval` (want = 2)."""
    n = dL.shape[0]
    d = dL.shape[1]
    for p in prange(n):
        mat = material[p]
        if table[mat, 3] < 0.5:
            tr = 0.0
            for a in range(d):
                tr += dL[p, a, a]
            sc = c[p] * tr
            for a in range(d):
                dS[p, a, a] += sc
        else:
            dF = np.empty((d, d))
            for a in range(d):
                for b in range(d):
                    acc = 0.0
                    for k in range(d):
                        acc += dt * dL[p, a, k] * F[p, k, b]
                    dF[a, b] = acc
            dP = _solid_dP(dF, U[p], V[p], Hs[p], pair[p])
            sc = dt * vol0[p]
            for a in range(d):
                for b in range(d):
                    acc = 0.0
                    for k in range(d):
                        acc += dP[a, k] * F[p, b, k]
                    dS[p, a, b] += sc * acc


@njit(parallel=True, cache=True)
def elastic_diag(idx, gw, F, vol0, material, table, dt, U, V, Hs, pair, c, order, starts, blocks,
                 color_ptr, diag):
    """Node-diagonal d×d blocks of the elastic Hessian, diag (n_act, d, d) accumulated into.

    Block of node i: Σ_p ∂²e_p/∂v̂_i∂v̂_i = Σ_p [c_p ∇w ∇wᵀ] (liquid) or dt² V⁰ H_p(e_b qᵀ) q per column b
    with q = F_pᵀ ∇w_ip (solid). Race-free coloured scatter as :func:`solver.grid.implicit_grid.scatter_stress`.
    """
    ns = idx.shape[1]
    d = diag.shape[1]
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            k = blocks[bb]
            qv = np.empty(d)
            qt = np.empty(d)
            E = np.empty((d, d))
            dPt = np.empty((d, d))
            K = np.empty((d, d))
            UK = np.empty((d, d))
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                mat = material[p]
                solid = table[mat, 3] >= 0.5
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    if not solid:
                        cp = c[p]
                        for a in range(d):
                            for b in range(d):
                                diag[i, a, b] += cp * gw[p, s, a] * gw[p, s, b]
                    else:
                        # block = dt² V⁰ Σ_b (δP(e_b qᵀ) q) e_bᵀ, q = F_pᵀ ∇w; in the singular frame
                        # (q̃ = Vᵀ q, E_b = u_b q̃ᵀ with u_b row b of U) it is U K Uᵀ with
                        # K[:, j] = dPt(e_j q̃ᵀ) q̃: d frame products per node, no allocation
                        for a in range(d):
                            acc = 0.0
                            for k2 in range(d):
                                acc += F[p, k2, a] * gw[p, s, k2]
                            qv[a] = acc
                        for a in range(d):
                            acc = 0.0
                            for k2 in range(d):
                                acc += V[p, k2, a] * qv[k2]
                            qt[a] = acc
                        for j2 in range(d):
                            for a in range(d):
                                for b in range(d):
                                    E[a, b] = qt[b] if a == j2 else 0.0
                            _frame_dP(E, Hs[p], pair[p], dPt)
                            for m in range(d):
                                acc = 0.0
                                for n in range(d):
                                    acc += dPt[m, n] * qt[n]
                                K[m, j2] = acc
                        sc = dt * dt * vol0[p]
                        for a in range(d):
                            for m in range(d):
                                acc = 0.0
                                for j2 in range(d):
                                    acc += K[m, j2] * U[p, a, j2]
                                UK[a, m] = acc
                        for a in range(d):
                            for b in range(d):
                                acc = 0.0
                                for m in range(d):
                                    acc += U[p, a, m] * UK[b, m]
                                diag[i, a, b] += sc * acc


@njit(parallel=True, cache=True)
def hessp_fused(dv, idx, gw, F, vol0, J, material, table, dt, U, V, Hs, pair, c, order, starts, blocks,
                color_ptr, geo, geo_exact, out):
    """out[i] += Σ_p (∂²e_p/∂L²: δL_p) ∇w_ip with δL_p = Σ_i dv_i ∇w_ipᵀ, in one coloured pass.

    The Hessian-vector product of the elastic energy (liquid and solid, as :func:`elastic_hvp`) plus
    the Newtonian viscosity of :mod:`solver.terms.energy_viscous` (δS = dt η V⁰ J (δL + δLᵀ); the formula is
    repeated here so the fused kernel stays self-contained), plus, when ``geo`` (N,) [J s²] is given
    (shape (0,): none), a deviatoric term δS = geo_p dev sym δL (the PSD Hessian of the pressure's
    second-order volume term of :mod:`solver.integrators.implicit_surface`), without the (N, d, d) intermediate
    arrays. With ``geo_exact`` (liquid rows) the term is instead that volume term's exact Hessian at
    L̂ = 0, δS = geo_p (δLᵀ − tr δL I) with geo_p = V p dt² signed (:class:`solver.terms.PressureGeometric`
    with ``exact_hessian``: the PSD part drops its rotational and volumetric parts, and Newton then
    converges only linearly, at ~3 % per iteration on the report's drop). Gathering is race-free because ``dv`` is only read; the scatter writes nodes of blocks of
    one colour only. out : (n_act, d) accumulated into.
    """
    ns = idx.shape[1]
    d = out.shape[1]
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            kb = blocks[bb]
            dL = np.empty((d, d))
            dS = np.empty((d, d))
            dF = np.empty((d, d))    # solid scratch (no allocation per particle)
            dP = np.empty((d, d))
            E = np.empty((d, d))
            dPt = np.empty((d, d))
            for j in range(starts[kb], starts[kb + 1]):
                p = order[j]
                mat = material[p]
                gp = geo[p] if geo.shape[0] > 0 else 0.0
                if table[mat, 3] < 0.5 and table[mat, 4] == 0.0 and gp == 0.0:
                    # inviscid liquid: δS = c (div δv) I, so only the divergence is needed
                    div = 0.0
                    for s in range(ns):
                        i = idx[p, s]
                        if i >= 0:
                            for a in range(d):
                                div += dv[i, a] * gw[p, s, a]
                    cd = c[p] * div
                    for s in range(ns):
                        i = idx[p, s]
                        if i >= 0:
                            for a in range(d):
                                out[i, a] += cd * gw[p, s, a]
                    continue
                if table[mat, 3] < 0.5:
                    # viscous liquid (and/or the geo term): δS = c tr δL I + kv (δL + δLᵀ) + geo dev sym δL,
                    # or with geo_exact + geo (δLᵀ − tr δL I) (not symmetric in δL); the d = 2 / 3 sums
                    # written out (2.5× the generic loop below, measured in 3D)
                    kv = dt * table[mat, 4] * vol0[p] * J[p]
                    sk = 2.0 * kv + gp
                    hs = 0.5 * sk
                    if d == 3:
                        l00 = l01 = l02 = l10 = l11 = l12 = l20 = l21 = l22 = 0.0
                        for s in range(ns):
                            i = idx[p, s]
                            if i >= 0:
                                g0 = gw[p, s, 0]
                                g1 = gw[p, s, 1]
                                g2 = gw[p, s, 2]
                                v0 = dv[i, 0]
                                v1 = dv[i, 1]
                                v2 = dv[i, 2]
                                l00 += v0 * g0
                                l01 += v0 * g1
                                l02 += v0 * g2
                                l10 += v1 * g0
                                l11 += v1 * g1
                                l12 += v1 * g2
                                l20 += v2 * g0
                                l21 += v2 * g1
                                l22 += v2 * g2
                        tr = l00 + l11 + l22
                        if geo_exact:
                            dg = (c[p] - gp) * tr
                            s01 = kv * (l01 + l10) + gp * l10
                            s10 = kv * (l01 + l10) + gp * l01
                            s02 = kv * (l02 + l20) + gp * l20
                            s20 = kv * (l02 + l20) + gp * l02
                            s12 = kv * (l12 + l21) + gp * l21
                            s21 = kv * (l12 + l21) + gp * l12
                        else:
                            dg = c[p] * tr - gp * tr / 3.0
                            s01 = s10 = hs * (l01 + l10)
                            s02 = s20 = hs * (l02 + l20)
                            s12 = s21 = hs * (l12 + l21)
                        s00 = dg + sk * l00
                        s11 = dg + sk * l11
                        s22 = dg + sk * l22
                        for s in range(ns):
                            i = idx[p, s]
                            if i >= 0:
                                g0 = gw[p, s, 0]
                                g1 = gw[p, s, 1]
                                g2 = gw[p, s, 2]
                                out[i, 0] += s00 * g0 + s01 * g1 + s02 * g2
                                out[i, 1] += s10 * g0 + s11 * g1 + s12 * g2
                                out[i, 2] += s20 * g0 + s21 * g1 + s22 * g2
                    else:
                        l00 = l01 = l10 = l11 = 0.0
                        for s in range(ns):
                            i = idx[p, s]
                            if i >= 0:
                                g0 = gw[p, s, 0]
                                g1 = gw[p, s, 1]
                                v0 = dv[i, 0]
                                v1 = dv[i, 1]
                                l00 += v0 * g0
                                l01 += v0 * g1
                                l10 += v1 * g0
                                l11 += v1 * g1
                        tr = l00 + l11
                        if geo_exact:
                            dg = (c[p] - gp) * tr
                            s01 = kv * (l01 + l10) + gp * l10
                            s10 = kv * (l01 + l10) + gp * l01
                        else:
                            dg = c[p] * tr - gp * tr / 2.0
                            s01 = s10 = hs * (l01 + l10)
                        s00 = dg + sk * l00
                        s11 = dg + sk * l11
                        for s in range(ns):
                            i = idx[p, s]
                            if i >= 0:
                                g0 = gw[p, s, 0]
                                g1 = gw[p, s, 1]
                                out[i, 0] += s00 * g0 + s01 * g1
                                out[i, 1] += s10 * g0 + s11 * g1
                    continue
                for a in range(d):
                    for b in range(d):
                        dL[a, b] = 0.0
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    for a in range(d):
                        va = dv[i, a]
                        for b in range(d):
                            dL[a, b] += va * gw[p, s, b]
                # fixed-corotated solid (liquids took one of the paths above)
                for a in range(d):
                    for b in range(d):
                        acc = 0.0
                        for k in range(d):
                            acc += dt * dL[a, k] * F[p, k, b]
                        dF[a, b] = acc
                _solid_dP_into(dF, U[p], V[p], Hs[p], pair[p], E, dPt, dP)
                sc = dt * vol0[p]
                for a in range(d):
                    for b in range(d):
                        acc = 0.0
                        for k in range(d):
                            acc += dP[a, k] * F[p, b, k]
                        dS[a, b] = sc * acc
                kv = dt * table[mat, 4] * vol0[p] * J[p]
                if kv != 0.0:
                    for a in range(d):
                        for b in range(d):
                            dS[a, b] += kv * (dL[a, b] + dL[b, a])
                if gp != 0.0:
                    tr = 0.0
                    for a in range(d):
                        tr += dL[a, a]
                    for a in range(d):
                        for b in range(d):
                            dS[a, b] += gp * 0.5 * (dL[a, b] + dL[b, a])
                        dS[a, a] -= gp * tr / d
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    for a in range(d):
                        acc = 0.0
                        for b in range(d):
                            acc += dS[a, b] * gw[p, s, b]
                        out[i, a] += acc


@njit(parallel=True, cache=True)
def liquid_hvp(dv, x, origin, dx, idx, c, order, starts, blocks, color_ptr, out):
    """out[i] += Σ_p c_p (Σ_j δv_j·∇w_jp) ∇w_ip: the Hessian-vector product of an inviscid liquid
    (kind 0, η = 0: δS = c (div δv) I, as :func:`hessp_fused`).

    The weight gradients ∇w_ip [1/m] are recomputed from the positions x (N, d) [m] (the same
    arithmetic as :func:`solver.grid.implicit_grid.stencil_2d` / ``stencil_3d``, so the same bits) instead
    of read from the (N, 3^d, d) table, and idx is the stencil's compact node index table as int32
    (N, 3^d): per particle and product 52 instead of 216 bytes in 2D, 132 instead of 864 in 3D — CG
    at production sizes is memory-bound. The d = 2 / 3 sums are written out. Race-free coloured
    blocks (same bits on any thread count). dv, out : (n_act, d); c : (N,) from the Hessian cache.
    """
    d = dv.shape[1]
    inv_dx = 1.0 / dx
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            kb = blocks[bb]
            for j in range(starts[kb], starts[kb + 1]):
                p = order[j]
                bx, _fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((x[p, 0] - origin[0]) * inv_dx)
                by, _fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((x[p, 1] - origin[1]) * inv_dx)
                wx = (wx0, wx1, wx2)
                wy = (wy0, wy1, wy2)
                gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
                gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
                div = 0.0
                if d == 2:
                    s = 0
                    for a in range(3):
                        for b in range(3):
                            i = idx[p, s]
                            if i >= 0:
                                div += dv[i, 0] * (gx[a] * wy[b]) + dv[i, 1] * (wx[a] * gy[b])
                            s += 1
                    cd = c[p] * div
                    s = 0
                    for a in range(3):
                        for b in range(3):
                            i = idx[p, s]
                            if i >= 0:
                                out[i, 0] += cd * (gx[a] * wy[b])
                                out[i, 1] += cd * (wx[a] * gy[b])
                            s += 1
                else:
                    bz, _fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((x[p, 2] - origin[2]) * inv_dx)
                    wz = (wz0, wz1, wz2)
                    gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
                    s = 0
                    for a in range(3):
                        for b in range(3):
                            for e in range(3):
                                i = idx[p, s]
                                if i >= 0:
                                    div += (dv[i, 0] * (gx[a] * wy[b] * wz[e]) + dv[i, 1] * (wx[a] * gy[b] * wz[e])
                                            + dv[i, 2] * (wx[a] * wy[b] * gz[e]))
                                s += 1
                    cd = c[p] * div
                    s = 0
                    for a in range(3):
                        for b in range(3):
                            for e in range(3):
                                i = idx[p, s]
                                if i >= 0:
                                    out[i, 0] += cd * (gx[a] * wy[b] * wz[e])
                                    out[i, 1] += cd * (wx[a] * gy[b] * wz[e])
                                    out[i, 2] += cd * (wx[a] * wy[b] * gz[e])
                                s += 1

@njit(parallel=True, cache=True)
def liquid_grad_diag(v, idx, gw, J, vol0, material, table, dt, order, starts, blocks, color_ptr, out,
                     diag, c):
    """Gradient, Hessian cache and node-diagonal Hessian blocks of an inviscid liquid in one pass.

    For every particle (all kind 0, η = 0): div_p = Σ_i v̂_i·∇w_ip, Ĵ = J_p (1 + dt div_p),
    S_p = V⁰ λ (Ĵ − 1) J_p dt (the stress ∂e/∂L = S_p I), c_p = V⁰ λ J_p² dt²; then
    out[i] += S_p ∇w_ip (the elastic part of ∂E/∂v̂, :func:`elastic_eval` + scatter) and
    diag[i] += c_p ∇w_ip ∇w_ipᵀ (:func:`elastic_diag`), race-free by coloured blocks. v, out :
    (n_act, d); diag : (n_act, d, d) accumulated into; c : (N,) written.
    """
    ns = idx.shape[1]
    d = v.shape[1]
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            kb = blocks[bb]
            for j in range(starts[kb], starts[kb + 1]):
                p = order[j]
                mat = material[p]
                lam = table[mat, 1]
                div = 0.0
                for s in range(ns):
                    i = idx[p, s]
                    if i >= 0:
                        for a in range(d):
                            div += v[i, a] * gw[p, s, a]
                Jp = J[p]
                Jh = Jp * (1.0 + dt * div)
                sc = vol0[p] * lam * (Jh - 1.0) * Jp * dt
                cp = vol0[p] * lam * Jp * Jp * dt * dt
                c[p] = cp
                for s in range(ns):
                    i = idx[p, s]
                    if i >= 0:
                        for a in range(d):
                            ga = gw[p, s, a]
                            out[i, a] += sc * ga
                            for b in range(d):
                                diag[i, a, b] += cp * ga * gw[p, s, b]


@njit(parallel=True, cache=True)
def liquid_stress_grad_diag(L, Sx, J, vol0, material, table, dt, idx, gw, order, starts, blocks, color_ptr,
                            out, diag, c):
    """As :func:`liquid_grad_diag`, for inviscid liquids that carry other bulk stresses (the pressure
    geometric term of the surface stage): from the gathered L_p (N, d, d) [1/s] and the other terms'
    stress Sx (N, d, d) [J], in one coloured pass, out[i] += (S_p I + Sx_p) ∇w_ip with
    S_p = V⁰ λ (Ĵ − 1) J dt, Ĵ = J (1 + dt tr L_p), diag[i] += c_p ∇w_ip ∇w_ipᵀ, c_p = V⁰ λ J² dt²
    (written to c (N,)). Replaces the divergence gather and the separate stress scatter of
    liquid_grad_diag + :func:`solver.grid.implicit_grid.scatter_stress` (one gather and one scatter
    pass less per Newton iteration). out (n_act, d), diag (n_act, d, d) accumulated into."""
    ns = idx.shape[1]
    d = out.shape[1]
    for col in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[col], color_ptr[col + 1]):
            kb = blocks[bb]
            s_ = np.empty((d, d))
            for j in range(starts[kb], starts[kb + 1]):
                p = order[j]
                lam = table[material[p], 1]
                tr = 0.0
                for a in range(d):
                    tr += L[p, a, a]
                Jp = J[p]
                sc = vol0[p] * lam * (Jp * (1.0 + dt * tr) - 1.0) * Jp * dt
                cp = vol0[p] * lam * Jp * Jp * dt * dt
                c[p] = cp
                for a in range(d):
                    for b in range(d):
                        s_[a, b] = Sx[p, a, b]
                    s_[a, a] += sc
                if d == 3:
                    s00 = s_[0, 0]
                    s01 = s_[0, 1]
                    s02 = s_[0, 2]
                    s10 = s_[1, 0]
                    s11 = s_[1, 1]
                    s12 = s_[1, 2]
                    s20 = s_[2, 0]
                    s21 = s_[2, 1]
                    s22 = s_[2, 2]
                    for s in range(ns):
                        i = idx[p, s]
                        if i < 0:
                            continue
                        g0 = gw[p, s, 0]
                        g1 = gw[p, s, 1]
                        g2 = gw[p, s, 2]
                        out[i, 0] += s00 * g0 + s01 * g1 + s02 * g2
                        out[i, 1] += s10 * g0 + s11 * g1 + s12 * g2
                        out[i, 2] += s20 * g0 + s21 * g1 + s22 * g2
                        c0 = cp * g0
                        c1 = cp * g1
                        c2 = cp * g2
                        diag[i, 0, 0] += c0 * g0
                        diag[i, 0, 1] += c0 * g1
                        diag[i, 0, 2] += c0 * g2
                        diag[i, 1, 0] += c1 * g0
                        diag[i, 1, 1] += c1 * g1
                        diag[i, 1, 2] += c1 * g2
                        diag[i, 2, 0] += c2 * g0
                        diag[i, 2, 1] += c2 * g1
                        diag[i, 2, 2] += c2 * g2
                    continue
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    for a in range(d):
                        acc = 0.0
                        for b in range(d):
                            acc += s_[a, b] * gw[p, s, b]
                        out[i, a] += acc
                        ga = cp * gw[p, s, a]
                        for b in range(d):
                            diag[i, a, b] += ga * gw[p, s, b]
