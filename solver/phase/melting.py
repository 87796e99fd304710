"""Compiled kernels of melting and solidification (latent-buffer update, phase switch).

Latent buffer (enthalpy form). Each particle of a melting material carries its temperature T [K]
and melt fraction f ∈ [0, 1]; its specific enthalpy above the solid at the melting point is

    e = c_p (T − T_m) + L f            [J/kg]                                          (1)

The heat stage diffuses T as if nothing melted (backward Euler with weights m c_p); afterwards
:func:`latent_update` gives each particle back the (T, f) of the same e:

    e ≤ 0:       f = 0,      T = T_m + e / c_p        (solid, below or at T_m)
    0 < e < L:   f = e / L,  T = T_m                  (mushy: T holds at T_m)
    e ≥ L:       f = 1,      T = T_m + (e − L) / c_p  (liquid)                          (2)

i.e. for T > T_m and f < 1 the excess c_p (T − T_m) goes into f (Δf = min(1 − f, c_p (T − T_m)/L))
and T drops accordingly, and the reverse when freezing. (2) keeps e of every particle, so
Σ_p m_p (c_p T_p + L f_p) is conserved exactly by the update (to round-off, ~1e-16 relative per
particle); with the diffusion's own conservation of Σ m c_p T the total is conserved step by step.

Phase switch (:func:`switch_phase`): a solid-row particle whose f reached ``melt_at`` (default ½)
takes its liquid row, with J ← det F and F ← J^(1/d) I (the elastic memory dropped, the volume kept:
the liquid pressure −λ (J − 1) continues from the solid's volume); a liquid-row particle whose f fell
to ``freeze_at`` (default ½, and below ``melt_at``) takes its solid row with F ← J^(1/d) I, so its
current shape becomes the rest shape (a refrozen drip keeps its form) while its volume change stays
elastic.
"""
from __future__ import annotations

from numba import njit, prange


@njit(parallel=True, cache=True)
def latent_update(T, f, material, tm, lat, cp):
    """Equation (2) in place. T (N,) [K], f (N,) [1]; material (N,) int32; per material row: tm
    (n_mat,) T_m [K], lat (n_mat,) L [J/kg] (0: the row does not melt, its particles are skipped),
    cp (n_mat,) c_p [J/(kg K)] (> 0 where lat > 0)."""
    n = T.shape[0]
    for p in prange(n):
        r = material[p]
        L = lat[r]
        if L <= 0.0:
            continue
        c = cp[r]
        e = c * (T[p] - tm[r]) + L * f[p]
        if e <= 0.0:
            f[p] = 0.0
            T[p] = tm[r] + e / c
        elif e >= L:
            f[p] = 1.0
            T[p] = tm[r] + (e - L) / c
        else:
            f[p] = e / L
            T[p] = tm[r]


@njit(cache=True)
def _det(F, p, d):
    if d == 2:
        return F[p, 0, 0] * F[p, 1, 1] - F[p, 0, 1] * F[p, 1, 0]
    return (F[p, 0, 0] * (F[p, 1, 1] * F[p, 2, 2] - F[p, 1, 2] * F[p, 2, 1])
            - F[p, 0, 1] * (F[p, 1, 0] * F[p, 2, 2] - F[p, 1, 2] * F[p, 2, 0])
            + F[p, 0, 2] * (F[p, 1, 0] * F[p, 2, 1] - F[p, 1, 1] * F[p, 2, 0]))


@njit(parallel=True, cache=True)
def switch_phase(f, material, J, F, other, solid, melt_at, freeze_at, flag):
    """The phase switch of the module docstring, in place. f (N,) melt fraction; material (N,) int32;
    J (N,) volume ratio; F (N, d, d) deformation gradient; per material row: other (n_mat,) int32 the
    partner row (−1: no phase change), solid (n_mat,) int32 1 for a solid row; melt_at, freeze_at the
    switching fractions (freeze_at ≤ melt_at): a solid row melts at f ≥ melt_at, a liquid row freezes
    at f ≤ freeze_at and f < melt_at (so with freeze_at = melt_at a particle whose f does not change
    never switches back). flag (N,) int32 out: +1 melted, −1 frozen, 0 unchanged this call."""
    n = f.shape[0]
    d = F.shape[1]
    for p in prange(n):
        flag[p] = 0
        r = material[p]
        o = other[r]
        if o < 0:
            continue
        if solid[r] == 1:
            if f[p] < melt_at:
                continue
            J[p] = _det(F, p, d)
            flag[p] = 1
        else:
            if f[p] > freeze_at or f[p] >= melt_at:
                continue
            flag[p] = -1
        material[p] = o
        s = J[p] ** (1.0 / d) if J[p] > 0.0 else 1.0
        for a in range(d):
            for b in range(d):
                F[p, a, b] = s if a == b else 0.0
