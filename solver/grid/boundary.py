"""Grid velocity update and boundary conditions: box walls and collider signed-distance grids.

Colliders are dense SDF arrays (negative inside, metres) sampled at ``origin + i * spacing``, looked
up trilinearly (bilinearly in 2D); the normal is the normalised gradient of the interpolant. Each step
the colliders are sampled once at the MPM grid nodes (union = minimum distance); the node update then
applies, for nodes inside a collider (φ ≤ 0) or in a box wall band (nodes up to and including the
wall plane, ``wall_cells`` cells inside the grid edge), to the velocity relative to the wall v_rel = v − v_c with n the wall normal and v_n = v_rel·n:

    sticky:   v_rel = 0
    slip:     v_rel ← v_rel − v_n n
    separate: v_rel ← v_rel − min(v_n, 0) n
    Coulomb friction (slip/separate, when v_n < 0): |v_t| ← max(0, |v_t| + μ v_n)

After advection, particles that ended inside a collider are projected to its surface along n and
lose their inward relative normal velocity, so no particle stays inside a collider.
"""
import numpy as np
from numba import njit, prange

STICKY = 0
SLIP = 1
SEPARATE = 2


@njit(cache=True, inline="always")
def _apply_bc(v0, v1, v2, c0, c1, c2, n0, n1, n2, kind, mu):
    """Boundary condition on velocity (v) against a wall moving at (c) with unit normal (n)."""
    r0 = v0 - c0
    r1 = v1 - c1
    r2 = v2 - c2
    if kind == STICKY:
        return c0, c1, c2
    vn = r0 * n0 + r1 * n1 + r2 * n2
    if kind == SEPARATE and vn >= 0.0:
        return v0, v1, v2
    t0 = r0 - vn * n0
    t1 = r1 - vn * n1
    t2 = r2 - vn * n2
    if mu > 0.0 and vn < 0.0:
        vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if vt > 0.0:
            s = max(0.0, 1.0 + mu * vn / vt)
            t0 *= s
            t1 *= s
            t2 *= s
    return c0 + t0, c1 + t1, c2 + t2


@njit(cache=True, inline="always")
def _sdf3(sdf, o0, o1, o2, h, x0, x1, x2):
    """Trilinear SDF value and (unnormalised) gradient at a point; far positive outside the grid."""
    nx, ny, nz = sdf.shape
    u0 = (x0 - o0) / h
    u1 = (x1 - o1) / h
    u2 = (x2 - o2) / h
    if u0 < 0.0 or u1 < 0.0 or u2 < 0.0 or u0 > nx - 1 or u1 > ny - 1 or u2 > nz - 1:
        return 1.0e30, 0.0, 0.0, 0.0
    i = min(int(u0), nx - 2)
    j = min(int(u1), ny - 2)
    k = min(int(u2), nz - 2)
    a = u0 - i
    b = u1 - j
    c = u2 - k
    s000 = sdf[i, j, k]
    s100 = sdf[i + 1, j, k]
    s010 = sdf[i, j + 1, k]
    s110 = sdf[i + 1, j + 1, k]
    s001 = sdf[i, j, k + 1]
    s101 = sdf[i + 1, j, k + 1]
    s011 = sdf[i, j + 1, k + 1]
    s111 = sdf[i + 1, j + 1, k + 1]
    e00 = s000 + a * (s100 - s000)
    e10 = s010 + a * (s110 - s010)
    e01 = s001 + a * (s101 - s001)
    e11 = s011 + a * (s111 - s011)
    f0 = e00 + b * (e10 - e00)
    f1 = e01 + b * (e11 - e01)
    phi = f0 + c * (f1 - f0)
    gx = ((1 - b) * (1 - c) * (s100 - s000) + b * (1 - c) * (s110 - s010)
          + (1 - b) * c * (s101 - s001) + b * c * (s111 - s011)) / h
    gy = ((1 - c) * (e10 - e00) + c * (e11 - e01)) / h
    gz = (f1 - f0) / h
    return phi, gx, gy, gz


@njit(cache=True, inline="always")
def _sdf2(sdf, o0, o1, h, x0, x1):
    """Bilinear SDF value and gradient at a point; far positive outside the grid."""
    nx, ny = sdf.shape
    u0 = (x0 - o0) / h
    u1 = (x1 - o1) / h
    if u0 < 0.0 or u1 < 0.0 or u0 > nx - 1 or u1 > ny - 1:
        return 1.0e30, 0.0, 0.0
    i = min(int(u0), nx - 2)
    j = min(int(u1), ny - 2)
    a = u0 - i
    b = u1 - j
    s00 = sdf[i, j]
    s10 = sdf[i + 1, j]
    s01 = sdf[i, j + 1]
    s11 = sdf[i + 1, j + 1]
    e0 = s00 + a * (s10 - s00)
    e1 = s01 + a * (s11 - s01)
    phi = e0 + b * (e1 - e0)
    gx = ((1 - b) * (s10 - s00) + b * (s11 - s01)) / h
    gy = (e1 - e0) / h
    return phi, gx, gy


@njit(parallel=True, cache=True)
def sample_collider_3d(sdf, sdf_origin, spacing, shift, cid, origin, dx, node_phi, node_n, node_id):
    """Union one collider into the node fields: where its φ at node x_i − shift is below node_phi.

    sdf : (sx, sy, sz); sdf_origin, shift, origin : (3,) [m]; node_phi : (nx, ny, nz) initialised to
    +inf; node_n : (nx, ny, nz, 3) unit normals; node_id : (nx, ny, nz) int32 collider index or −1.
    """
    nx, ny, nz = node_phi.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                phi, g0, g1, g2 = _sdf3(sdf, sdf_origin[0], sdf_origin[1], sdf_origin[2], spacing,
                                        origin[0] + i * dx - shift[0], origin[1] + j * dx - shift[1],
                                        origin[2] + k * dx - shift[2])
                if phi < node_phi[i, j, k]:
                    gn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                    if gn > 0.0:
                        node_phi[i, j, k] = phi
                        node_n[i, j, k, 0] = g0 / gn
                        node_n[i, j, k, 1] = g1 / gn
                        node_n[i, j, k, 2] = g2 / gn
                        node_id[i, j, k] = cid


@njit(parallel=True, cache=True)
def sample_collider_2d(sdf, sdf_origin, spacing, shift, cid, origin, dx, node_phi, node_n, node_id):
    """2D version of :func:`sample_collider_3d`."""
    nx, ny = node_phi.shape
    for i in prange(nx):
        for j in range(ny):
            phi, g0, g1 = _sdf2(sdf, sdf_origin[0], sdf_origin[1], spacing,
                                origin[0] + i * dx - shift[0], origin[1] + j * dx - shift[1])
            if phi < node_phi[i, j]:
                gn = np.sqrt(g0 * g0 + g1 * g1)
                if gn > 0.0:
                    node_phi[i, j] = phi
                    node_n[i, j, 0] = g0 / gn
                    node_n[i, j, 1] = g1 / gn
                    node_id[i, j] = cid


@njit(parallel=True, cache=True)
def grid_update_3d(G, dt, gravity, wall_cells, wall_kind, wall_mu, node_phi, node_n, node_id,
                   col_kind, col_mu, col_vel):
    """Momentum -> velocity, gravity, box walls and collider conditions on a 3D grid, in place.

    G : (nx, ny, nz, 4) [m_i, (m v)_i] in, [m_i, v_i] out (v = 0 at empty nodes).
    gravity : (3,) [m/s²]; wall_kind : −1 for no walls else STICKY/SLIP/SEPARATE; node fields from
    :func:`sample_collider_3d` (node_phi empty, shape (0, 0, 0), when there are no colliders);
    col_kind (nc,) int64, col_mu (nc,), col_vel (nc, 3) per collider.
    """
    nx, ny, nz = G.shape[0], G.shape[1], G.shape[2]
    has_col = node_phi.shape[0] == nx
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                m = G[i, j, k, 0]
                if m <= 0.0:
                    G[i, j, k, 1] = 0.0
                    G[i, j, k, 2] = 0.0
                    G[i, j, k, 3] = 0.0
                    continue
                v0 = G[i, j, k, 1] / m + dt * gravity[0]
                v1 = G[i, j, k, 2] / m + dt * gravity[1]
                v2 = G[i, j, k, 3] / m + dt * gravity[2]
                if has_col:
                    c = node_id[i, j, k]
                    if c >= 0 and node_phi[i, j, k] <= 0.0:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, col_vel[c, 0], col_vel[c, 1], col_vel[c, 2],
                                               node_n[i, j, k, 0], node_n[i, j, k, 1], node_n[i, j, k, 2],
                                               col_kind[c], col_mu[c])
                if wall_kind >= 0:
                    if i <= wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, wall_kind, wall_mu)
                    elif i >= nx - 1 - wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, wall_kind, wall_mu)
                    if j <= wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, wall_kind, wall_mu)
                    elif j >= ny - 1 - wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, wall_kind, wall_mu)
                    if k <= wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, wall_kind, wall_mu)
                    elif k >= nz - 1 - wall_cells:
                        v0, v1, v2 = _apply_bc(v0, v1, v2, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, wall_kind, wall_mu)
                G[i, j, k, 1] = v0
                G[i, j, k, 2] = v1
                G[i, j, k, 3] = v2


@njit(parallel=True, cache=True)
def grid_update_2d(G, dt, gravity, wall_cells, wall_kind, wall_mu, node_phi, node_n, node_id,
                   col_kind, col_mu, col_vel):
    """2D version of :func:`grid_update_3d`; G : (nx, ny, 3)."""
    nx, ny = G.shape[0], G.shape[1]
    has_col = node_phi.shape[0] == nx
    for i in prange(nx):
        for j in range(ny):
            m = G[i, j, 0]
            if m <= 0.0:
                G[i, j, 1] = 0.0
                G[i, j, 2] = 0.0
                continue
            v0 = G[i, j, 1] / m + dt * gravity[0]
            v1 = G[i, j, 2] / m + dt * gravity[1]
            v2 = 0.0
            if has_col:
                c = node_id[i, j]
                if c >= 0 and node_phi[i, j] <= 0.0:
                    v0, v1, v2 = _apply_bc(v0, v1, 0.0, col_vel[c, 0], col_vel[c, 1], 0.0,
                                           node_n[i, j, 0], node_n[i, j, 1], 0.0, col_kind[c], col_mu[c])
            if wall_kind >= 0:
                if i <= wall_cells:
                    v0, v1, v2 = _apply_bc(v0, v1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, wall_kind, wall_mu)
                elif i >= nx - 1 - wall_cells:
                    v0, v1, v2 = _apply_bc(v0, v1, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, wall_kind, wall_mu)
                if j <= wall_cells:
                    v0, v1, v2 = _apply_bc(v0, v1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, wall_kind, wall_mu)
                elif j >= ny - 1 - wall_cells:
                    v0, v1, v2 = _apply_bc(v0, v1, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, wall_kind, wall_mu)
            G[i, j, 1] = v0
            G[i, j, 2] = v1


@njit(parallel=True, cache=True)
def project_particles_3d(sdf, sdf_origin, spacing, shift, vel, x, v):
    """Push particles inside one collider back to its surface and drop inward relative velocity.

    Returns the number of particles moved. x, v : (N, 3); vel : (3,) collider velocity [m/s].
    """
    n = x.shape[0]
    moved = 0
    for p in prange(n):
        phi, g0, g1, g2 = _sdf3(sdf, sdf_origin[0], sdf_origin[1], sdf_origin[2], spacing,
                                x[p, 0] - shift[0], x[p, 1] - shift[1], x[p, 2] - shift[2])
        if phi < 0.0:
            gn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            if gn > 0.0:
                n0 = g0 / gn
                n1 = g1 / gn
                n2 = g2 / gn
                x[p, 0] -= phi * n0
                x[p, 1] -= phi * n1
                x[p, 2] -= phi * n2
                vn = (v[p, 0] - vel[0]) * n0 + (v[p, 1] - vel[1]) * n1 + (v[p, 2] - vel[2]) * n2
                if vn < 0.0:
                    v[p, 0] -= vn * n0
                    v[p, 1] -= vn * n1
                    v[p, 2] -= vn * n2
                moved += 1
    return moved


@njit(parallel=True, cache=True)
def project_particles_2d(sdf, sdf_origin, spacing, shift, vel, x, v):
    """2D version of :func:`project_particles_3d`."""
    n = x.shape[0]
    moved = 0
    for p in prange(n):
        phi, g0, g1 = _sdf2(sdf, sdf_origin[0], sdf_origin[1], spacing, x[p, 0] - shift[0],
                            x[p, 1] - shift[1])
        if phi < 0.0:
            gn = np.sqrt(g0 * g0 + g1 * g1)
            if gn > 0.0:
                n0 = g0 / gn
                n1 = g1 / gn
                x[p, 0] -= phi * n0
                x[p, 1] -= phi * n1
                vn = (v[p, 0] - vel[0]) * n0 + (v[p, 1] - vel[1]) * n1
                if vn < 0.0:
                    v[p, 0] -= vn * n0
                    v[p, 1] -= vn * n1
                moved += 1
    return moved


@njit(parallel=True, cache=True)
def project_box(x, v, lo, hi, kind):
    """Keep particles inside the box walls [lo, hi] (d,) [m]: positions beyond a wall plane are moved
    onto it and the velocity component into the wall is removed (all of it for sticky walls).
    Returns the number of particles moved."""
    n, d = x.shape
    moved = 0
    for p in prange(n):
        hit = 0
        for a in range(d):
            if x[p, a] < lo[a]:
                x[p, a] = lo[a]
                if v[p, a] < 0.0:
                    v[p, a] = 0.0
                hit = 1
            elif x[p, a] > hi[a]:
                x[p, a] = hi[a]
                if v[p, a] > 0.0:
                    v[p, a] = 0.0
                hit = 1
        if hit == 1 and kind == STICKY:
            for a in range(d):
                v[p, a] = 0.0
        moved += hit
    return moved
