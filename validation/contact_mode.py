"""The static balance of a drop's contact angle, in seconds instead of a settled run: the generalized
force of the surface stage's terms on the volume-preserving affine mode that raises a cap on a
support.

A spherical cap of contact angle θ on a wall of Young angle θ_Y is in equilibrium, so the first
variation of its energy vanishes along every volume-preserving velocity field that the wall admits.
The affine field v = ε A (x − c), A = diag(−1/(d−1), ..., −1/(d−1), 1), c on the support under the
cap's centroid, stretches the cap upwards and draws its footprint in; it is admissible on a slip
floor (v_z = 0 at z = 0). Its power is

    P = −(1/dt) Σ_i g_i · v_i   [W per unit ε],

g_i = ∂E/∂v̂_i the gradient at v̂ = 0 of every term of the implicit step (the surface tension, the
wetting, the wall's traction, the band line, the bulk), with v_i's normal component zeroed on the
nodes that carry the support's condition, like the solver's constraint. For the continuum cap
P = k π R² sin² θ (cos θ − cos θ_Y) in 3D, so P > 0 below θ_Y (the forces raise the cap) and P < 0
above it; the discrete P of lattice caps of θ around θ_Y crosses zero at the angle the discretization
holds in equilibrium. It predicted the settled angles of the 1.2 s sessile runs within about 1°
(3D, radius 10 cells: 59.0°, 90.2°, 119.9°, 147.7° against 59.6°, 90.9°, 120.0°, 147.8° by the
contact line; 150° without the band's k sin θ 144.9° against 145.7°, and without the band line 153°
against 151.6°; docs/validation/contact.md, session 18). At 30° it does not: the lattice caps cross
zero near 28°, and the drop is held high by the dynamics of its tip.

P is normalised by k × the contact line's length (2π a in 3D, a = R sin θ_Y the footprint's radius;
2 contact points in 2D) and by dx: units k dx per unit of line and of ε.
"""
from __future__ import annotations

import math

import numpy as np


def _stage_gradients(model, p, k: float, pressure: float, dt: float):
    """(q, prob, ws, {term name: ∂E/∂v̂ at v̂ = 0 (n_act, d)}, ``"bulk"``: the rest, ``"total"``) for
    the cap ``p`` with J set to the uniform ``pressure`` [Pa] and v = 0, through the surface stage's
    split state and terms (:func:`mode_power`, :func:`rim_balance`). ``p`` is not changed."""
    from solver.integrators.implicit import ImplicitWorkspace, Problem
    from solver import terms as T
    from solver.surface.surface_step import SurfaceStage

    q = p.copy()
    q.v[:] = 0.0
    q.C[:] = 0.0
    lam = model.materials[0].bulk
    q.J[:] = 1.0 - pressure / lam
    stage = SurfaceStage(k)
    stage.begin(model, q, 0.0, 1.0)
    ws = ImplicitWorkspace(model, q.n)
    split, terms, _ = stage.before(model, q, dt, 0.0, ws, "implicit")
    prob = Problem(model, split, dt, 0.0, ws, T.material_terms(model) + terms)
    zero = np.zeros_like(prob.vstar)
    total = prob.gradient(zero)
    grads: dict = {}
    rest = total.copy()
    for term in prob.terms:
        gt = np.zeros_like(zero)
        term.add_gradient(prob, zero, gt)
        rest -= gt
        name = type(term).__name__
        grads[name] = grads.get(name, 0.0) + gt
    grads["bulk"] = rest
    grads["total"] = total
    return q, prob, ws, grads


def mode_power(model, p, floor: float, k: float, pressure: float, dt: float = 1e-3) -> dict:
    """{term name: P} and ``"total"`` for the cap ``p`` on the floor plane z = ``floor`` [m] of
    ``model`` (a slip box floor), surface tension k [N/m] (a number), the particles' J set to the
    uniform ``pressure`` [Pa] (the cap's Laplace pressure (d − 1) k / R; through the first material's
    bulk modulus, one liquid), or to one pressure per particle (an (N,) array, :func:`running_balance`),
    and their velocity to zero.
    ``"bulk"`` is everything not in the stage's terms (the bulk's pressure and the inertia, zero at
    v̂ = v* = 0). Units: k dx per unit of contact line (module docstring). ``p`` is not changed."""
    from solver.terms import energy_wall

    g = model.grid
    d, dx = g.dim, float(g.dx)
    q, prob, ws, grads = _stage_gradients(model, p, k, pressure, dt)
    idx = np.array(np.unravel_index(prob.act, ws.shape)).T
    xn = np.asarray(ws.origin) + idx * dx
    c = (q.mass[:, None] * q.x).sum(0) / q.mass.sum()
    c[-1] = floor
    A = np.full(d, -1.0 / (d - 1))
    A[-1] = 1.0
    v = (xn - c) * A
    held = energy_wall.held_nodes(model, ws).reshape(-1)[prob.act]
    v[held, -1] = 0.0
    # the contact line's length: the footprint of the wetted or free surface at the floor
    bottom = q.x[:, -1] < floor + 0.5 * dx
    a = float(np.linalg.norm(q.x[bottom, :-1] - c[:-1], axis=1).max()) + 0.25 * dx if bottom.any() else dx
    line = 2.0 * math.pi * a if d == 3 else 2.0
    norm = -1.0 / (dt * k * line * dx)
    return {name: float((gt * v).sum()) * norm for name, gt in grads.items()}


def particle_accelerations(model, prob, ws, grads: dict, x: np.ndarray) -> dict:
    """{name: (N, d) [m/s²]}: each gradient of ``grads`` as the grid's acceleration −∂E/∂v̂_i / (dt m_i)
    (the normal component removed on the nodes that carry a support's condition, which the constraint
    takes), interpolated at the points x (N, d) [m] with the quadratic B-spline weights N_i(x): the
    acceleration that one explicit step of that term alone would give the particles there. The
    support's normal is taken along the last axis (a box floor or a flat collider): keep the liquid
    away from the other walls' held nodes."""
    from solver.terms import energy_wall
    from solver.terms.energy_contact import line_stencil

    d = prob.d
    idx, _ = prob.stencil_at(np.ascontiguousarray(x, np.float64))
    w = np.empty(idx.shape + (d,))
    e0 = np.zeros((x.shape[0], d))
    e0[:, 0] = 1.0
    line_stencil(np.ascontiguousarray(x, np.float64), e0, ws.origin, float(model.grid.dx), w)
    w = np.where(idx >= 0, w[..., 0], 0.0)
    held = energy_wall.held_nodes(model, ws).reshape(-1)[prob.act]
    normal = np.zeros(d)
    normal[-1] = 1.0
    out = {}
    for name, gt in grads.items():
        a = np.divide(-gt / prob.dt, prob.m[:, None], out=np.zeros_like(gt), where=prob.m[:, None] > 0.0)
        a[held] -= np.outer(a[held] @ normal, normal)     # (box floors and flat colliders: normal along the last axis)
        out[name] = np.einsum("nk,nkd->nd", w, a[np.maximum(idx, 0)])
    return out


def rim_balance(model, p, floor: float, k: float, pressure: float, dt: float = 1e-3) -> dict:
    """The local balance at a cap's contact line: {term name: (corners, rim)} of the mean acceleration
    of the lowest layer's particles along the support, away from the cap's axis (radial; + outwards),
    from each term and in ``"total"`` (:func:`particle_accelerations`; the cap as :func:`mode_power`
    sets it). The rim is the lowest layer's particles within a cell of its outermost one; the corners
    are the rim's particles with at most 2 others within one spacing (the stair-step ends of a lattice
    footprint; NaN where there are none). Units: k / (ρ dx²), ρ the first material's particle density
    (mass / vol0). A cap in equilibrium at its contact line reads 0; a total > 0 pushes the rim outwards
    along the support (3D 60°, radius 10 cells: corners +0.16, rim +0.08; 90° −0.02). It does not by
    itself predict a run-out: the 2D 60° drop's rim reads +0.12 and settles, and ghosts sheared twice
    balance the 3D 60° rim (−0.02) while its drop runs out (docs/validation/contact.md, session 21)."""
    from scipy.spatial import cKDTree

    dx = float(model.grid.dx)
    q, prob, ws, grads = _stage_gradients(model, p, k, pressure, dt)
    acc = particle_accelerations(model, prob, ws, grads, q.x)
    z = q.x[:, -1] - floor
    low = z < z.min() + 0.01 * dx
    axis = q.x[low, :-1].mean(axis=0)
    rvec = q.x[:, :-1] - axis
    r = np.linalg.norm(rvec, axis=1)
    er = rvec / np.maximum(r, 1e-300)[:, None]
    rim = low & (r > r[low].max() - dx)
    sp = float(np.cbrt(q.vol0.mean())) if q.dim == 3 else float(np.sqrt(q.vol0.mean()))
    nn = cKDTree(q.x).query_ball_point(q.x, 1.01 * sp, return_length=True) - 1
    corner = rim & (nn <= 2)
    rho = float((q.mass / q.vol0).mean())
    unit = k / (rho * dx * dx)

    def mean(a, sel):
        return float(a[sel].mean()) / unit if sel.any() else math.nan

    out = {}
    for name, a in acc.items():
        ar = (a[:, :-1] * er).sum(axis=1)
        out[name] = (mean(ar, corner), mean(ar, rim))
    return out


def zero_crossing(angles, totals) -> float:
    """The angle [deg] where the linear least-squares fit of the totals over the angles crosses zero."""
    slope, icpt = np.polyfit(np.asarray(angles, float), np.asarray(totals, float), 1)
    return float(-icpt / slope)


def running_balance(model, p, floor: float, k: float, radius: float, dt: float = 1e-3) -> dict:
    """The balance of a running drop ``p`` (any arrangement, e.g. after an advance) on the floor plane z =
    ``floor`` [m], whose settled cap has radius ``radius`` [m] (its Laplace pressure p_L = (d − 1) k / R):

    - ``"uniform"``: :func:`mode_power` with the particles' J set to the uniform p_L, as for lattice caps;
    - ``"own"``: the same with each particle's own pressure λ (1 − J_p) (its own J);
    - ``"own_bottom_uniform"``: its own J but the bottom row's (z < ½ dx above the floor) at p_L;
    - ``"rows"``: the mean pressure over p_L of the particles in rows of ½ dx above the floor, from the
      lowest: [(row's lower edge [dx], mean p / p_L, count), ...] up to 3 dx.

    Units of the powers: k dx per unit of contact line (module docstring); each entry is the dict of
    :func:`mode_power`. A drop held where its uniform-pressure power is not zero is held by its
    pressure field: session 24's 2D 30° drop (radius 30 cells) at 34.6° reads −0.47 uniform, −0.02
    with its own J, −0.22 with its bottom row at p_L."""
    dx = float(model.grid.dx)
    lam = model.materials[0].bulk
    pl = (model.grid.dim - 1) * k / radius
    own = (1.0 - p.J) * lam
    z = (p.x[:, -1] - floor) / dx
    bottom = z < 0.5
    mixed = np.where(bottom, pl, own)
    rows = []
    for i in range(6):
        sel = (z >= 0.5 * i) & (z < 0.5 * (i + 1))
        if sel.any():
            rows.append((0.5 * i, float(own[sel].mean() / pl), int(sel.sum())))
    return {"uniform": mode_power(model, p, floor, k, pl, dt), "own": mode_power(model, p, floor, k, own, dt),
            "own_bottom_uniform": mode_power(model, p, floor, k, mixed, dt), "rows": rows}
