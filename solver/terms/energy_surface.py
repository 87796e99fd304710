"""Surface energy Ψ_σ of the implicit solve and its explicit force (Chen et al. 2021, Eqs. 5–9;
Hyde et al. 2020, Sec. 4).

Unknowns are the grid node velocities v̂_i (the backward-Euler minimisation of docs/architecture.md §2):
x̂_i = x_i + dt v̂_i and, at a surface particle s_r,

    F̂_r = I + dt Σ_i v̂_i ∇N_i(s_r)ᵀ               (d × d, quadratic B-splines, sum over the 3^d stencil)

The energy is the updated-Lagrangian surface area weighted by the per-particle coefficient k_r [N/m]
(Nanson's formula: ds = |cof(F̂) n| dA):

    Ψ_σ(v̂) = Σ_r k_r dA_r |cof(F̂_r) n_r|          [J]
           = Σ_r k_r dA_r |F̂_r t_r|                 2D, t_r = n_r rotated by 90°
           = Σ_r k_r dA_r |F̂_r t1_r × F̂_r t2_r|     3D, (t1, t2, n) a right-handed orthonormal frame

Gradient (a = F̂ t in 2D; a1 = F̂ t1, a2 = F̂ t2, w = a1 × a2, ŵ = w/|w| in 3D):

    ∂Ψ/∂v̂_i = dt Σ_r k_r dA_r (a/|a|) (∇N_i·t)                                   2D
    ∂Ψ/∂v̂_i = dt Σ_r k_r dA_r [(a2 × ŵ)(∇N_i·t1) + (ŵ × a1)(∇N_i·t2)]           3D

Hessian, per surface particle in the variables a (2) or (a1, a2) (6), chained through the linear maps
δa = dt Σ_i δv̂_i (∇N_i·t):

    2D: H_r = k dA (I − â âᵀ)/|a|                     positive semi-definite: Ψ_σ is convex in 2D
    3D: H_r = k dA [Mᵀ (I − ŵŵᵀ) M / |w| + X],  M = [−[a2]×, [a1]×],  X = [[0, −[ŵ]×], [[ŵ]×, 0]]

X is indefinite, so in 3D the 6 × 6 block is projected onto the PSD cone (eigenvalues clamped at zero,
the per-element definiteness fix of docs/architecture.md §2) unless ``project=False``; the projected
Hessian-vector product is then the one of an SPD Newton system. ``project`` may also name another
fix: "clamp" (= True), "abs" (negative eigenvalues flipped), "gauss-newton" (X dropped), "none", or
"convex", which replaces the energy itself (below).

**Convex surrogate (3D, "convex").** With A = [a1 a2] = F̂ [t1 t2] (3 × 2, singular values σ1, σ2):

    ψ̃_r = k_r dA_r ((σ1 + σ2)/2)² = k_r dA_r (|a1|² + |a2|² + 2 |a1 × a2|)/4
        = k_r dA_r [σ1 σ2 + (σ1 − σ2)²/4]                          ≥ ψ_r = k_r dA_r σ1 σ2

(the mean of the Dirichlet and the area energies). It is convex in A (the square of the nuclear norm),
so Ψ̃_σ(v̂) is convex and its exact Hessian, ½ (area Hessian) + ½ k dA I₆, is PSD with no eigenvalue
fix: Newton keeps its quadratic convergence. It equals the area for isotropic in-plane stretch, has
the same gradient as the area at F̂ = I (so the explicit force is unchanged) and the same curvature for
normal tilting; the difference is a penalty k dA (σ1 − σ2)²/4 on the in-plane deviatoric stretch of the
step, O(dt² |∇v̂|²) like the area error of the linear map F̂ = I + dt ∇v̂ itself (a surface viscosity of
order k dt). Why it is needed: that linear map loses area under an in-plane shear, |a1 × a2| = 1 − ε²
for a1 = t1 + ε t2, a2 = t2 + ε t1 (X above; a continuous flow would keep it), so at F̂ ≈ I the exact
Ψ_σ has negative curvature ≈ −k dA dt²|∇N|² per node, which outweighs the node mass ρ dx³ once
k dt²/(ρ dx³) ≳ 1, i.e. beyond ~2.5 × the capillary limit dt_c = sqrt(ρ dx³/(2π k)). The incremental
potential's minimiser then folds the surface (measured on a cube of 8 dx, dt = 100 dt_c: local area
ratios |cof(F̂) n| down to 6e-6, Ψ_σ 0.33 → 0.047 J, nodes moving > 100 cells); with clamped
eigenvalues Newton slides along these directions until its iteration cap. Since ψ̃ ≥ ψ with equality
at v̂ = 0, minimising E with Ψ̃_σ still bounds the exact incremental potential: E_exact(v̂) ≤ E(0).

Ψ_σ depends on v̂ only through F̂, which is invariant to a uniform shift of v̂ (Σ_i ∇N_i = 0) and
rotates with a rigid rotation of x̂: the force −∂Ψ/∂x̂ conserves linear and angular momentum on the
grid. A spatially varying k_r makes the net tangential force (Marangoni stress ∇ˢk) appear without
any extra term, and no curvature is ever computed.

**Explicit mode** uses the force at the current configuration (F̂ = I, i.e. v̂ = 0):

    f_i = −∂Ψ/∂x̂_i |_{x̂=x} = −Σ_r k_r dA_r (I − n_r n_rᵀ) ∇N_i(s_r)   [N]

Two equivalent forms:

* :class:`SurfaceEnergy` works on dense, node-major grid arrays ``(nx, ny[, nz], d)`` float64 with
  nodes at ``origin + i dx`` (the layout of ``G[..., 1:]`` in :mod:`solver.grid.transfer`): value,
  gradient, linearize + Hessian-vector product, explicit force. Self-contained, used by the explicit
  step and the finite-difference tests.
* :class:`SurfaceTerm` is the per-point form that matches :class:`solver.integrators.implicit.Problem`'s other
  energies: functions of L_r = ∇v̂(s_r) (psi_r, S_r = ∂psi_r/∂L_r, ∂²psi/∂L² : dL, node-diagonal
  blocks), to be composed with that integrator's stencil table / gather / coloured scatter over its
  compact active nodes (``tests/test_surface_energy.py`` checks that the two forms agree).

Kernels are serial ``@njit(cache=True)`` with a fixed accumulation order (deterministic; surface work
is small next to the bulk transfers).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from solver.errors import InputError
from solver.grid.implicit_grid import gather_grad
from solver.grid.transfer import _weights


@njit(cache=True, inline="always")
def _tangents(n0, n1, n2):
    """Orthonormal t1, t2 with t1 × t2 = n for a unit normal n (3D)."""
    if abs(n0) < 0.8:
        # t1 = normalise(e_x × n) = (0, −n2, n1)/|.|
        l = math.sqrt(n1 * n1 + n2 * n2)
        a0, a1, a2 = 0.0, -n2 / l, n1 / l
    else:
        # t1 = normalise(e_y × n) = (n2, 0, −n0)/|.|
        l = math.sqrt(n0 * n0 + n2 * n2)
        a0, a1, a2 = n2 / l, 0.0, -n0 / l
    # t2 = n × t1
    b0 = n1 * a2 - n2 * a1
    b1 = n2 * a0 - n0 * a2
    b2 = n0 * a1 - n1 * a0
    return a0, a1, a2, b0, b1, b2


# ----------------------------------------------------------------------------------------------
# 2D


@njit(cache=True)
def energy_grad_2d(s, n, wk, origin, dx, dt, vhat, grad, want_grad):
    """Ψ_σ (returned, [J]) and, if ``want_grad``, grad += ∂Ψ/∂v̂ ([J s/m], grid-shaped (nx, ny, 2)).

    s, n : (R, 2) positions [m] and unit normals; wk : (R,) k_r dA_r [N]; vhat : (nx, ny, 2) [m/s].
    """
    inv_dx = 1.0 / dx
    E = 0.0
    for r in range(s.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        t0 = -n[r, 1]
        t1 = n[r, 0]
        a0 = t0
        a1 = t1
        for i in range(3):
            for j in range(3):
                nt = dt * (gx[i] * wy[j] * t0 + wx[i] * gy[j] * t1)
                a0 += vhat[bx + i, by + j, 0] * nt
                a1 += vhat[bx + i, by + j, 1] * nt
        la = math.sqrt(a0 * a0 + a1 * a1)
        E += wk[r] * la
        if want_grad and la > 0.0:
            c0 = wk[r] * a0 / la
            c1 = wk[r] * a1 / la
            for i in range(3):
                for j in range(3):
                    nt = dt * (gx[i] * wy[j] * t0 + wx[i] * gy[j] * t1)
                    grad[bx + i, by + j, 0] += c0 * nt
                    grad[bx + i, by + j, 1] += c1 * nt
    return E


@njit(cache=True)
def hessian_blocks_2d(s, n, wk, origin, dx, dt, vhat):
    """Per-surface-particle Hessian blocks H_r = k dA (I − â âᵀ)/|a| (R, 2, 2) [N] w.r.t. a = F̂ t."""
    inv_dx = 1.0 / dx
    R = s.shape[0]
    H = np.zeros((R, 2, 2))
    for r in range(R):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        t0 = -n[r, 1]
        t1 = n[r, 0]
        a0 = t0
        a1 = t1
        for i in range(3):
            for j in range(3):
                nt = dt * (gx[i] * wy[j] * t0 + wx[i] * gy[j] * t1)
                a0 += vhat[bx + i, by + j, 0] * nt
                a1 += vhat[bx + i, by + j, 1] * nt
        la = math.sqrt(a0 * a0 + a1 * a1)
        if la <= 0.0:
            continue
        u0 = a0 / la
        u1 = a1 / la
        c = wk[r] / la
        H[r, 0, 0] = c * (1.0 - u0 * u0)
        H[r, 0, 1] = -c * u0 * u1
        H[r, 1, 0] = -c * u0 * u1
        H[r, 1, 1] = c * (1.0 - u1 * u1)
    return H


@njit(cache=True)
def hvp_2d(s, n, H, origin, dx, dt, dv, out):
    """out += (∂²Ψ/∂v̂²) dv with the blocks H of :func:`hessian_blocks_2d`; dv, out (nx, ny, 2)."""
    inv_dx = 1.0 / dx
    for r in range(s.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        t0 = -n[r, 1]
        t1 = n[r, 0]
        d0 = 0.0
        d1 = 0.0
        for i in range(3):
            for j in range(3):
                nt = dt * (gx[i] * wy[j] * t0 + wx[i] * gy[j] * t1)
                d0 += dv[bx + i, by + j, 0] * nt
                d1 += dv[bx + i, by + j, 1] * nt
        y0 = H[r, 0, 0] * d0 + H[r, 0, 1] * d1
        y1 = H[r, 1, 0] * d0 + H[r, 1, 1] * d1
        for i in range(3):
            for j in range(3):
                nt = dt * (gx[i] * wy[j] * t0 + wx[i] * gy[j] * t1)
                out[bx + i, by + j, 0] += y0 * nt
                out[bx + i, by + j, 1] += y1 * nt


# ----------------------------------------------------------------------------------------------
# 3D


@njit(cache=True)
def energy_grad_3d(s, n, wk, origin, dx, dt, vhat, grad, want_grad):
    """3D version of :func:`energy_grad_2d`; vhat, grad (nx, ny, nz, 3)."""
    inv_dx = 1.0 / dx
    E = 0.0
    for r in range(s.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((s[r, 2] - origin[2]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
        a0, a1, a2 = p0, p1, p2
        b0, b1, b2 = q0, q1, q2
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    N0 = gx[i] * wy[j] * wz[k]
                    N1 = wx[i] * gy[j] * wz[k]
                    N2 = wx[i] * wy[j] * gz[k]
                    e1 = dt * (N0 * p0 + N1 * p1 + N2 * p2)
                    e2 = dt * (N0 * q0 + N1 * q1 + N2 * q2)
                    u0 = vhat[bx + i, by + j, bz + k, 0]
                    u1 = vhat[bx + i, by + j, bz + k, 1]
                    u2 = vhat[bx + i, by + j, bz + k, 2]
                    a0 += u0 * e1
                    a1 += u1 * e1
                    a2 += u2 * e1
                    b0 += u0 * e2
                    b1 += u1 * e2
                    b2 += u2 * e2
        w0 = a1 * b2 - a2 * b1
        w1 = a2 * b0 - a0 * b2
        w2 = a0 * b1 - a1 * b0
        lw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        E += wk[r] * lw
        if want_grad and lw > 0.0:
            h0 = w0 / lw
            h1 = w1 / lw
            h2 = w2 / lw
            # g1 = a2 × ŵ, g2 = ŵ × a1 (here a1 -> a, a2 -> b)
            g10 = wk[r] * (b1 * h2 - b2 * h1)
            g11 = wk[r] * (b2 * h0 - b0 * h2)
            g12 = wk[r] * (b0 * h1 - b1 * h0)
            g20 = wk[r] * (h1 * a2 - h2 * a1)
            g21 = wk[r] * (h2 * a0 - h0 * a2)
            g22 = wk[r] * (h0 * a1 - h1 * a0)
            for i in range(3):
                for j in range(3):
                    for k in range(3):
                        N0 = gx[i] * wy[j] * wz[k]
                        N1 = wx[i] * gy[j] * wz[k]
                        N2 = wx[i] * wy[j] * gz[k]
                        e1 = dt * (N0 * p0 + N1 * p1 + N2 * p2)
                        e2 = dt * (N0 * q0 + N1 * q1 + N2 * q2)
                        g = grad[bx + i, by + j, bz + k]
                        g[0] += g10 * e1 + g20 * e2
                        g[1] += g11 * e1 + g21 * e2
                        g[2] += g12 * e1 + g22 * e2
    return E


@njit(cache=True, inline="always")
def _skew(M, r0, c0, s, x0, x1, x2):
    """M[r0:r0+3, c0:c0+3] = s [x]× (the cross-product matrix, [x]× y = x × y)."""
    M[r0 + 0, c0 + 1] = -s * x2
    M[r0 + 0, c0 + 2] = s * x1
    M[r0 + 1, c0 + 0] = s * x2
    M[r0 + 1, c0 + 2] = -s * x0
    M[r0 + 2, c0 + 0] = -s * x1
    M[r0 + 2, c0 + 1] = s * x0


@njit(cache=True)
def _block3(a0, a1, a2, b0, b1, b2, wk, project, Hr):
    """Hr (6, 6) = ∂²(wk |a × b|)/∂(a, b)² with the definiteness fix ``project``: 0 none (exact),
    1 negative eigenvalues clamped to 0, 2 negative eigenvalues flipped (|λ|), 3 Gauss-Newton (the
    indefinite X term dropped); 4 the exact Hessian of the convex surrogate
    wk (|a|² + |b|² + 2 |a × b|)/4 (:data:`CONVEX`), i.e. ½ the area Hessian + ½ wk I₆ (PSD)."""
    w0 = a1 * b2 - a2 * b1
    w1 = a2 * b0 - a0 * b2
    w2 = a0 * b1 - a1 * b0
    lw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if lw <= 0.0:
        Hr[:, :] = 0.0
        if project == 4:
            for x in range(6):
                Hr[x, x] = 0.5 * wk
        return
    h = (w0 / lw, w1 / lw, w2 / lw)
    M = np.zeros((3, 6))
    _skew(M, 0, 0, -1.0, b0, b1, b2)
    _skew(M, 0, 3, 1.0, a0, a1, a2)
    P = np.empty((3, 3))
    for x in range(3):
        for y in range(3):
            P[x, y] = (1.0 if x == y else 0.0) - h[x] * h[y]
    c = wk / lw
    for x in range(6):
        for y in range(6):
            acc = 0.0
            for u in range(3):
                for v in range(3):
                    acc += M[u, x] * P[u, v] * M[v, y]
            Hr[x, y] = c * acc
    if project == 3:  # Gauss-Newton: drop the indefinite X term
        return
    X = np.zeros((6, 6))
    _skew(X, 0, 3, -wk, h[0], h[1], h[2])
    _skew(X, 3, 0, wk, h[0], h[1], h[2])
    for x in range(6):
        for y in range(6):
            Hr[x, y] += X[x, y]
    if project == 4:  # convex surrogate: ½ (exact area Hessian) + ½ wk I₆ (the Dirichlet part)
        for x in range(6):
            for y in range(6):
                Hr[x, y] *= 0.5
            Hr[x, x] += 0.5 * wk
        return
    if project == 1 or project == 2:
        lam, Q = np.linalg.eigh(Hr.copy())
        if lam[0] < 0.0:
            for x in range(6):
                for y in range(6):
                    acc = 0.0
                    for e in range(6):
                        le = lam[e] if project == 1 else abs(lam[e])
                        if le > 0.0:
                            acc += Q[x, e] * le * Q[y, e]
                    Hr[x, y] = acc


@njit(cache=True)
def hessian_blocks_3d(s, n, wk, origin, dx, dt, vhat, project):
    """Per-surface-particle Hessian blocks (R, 6, 6) [N] w.r.t. (a1, a2) = (F̂ t1, F̂ t2):

        H_r = k dA [Mᵀ (I − ŵŵᵀ) M / |w| + X],  M = [−[a2]×, [a1]×],  X = [[0, −[ŵ]×], [[ŵ]×, 0]],

    projected onto the PSD cone (negative eigenvalues set to zero) when ``project``.
    """
    inv_dx = 1.0 / dx
    R = s.shape[0]
    H = np.zeros((R, 6, 6))
    for r in range(R):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((s[r, 2] - origin[2]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
        a0, a1, a2 = p0, p1, p2
        b0, b1, b2 = q0, q1, q2
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    N0 = gx[i] * wy[j] * wz[k]
                    N1 = wx[i] * gy[j] * wz[k]
                    N2 = wx[i] * wy[j] * gz[k]
                    e1 = dt * (N0 * p0 + N1 * p1 + N2 * p2)
                    e2 = dt * (N0 * q0 + N1 * q1 + N2 * q2)
                    u0 = vhat[bx + i, by + j, bz + k, 0]
                    u1 = vhat[bx + i, by + j, bz + k, 1]
                    u2 = vhat[bx + i, by + j, bz + k, 2]
                    a0 += u0 * e1
                    a1 += u1 * e1
                    a2 += u2 * e1
                    b0 += u0 * e2
                    b1 += u1 * e2
                    b2 += u2 * e2
        w0 = a1 * b2 - a2 * b1
        w1 = a2 * b0 - a0 * b2
        w2 = a0 * b1 - a1 * b0
        lw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if lw <= 0.0:
            continue
        _block3(a0, a1, a2, b0, b1, b2, wk[r], project, H[r])
    return H


@njit(cache=True)
def hvp_3d(s, n, H, origin, dx, dt, dv, out):
    """out += (∂²Ψ/∂v̂²) dv with the (R, 6, 6) blocks of :func:`hessian_blocks_3d`; dv, out (nx, ny, nz, 3)."""
    inv_dx = 1.0 / dx
    da = np.empty(6)
    for r in range(s.shape[0]):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((s[r, 2] - origin[2]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        wz = (wz0, wz1, wz2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
        p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
        da[:] = 0.0
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    N0 = gx[i] * wy[j] * wz[k]
                    N1 = wx[i] * gy[j] * wz[k]
                    N2 = wx[i] * wy[j] * gz[k]
                    e1 = dt * (N0 * p0 + N1 * p1 + N2 * p2)
                    e2 = dt * (N0 * q0 + N1 * q1 + N2 * q2)
                    for c in range(3):
                        u = dv[bx + i, by + j, bz + k, c]
                        da[c] += u * e1
                        da[3 + c] += u * e2
        y = H[r] @ da
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    N0 = gx[i] * wy[j] * wz[k]
                    N1 = wx[i] * gy[j] * wz[k]
                    N2 = wx[i] * wy[j] * gz[k]
                    e1 = dt * (N0 * p0 + N1 * p1 + N2 * p2)
                    e2 = dt * (N0 * q0 + N1 * q1 + N2 * q2)
                    for c in range(3):
                        out[bx + i, by + j, bz + k, c] += y[c] * e1 + y[3 + c] * e2


PROJECT_MODES = {"none": 0, "clamp": 1, "abs": 2, "gauss-newton": 3, "convex": 4}
CONVEX = 4  # kernel code of the convex surrogate energy (module docstring, "Convex surrogate")


def project_mode(project) -> int:
    """Kernel code of a definiteness fix: True/"clamp" 1, False/"none" 0, "abs" 2, "gauss-newton" 3."""
    if isinstance(project, (bool, np.bool_)):
        return 1 if project else 0
    if project not in PROJECT_MODES:
        raise InputError(f"definiteness fix must be a bool or one of {sorted(PROJECT_MODES)}, got {project!r}")
    return PROJECT_MODES[project]


# ----------------------------------------------------------------------------------------------
# per-point form for solver.integrators.implicit.Problem: functions of L_r = ∇v̂(s_r), F̂_r = I + dt L_r


@njit(parallel=True, cache=True)
def surface_eval(L, n, wk, dt, want, project, psi, S, H):
    """Per surface particle: psi[r] = wk_r |cof(I + dt L_r) n_r| [J]; want ≥ 1: S[r] += ∂psi_r/∂L_r
    [J s] (= dt ∂psi/∂F̂: 2D dt wk â tᵀ; 3D dt wk [(a2 × ŵ) t1ᵀ + (ŵ × a1) t2ᵀ]); want ≥ 2: H[r] the
    Hessian block in a = F̂ t (2D, (R, 2, 2)) or (a1, a2) (3D, (R, 6, 6), PSD-projected if project).

    L : (R, d, d) [1/s] velocity gradients at the surface particles (``gather_grad`` of the implicit
    grid with the surface particles' stencil table); n : (R, d); wk : (R,) k_r dA_r [N].
    """
    R, d = n.shape
    for r in prange(R):     # independent per point: same bits on any thread count
        if d == 2:
            t0 = -n[r, 1]
            t1 = n[r, 0]
            a0 = t0 + dt * (L[r, 0, 0] * t0 + L[r, 0, 1] * t1)
            a1 = t1 + dt * (L[r, 1, 0] * t0 + L[r, 1, 1] * t1)
            la = math.sqrt(a0 * a0 + a1 * a1)
            psi[r] = wk[r] * la
            if la <= 0.0:
                if want >= 2:
                    H[r, :, :] = 0.0
                continue
            u0 = a0 / la
            u1 = a1 / la
            if want >= 1:
                c = dt * wk[r]
                S[r, 0, 0] += c * u0 * t0
                S[r, 0, 1] += c * u0 * t1
                S[r, 1, 0] += c * u1 * t0
                S[r, 1, 1] += c * u1 * t1
            if want >= 2:
                c = wk[r] / la
                H[r, 0, 0] = c * (1.0 - u0 * u0)
                H[r, 0, 1] = -c * u0 * u1
                H[r, 1, 0] = -c * u0 * u1
                H[r, 1, 1] = c * (1.0 - u1 * u1)
        else:
            p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
            a0 = p0 + dt * (L[r, 0, 0] * p0 + L[r, 0, 1] * p1 + L[r, 0, 2] * p2)
            a1 = p1 + dt * (L[r, 1, 0] * p0 + L[r, 1, 1] * p1 + L[r, 1, 2] * p2)
            a2 = p2 + dt * (L[r, 2, 0] * p0 + L[r, 2, 1] * p1 + L[r, 2, 2] * p2)
            b0 = q0 + dt * (L[r, 0, 0] * q0 + L[r, 0, 1] * q1 + L[r, 0, 2] * q2)
            b1 = q1 + dt * (L[r, 1, 0] * q0 + L[r, 1, 1] * q1 + L[r, 1, 2] * q2)
            b2 = q2 + dt * (L[r, 2, 0] * q0 + L[r, 2, 1] * q1 + L[r, 2, 2] * q2)
            w0 = a1 * b2 - a2 * b1
            w1 = a2 * b0 - a0 * b2
            w2 = a0 * b1 - a1 * b0
            lw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            cvx = project == CONVEX
            if cvx:   # wk (|a1|² + |a2|² + 2 |a1 × a2|)/4 = wk ((σ1 + σ2)/2)²
                psi[r] = wk[r] * (0.5 * lw + 0.25 * (a0 * a0 + a1 * a1 + a2 * a2 + b0 * b0 + b1 * b1 + b2 * b2))
            else:
                psi[r] = wk[r] * lw
            if want >= 2:
                _block3(a0, a1, a2, b0, b1, b2, wk[r], project, H[r])
            if want >= 1 and (lw > 0.0 or cvx):
                c = dt * wk[r]
                if lw > 0.0:
                    h0 = w0 / lw
                    h1 = w1 / lw
                    h2 = w2 / lw
                    g1 = (b1 * h2 - b2 * h1, b2 * h0 - b0 * h2, b0 * h1 - b1 * h0)
                    g2 = (h1 * a2 - h2 * a1, h2 * a0 - h0 * a2, h0 * a1 - h1 * a0)
                else:
                    g1 = (0.0, 0.0, 0.0)
                    g2 = (0.0, 0.0, 0.0)
                if cvx:
                    g1 = (0.5 * (g1[0] + a0), 0.5 * (g1[1] + a1), 0.5 * (g1[2] + a2))
                    g2 = (0.5 * (g2[0] + b0), 0.5 * (g2[1] + b1), 0.5 * (g2[2] + b2))
                tp = (p0, p1, p2)
                tq = (q0, q1, q2)
                for x in range(3):
                    for y in range(3):
                        S[r, x, y] += c * (g1[x] * tp[y] + g2[x] * tq[y])


@njit(cache=True)
def surface_hvp(dL, n, dt, H, dS):
    """dS[r] += ∂²psi_r/∂L_r² : dL_r with the blocks H of :func:`surface_eval` (want = 2).
    dL, dS : (R, d, d)."""
    R, d = n.shape
    da = np.empty(6)
    y = np.empty(6)
    for r in range(R):
        if d == 2:
            t0 = -n[r, 1]
            t1 = n[r, 0]
            d0 = dt * (dL[r, 0, 0] * t0 + dL[r, 0, 1] * t1)
            d1 = dt * (dL[r, 1, 0] * t0 + dL[r, 1, 1] * t1)
            y0 = H[r, 0, 0] * d0 + H[r, 0, 1] * d1
            y1 = H[r, 1, 0] * d0 + H[r, 1, 1] * d1
            dS[r, 0, 0] += dt * y0 * t0
            dS[r, 0, 1] += dt * y0 * t1
            dS[r, 1, 0] += dt * y1 * t0
            dS[r, 1, 1] += dt * y1 * t1
        else:
            p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
            for x in range(3):
                da[x] = dt * (dL[r, x, 0] * p0 + dL[r, x, 1] * p1 + dL[r, x, 2] * p2)
                da[3 + x] = dt * (dL[r, x, 0] * q0 + dL[r, x, 1] * q1 + dL[r, x, 2] * q2)
            for x in range(6):
                acc = 0.0
                for z in range(6):
                    acc += H[r, x, z] * da[z]
                y[x] = acc
            tp = (p0, p1, p2)
            tq = (q0, q1, q2)
            for x in range(3):
                for z in range(3):
                    dS[r, x, z] += dt * (y[x] * tp[z] + y[3 + x] * tq[z])


@njit(cache=True)
def surface_diag(idx, gw, n, dt, H, diag):
    """Node-diagonal d × d Hessian blocks of Ψ_σ, accumulated into diag (n_act, d, d) (block-Jacobi).

    idx (R, 3^d) int64 compact node index or −1, gw (R, 3^d, d) ∇N_i(s_r) [1/m]: the stencil table
    of the surface particles. With c = ∇N_i·t: 2D diag_i += dt² c² H_r; 3D diag_i += dt² [c1² H11 +
    c1 c2 (H12 + H21) + c2² H22]. Serial (deterministic).
    """
    R, d = n.shape
    ns = idx.shape[1]
    for r in range(R):
        if d == 2:
            t0 = -n[r, 1]
            t1 = n[r, 0]
            for s in range(ns):
                i = idx[r, s]
                if i < 0:
                    continue
                c = dt * (gw[r, s, 0] * t0 + gw[r, s, 1] * t1)
                c2 = c * c
                for x in range(2):
                    for z in range(2):
                        diag[i, x, z] += c2 * H[r, x, z]
        else:
            p0, p1, p2, q0, q1, q2 = _tangents(n[r, 0], n[r, 1], n[r, 2])
            for s in range(ns):
                i = idx[r, s]
                if i < 0:
                    continue
                c1 = dt * (gw[r, s, 0] * p0 + gw[r, s, 1] * p1 + gw[r, s, 2] * p2)
                c2 = dt * (gw[r, s, 0] * q0 + gw[r, s, 1] * q1 + gw[r, s, 2] * q2)
                for x in range(3):
                    for z in range(3):
                        diag[i, x, z] += (c1 * c1 * H[r, x, z] + c1 * c2 * (H[r, x, 3 + z] + H[r, 3 + x, z])
                                          + c2 * c2 * H[r, 3 + x, 3 + z])


@njit(cache=True)
def surface_stencil(s, origin, dx, shape, node_idx, idx, gw):
    """Stencil table of the surface particles over compact grid nodes (2D or 3D).

    s : (R, d) [m]; shape : (d,) int64 node counts; node_idx : (prod(shape),) int64 compact index of
    each node or −1 (inactive: its contribution is dropped, as for massless nodes in Hyde 2020).
    Fills idx (R, 3^d) int64 and gw (R, 3^d, d) ∇N_i(s_r) [1/m]; slot order a, b(, c) row-major.
    """
    R, d = s.shape
    inv_dx = 1.0 / dx
    for r in range(R):
        bx, fx, wx0, wx1, wx2, gx0, gx1, gx2 = _weights((s[r, 0] - origin[0]) * inv_dx)
        by, fy, wy0, wy1, wy2, gy0, gy1, gy2 = _weights((s[r, 1] - origin[1]) * inv_dx)
        wx = (wx0, wx1, wx2)
        wy = (wy0, wy1, wy2)
        gx = (gx0 * inv_dx, gx1 * inv_dx, gx2 * inv_dx)
        gy = (gy0 * inv_dx, gy1 * inv_dx, gy2 * inv_dx)
        if d == 2:
            q = 0
            for a in range(3):
                for b in range(3):
                    idx[r, q] = node_idx[(bx + a) * shape[1] + by + b]
                    gw[r, q, 0] = gx[a] * wy[b]
                    gw[r, q, 1] = wx[a] * gy[b]
                    q += 1
        else:
            bz, fz, wz0, wz1, wz2, gz0, gz1, gz2 = _weights((s[r, 2] - origin[2]) * inv_dx)
            wz = (wz0, wz1, wz2)
            gz = (gz0 * inv_dx, gz1 * inv_dx, gz2 * inv_dx)
            q = 0
            for a in range(3):
                for b in range(3):
                    for c in range(3):
                        idx[r, q] = node_idx[((bx + a) * shape[1] + by + b) * shape[2] + bz + c]
                        gw[r, q, 0] = gx[a] * wy[b] * wz[c]
                        gw[r, q, 1] = wx[a] * gy[b] * wz[c]
                        gw[r, q, 2] = wx[a] * wy[b] * gz[c]
                        q += 1


# L_r = Σ_s v[idx[r, s]] ⊗ gw[r, s] (R, d, d) [1/s] from compact node velocities v (n_act, d): the
# integrator's particle gather serves the surface points too (same table layout, parallel per point)
surface_gather = gather_grad


@njit(cache=True)
def surface_scatter(S, idx, gw, out):
    """out[i] += Σ_r S_r ∇N_i(s_r) over the compact nodes (serial, fixed order: deterministic; the 3D
    sums written out)."""
    R, ns = idx.shape
    d = out.shape[1]
    for r in range(R):
        if d == 3:
            s00, s01, s02 = S[r, 0, 0], S[r, 0, 1], S[r, 0, 2]
            s10, s11, s12 = S[r, 1, 0], S[r, 1, 1], S[r, 1, 2]
            s20, s21, s22 = S[r, 2, 0], S[r, 2, 1], S[r, 2, 2]
            for q in range(ns):
                i = idx[r, q]
                if i < 0:
                    continue
                g0 = gw[r, q, 0]
                g1 = gw[r, q, 1]
                g2 = gw[r, q, 2]
                out[i, 0] += s00 * g0 + s01 * g1 + s02 * g2
                out[i, 1] += s10 * g0 + s11 * g1 + s12 * g2
                out[i, 2] += s20 * g0 + s21 * g1 + s22 * g2
            continue
        for q in range(ns):
            i = idx[r, q]
            if i < 0:
                continue
            for a in range(d):
                acc = 0.0
                for b in range(d):
                    acc += S[r, a, b] * gw[r, q, b]
                out[i, a] += acc


class SurfaceTerm:
    """Ψ_σ in the per-point form that :class:`solver.integrators.implicit.Problem` uses for its other energies.

    The integrator builds a stencil table (idx, gw) for the surface particle positions s_r over its
    compact active nodes (:func:`surface_stencil`), gathers L_r = ∇v̂(s_r) (:func:`surface_gather`),
    calls :meth:`eval` / :meth:`hvp` here, and scatters ``S`` / ``dS`` back to node forces
    (:func:`surface_scatter`); :meth:`diag` adds the block-Jacobi diagonal. The gather is
    :func:`solver.grid.implicit_grid.gather_grad`; the scatter stays here (serial, fixed order: the surface
    points are not sorted into coloured blocks).

    n : (R, d) unit normals; dA : (R,) [m or m²]; k : (R,) or scalar [N/m]; dt [s].
    """

    def __init__(self, n, dA, k, dt, project=True):
        self.n = np.ascontiguousarray(n, np.float64)
        R, d = self.n.shape
        self.wk = np.ascontiguousarray(np.broadcast_to(np.asarray(k, np.float64), (R,))
                                       * np.broadcast_to(np.asarray(dA, np.float64), (R,)))
        self.dt = float(dt)
        self.project = project_mode(project)
        m = 2 if d == 2 else 6
        self.H = np.zeros((R, m, m))
        self.psi = np.zeros(R)
        self.S = np.zeros((R, d, d))

    def eval(self, L, want=1) -> float:
        """Σ_r psi_r [J]; want ≥ 1 fills ``self.S`` = ∂psi/∂L (R, d, d) [J s] (overwritten), want ≥ 2
        also caches the Hessian blocks for :meth:`hvp` / :meth:`diag`."""
        if want >= 1:
            self.S.fill(0.0)
        surface_eval(L, self.n, self.wk, self.dt, int(want), self.project, self.psi, self.S, self.H)
        return float(self.psi.sum())

    def hvp(self, dL, out=None):
        """∂²Ψ/∂L² : dL per point, (R, d, d); accumulated into ``out`` when given."""
        dS = np.zeros_like(self.S) if out is None else out
        surface_hvp(dL, self.n, self.dt, self.H, dS)
        return dS

    def diag(self, idx, gw, D):
        """Add the node-diagonal blocks to D (n_act, d, d) in place."""
        surface_diag(idx, gw, self.n, self.dt, self.H, D)
        return D


# ----------------------------------------------------------------------------------------------
# Python-facing energy object


class SurfaceEnergy:
    """Ψ_σ(v̂) for one step: value, gradient and (projected) Hessian-vector product (module docstring).

    Parameters
    ----------
    s : (R, d) surface particle positions s_r [m] at t^n
    n : (R, d) unit outward normals n_r
    dA : (R,) facet length [m] (2D) / area [m²] (3D)
    k : (R,) or scalar surface tension coefficient [N/m], frozen for the step
    origin : (d,) grid origin [m]; dx : grid spacing [m]; grid_shape : node counts (nx, ny[, nz])
    dt : time step [s]
    project : clamp negative eigenvalues of the 3D per-particle Hessian blocks (2D is PSD already)

    The interface every energy of the implicit integrator shares: ``value(vhat)``,
    ``gradient(vhat, out=None)``, ``value_and_gradient(vhat, out=None)``, ``linearize(vhat)`` then
    ``hvp(dv, out=None)``; ``out`` (when given) is accumulated into, so energies can be summed in place.
    Grid arrays are (nx, ny[, nz], d) float64 [m/s].
    """

    def __init__(self, s, n, dA, k, origin, dx, grid_shape, dt, project=True):
        self.s = np.ascontiguousarray(s, np.float64)
        self.n = np.ascontiguousarray(n, np.float64)
        R, d = self.s.shape
        if d not in (2, 3) or self.n.shape != (R, d):
            raise InputError(f"surface positions {self.s.shape} and normals {self.n.shape} must be (R, 2|3)")
        self.dA = np.ascontiguousarray(np.broadcast_to(np.asarray(dA, np.float64), (R,)))
        self.k = np.ascontiguousarray(np.broadcast_to(np.asarray(k, np.float64), (R,)))
        self.wk = self.k * self.dA
        self.origin = np.asarray(origin, np.float64)
        self.dx = float(dx)
        self.shape = tuple(int(v) for v in grid_shape) + (d,)
        if len(self.shape) != d + 1:
            raise InputError(f"grid shape {grid_shape} does not match {d}D surface particles")
        self.dt = float(dt)
        self.project = project_mode(project)
        if self.project == CONVEX:
            raise InputError("the convex surrogate is a per-point SurfaceTerm energy; SurfaceEnergy is the area")
        self.dim = d
        self.H = None
        self._check_inside()

    @classmethod
    def from_surface(cls, surf, grid, dt, project=True) -> "SurfaceEnergy":
        """From :class:`solver.surface.surface_particles.SurfaceParticles` and :class:`solver.state.GridSpec`."""
        return cls(surf.s, surf.n, surf.dA, surf.k, grid.origin, grid.dx, grid.shape, dt, project)

    def _check_inside(self):
        if not self.s.shape[0]:
            return
        lo = self.origin + 1.5 * self.dx
        hi = self.origin + (np.asarray(self.shape[:-1]) - 1) * self.dx - 1.5 * self.dx
        if (self.s < lo).any() or (self.s > hi).any():
            raise InputError("surface particles lie outside the grid's stencil margin (1.5 dx)")

    def _vec(self, a, name):
        a = np.asarray(a, np.float64)
        if a.shape != self.shape:
            raise InputError(f"{name} must have shape {self.shape}, got {a.shape}")
        return a

    def _kern(self, vhat, out, want):
        f = energy_grad_3d if self.dim == 3 else energy_grad_2d
        return f(self.s, self.n, self.wk, self.origin, self.dx, self.dt, vhat, out, want)

    def value(self, vhat) -> float:
        """Ψ_σ(v̂) [J]."""
        return float(self._kern(self._vec(vhat, "vhat"), np.zeros((1,) * (self.dim + 1)), False))

    def value_and_gradient(self, vhat, out=None):
        """(Ψ_σ [J], ∂Ψ_σ/∂v̂ [J s/m]); the gradient is added to ``out`` when given."""
        vhat = self._vec(vhat, "vhat")
        g = np.zeros(self.shape) if out is None else out
        return float(self._kern(vhat, g, True)), g

    def gradient(self, vhat, out=None):
        """∂Ψ_σ/∂v̂ (grid-shaped) [J s/m]; added to ``out`` when given."""
        return self.value_and_gradient(vhat, out)[1]

    def linearize(self, vhat) -> None:
        """Compute the per-surface-particle Hessian blocks at v̂ (PSD-projected in 3D if ``project``)."""
        vhat = self._vec(vhat, "vhat")
        if self.dim == 3:
            self.H = hessian_blocks_3d(self.s, self.n, self.wk, self.origin, self.dx, self.dt, vhat,
                                       self.project)
        else:
            self.H = hessian_blocks_2d(self.s, self.n, self.wk, self.origin, self.dx, self.dt, vhat)

    def hvp(self, dv, out=None):
        """(∂²Ψ_σ/∂v̂²) dv at the point of the last :meth:`linearize` [J s²/m² · m/s]; added to ``out``."""
        if self.H is None:
            raise InputError("SurfaceEnergy.hvp needs linearize(vhat) first")
        dv = self._vec(dv, "dv")
        y = np.zeros(self.shape) if out is None else out
        f = hvp_3d if self.dim == 3 else hvp_2d
        f(self.s, self.n, self.H, self.origin, self.dx, self.dt, dv, y)
        return y

    def explicit_force(self, out=None):
        """Grid force at the current configuration, f_i = −Σ_r k_r dA_r (I − n nᵀ) ∇N_i(s_r) [N]
        (= −(1/dt) ∂Ψ_σ/∂v̂ at v̂ = 0); subtracted into ``out`` when given (out += f)."""
        f = energy_grad_3d if self.dim == 3 else energy_grad_2d
        g = np.zeros(self.shape)
        f(self.s, self.n, self.wk, self.origin, self.dx, 1.0, np.zeros(self.shape), g, True)
        if out is None:
            return -g
        out -= g
        return out
