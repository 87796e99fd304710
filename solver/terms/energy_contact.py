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

**Hysteresis** (:class:`solver.terms.WettingHysteresis`; advancing and receding angles θ_a ≥ θ_r,
k_a = −k cos θ_a ≥ k_r = −k cos θ_r). Advancing the contact line by δ > 0 (per unit length) must cost
k_a δ of wetting energy and receding (δ < 0) k_r δ: the wetting energy becomes a dissipation potential of
the contact line's displacement over the step,

    Ψ_h = Σ_r k̄ dA_r [1 + dt tr((I − n_r n_rᵀ) L_r)] + Σ_c ℓ_c ½Δ |δ_c|_ε,   δ_c = dt m_c · v̂(s_c)      [J]

k̄ = ½ (k_a + k_r), ½Δ = ½ (k_a − k_r) = ½ k (cos θ_r − cos θ_a) ≥ 0: the first sum is :func:`contact_eval` at
k̄ over the wetted facets (the net change of the wetted area), the second runs over points s_c of the
contact line (m_c its unit normal in the support's plane, towards the dry side; ℓ_c the line's length
per point: 1 per unit depth in 2D). Without the blend, k̄ δ + ½Δ |δ| = max(k_a δ, k_r δ) at each end. It is
convex with a kink at δ = 0, so the line stays put (δ = 0 minimises the step) while the rest of the
incremental potential pulls on it with less than ½Δ off k̄, i.e. while k cos θ_dyn lies between k cos θ_a
and k cos θ_r. A translation along the support advances one end and recedes the other: Ψ_h rises by
Δ δ per unit depth (2D), so a drop slides down a tilt when m g sin α > k (cos θ_r − cos θ_a) (Furmidge).

The wetted-area rate of each facet, x_r = dt tr((I − n nᵀ) L_r), is not the place for the kink: a
translating (or rolling) drop has tr((I − n nᵀ) ∇v̂) = 0 inside its footprint, the area changing only
at its ends, so max(k_a x_r, k_r x_r) over the facets gives no resistance to sliding and little to
spreading (measured, 2D R = 6 cells from 90° with θ_r = 40°, θ_a = 100°: 90° → 80° in 0.4 s, against
74° without hysteresis; docs/validation/contact.md). The contact line's own normal speed is.

**Points of the line.** Box walls: where the level set's linear interpolant on the wall's node row
(2D) or plane (3D, marching squares) crosses zero (:func:`solver.surface.wetting.wall_contact_line`);
colliders: on the facets of the SDF's contour the wetted region's edge crosses
(:func:`solver.surface.wetting.collider_contact_line`). Each point is sampled at the heights
:data:`solver.surface.surface_step.LINE_LEVELS` (0, ½, 1 cells) above the support with equal weights:
the particles that place the level set's crossing sit up to a cell above it, and held at the
support alone the liquid above it still rolled out (footprint +0.4 cells in 0.4 s, +0.07 with the three
heights). The speed m · v̂(s_c) is linear in v̂: gathered with the stencil gw = N_i(s_c) m_c
(:func:`line_stencil`), L_c = v̂(s_c) ⊗ m_c and tr((I − n nᵀ) L_c) = m_c · v̂(s_c), so the term is a
surface-point term of the same form as the facets' and runs through the same kernels.

**Blend and Newton blocks.** |δ|_ε = δ²/(2ε) for |δ| ≤ ε, |δ| − ε/2 beyond (Huber), ε = u_ε dt [m]
(``Model.hysteresis_creep`` u_ε, default 1 mm/s). Inside the blend the line is held by a stiff drag
instead of a hard pin: a "pinned" line creeps at up to about u_ε (times the fraction of the band its
drive uses) towards the angle of k̄. The Newton block per point is rank one,
ℓ ½Δ w u uᵀ in the surface blocks' variables (u = t in 2D, (t1, t2) in 3D: x = tᵀ δa, resp. t1ᵀ δa1 +
t2ᵀ δa2), w = 1/ε inside the blend (exact) and 1/|δ| beyond it: the Huber majorizer's curvature instead
of the exact 0, so the quadratic model bounds the energy from above and Newton's step cannot overshoot
the kink (with the kink on the facets' x_r above, the exact 0 had steps of the 2D drop fail to converge
in 30 Newton iterations and halved down to 1e-5 s, the majorizer none; on the contact line at u_ε = 1 mm/s
both converge, 1 and 0 halved steps in 0.4 s; at u_ε = 0.1 mm/s both fail repeatedly: the blend's
stiffness ½Δ ℓ dt/u_ε per point against the node mass sets the smallest usable u_ε). Equal angles keep
:func:`contact_eval` alone (:class:`solver.terms.Wetting`): the same bits.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from solver.grid.transfer import _weights
from solver.terms.energy_surface import _tangents


@njit(cache=True, inline="always")
def _in_plane_trace(L, n, r, d):
    """tr((I − n_r n_rᵀ) L_r) = tr L_r − n_rᵀ L_r n_r (the sum in this order)."""
    tr = 0.0
    for a in range(d):
        tr += L[r, a, a]
        for b in range(d):
            tr -= n[r, a] * L[r, a, b] * n[r, b]
    return tr


@njit(parallel=True, cache=True)
def contact_eval(L, n, wk, dt, want, psi, S):
    """psi[r] = wk_r [1 + dt (tr L_r − n_rᵀ L_r n_r)] [J]; when ``want``, S[r] = wk_r dt (I − n_r n_rᵀ)
    [J s] (overwritten). L : (R, d, d) [1/s]; n : (R, d) unit normals; wk : (R,) k_w dA [N]; psi (R,),
    S (R, d, d). Independent per point: the same bits on any thread count."""
    R, d = n.shape
    for r in prange(R):
        tr = _in_plane_trace(L, n, r, d)
        psi[r] = wk[r] * (1.0 + dt * tr)
        if want:
            c = wk[r] * dt
            for a in range(d):
                for b in range(d):
                    S[r, a, b] = c * ((1.0 if a == b else 0.0) - n[r, a] * n[r, b])


@njit(parallel=True, cache=True)
def hysteresis_eval(L, n, dA, kbar, half, dt, eps, want, psi, S, H, major):
    """The hysteresis term per point (module docstring): psi[r] = dA_r [k̄_r (1 + x_r) + half_r |x_r|_ε]
    [J], x_r = dt (tr L_r − n_rᵀ L_r n_r); want ≥ 1: S[r] = ∂psi_r/∂L_r [J s] (overwritten); want ≥ 2:
    H[r] the Hessian block dA half |x|_ε'' u uᵀ in the surface blocks' variables ((R, 2, 2) 2D, u = t;
    (R, 6, 6) 3D, u = (t1, t2) of :func:`solver.terms.energy_surface._tangents`). dA, kbar [N/m], half
    (= ½ Δ [N/m]) : (R,); eps > 0. ``major``: beyond the blend the block takes the Huber majorizer's
    curvature 1/|x| instead of the exact 0 (the quadratic model then bounds ψ from above: Newton's step
    cannot overshoot the kink; iteratively reweighted least squares). Used on the contact line's points
    (dA = ℓ_c, kbar = 0, x = δ_c [m], :class:`solver.terms.WettingHysteresis`). Independent per point."""
    R, d = n.shape
    for r in prange(R):
        x = dt * _in_plane_trace(L, n, r, d)
        if abs(x) <= eps:
            hub = 0.5 * x * x / eps
            dh = x / eps
            d2 = 1.0 / eps
        else:
            hub = abs(x) - 0.5 * eps
            dh = 1.0 if x > 0.0 else -1.0
            d2 = 1.0 / abs(x) if major else 0.0
        psi[r] = dA[r] * (kbar[r] * (1.0 + x) + half[r] * hub)
        if want >= 1:
            c = dA[r] * (kbar[r] + half[r] * dh) * dt
            for a in range(d):
                for b in range(d):
                    S[r, a, b] = c * ((1.0 if a == b else 0.0) - n[r, a] * n[r, b])
        if want >= 2:
            c = dA[r] * half[r] * d2
            if d == 2:
                t0 = -n[r, 1]
                t1 = n[r, 0]
                H[r, 0, 0] = c * t0 * t0
                H[r, 0, 1] = c * t0 * t1
                H[r, 1, 0] = c * t1 * t0
                H[r, 1, 1] = c * t1 * t1
            else:
                p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
                u = (p0, p1, p2, q0, q1, q2)
                for a in range(6):
                    for b in range(6):
                        H[r, a, b] = c * u[a] * u[b]


@njit(cache=True)
def line_stencil(s, m, origin, dx, gw):
    """gw[c, q] = N_q(s_c) m_c (C, 3^d, d): the B-spline weights of the points s (C, d) [m] in the
    slot order of :func:`solver.terms.energy_surface.surface_stencil`, times the unit vectors m (C, d)
    (the contact line's in-plane normals). Gathered with it, L_c = v̂(s_c) ⊗ m_c, so that
    tr((I − n nᵀ) L_c) = m_c · v̂(s_c) for m_c ⊥ n_c: the contact line's normal speed [m/s]."""
    C, d = s.shape
    inv = 1.0 / dx
    for c in range(C):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[c, 0] - origin[0]) * inv)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[c, 1] - origin[1]) * inv)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        q = 0
        if d == 2:
            for a in range(3):
                for b in range(3):
                    w = wx[a] * wy[b]
                    for k in range(2):
                        gw[c, q, k] = w * m[c, k]
                    q += 1
        else:
            bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((s[c, 2] - origin[2]) * inv)
            wz = (wz0, wz1, wz2)
            for a in range(3):
                for b in range(3):
                    for e in range(3):
                        w = wx[a] * wy[b] * wz[e]
                        for k in range(3):
                            gw[c, q, k] = w * m[c, k]
                        q += 1
