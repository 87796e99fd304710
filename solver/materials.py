"""Constitutive models: particle stresses for the explicit force (and the implicit energy).

Liquid (J-based, weakly compressible): ψ(J) = λ/2 (J − 1)², Kirchhoff stress τ = J ψ'(J) I
= λ J (J − 1) I, so the grid force is f_i = −Σ_p V_p⁰ λ J_p (J_p − 1) ∇w_ip (pressure p = −λ (J − 1)).

The material table is (n_materials, 4) float64 rows [density, λ, μ, kind] as built by
``Model.material_table()`` (kind 0 = liquid, 1 = solid).
"""
import numpy as np
from numba import njit, prange

LIQUID = 0
SOLID = 1


@njit(parallel=True, cache=True)
def liquid_stress(J, vol0, material, table, out):
    """V_p⁰ τ_p for J-based liquids: out[p] = V_p⁰ λ J (J − 1) I.

    J, vol0 : (N,); material : (N,) int32; table : (n_mat, 4); out : (N, d, d) [J] overwritten.
    """
    n = J.shape[0]
    d = out.shape[1]
    for p in prange(n):
        lam = table[material[p], 1]
        s = vol0[p] * lam * J[p] * (J[p] - 1.0)
        for a in range(d):
            for b in range(d):
                out[p, a, b] = s if a == b else 0.0


@njit(cache=True)
def liquid_pressure(J, material, table):
    """Pressure p = −∂ψ/∂J = −λ (J − 1) [Pa] per particle, (N,)."""
    n = J.shape[0]
    out = np.empty(n)
    for p in range(n):
        out[p] = -table[material[p], 1] * (J[p] - 1.0)
    return out
