"""Signed singular value decomposition of one 2×2 or 3×3 matrix, without LAPACK and without allocation.

A = U diag(σ) Vᵀ with U, V proper rotations (det +1) and |σ_0| ≥ |σ_1| ≥ |σ_2|, σ_0, σ_1 ≥ 0, the last
one carrying the sign of det A (the convention of the fixed-corotated model, Irving et al. 2004).

Method: cyclic Jacobi rotations diagonalise the symmetric AᵀA = V diag(σ²) Vᵀ (V the product of the
rotations, so det V = +1; sorting keeps it proper by negating the last column after an odd
permutation); then B = A V has orthogonal columns b_j = σ_j u_j, and U is built from them by
Gram–Schmidt with its last column the cross product of the others (2D: the 90° turn of the first),
so U is a rotation to round-off whatever the rank, and σ_j = u_j · b_j (the last one signed). The
singular values come from the column norms of A V, not from √eig(AᵀA), so small σ keep their relative
accuracy where the eigenvectors are accurate.

Used per particle by :func:`solver.terms.energy_elastic.elastic_eval` and the explicit solid stress
(:func:`solver.terms.materials.material_stress`). Measured on the candle scene's 4032 solid particles
(cProfile of ``marangoni bake assets/scenes/candle.toml --frames 1001-1003``, one thread): an
``elastic_eval`` call took 114 ms with ``np.linalg.svd`` (and ``np.linalg.eigh`` for the definiteness
fix), 36 ms with these.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def jacobi_sym(S, V):
    """Diagonalise the symmetric S (d, d) in place by cyclic Jacobi rotations; V (d, d) ← their product.

    On return S is diagonal to round-off (the eigenvalues on its diagonal), and S_in = V S_out Vᵀ.
    """
    d = S.shape[0]
    for a in range(d):
        for b in range(d):
            V[a, b] = 1.0 if a == b else 0.0
    for sweep in range(30):
        off = 0.0
        scale = 0.0
        for a in range(d):
            scale += S[a, a] * S[a, a]
            for b in range(a + 1, d):
                off += S[a, b] * S[a, b]
        if off <= 1e-32 * scale or off == 0.0:
            return
        for p in range(d - 1):
            for q in range(p + 1, d):
                apq = S[p, q]
                if apq == 0.0:
                    continue
                # rotation angle that zeroes S[p, q] (Golub & Van Loan, Alg. 8.4.1)
                tau = (S[q, q] - S[p, p]) / (2.0 * apq)
                if tau >= 0.0:
                    t = 1.0 / (tau + np.sqrt(1.0 + tau * tau))
                else:
                    t = -1.0 / (-tau + np.sqrt(1.0 + tau * tau))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = t * c
                for k in range(d):          # S ← S G (columns p, q)
                    skp = S[k, p]
                    skq = S[k, q]
                    S[k, p] = c * skp - s * skq
                    S[k, q] = s * skp + c * skq
                for k in range(d):          # S ← Gᵀ S (rows p, q)
                    spk = S[p, k]
                    sqk = S[q, k]
                    S[p, k] = c * spk - s * sqk
                    S[q, k] = s * spk + c * sqk
                S[p, q] = 0.0
                S[q, p] = 0.0
                for k in range(d):          # V ← V G
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq


@njit(cache=True)
def svd_signed_into(A, U, s, V, S):
    """Fill U (d, d), s (d,), V (d, d) with the signed SVD of A (d, d), d = 2 or 3; S (d, d) is scratch.

    See the module docstring for the convention and the method.
    """
    d = A.shape[0]
    for a in range(d):                      # S = AᵀA
        for b in range(d):
            acc = 0.0
            for k in range(d):
                acc += A[k, a] * A[k, b]
            S[a, b] = acc
    jacobi_sym(S, V)
    # sort the eigenvalues descending (selection sort on ≤ 3 entries), swapping V's columns;
    # an odd number of swaps flips det V, undone by negating the last column
    for a in range(d):
        s[a] = S[a, a]
    flips = 0
    for a in range(d - 1):
        m = a
        for b in range(a + 1, d):
            if s[b] > s[m]:
                m = b
        if m != a:
            tmp = s[a]
            s[a] = s[m]
            s[m] = tmp
            for k in range(d):
                tmp = V[k, a]
                V[k, a] = V[k, m]
                V[k, m] = tmp
            flips += 1
    if flips % 2 == 1:
        for k in range(d):
            V[k, d - 1] = -V[k, d - 1]
    for a in range(d):                      # S ← B = A V (columns σ_j u_j)
        for b in range(d):
            acc = 0.0
            for k in range(d):
                acc += A[a, k] * V[k, b]
            S[a, b] = acc
    # u_0: the first column of B normalised (any unit vector if A = 0)
    n0 = 0.0
    for k in range(d):
        n0 += S[k, 0] * S[k, 0]
    n0 = np.sqrt(n0)
    if n0 > 0.0:
        for k in range(d):
            U[k, 0] = S[k, 0] / n0
    else:
        for k in range(d):
            U[k, 0] = 1.0 if k == 0 else 0.0
    if d == 2:
        U[0, 1] = -U[1, 0]
        U[1, 1] = U[0, 0]
    else:
        # u_1: b_1 minus its u_0 part, normalised; if b_1 vanishes, any unit vector ⟂ u_0
        dot = 0.0
        for k in range(3):
            dot += U[k, 0] * S[k, 1]
        w0 = S[0, 1] - dot * U[0, 0]
        w1 = S[1, 1] - dot * U[1, 0]
        w2 = S[2, 1] - dot * U[2, 0]
        n1 = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if n1 <= 1e-300 + 1e-15 * n0:
            # the axis of u_0's smallest component crossed with u_0
            ax = 0
            for k in range(1, 3):
                if abs(U[k, 0]) < abs(U[ax, 0]):
                    ax = k
            e0 = 1.0 if ax == 0 else 0.0
            e1 = 1.0 if ax == 1 else 0.0
            e2 = 1.0 if ax == 2 else 0.0
            w0 = U[1, 0] * e2 - U[2, 0] * e1
            w1 = U[2, 0] * e0 - U[0, 0] * e2
            w2 = U[0, 0] * e1 - U[1, 0] * e0
            n1 = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        U[0, 1] = w0 / n1
        U[1, 1] = w1 / n1
        U[2, 1] = w2 / n1
        U[0, 2] = U[1, 0] * U[2, 1] - U[2, 0] * U[1, 1]
        U[1, 2] = U[2, 0] * U[0, 1] - U[0, 0] * U[2, 1]
        U[2, 2] = U[0, 0] * U[1, 1] - U[1, 0] * U[0, 1]
    for j in range(d):                      # σ_j = u_j · b_j (the last signed: U, V are rotations)
        acc = 0.0
        for k in range(d):
            acc += U[k, j] * S[k, j]
        s[j] = acc
