"""Wetting energy Ψ_w of the liquid–solid interface in the implicit solve and its explicit force
(Young's law; Chen et al. 2021: the wetted interface's surface particles take γ_SL − γ_SG).

Over the wetted-interface surface particles r (on a wall or collider, n_r the support's normal, dA_r
their wetted length [m] / area [m²], :mod:`solver.surface.wetting`), with L_r = ∇v̂(s_r) [1/s]:

    Ψ_w(v̂) = Σ_r k_w,r dA_r [1 + dt tr((I − n_r n_rᵀ) L_r)],   k_w = γ_SL − γ_SG = −k cos θ     [J]

the wetted area after the step to first order: the in-plane divergence of the velocity along the
support is the rate of the wetted area (2D: dA (1 + dt tᵀ L t) is exactly the length of the deformed
facet projected onto the wall, F̂ t·t). Its gradient, ∂ψ_r/∂L_r = k_w dA dt (I − n nᵀ) [J s], is
constant, so its force on the grid is the explicit one, f_i = −k_w dA (I − n nᵀ) ∇N_i(s_r) [N]
(the area energy's at F̂ = I, :meth:`solver.terms.energy_surface.SurfaceEnergy.explicit_force`),
and its Hessian is zero: no definiteness fix for either sign of k_w, the Newton systems are those
without it.

Why not the area |cof(F̂) n| of Ψ_σ with k_w: the wetted interface stays on the support, but the
deformed facet's area also grows when the velocity normal to the support varies along it (the nodes
one cell inside the liquid are free). With k_w < 0 (θ < 90°) that rewards tilting the wetted facets off
the wall, a negative stiffness no constraint holds: measured on the 2D drop at θ = 60° (R = 10
cells), a film of particles shot out along the floor after 0.7 s and Newton failed
(``docs/validation/contact.md``). The projection onto the support removes it; the linearisation drops
only the O(dt² |∇v̂|²) in-plane area change of the 3D facets (the order of the linear map's own area
error).

Only ∇v̂ enters (Σ_i ∇N_i = 0): a uniform translation changes nothing, the force conserves linear
momentum (and, being a surface stress (I − n nᵀ) in the support's plane, has no torque about the
support's normal for a symmetric interface).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def contact_eval(L, n, wk, dt, want, psi, S):
    """psi[r] = wk_r [1 + dt (tr L_r − n_rᵀ L_r n_r)] [J]; when ``want``, S[r] = wk_r dt (I − n_r n_rᵀ)
    [J s] (overwritten). L : (R, d, d) [1/s]; n : (R, d) unit normals; wk : (R,) k_w dA [N]; psi (R,),
    S (R, d, d). Independent per point: the same bits on any thread count."""
    R, d = n.shape
    for r in prange(R):
        tr = 0.0
        for a in range(d):
            tr += L[r, a, a]
            for b in range(d):
                tr -= n[r, a] * L[r, a, b] * n[r, b]
        psi[r] = wk[r] * (1.0 + dt * tr)
        if want:
            c = wk[r] * dt
            for a in range(d):
                for b in range(d):
                    S[r, a, b] = c * ((1.0 if a == b else 0.0) - n[r, a] * n[r, b])
