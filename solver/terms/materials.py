"""Constitutive models: particle stresses for the explicit force (and the implicit energy).

Liquid (J-based, weakly compressible): ψ(J) = λ/2 (J − 1)², Kirchhoff stress τ = J ψ'(J) I
= λ J (J − 1) I, so the grid force is f_i = −Σ_p V_p⁰ τ_p ∇w_ip (pressure p = −λ (J − 1)).
Newtonian viscosity adds τ_η = η J (∇v + ∇vᵀ), with the APIC matrix C_p as the velocity gradient
(as in MLS-MPM); it is symmetric, so angular momentum is still conserved.

The material table is (n_materials, 5) float64 rows [density, λ, μ, kind, η] as built by
``Model.material_table()`` (kind 0 = liquid, 1 = solid).
"""
import numpy as np
from numba import njit, prange
from solver.linalg.svd_small import svd_signed_into

LIQUID = 0
SOLID = 1


@njit(parallel=True, cache=True)
def liquid_stress(J, C, vol0, material, table, out):
    """V_p⁰ τ_p for J-based liquids: out[p] = V_p⁰ [λ J (J − 1) I + η J (C_p + C_pᵀ)].

    J, vol0 : (N,); C : (N, d, d) [1/s]; material : (N,) int32; table : (n_mat, 5);
    out : (N, d, d) [J] overwritten.
    """
    n = J.shape[0]
    d = out.shape[1]
    for p in prange(n):
        mat = material[p]
        s = vol0[p] * table[mat, 1] * J[p] * (J[p] - 1.0)
        eta = vol0[p] * table[mat, 4] * J[p]
        for a in range(d):
            for b in range(d):
                out[p, a, b] = eta * (C[p, a, b] + C[p, b, a]) + (s if a == b else 0.0)


@njit(cache=True)
def liquid_pressure(J, material, table):
    """Pressure p = −∂ψ/∂J = −λ (J − 1) [Pa] per particle, (N,)."""
    n = J.shape[0]
    out = np.empty(n)
    for p in range(n):
        out[p] = -table[material[p], 1] * (J[p] - 1.0)
    return out


@njit(parallel=True, cache=True)
def material_stress(J, F, C, vol0, material, table, out):
    """V_p⁰ τ_p for liquids and fixed-corotated solids (explicit force; the implicit integrator's
    energy gradient at v̂ = 0 is dt times this, see tests/test_implicit_energies.py).

    Liquid rows as :func:`liquid_stress`. Solid rows (kind 1): τ = P Fᵀ = 2 μ (F − R) Fᵀ + λ (J − 1) J I
    with R = U Vᵀ the rotation of the polar decomposition of F from its signed SVD
    (:mod:`solver.linalg.svd_small`, so R is proper also for inverted F) and J = det F; plus
    η J (C + Cᵀ) for either kind. F : (N, d, d) (may have 0 rows when no particle is solid).
    """
    n = J.shape[0]
    d = out.shape[1]
    for p in prange(n):
        mat = material[p]
        lam = table[mat, 1]
        eta = vol0[p] * table[mat, 4] * J[p]
        if table[mat, 3] < 0.5:
            s = vol0[p] * lam * J[p] * (J[p] - 1.0)
            for a in range(d):
                for b in range(d):
                    out[p, a, b] = eta * (C[p, a, b] + C[p, b, a]) + (s if a == b else 0.0)
        else:
            mu = table[mat, 2]
            Fp = np.ascontiguousarray(F[p])
            U = np.empty((d, d))
            sig = np.empty(d)
            V = np.empty((d, d))
            S = np.empty((d, d))
            svd_signed_into(Fp, U, sig, V, S)       # U, V rotations, so R = U Vᵀ is proper
            Jf = 1.0
            for a in range(d):
                Jf *= sig[a]
            for a in range(d):                      # S ← F − R
                for b in range(d):
                    acc = 0.0
                    for k in range(d):
                        acc += U[a, k] * V[b, k]
                    S[a, b] = Fp[a, b] - acc
            for a in range(d):
                for b in range(d):
                    acc = 0.0
                    for k in range(d):
                        acc += S[a, k] * Fp[b, k]
                    tau_ab = 2.0 * mu * acc + (lam * (Jf - 1.0) * Jf if a == b else 0.0)
                    out[p, a, b] = vol0[p] * tau_ab + eta * (C[p, a, b] + C[p, b, a])


def solid_material(name: str = "solid", density: float = 1000.0, young: float = 1.0e5,
                   poisson: float = 0.3, viscosity: float = 0.0):
    """A fixed-corotated solid :class:`~solver.state.Material` from Young's modulus E [Pa] and Poisson
    ratio ν: μ = E / (2 (1 + ν)), λ = E ν / ((1 + ν)(1 − 2 ν)).

    Raises :class:`~solver.errors.InputError` naming the parameter for E ≤ 0, ν ≤ 0 (λ must be
    positive) or ν ≥ 0.5 (incompressible: λ infinite).
    """
    from solver.errors import InputError
    from solver.state import Material

    if not (np.isfinite(young) and young > 0):
        raise InputError(f"material '{name}': Young's modulus (young) must be positive and finite, got {young}")
    if not np.isfinite(poisson) or poisson >= 0.5:
        raise InputError(f"material '{name}': Poisson ratio (poisson) must be below 0.5, got {poisson} "
                         "(0.5 is incompressible and makes λ infinite)")
    if poisson <= 0.0:
        raise InputError(f"material '{name}': Poisson ratio (poisson) must be positive here (λ > 0), got {poisson}")
    mu = young / (2.0 * (1.0 + poisson))
    lam = young * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson))
    return Material(name=name, density=density, bulk=lam, kind="solid", mu=mu, viscosity=viscosity)
