"""Wall and collider constraints of the implicit solve as per-node projectors (compiled).

A constrained active node i carries an orthogonal projector P_i (d, d) onto its free directions and the
fixed part (I − P_i) v_c [m/s] of the wall velocity (docs/architecture.md §2, "Boundaries inside the
solve"; :mod:`solver.integrators.implicit`). The constraints are collected as a list, one entry per (node, wall)
pair with the wall's unit normal n (pointing into the liquid), kind (sticky / slip / separate), Coulomb
μ and velocity v_c; a node with several entries gets P = I − Q Qᵀ, Q the Gram–Schmidt orthonormal
basis of its normals in list order (sticky anywhere: P = 0).

* :func:`box_wall_constraints` — the entries of the box walls for the active nodes inside the wall
  band (``wall_cells`` nodes from each face, the face node included), in node order;
* :func:`assemble_projectors` — P, (I − P) v_c, v_c, μ and the sticky flag per constrained node from a
  node-sorted entry list, skipping entries switched off (separating walls not in contact).

These replace NumPy code of about 15 array passes per step that dominated small implicit scenes.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def box_wall_constraints(act, shape, wall_cells):
    """Box-wall constraint entries of the active nodes.

    act : (n_act,) int64 flat indices of the active nodes (C order over ``shape``, (d,) int64 node
    counts); wall_cells : the band width in cells. Returns (k_node (K,) int64 compact node index,
    k_axis (K,) int64 axis of the wall normal, k_sign (K,) float64 ±1 its direction): the entries of
    each node in the order axis 0 low face, axis 0 high face, axis 1 low, … (the order of the
    projector's Gram–Schmidt), nodes ascending.
    """
    d = shape.shape[0]
    n = act.shape[0]
    k_node = np.empty(2 * d * n, np.int64)
    k_axis = np.empty(2 * d * n, np.int64)
    k_sign = np.empty(2 * d * n)
    coord = np.empty(d, np.int64)
    K = 0
    for q in range(n):
        f = act[q]
        for a in range(d - 1, -1, -1):
            coord[a] = f % shape[a]
            f //= shape[a]
        for a in range(d):
            if coord[a] <= wall_cells:
                k_node[K] = q
                k_axis[K] = a
                k_sign[K] = 1.0
                K += 1
            if coord[a] >= shape[a] - 1 - wall_cells:
                k_node[K] = q
                k_axis[K] = a
                k_sign[K] = -1.0
                K += 1
    return k_node[:K].copy(), k_axis[:K].copy(), k_sign[:K].copy()


@njit(cache=True)
def assemble_projectors(k_node, k_n, k_kind, k_mu, k_vel, k_on, sticky_kind):
    """Per-node projectors from a node-sorted constraint list.

    k_node (K,) int64 ascending; k_n (K, d) unit normals; k_kind (K,) int64; k_mu (K,) Coulomb
    coefficients; k_vel (K, d) wall velocities [m/s]; k_on (K,) bool (an entry that is off is
    ignored); sticky_kind: the kind code of a sticky wall. Returns (cnode (nc,) int64, P (nc, d, d),
    cfix (nc, d) = (I − P) v_c, cvel (nc, d) = v_c (the last entry of the node with a nonzero wall
    velocity, else 0), cmu (nc,) = the largest μ of the node's entries (0 if sticky), csticky (nc,)).
    """
    K = k_node.shape[0]
    d = k_n.shape[1]
    nc = 0
    last = -1
    for j in range(K):
        if k_on[j] and k_node[j] != last:
            nc += 1
            last = k_node[j]
    cnode = np.empty(nc, np.int64)
    P = np.zeros((nc, d, d))
    cfix = np.zeros((nc, d))
    cvel = np.zeros((nc, d))
    cmu = np.zeros(nc)
    csticky = np.zeros(nc, np.bool_)
    Q = np.zeros((d, d))
    nrm = np.empty(d)
    c = -1
    last = -1
    cnt = 0
    for j in range(K):
        if not k_on[j]:
            continue
        if k_node[j] != last:
            c += 1
            last = k_node[j]
            cnode[c] = last
            cnt = 0
        if k_kind[j] == sticky_kind:
            csticky[c] = True
        if k_mu[j] > cmu[c]:
            cmu[c] = k_mu[j]
        moving = 0.0
        for a in range(d):
            moving += abs(k_vel[j, a])
        if moving > 0.0:
            for a in range(d):
                cvel[c, a] = k_vel[j, a]
        # Gram–Schmidt of this normal against the node's basis so far
        for a in range(d):
            nrm[a] = k_n[j, a]
        for q in range(cnt):
            pr = 0.0
            for a in range(d):
                pr += nrm[a] * Q[a, q]
            for a in range(d):
                nrm[a] -= pr * Q[a, q]
        nn = 0.0
        for a in range(d):
            nn += nrm[a] * nrm[a]
        nn = np.sqrt(nn)
        if nn > 1e-6 and cnt < d:
            for a in range(d):
                Q[a, cnt] = nrm[a] / nn
            cnt += 1
        # P = I − Q Qᵀ of the basis so far (rewritten with every entry of the node; the last wins)
        for a in range(d):
            for b in range(d):
                acc = 1.0 if a == b else 0.0
                for q in range(cnt):
                    acc -= Q[a, q] * Q[b, q]
                P[c, a, b] = acc
    for c in range(nc):
        if csticky[c]:
            cmu[c] = 0.0
            for a in range(d):
                for b in range(d):
                    P[c, a, b] = 0.0
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += P[c, a, b] * cvel[c, b]
            cfix[c, a] = cvel[c, a] - acc
    return cnode, P, cfix, cvel, cmu, csticky


@njit(cache=True)
def project_rows(cnode, P, r):
    """r[cnode[c]] ← P[c] r[cnode[c]] for every constrained node (in place); r (n_act, d)."""
    d = r.shape[1]
    tmp = np.empty(d)
    for c in range(cnode.shape[0]):
        i = cnode[c]
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += P[c, a, b] * r[i, b]
            tmp[a] = acc
        for a in range(d):
            r[i, a] = tmp[a]


@njit(cache=True)
def feasible_rows(cnode, P, cfix, v):
    """v[cnode[c]] ← P[c] v[cnode[c]] + cfix[c] (in place): the wall's components imposed."""
    d = v.shape[1]
    tmp = np.empty(d)
    for c in range(cnode.shape[0]):
        i = cnode[c]
        for a in range(d):
            acc = cfix[c, a]
            for b in range(d):
                acc += P[c, a, b] * v[i, b]
            tmp[a] = acc
        for a in range(d):
            v[i, a] = tmp[a]


@njit(cache=True)
def block_jacobi_inverse(D, cnode, P):
    """Projected block-Jacobi preconditioner (n_act, d, d) from the Hessian's node blocks D (in place).

    Constrained nodes: D ← P D P + s (I − P) before inverting, s = tr(D_i)/d [kg] (the block's own
    scale), the inverse then projected, P D⁻¹ P = (P D P)⁺: the pseudo-inverse on the free directions,
    the same for every s > 0, so the preconditioned residual stays in the free directions. The scale
    matters in floating point: with s = 1 (a unit mismatch, D is in kg) a node of tiny mass next to a
    tilted collider (a particle at the edge of its B-spline support: m_i ~ 1e-22 kg, found where a
    surface-tension drop lands on a mesh) had P D P lost below the round-off of the O(1) entries of
    n nᵀ, and the block was singular (det = 0). Blocks inverted by cofactors (d = 2 or 3).

    Returns (Minv (n_act, d, d), n_bad, first_bad): blocks whose determinant is zero or not finite are
    counted (n_bad, and the first such node index, −1 if none) and left as zeros; the caller treats
    n_bad > 0 as a failed step.
    """
    n = D.shape[0]
    d = D.shape[1]
    A = np.empty((d, d))
    B = np.empty((d, d))
    for c in range(cnode.shape[0]):
        i = cnode[c]
        s = 0.0
        for a in range(d):
            s += D[i, a, a]
        s /= d
        if not s > 0.0:
            s = 1.0
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for k in range(d):
                    for l in range(d):
                        acc += P[c, a, k] * D[i, k, l] * P[c, l, b]
                A[a, b] = acc + s * ((1.0 if a == b else 0.0) - P[c, a, b])
        for a in range(d):
            for b in range(d):
                D[i, a, b] = A[a, b]
    out = np.zeros_like(D)
    n_bad = 0
    first_bad = -1
    for i in range(n):
        if d == 2:
            a00, a01, a10, a11 = D[i, 0, 0], D[i, 0, 1], D[i, 1, 0], D[i, 1, 1]
            det = a00 * a11 - a01 * a10
            if det == 0.0 or not np.isfinite(det):
                n_bad += 1
                if first_bad < 0:
                    first_bad = i
                continue
            inv = 1.0 / det
            out[i, 0, 0] = a11 * inv
            out[i, 0, 1] = -a01 * inv
            out[i, 1, 0] = -a10 * inv
            out[i, 1, 1] = a00 * inv
        else:
            for a in range(3):
                for b in range(3):
                    # cofactor C_ba / det (inverse = adjugate / det)
                    r0, r1 = (b + 1) % 3, (b + 2) % 3
                    c0, c1 = (a + 1) % 3, (a + 2) % 3
                    B[a, b] = D[i, r0, c0] * D[i, r1, c1] - D[i, r0, c1] * D[i, r1, c0]
            det = D[i, 0, 0] * B[0, 0] + D[i, 0, 1] * B[1, 0] + D[i, 0, 2] * B[2, 0]
            if det == 0.0 or not np.isfinite(det):
                n_bad += 1
                if first_bad < 0:
                    first_bad = i
                continue
            for a in range(3):
                for b in range(3):
                    out[i, a, b] = B[a, b] / det
    for c in range(cnode.shape[0]):
        i = cnode[c]
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for k in range(d):
                    for l in range(d):
                        acc += P[c, a, k] * out[i, k, l] * P[c, l, b]
                B[a, b] = acc
        for a in range(d):
            for b in range(d):
                out[i, a, b] = B[a, b]
    return out, n_bad, first_bad
