"""Backward-Euler diffusion of one particle scalar on the MPM grid (temperature or concentration).

For a scalar u carried by the particles (temperature T [K], or the solute mass fraction c [1]) with
capacity weights w_p (m_p c_p [J/K] for T, m_p [kg] for c) and conductances g_p = V_p κ_p (V_p the
current volume [m³], κ_p the conductivity [W/(m K)]; for c: m_p D_p, so that the flux is ρ D ∇c),
one step of length dt solves, over the grid nodes i touched by the particles or the boundary points,

    (M/dt + K + R) u = M ũ/dt + f,                                         (1)

    M_ii = Σ_p w_p N_i(x_p)                    lumped capacity [J/K]
    ũ_i  = Σ_p w_p N_i(x_p) u_p / M_ii        the particles' value on the grid (P2G)
    K_ij = Σ_p g_p ∇N_i(x_p)·∇N_j(x_p)         conduction by particle quadrature [W/K]
    R_ij = Σ_r β_r N_i(y_r) N_j(y_r)           Robin exchange at boundary points y_r, β_r = h_r dA_r [W/K]
    f_i  = Σ_r N_i(y_r) (β_r u∞_r + q_r dA_r) + Σ_p N_i(x_p) V_p s_p

with N_i the quadratic B-spline of :mod:`solver.grid.transfer`, u∞_r the exchange (ambient, wall)
value, q_r a prescribed flux into the liquid [W/m²] (Neumann) and s_p a volumetric source [W/m³].
The matrix is symmetric positive definite on the nodes with M_ii > 0 or a Robin point; it is never
formed: :func:`apply` is one fused gather/scatter over the particles (race-free coloured blocks of
:func:`solver.grid.transfer.sort_particles`, so bit-identical for any thread count) plus a serial
loop over the boundary points. :func:`pcg` is a compiled Jacobi-preconditioned conjugate gradient
started from ũ; it ends with the exact minimisation of the quadratic energy along the constant
vector 1 (K 1 = 0), u ← u + Σ_i r_i / Σ_i (A 1)_i, after which Σ_i r_i = 0 to round-off, i.e. the
discrete balance

    Σ_i M_ii (u_i − ũ_i) = dt [Σ_r (β_r (u∞_r − u(y_r)) + q_r dA_r) + Σ_p V_p s_p]        (2)

holds to round-off whatever the CG tolerance (insulated: Σ_p w_p u_p is conserved exactly).

G2P (:func:`g2p`) is FLIP on the resolved part and PIC on the sub-grid part: with r_p = u_p − Σ_i
N_i(x_p) ũ'_i the particle's part that the grid does not hold (ũ' the P2G values sharpened towards the
particles' L2 projection onto the B-spline space, :func:`subgrid_part`),

    u_p ← u_p + Σ_i N_i(x_p) (u_i − ũ_i) − φ_p r_p,     φ_p = 1 − exp(−c α_p dt / dx²),           (3)

α_p the particle's diffusivity [m²/s] and c = π² by default (``HeatSettings.subgrid_relaxation``): the
sub-grid part decays at the rate of the finest grid mode (wavelength 2 dx), the resolved part by the
grid solve alone. Each part conserves Σ_p w_p u_p (Σ_p w_p N_i(x_p) = M_ii and Σ_p w_p r_p = 0; where φ differs between
materials, the capacity-weighted mean of φ_p r_p is taken out of it).
Plain FLIP (φ = 0) keeps a sharp initial jump's sub-grid part forever (measured: a c step 0.19 off
erf at particles next to it after diffusing over 8 dx); plain PIC (u_p ← Σ_i N_i u_i, every step)
smooths resolved modes like a numerical diffusivity dx²/(4 dt), far above any liquid's at the
momentum solve's steps; the sharpening (2 iterations) leaves a resolved mode of wavenumber k only a
part (k² dx²/4)³ of itself in r, so (3) does not smooth it (docs/validation/heat.md).
With ``bounds`` (:func:`g2p`) each particle's new value is kept within the range of the old values
and the boundary values (or at its PIC value Σ_i N_i(x_p) u_i where that lies beyond), the
corrections taken off balanced so that Σ_p w_p u_p still changes by exactly (2): a discrete
maximum principle (FLIP increments alone drove an evaporating c below 0 and a sourceless c above its
initial maximum; bounds between a particle's old and PIC values instead limited half the particles
of a cooling slab and put its centre 3.6 % off the series).

Shapes: N particles, B boundary points, n active nodes, S = 3^d stencil slots; arrays float64.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from solver.errors import StepFailure
from solver.grid import implicit_grid, transfer


@njit(cache=True)
def mark_nodes(x, origin, inv_dx, shape, mark):
    """mark[flat node] = True for every node of the quadratic B-spline stencil of each point x (P, d)
    [m] (origin (d,) [m], shape (d,) int64 node counts, mark (prod shape,) bool). Serial."""
    d = x.shape[1]
    for p in range(x.shape[0]):
        b0 = int(np.floor((x[p, 0] - origin[0]) * inv_dx - 0.5))
        b1 = int(np.floor((x[p, 1] - origin[1]) * inv_dx - 0.5))
        if d == 2:
            for a in range(3):
                for b in range(3):
                    mark[(b0 + a) * shape[1] + b1 + b] = True
        else:
            b2 = int(np.floor((x[p, 2] - origin[2]) * inv_dx - 0.5))
            for a in range(3):
                for b in range(3):
                    for c in range(3):
                        mark[((b0 + a) * shape[1] + b1 + b) * shape[2] + b2 + c] = True


@njit(parallel=True, cache=True)
def conduct(u, idx, gw, g, order, starts, blocks, color_ptr, out, diag):
    """out_i += (K u)_i = Σ_p g_p ∇N_i(x_p)·(Σ_j u_j ∇N_j(x_p)) [W] for node values u (n,); with
    ``diag`` instead out_i += K_ii = Σ_p g_p |∇N_i(x_p)|² (u unread).

    idx (N, S) compact node per stencil slot (−1: none), gw (N, S, d) ∇N [1/m], g (N,) conductances
    [W m/K]; order/starts/blocks/color_ptr from :func:`solver.grid.transfer.sort_particles` of the same
    positions (blocks of one colour write disjoint nodes: race-free, fixed order)."""
    ns = idx.shape[1]
    d = gw.shape[2]
    for c in range(color_ptr.shape[0] - 1):
        for bb in prange(color_ptr[c], color_ptr[c + 1]):
            k = blocks[bb]
            for j in range(starts[k], starts[k + 1]):
                p = order[j]
                gp = g[p]
                if gp == 0.0:
                    continue
                q0 = 0.0
                q1 = 0.0
                q2 = 0.0
                if not diag:
                    for s in range(ns):
                        i = idx[p, s]
                        if i < 0:
                            continue
                        ui = u[i]
                        q0 += ui * gw[p, s, 0]
                        q1 += ui * gw[p, s, 1]
                        if d == 3:
                            q2 += ui * gw[p, s, 2]
                for s in range(ns):
                    i = idx[p, s]
                    if i < 0:
                        continue
                    g0 = gw[p, s, 0]
                    g1 = gw[p, s, 1]
                    g2 = gw[p, s, 2] if d == 3 else 0.0
                    if diag:
                        out[i] += gp * (g0 * g0 + g1 * g1 + g2 * g2)
                    else:
                        out[i] += gp * (q0 * g0 + q1 * g1 + q2 * g2)


@njit(cache=True)
def spread(ridx, rw, val, out, power):
    """out_i += Σ_r val_r N_i(y_r)^power over boundary points r (ridx/rw (B, S) their stencil nodes
    and weights, val (B,)): power 1 a point load (val = β_r u∞_r + q_r dA_r: the right side), power 2
    with val = β the diagonal R_ii. Serial (fixed order)."""
    ns = ridx.shape[1]
    for r in range(ridx.shape[0]):
        v = val[r]
        if v == 0.0:
            continue
        for s in range(ns):
            i = ridx[r, s]
            if i >= 0:
                out[i] += v * (rw[r, s] if power == 1 else rw[r, s] * rw[r, s])


@njit(cache=True)
def robin(u, ridx, rw, beta, out):
    """out_i += (R u)_i = Σ_r β_r N_i(y_r) u(y_r), u(y_r) = Σ_j N_j(y_r) u_j; beta (B,) [W/K]."""
    ns = ridx.shape[1]
    flux = np.zeros(ridx.shape[0])
    for r in range(ridx.shape[0]):
        if beta[r] != 0.0:
            ur = 0.0
            for s in range(ns):
                if ridx[r, s] >= 0:
                    ur += rw[r, s] * u[ridx[r, s]]
            flux[r] = beta[r] * ur
    spread(ridx, rw, flux, out, 1)


@njit(cache=True)
def apply(u, mdt, idx, gw, g, order, starts, blocks, color_ptr, ridx, rw, beta, out):
    """out = A u = (M/dt + K + R) u of equation (1); mdt (n,) = M_ii/dt [W/K]."""
    for i in range(u.shape[0]):
        out[i] = mdt[i] * u[i]
    conduct(u, idx, gw, g, order, starts, blocks, color_ptr, out, False)
    robin(u, ridx, rw, beta, out)


@njit(cache=True)
def _dot(a, b):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def pcg(b, mdt, idx, gw, g, order, starts, blocks, color_ptr, ridx, rw, beta, inv_diag, u, rtol, maxit):
    """Solve A u = b (equation (1)) in place from the initial guess u (n,) by Jacobi-preconditioned CG
    (inv_diag (n,) = 1/A_ii, 0 on empty rows), until |r|₂ ≤ rtol |r₀|₂ or ``maxit`` iterations; then
    the exact line minimisation along the constant vector (module docstring), so that Σ_i r_i = 0.
    Returns (iterations, |r|₂ / |r₀|₂ before that correction). Serial sums: deterministic."""
    n = b.shape[0]
    r = np.empty(n)
    z = np.empty(n)
    pdir = np.empty(n)
    q = np.empty(n)
    apply(u, mdt, idx, gw, g, order, starts, blocks, color_ptr, ridx, rw, beta, q)
    for i in range(n):
        r[i] = b[i] - q[i]
    r0 = np.sqrt(_dot(r, r))
    it = 0
    rel = 0.0
    if r0 > 0.0:
        for i in range(n):
            z[i] = inv_diag[i] * r[i]
            pdir[i] = z[i]
        rz = _dot(r, z)
        while it < maxit:
            apply(pdir, mdt, idx, gw, g, order, starts, blocks, color_ptr, ridx, rw, beta, q)
            pq = _dot(pdir, q)
            if not pq > 0.0:
                break
            alpha = rz / pq
            for i in range(n):
                u[i] += alpha * pdir[i]
                r[i] -= alpha * q[i]
            it += 1
            rel = np.sqrt(_dot(r, r)) / r0
            if rel <= rtol:
                break
            for i in range(n):
                z[i] = inv_diag[i] * r[i]
            rz_new = _dot(r, z)
            bet = rz_new / rz
            rz = rz_new
            for i in range(n):
                pdir[i] = z[i] + bet * pdir[i]
    # exact minimisation along 1: the true residual's sum over (A 1)'s sum = Σ M/dt + Σ β (K 1 = 0)
    apply(u, mdt, idx, gw, g, order, starts, blocks, color_ptr, ridx, rw, beta, q)
    num = 0.0
    for i in range(n):
        num += b[i] - q[i]
    den = 0.0
    for i in range(n):
        den += mdt[i]
    for k in range(beta.shape[0]):
        den += beta[k]
    if den > 0.0:
        shift = num / den
        for i in range(n):
            u[i] += shift
    return it, rel


@njit(parallel=True, cache=True)
def g2p(u_new, u_old, idx, w, relax, active, vals, cap, lo, hi):
    """vals_p ← the particles' new values (equation (3)) for the particles with active_p; idx/w (N, S)
    their stencil nodes and weights, relax_p = φ_p r_p, cap (N,) the capacity weights w_p.

    The FLIP update u_p^F = u_p + Σ_s w_ps (u_new − u_old)_i − relax_p, bounded by [lo, hi] (the range
    the exact solution keeps: the particles' old values and the boundary values; ±inf: unbounded,
    then this is plain FLIP). Bounded, the update is split as u_p^F = u_p^P + d_p, u_p^P = Σ_s w_ps
    u_new_i the PIC value and d_p the correction (Σ_p w_p d_p = 0 up to round-off: both conserve
    Σ_p w_p u_p, equation (2)), and the particle takes u_p^P + θ_p d_p with the largest θ_p ∈ [0, 1]
    that keeps it within [a_p, b_p] = [min(lo, u_p^P), max(hi, u_p^P)]. What the limited particles
    could not take, e_p = w_p (u_p^F − u_p), is handed back locally: scattered to the nodes of their
    stencils, E_i = Σ_p N_i(x_p) e_p, and from each node to the particles of its support in proportion
    to N_i(x_q) w_q (b_q − u_q) (E_i > 0) or N_i(x_q) w_q (u_q − a_q) (E_i < 0), at most their room, so
    no particle leaves its bounds; what a node's support has no room for is spread over every
    particle's remaining room. Σ_p w_p u_p changes by exactly Σ_i M_ii (u_new − u_old)_i, the exchange of
    equation (2), to round-off, and the excess stays where it arose (a global balance instead moved an
    evaporating contact line's deficit into the whole pool). Particles keep the FLIP value's bits when
    nothing is limited.

    Returns (particles limited, the capacity-weighted amount spread globally) ((0, 1.0) when none
    is limited). Serial loops: deterministic."""
    n = idx.shape[0]
    ns = idx.shape[1]
    uf = np.empty(n)
    up = np.empty(n)
    theta = np.ones(n)
    for p in prange(n):
        if not active[p]:
            continue
        du = 0.0
        pic = 0.0
        for s in range(ns):
            i = idx[p, s]
            if i < 0:
                continue
            du += w[p, s] * (u_new[i] - u_old[i])
            pic += w[p, s] * u_new[i]
        f = vals[p] + du - relax[p]
        uf[p] = f
        up[p] = pic
        a = min(lo, pic)
        b = max(hi, pic)
        if f > b:
            theta[p] = (b - pic) / (f - pic)
        elif f < a:
            theta[p] = (a - pic) / (f - pic)
    limited = 0
    if lo > -np.inf or hi < np.inf:
        for p in range(n):
            if active[p] and theta[p] < 1.0:
                limited += 1
    if limited == 0:
        for p in prange(n):
            if active[p]:
                vals[p] = uf[p]
        return 0, 1.0
    # each limited particle's excess e_p = w_p (u_F − u_lim) goes to the nodes of its stencil (by N_i)
    # and from each node to the particles of its support with room towards their bound, in proportion
    # to N_i w_q room_q; serial loops: a fixed order, the same bits on any thread count
    nn = u_new.shape[0]
    ul = np.empty(n)
    la = np.empty(n)
    lb = np.empty(n)
    E = np.zeros(nn)
    Rup = np.zeros(nn)
    Rdn = np.zeros(nn)
    for p in range(n):
        if not active[p]:
            continue
        a = min(lo, up[p])
        b = max(hi, up[p])
        v = uf[p]
        if theta[p] < 1.0:
            v = min(max(up[p] + theta[p] * (uf[p] - up[p]), a), b)
        ul[p] = v
        la[p] = a
        lb[p] = b
        e = cap[p] * (uf[p] - v)
        ru = cap[p] * (b - v)
        rd = cap[p] * (v - a)
        for s in range(ns):
            i = idx[p, s]
            if i < 0:
                continue
            E[i] += w[p, s] * e
            Rup[i] += w[p, s] * ru
            Rdn[i] += w[p, s] * rd
    left = 0.0         # what a node's support had no room for
    for i in range(nn):
        if E[i] > 0.0:
            f = min(1.0, E[i] / Rup[i]) if Rup[i] > 0.0 else 0.0
            left += E[i] - f * Rup[i]
            E[i] = f
        elif E[i] < 0.0:
            f = min(1.0, -E[i] / Rdn[i]) if Rdn[i] > 0.0 else 0.0
            left += E[i] + f * Rdn[i]
            E[i] = -f
    room_up = 0.0
    room_dn = 0.0
    for p in range(n):
        if not active[p]:
            continue
        gu = 0.0
        gd = 0.0
        for s in range(ns):
            i = idx[p, s]
            if i < 0:
                continue
            if E[i] > 0.0:
                gu += w[p, s] * E[i]
            else:
                gd -= w[p, s] * E[i]
        v = min(max(ul[p] + gu * (lb[p] - ul[p]) - gd * (ul[p] - la[p]), la[p]), lb[p])
        vals[p] = v
        room_up += cap[p] * (lb[p] - v)
        room_dn += cap[p] * (v - la[p])
    # the rest (rare: supports without room) over every particle's remaining room
    if left > 0.0 and room_up > 0.0:
        g = min(1.0, left / room_up)
        for p in range(n):
            if active[p]:
                vals[p] += g * (lb[p] - vals[p])
    elif left < 0.0 and room_dn > 0.0:
        g = min(1.0, -left / room_dn)
        for p in range(n):
            if active[p]:
                vals[p] -= g * (vals[p] - la[p])
    return limited, left


SHARPEN = 2
"""Iterations of the grid values' sharpening towards the particles' L2 projection (module docstring)."""


def subgrid_part(u, w_eff, has_m, M, ut, idx, w, order, starts, blocks, color_ptr, iterations=SHARPEN):
    """The particles' sub-grid part r_p = u_p − Σ_i N_i(x_p) ũ_i, with ũ the lumped P2G values ``ut``
    sharpened by ``iterations`` steps ũ ← ũ + M⁻¹ Σ_p w_p N_i(x_p) r_p (Jacobi iterations towards the
    L2 projection onto the B-spline space; each keeps Σ_i M_ii ũ_i = Σ_p w_p u_p, so Σ_p w_p r_p = 0).
    A resolved mode of wavenumber k keeps a part (k² dx² / 4)^(iterations + 1) of itself in r."""
    n = u.shape[0]
    g = ut.copy()
    inv_m = np.where(has_m, 1.0 / np.where(has_m, M, 1.0), 0.0)
    at = np.empty((n, 1))
    for _ in range(iterations + 1):
        implicit_grid.interp_nodes(np.ascontiguousarray(g[:, None]), idx, w, at)
        r = u - at[:, 0]
        if _ == iterations:
            break
        acc = np.zeros((g.shape[0], 1))
        implicit_grid.scatter_weighted(w_eff, np.ascontiguousarray(r[:, None]), idx, w, order, starts, blocks,
                                       color_ptr, acc)
        g += inv_m * acc[:, 0]
    return r


def diffuse(grid, x, weight, cond, u, dt, points=None, beta=None, load=None, source=None, phi=0.0,
            rtol=1.0e-8, maxit=2000, bounds=None) -> dict:
    """One backward-Euler step of equation (1) for the particle values u (N,), in place.

    grid : :class:`solver.state.GridSpec`; x (N, d) [m] the particles' positions; weight (N,) w_p
    (≤ 0: the particle takes no part: no capacity, no conduction, its value unchanged); cond (N,) g_p
    = V_p κ_p; dt [s]; points (B, d) boundary points y_r [m] with beta (B,) β_r = h_r dA_r and load
    (B,) β_r u∞_r + q_r dA_r; source (N,) V_p s_p (in u's unit times w's per second, W for heat);
    phi : the sub-grid relaxation φ_p of equation (3), a number or (N,); rtol, maxit : the CG stopping
    rule (relative to the residual of the initial guess ũ); bounds : None (plain G2P), or (lo, hi)
    the boundary values the solution can reach (−inf / inf: a side without bound, e.g. under a
    prescribed flux); the particles' new values are then kept within [min(lo, min u), max(hi, max u)]
    over the taking-part particles' old values u (:func:`g2p`: the maximum principle, conservative).

    Returns {"cg": iterations, "residual": relative CG residual, "nodes": active nodes, "point_flux":
    (B,) each boundary point's exchange β_r (u∞_r − u(y_r)) + q_r dA_r with the solved u (into the
    liquid; W for heat, kg/s for c: the terms of equation (2)), "exchanged": dt Σ (point_flux + V_p s_p)
    (J, kg: what Σ_p w_p u_p gained this step, to round-off), "limited": particles whose update
    :func:`g2p` limited}.
    """
    x = np.ascontiguousarray(x, np.float64)
    n, d = x.shape
    dx = float(grid.dx)
    origin = np.asarray(grid.origin, np.float64)
    shape = np.asarray(grid.shape, np.int64)
    inv_dx = 1.0 / dx
    weight = np.ascontiguousarray(weight, np.float64)
    active = weight > 0.0
    cond = np.where(active, np.ascontiguousarray(cond, np.float64), 0.0)
    w_eff = np.where(active, weight, 0.0)
    if points is None or len(points) == 0:
        points = np.zeros((0, d))
        beta = np.zeros(0)
        load = np.zeros(0)
    points = np.ascontiguousarray(points, np.float64)
    beta = np.ascontiguousarray(beta, np.float64)
    load = np.ascontiguousarray(load, np.float64)
    mark = np.zeros(int(np.prod(shape)), np.bool_)
    mark_nodes(np.ascontiguousarray(x[active]), origin, inv_dx, shape, mark)
    node_idx = np.cumsum(mark, dtype=np.int64) - 1
    node_idx[~mark] = -1
    nn = int(mark.sum())
    S = 3 ** d
    stencil = implicit_grid.stencil_3d if d == 3 else implicit_grid.stencil_2d
    idx = np.empty((n, S), np.int64)
    gw = np.empty((n, S, d))
    w = np.empty((n, S))
    stencil(x, origin, dx, shape, node_idx, idx, gw, w)
    nb = points.shape[0]
    ridx = np.empty((nb, S), np.int64)
    rw = np.empty((nb, S))
    stencil(points, origin, dx, shape, node_idx, ridx, np.empty((nb, S, d)), rw)
    # a boundary point's stencil nodes without capacity are left out and its weights renormalised:
    # with them in, those nodes (rows of R alone, singular) took T∞ and the points' flux vanished
    # (a still disc cooled 8 % too slowly, docs/validation/heat.md)
    rw[ridx < 0] = 0.0
    wsum = rw.sum(axis=1)
    ok = wsum > 0.0
    rw[ok] /= wsum[ok, None]
    beta = np.where(ok, beta, 0.0)
    load = np.where(ok, load, 0.0)
    order, starts, blocks, color_ptr = transfer.sort_particles(x, origin, inv_dx, shape, transfer.BLOCK)
    cols = np.ones((n, 2))
    cols[:, 1] = u
    grid_sums = np.zeros((nn, 2))
    implicit_grid.scatter_weighted(w_eff, cols, idx, w, order, starts, blocks, color_ptr, grid_sums)
    M = grid_sums[:, 0]
    has_m = M > 0.0
    ut = np.where(has_m, grid_sums[:, 1] / np.where(has_m, M, 1.0), 0.0)
    mdt = M / dt
    b = mdt * ut
    spread(ridx, rw, load, b, 1)
    if source is not None:     # Σ_p N_i(x_p) V_p s_p
        src_nodes = np.zeros((nn, 1))
        implicit_grid.scatter_weighted(np.where(active, np.asarray(source, np.float64), 0.0), np.ones((n, 1)), idx,
                                       w, order, starts, blocks, color_ptr, src_nodes)
        b += src_nodes[:, 0]
    diag = mdt.copy()
    conduct(mdt, idx, gw, cond, order, starts, blocks, color_ptr, diag, True)
    spread(ridx, rw, beta, diag, 2)
    inv_diag = np.where(diag > 0.0, 1.0 / np.where(diag > 0.0, diag, 1.0), 0.0)
    u0 = np.where(has_m, ut, b * inv_diag)
    unew = u0.copy()
    it, rel = pcg(b, mdt, idx, gw, cond, order, starts, blocks, color_ptr, ridx, rw, beta, inv_diag, unew,
                  float(rtol), int(maxit))
    if not np.isfinite(unew).all():
        raise StepFailure("the diffusion solve gave non-finite values")
    phi_a = np.ascontiguousarray(np.broadcast_to(np.asarray(phi, np.float64), (n,)))
    relax = np.zeros(n)
    if phi_a.any():
        relax = np.where(active, phi_a * subgrid_part(u, w_eff, has_m, M, ut, idx, w, order, starts, blocks,
                                                      color_ptr), 0.0)
        if np.ptp(phi_a[active]) > 0.0:
            # Σ_p w_p r_p = 0 but Σ_p w_p φ_p r_p need not be where φ varies (several materials): its
            # capacity-weighted mean is taken out, so Σ_p w_p u_p stays exact
            relax = np.where(active, relax - float((w_eff * relax).sum()) / float(w_eff.sum()), 0.0)
    lo, hi = -np.inf, np.inf
    if bounds is not None and active.any():
        lo = min(float(bounds[0]), float(u[active].min()))
        hi = max(float(bounds[1]), float(u[active].max()))
    limited, _ = g2p(unew, u0, idx, w, relax, active, u, w_eff, lo, hi)
    at_points = (rw * np.where(ridx >= 0, unew[np.maximum(ridx, 0)], 0.0)).sum(axis=1)
    point_flux = load - beta * at_points
    gain = float(point_flux.sum())
    if source is not None:
        gain += float(np.where(active, np.asarray(source, np.float64), 0.0).sum())
    return {"cg": int(it), "residual": float(rel), "nodes": nn, "point_flux": point_flux,
            "exchanged": dt * gain, "limited": int(limited)}
