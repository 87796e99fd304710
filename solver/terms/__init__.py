"""Energy terms of the incremental potential: one interface, one list per step.

A backward-Euler step minimises (docs/architecture.md §2)

    E(v̂) = Σ_i ½ m_i |v̂_i − v*_i|² + Σ_terms Ψ(v̂)

over the active nodes' velocities v̂ (n_act, d) [m/s]. :class:`solver.integrators.implicit.Problem` owns the
inertia, the stencil table and the constraints; every other part of E is a :class:`Term` from the list
the step was given. A term's interface (all arrays over the Problem's compact nodes, SI units):

* ``prepare(prob)``: per-step data (its own stencil over ``prob``'s nodes, coefficients frozen for the
  step); called once by the Problem;
* ``value(prob, v)`` [J]; ``add_gradient(prob, v, out, hessian)``: out += ∂Ψ/∂v̂ (n_act, d) [kg m/s],
  and with ``hessian`` the (definiteness-fixed) Hessian at v is cached for the next two calls;
* ``add_hessp(prob, dv, out)``: out += H dv; ``add_diag(prob, D)``: D (n_act, d, d) += its
  node-diagonal blocks (the block-Jacobi preconditioner);
* ``quadratic``: Ψ is quadratic in v̂ (then one Newton step solves a problem of only such terms);
* ``exact_translation``: Ψ sees only ∇v̂ and the solve may finish with the exact minimisation along a
  uniform translation (:func:`solver.integrators.implicit.solve`; needed for momentum where the stopping rule is
  blind to the net force, see :class:`SurfaceTension`).

Two families share fast paths. *Bulk* terms (``bulk = True``: :class:`Elastic`, :class:`Viscous`,
:class:`PressureGeometric`) are per-particle functions of L_p = ∇v̂(x_p): the Problem gathers L once
and each adds its stress ∂Ψ/∂L_p (``add_stress``) before one scatter, and their Hessian products run
in one fused gather–apply–scatter kernel (:func:`solver.terms.energy_elastic.hessp_fused`, with the
pressure geometric coefficient as its ``geo`` argument) inside the compiled CG. *Surface-point* terms
(:class:`SurfaceTension`, :class:`Wetting`) live on surface particles with
their own stencil; their products also run inside the compiled CG
(:func:`solver.linalg.krylov.pcg`) through ``surface_product()``. A term that provides neither fast path
still works: the Problem then runs its CG loop in NumPy through ``add_hessp``.

Terms by name (:func:`make`): ``elastic``, ``viscous``, ``pressure_geometric``, ``surface``, ``wetting``
(:class:`Wetting`, the contact-angle term: Ψ_σ's kernels with k_w = −k cos θ on the wetted interface),
``wetting_hysteresis`` (:class:`WettingHysteresis`, the same with advancing and receding angles).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from solver.terms import energy_elastic as _el
from solver.terms import energy_viscous as _vi
from solver.grid import implicit_grid as _ig
from solver.terms.energy_surface import SurfaceEnergy as _SurfaceGrid
from solver.terms.energy_surface import SurfaceTerm as _SurfacePoints
from solver.terms.energy_surface import surface_scatter, surface_stencil
from solver.terms.energy_contact import contact_eval, hysteresis_eval, line_stencil
from solver.terms import energy_wall as _wall
from solver.terms.energy_surface import surface_diag, surface_hvp
from solver.errors import InputError


class Term:
    """Base of the energy terms (module docstring): a term adds nothing unless it overrides."""

    name = "term"
    quadratic = True
    bulk = False
    exact_translation = False

    def prepare(self, prob) -> None:
        pass

    def value(self, prob, v) -> float:
        return 0.0

    def add_gradient(self, prob, v, out, hessian=False) -> None:
        pass

    def add_hessp(self, prob, dv, out) -> None:
        pass

    def add_diag(self, prob, D) -> None:
        pass

    def explicit_force(self, model, ws, dt):
        """The explicit integrator's grid force −∂Ψ/∂x̂, (*grid.shape, d) [N], or None (a bulk term's
        force is the integrator's own stress)."""
        return None

    def surface_product(self):
        """(idx, gw, n, dt, H) of a surface-point term for the compiled CG, or None."""
        return None


# ------------------------------------------------------------------------------------------------
# bulk terms: per particle, functions of L_p = ∇v̂(x_p)


class Elastic(Term):
    """Σ_p V⁰_p ψ(F̂_p): the J-based liquid ψ = λ/2 (J − 1)² with Ĵ = J (1 + dt tr L̂) and the
    fixed-corotated solid with F̂ = (I + dt L̂) F (:func:`solver.terms.energy_elastic.elastic_eval`).
    Quadratic for liquids only."""

    name = "elastic"
    bulk = True

    def prepare(self, prob) -> None:
        self.quadratic = not prob.has_solid

    def add_stress(self, prob, L, want, S) -> float:
        """Energy [J] (and, want ≥ 1, the stress added to S (N, d, d); want 2 caches the Hessian)."""
        p = prob.p
        _el.elastic_eval(L, p.J, prob.F, p.vol0, p.material, prob.table, prob.dt, want, prob.project_hessian,
                         prob._psi_e, S, prob.U, prob.V, prob.Hs, prob.pair, prob.c)
        return float(prob._psi_e.sum())

    def add_diag(self, prob, D) -> None:
        p = prob.p
        _el.elastic_diag(prob.idx, prob.gw, prob.F, p.vol0, p.material, prob.table, prob.dt, prob.U, prob.V,
                         prob.Hs, prob.pair, prob.c, *prob.sort, D)

    def add_hessp_stress(self, prob, dL, dS) -> None:
        p = prob.p
        _el.elastic_hvp(dL, prob.F, p.vol0, p.material, prob.table, prob.dt, prob.U, prob.V, prob.Hs,
                        prob.pair, prob.c, dS)


class Viscous(Term):
    """Σ_p dt η V_p |sym L̂_p|² (:mod:`solver.terms.energy_viscous`); quadratic."""

    name = "viscous"
    bulk = True

    def add_stress(self, prob, L, want, S) -> float:
        p = prob.p
        _vi.viscous_eval(L, p.J, p.vol0, p.material, prob.table, prob.dt, want, prob._psi_v, S)
        return float(prob._psi_v.sum())

    def add_diag(self, prob, D) -> None:
        p = prob.p
        _vi.viscous_diag(prob.idx, prob.gw, p.J, p.vol0, p.material, prob.table, prob.dt, *prob.sort, D)

    def add_hessp_stress(self, prob, dL, dS) -> None:
        p = prob.p
        _vi.viscous_hvp(dL, p.J, p.vol0, p.material, prob.table, prob.dt, dS)


@njit(cache=True)
def pressure_geometric_eval(L, w, dt, want, S):
    """Ψ_p = −Σ_p w_p [det(I + dt L_p) − 1 − dt tr L_p] [J] and, when ``want``, its stress
    S_p = −w_p dt (cof(I + dt L_p) − I) (overwritten, (N, d, d) [J s]); w_p = V_p p_p [J]
    (:class:`PressureGeometric`). Serial: the sum in particle order."""
    n, d = L.shape[0], L.shape[1]
    e = 0.0
    for p in range(n):
        if d == 3:
            a00 = 1.0 + dt * L[p, 0, 0]
            a01 = dt * L[p, 0, 1]
            a02 = dt * L[p, 0, 2]
            a10 = dt * L[p, 1, 0]
            a11 = 1.0 + dt * L[p, 1, 1]
            a12 = dt * L[p, 1, 2]
            a20 = dt * L[p, 2, 0]
            a21 = dt * L[p, 2, 1]
            a22 = 1.0 + dt * L[p, 2, 2]
            c00 = a11 * a22 - a12 * a21
            c01 = a12 * a20 - a10 * a22
            c02 = a10 * a21 - a11 * a20
            det = a00 * c00 + a01 * c01 + a02 * c02
            tr = dt * (L[p, 0, 0] + L[p, 1, 1] + L[p, 2, 2])
            e -= w[p] * (det - 1.0 - tr)
            if want:
                c = -w[p] * dt
                S[p, 0, 0] = c * (c00 - 1.0)
                S[p, 0, 1] = c * c01
                S[p, 0, 2] = c * c02
                S[p, 1, 0] = c * (a02 * a21 - a01 * a22)
                S[p, 1, 1] = c * (a00 * a22 - a02 * a20 - 1.0)
                S[p, 1, 2] = c * (a01 * a20 - a00 * a21)
                S[p, 2, 0] = c * (a01 * a12 - a02 * a11)
                S[p, 2, 1] = c * (a02 * a10 - a00 * a12)
                S[p, 2, 2] = c * (a00 * a11 - a01 * a10 - 1.0)
        else:
            a00 = 1.0 + dt * L[p, 0, 0]
            a01 = dt * L[p, 0, 1]
            a10 = dt * L[p, 1, 0]
            a11 = 1.0 + dt * L[p, 1, 1]
            det = a00 * a11 - a01 * a10
            tr = dt * (L[p, 0, 0] + L[p, 1, 1])
            e -= w[p] * (det - 1.0 - tr)
            if want:
                c = -w[p] * dt
                S[p, 0, 0] = c * (a11 - 1.0)
                S[p, 0, 1] = c * (-a10)
                S[p, 1, 0] = c * (-a01)
                S[p, 1, 1] = c * (a00 - 1.0)
    return e


class PressureGeometric(Term):
    """The liquid pressure's second-order volume term (needed with surface tension for the right
    capillary stiffness; derivation in :mod:`solver.integrators.implicit_surface`):

        Ψ_p(v̂) = −Σ_p V_p p_p [det(I + dt L̂_p) − 1 − dt tr L̂_p],  V_p = V⁰_p J_p, p_p = −λ (J_p − 1),

    pressure frozen at the start of the step. Its Hessian product, applied inside the fused bulk
    product (``prob.geo``, ``prob.geo_exact``), is one of two forms:

    * default, the PSD part V p⁺ dt² dev sym dL;
    * ``exact_hessian``: the exact Hessian at L̂ = 0, V p dt² (dLᵀ − tr dL I), from
      ∂²det(I + A)[X, X] = (tr X)² − tr(X X) at A = 0. It adds to the PSD form the rotational part
      −V p dt² |skew dL|², the volumetric part −V p dt² (1 − 1/d) (tr dL)² and the sign of p. It is
      not definite by itself, and is used only with the exact surface forms (surface fix "none"),
      where the node masses dominate every negative curvature (k dt² ≤ ρ dx³ bounds p dt² / (ρ dx²)
      by 2 dx / R). Against the PSD form, Newton on the report's l = 2 drop at R = 8 cells
      converges quadratically instead of linearly, at ~3 % per iteration: 3.14 → 2.0 Newton
      iterations per step. What remains inexact is the Hessian's change with L̂, which is O(dt |L̂|).

    ``convex``: the convex quadratic form Ψ_p⁺ = ½ Σ_p V_p max(p_p, 0) dt² |dev sym L̂_p|², whose
    Hessian the default product is exactly (used with the convex surface surrogate at large steps:
    the full Ψ_p is cubic in dt L̂ and unbounded below)."""

    name = "pressure_geometric"
    bulk = True
    quadratic = False

    def __init__(self, convex: bool = False, exact_hessian: bool = False):
        self.convex = bool(convex)
        self.quadratic = self.convex
        self.exact_hessian = bool(exact_hessian) and not self.convex

    def prepare(self, prob) -> None:
        p, tab = prob.p, prob.table
        liquid = tab[p.material, 3] < 0.5
        self.w = np.where(liquid, p.vol0 * p.J * (-tab[p.material, 1] * (p.J - 1.0)), 0.0)
        w = self.w if self.exact_hessian else np.maximum(self.w, 0.0)
        self.wpos = np.ascontiguousarray(w * prob.dt * prob.dt)
        prob.geo = self.wpos            # the fused bulk product (and the compiled CG) apply it
        prob.geo_exact = self.exact_hessian
        self._S = np.empty((p.n, prob.d, prob.d))

    def _dev_sym(self, prob, L):
        sym = 0.5 * (L + L.transpose(0, 2, 1))
        tr = np.trace(sym, axis1=1, axis2=2) / prob.d
        for a in range(prob.d):
            sym[:, a, a] -= tr
        return sym

    def add_stress(self, prob, L, want, S) -> float:
        if self.convex:
            sym = self._dev_sym(prob, L)
            e = 0.5 * float((self.wpos * (sym * sym).sum(axis=(1, 2))).sum())
            if want:
                S += self.wpos[:, None, None] * sym
            return e
        Sp = self._S if want else np.zeros((0, prob.d, prob.d))
        e = pressure_geometric_eval(L, self.w, prob.dt, bool(want), Sp)
        if want:
            S += Sp
        return e

    def hessp_stress(self, prob, dL):
        """The Hessian's product as a stress (N, d, d): V p⁺ dt² dev sym dL, or with ``exact_hessian``
        V p dt² (dLᵀ − tr dL I) (reference for the tests; the solver applies it inside the fused
        product)."""
        if self.exact_hessian:
            out = dL.transpose(0, 2, 1).copy()
            tr = np.trace(dL, axis1=1, axis2=2)
            for a in range(prob.d):
                out[:, a, a] -= tr
            return np.ascontiguousarray(self.wpos[:, None, None] * out)
        return np.ascontiguousarray(self.wpos[:, None, None] * self._dev_sym(prob, dL))

    def add_hessp_stress(self, prob, dL, dS) -> None:
        dS += self.hessp_stress(prob, dL)


# ------------------------------------------------------------------------------------------------
# surface-point terms


class SurfaceTension(Term):
    """Ψ_σ = Σ_r k_r dA_r |cof(I + dt ∇v̂(s_r)) n_r| over the surface particles ``surf``
    (:class:`solver.surface.surface_particles.SurfaceParticles`: s (R, d) [m], n (R, d), dA (R,) [m or m²],
    k (R,) [N/m]; Chen et al. 2021 eq. 5). ``fix``: the definiteness fix of the 3D blocks ("clamp",
    "abs", "gauss-newton", "convex" (the convex surrogate, exact PSD Hessian), False = exact) — see
    :func:`solver.integrators.implicit_surface.auto_surface_fix` for the choice.

    Only ∇v̂ enters, so a uniform translation leaves it unchanged (``exact_translation``)."""

    name = "surface"
    quadratic = False
    exact_translation = True

    def __init__(self, surf, fix="clamp"):
        self.surf = surf
        self.fix = fix

    def prepare(self, prob) -> None:
        surf, d = self.surf, prob.d
        fix = self.fix if (prob.project_hessian or self.fix == "convex") else False
        self.points = _SurfacePoints(surf.n, surf.dA, surf.k, prob.dt, fix)
        self.idx, self.gw = prob.stencil_at(surf.s)
        self._L = np.empty((surf.n_surface, d, d))

    def _eval(self, v, want):
        _ig.gather_grad(v, self.idx, self.gw, self._L)
        return self.points.eval(self._L, want)

    def value(self, prob, v) -> float:
        return self._eval(v, 0)

    def add_gradient(self, prob, v, out, hessian=False) -> None:
        self._eval(v, 2 if hessian else 1)
        surface_scatter(self.points.S, self.idx, self.gw, out)

    def add_hessp(self, prob, dv, out) -> None:
        _ig.gather_grad(dv, self.idx, self.gw, self._L)
        surface_scatter(self.points.hvp(self._L), self.idx, self.gw, out)

    def add_diag(self, prob, D) -> None:
        self.points.diag(self.idx, self.gw, D)

    def surface_product(self):
        pt = self.points
        return self.idx, self.gw, pt.n, pt.dt, pt.H

    def explicit_force(self, model, ws, dt):
        """−∂Ψ_σ/∂x̂ on the grid nodes, (*grid.shape, d) [N] (the explicit integrator's force,
        :meth:`solver.terms.energy_surface.SurfaceEnergy.explicit_force`)."""
        return _SurfaceGrid.from_surface(self.surf, model.grid, dt).explicit_force()


class Wetting(Term):
    """Ψ_w = Σ_r k_w,r dA_r [1 + dt tr((I − n_r n_rᵀ) ∇v̂(s_r))] over the wetted liquid–solid interface
    ``wet`` (:class:`solver.surface.surface_particles.SurfaceParticles` on the supports,
    :func:`solver.surface.surface_step.wetting_facets`; k = k_w = −k cos θ [N/m], Young): the excess
    energy of the wetted solid, its area to first order in the step (:mod:`solver.terms.energy_contact`
    for why). Linear in v̂ (zero Hessian: ``quadratic``, no definiteness fix for either sign); only ∇v̂
    enters (``exact_translation``); its explicit force is −k_w dA (I − n nᵀ) ∇N_i(s_r)."""

    name = "wetting"
    quadratic = True
    exact_translation = True

    def __init__(self, wet):
        self.surf = wet

    def prepare(self, prob) -> None:
        surf = self.surf
        self.n = np.ascontiguousarray(surf.n, np.float64)
        self.wk = np.ascontiguousarray(surf.k * surf.dA, np.float64)
        self.idx, self.gw = prob.stencil_at(surf.s)
        self._buffers(prob, surf.n_surface)

    def _buffers(self, prob, R: int) -> None:
        d = prob.d
        self._L = np.empty((R, d, d))
        self._psi = np.empty(R)
        self.S = np.empty((R, d, d))
        m = 2 if d == 2 else 6
        self._none = (np.zeros((0, 3 ** d), np.int64), np.zeros((0, 3 ** d, d)), np.zeros((0, d)), prob.dt,
                      np.zeros((0, m, m)))

    def _eval(self, prob, v, want):
        _ig.gather_grad(v, self.idx, self.gw, self._L)
        contact_eval(self._L, self.n, self.wk, prob.dt, want, self._psi, self.S)
        return float(self._psi.sum())

    def value(self, prob, v) -> float:
        return self._eval(prob, v, False)

    def add_gradient(self, prob, v, out, hessian=False) -> None:
        self._eval(prob, v, True)
        surface_scatter(self.S, self.idx, self.gw, out)

    def surface_product(self):
        """No Hessian: an empty table for the compiled CG."""
        return self._none

    def explicit_force(self, model, ws, dt):
        """−∂Ψ_w/∂x̂ = −Σ_r k_w,r dA_r (I − n_r n_rᵀ) ∇N_i(s_r) on the grid nodes, (*grid.shape, d) [N]."""
        return _SurfaceGrid.from_surface(self.surf, model.grid, dt).explicit_force()


class WallTraction(Wetting):
    """Ψ_t = Σ_b w_b [1 + dt m_b · v̂(s_b)], w_b = −p_b A_b: the wall's normal traction on the liquid
    next to it (:mod:`solver.terms.energy_wall`: the boundary term that the wall's node constraints
    leave out, whose absence compresses the liquid's bottom layer into a strut along the support).
    ``pts`` = (s, m, tan, w) of :func:`solver.surface.surface_step.wall_traction_points`. Linear in v̂
    (zero Hessian, ``quadratic``); it sees v̂ itself at the wall, so no ``exact_translation`` (a
    translation along the wall leaves it unchanged: m · v̂ is the wall-normal speed). Its points run
    through the wetting term's kernels with the stencil N_i(s_b) m_b
    (:func:`solver.terms.energy_contact.line_stencil`) and the normal ``tan`` ⊥ m_b, so that
    tr((I − tan tanᵀ) L_b) = m_b · v̂(s_b)."""

    name = "wall_traction"
    exact_translation = False

    def __init__(self, pts):
        self.s, self.m, self.tan, self.w = (np.ascontiguousarray(a, np.float64) for a in pts)

    def prepare(self, prob) -> None:
        from solver.integrators.explicit import sample_colliders

        self.n, self.wk = self.tan, self.w
        self.idx, _ = prob.stencil_at(self.s)
        sample_colliders(prob.model, prob.ws, prob.t)
        self.gw = self._stencil(prob.model, prob.ws, self.idx, prob.act)
        self._buffers(prob, self.s.shape[0])

    def _stencil(self, model, ws, idx, flat):
        """gw (B, 3^d, d) = N_i(s_b) m_b over the stencil ``idx`` (node numbers, −1 inactive; ``flat``
        maps them to grid nodes), zero on the nodes that carry a support condition
        (:func:`solver.terms.energy_wall.held_nodes`: there the constraint supplies the reaction)."""
        B, d = self.s.shape
        gw = np.empty((B, 3 ** d, d))
        line_stencil(self.s, self.m, ws.origin, float(model.grid.dx), gw)
        held = _wall.held_nodes(model, ws).reshape(-1)
        on = idx >= 0
        skip = np.zeros(idx.shape, bool)
        skip[on] = held[flat[idx[on]]]
        gw[skip] = 0.0
        return gw

    def explicit_force(self, model, ws, dt):
        """p_b A_b N_i(s_b) m_b on the grid nodes that carry no support condition, (*grid.shape, d) [N]:
        −∂Ψ_t/∂v̂ / dt through the same stencil and scatter as the implicit gradient, over all nodes."""
        g = model.grid
        shape = np.asarray(g.shape, np.int64)
        nodes = np.arange(int(shape.prod()), dtype=np.int64)
        B, d = self.s.shape
        idx = np.empty((B, 3 ** d), np.int64)
        surface_stencil(self.s, ws.origin, float(g.dx), shape, nodes, idx, np.empty((B, 3 ** d, d)))
        gw = self._stencil(model, ws, idx, nodes)
        S = -self.w[:, None, None] * (np.eye(d)[None] - self.tan[:, :, None] * self.tan[:, None, :])
        F = np.zeros((nodes.size, d))
        surface_scatter(np.ascontiguousarray(S), idx, gw, F)
        return F.reshape(tuple(int(c) for c in shape) + (d,))


class BandLine(Wetting):
    """The contact band's stretch along the contact line taken out of Ψ_σ (3D): Wetting's linear
    form Σ_r k_r dA_r [1 + dt tr((I − n_r n_rᵀ) ∇v̂(s_r))] over ``line``
    (:func:`solver.surface.surface_step.band_line_facets`: three points per band facet whose
    coefficients make −k dA dt tᵀ∇v̂ t, t along the contact line), so that at v̂ = 0 the band's pull
    acts across the line only and its area is no line tension (docs/validation/contact.md)."""

    name = "band_line"


class WettingHysteresis(Term):
    """Ψ_w with contact angle hysteresis (θ_a ≥ θ_r; :mod:`solver.terms.energy_contact`, "Hysteresis"):

        Ψ_h = Σ_r k̄_r dA_r [1 + dt tr((I − n_r n_rᵀ) ∇v̂(s_r))] + Σ_c ℓ_c ½Δ_c |dt m_c · v̂(s_c)|_ε

    over the wetted facets r (k̄ = ½ (k_adv + k_rec), the mean of −k cos θ_a and −k cos θ_r) and the
    contact line's points c (``wet.cl_*``: in-plane normal m_c towards the dry side, length ℓ_c,
    ½Δ_c = ½ k (cos θ_r − cos θ_a) ≥ 0); |·|_ε the Huber blend of |·| over ε = u_ε dt [m], u_ε =
    ``creep`` [m/s]. An advancing line pays k_a per unit of wetted area, a receding one k_r, and the
    line stays put while the rest of E pulls on it with less than ½Δ off k̄. Convex; the Newton
    Hessian is rank one per contact point (the Huber majorizer's curvature ½Δ ℓ / max(|x|, ε), exact
    inside the blend), passed to the compiled CG as surface blocks (``surface_product``: the points'
    stencil carries N_i(s_c) m_c, :func:`solver.terms.energy_contact.line_stencil`). The facets see
    ∇v̂ only, the contact line v̂ itself: a translation along the support moves the line (the Furmidge
    resistance), so no ``exact_translation``. Implicit only (the surface stage refuses an explicit
    advance with hysteresis)."""

    name = "wetting_hysteresis"
    quadratic = False
    exact_translation = False

    def __init__(self, wet, creep: float = 1.0e-3):
        if wet.k_adv is None or wet.k_rec is None:
            raise InputError("WettingHysteresis needs a wetted interface with k_adv and k_rec (contact angle "
                             "hysteresis); use Wetting without it")
        self.surf = wet
        self.creep = float(creep)

    def prepare(self, prob) -> None:
        surf, d = self.surf, prob.d
        self.n = np.ascontiguousarray(surf.n, np.float64)
        self.wk = np.ascontiguousarray(0.5 * (np.asarray(surf.k_adv, np.float64) + np.asarray(surf.k_rec, np.float64))
                                       * surf.dA)
        self.idx, self.gw = prob.stencil_at(surf.s)
        R = surf.n_surface
        self._L = np.empty((R, d, d))
        self._psi = np.empty(R)
        self.S = np.empty((R, d, d))
        m = 2 if d == 2 else 6
        C = 0 if surf.cl_s is None else surf.cl_s.shape[0]
        if C:
            self.cs = np.ascontiguousarray(surf.cl_s, np.float64)
            self.cn = np.ascontiguousarray(surf.cl_n, np.float64)
            self.cidx, _ = prob.stencil_at(self.cs)
            self.cgw = np.empty((C, 3 ** d, d))
            line_stencil(self.cs, np.ascontiguousarray(surf.cl_m, np.float64), prob.ws.origin,
                         float(prob.model.grid.dx), self.cgw)
            self.cl = np.ascontiguousarray(surf.cl_len, np.float64)
            self.chalf = np.ascontiguousarray(surf.cl_half, np.float64)
        else:
            self.cs = np.zeros((0, d))
            self.cn = np.zeros((0, d))
            self.cidx = np.zeros((0, 3 ** d), np.int64)
            self.cgw = np.zeros((0, 3 ** d, d))
            self.cl = np.zeros(0)
            self.chalf = np.zeros(0)
        self._zero = np.zeros(C)
        self._cL = np.empty((C, d, d))
        self._cpsi = np.empty(C)
        self.cS = np.empty((C, d, d))
        self.H = np.zeros((C, m, m))
        self.eps = self.creep * prob.dt
        self._dt = prob.dt

    def _eval(self, prob, v, want):
        _ig.gather_grad(v, self.idx, self.gw, self._L)
        contact_eval(self._L, self.n, self.wk, prob.dt, want >= 1, self._psi, self.S)
        _ig.gather_grad(v, self.cidx, self.cgw, self._cL)
        H = self.H if want >= 2 else np.zeros((0,) + self.H.shape[1:])
        hysteresis_eval(self._cL, self.cn, self.cl, self._zero, self.chalf, prob.dt, self.eps, want,
                        self._cpsi, self.cS, H, True)
        return float(self._psi.sum()) + float(self._cpsi.sum())

    def value(self, prob, v) -> float:
        return self._eval(prob, v, 0)

    def add_gradient(self, prob, v, out, hessian=False) -> None:
        self._eval(prob, v, 2 if hessian else 1)
        surface_scatter(self.S, self.idx, self.gw, out)
        surface_scatter(self.cS, self.cidx, self.cgw, out)

    def add_hessp(self, prob, dv, out) -> None:
        _ig.gather_grad(dv, self.cidx, self.cgw, self._cL)
        dS = np.zeros_like(self.cS)
        surface_hvp(self._cL, self.cn, prob.dt, self.H, dS)
        surface_scatter(dS, self.cidx, self.cgw, out)

    def add_diag(self, prob, D) -> None:
        surface_diag(self.cidx, self.cgw, self.cn, prob.dt, self.H, D)

    def surface_product(self):
        """The contact points' rank-one blocks (the facets' part is linear: no Hessian)."""
        return self.cidx, self.cgw, self.cn, self._dt, self.H

    def explicit_force(self, model, ws, dt):
        from solver.surface.surface_step import HYSTERESIS_EXPLICIT
        raise InputError(HYSTERESIS_EXPLICIT)


class ContactHold(Term):
    """The wetted contact of a separating support holds (no energy of its own): the implicit solve keeps
    the separating constraints of the nodes ``walls`` / ``colliders`` (:func:`solver.surface.contact_state.
    hold_masks`: the stencils of the liquid particles touching a separating box wall face or collider)
    switched on and never releases them, and the explicit step holds those nodes' normal velocity
    relative to the support both ways after its grid update (:meth:`constrain_grid`), as a slip support
    does. A liquid then leaves a separating support only where its contact line recedes (the surface
    and wetting energies move the line; a wetted contact never opens a gap under the liquid: the work of
    adhesion k (1 + cos θ) per unit area over a molecular distance). ``walls`` (2d, n_nodes) bool per
    face (−x, +x, −y, …) or None; ``colliders`` (n_nodes,) bool or None, over the grid's nodes (C order)."""

    name = "contact_hold"
    quadratic = True
    exact_translation = True

    def __init__(self, walls, colliders):
        self.walls, self.colliders = walls, colliders

    def prepare(self, prob) -> None:
        d = prob.d
        m = 2 if d == 2 else 6
        self._none = (np.zeros((0, 3 ** d), np.int64), np.zeros((0, 3 ** d, d)), np.zeros((0, d)), prob.dt,
                      np.zeros((0, m, m)))

    def surface_product(self):
        """No Hessian: an empty table for the compiled CG."""
        return self._none

    def wall_held(self, nodes, axis, sign) -> np.ndarray:
        """(K,) bool: which box-wall constraint entries (flat grid node indices ``nodes``, normal along
        ``axis`` with ``sign`` +1 on the low face, −1 on the high face) the contact holds."""
        if self.walls is None:
            return np.zeros(nodes.size, bool)
        face = 2 * axis + (sign < 0)
        return self.walls[face, nodes]

    def collider_held(self, nodes) -> np.ndarray:
        """(K,) bool: which collider constraint entries (flat grid node indices) the contact holds."""
        if self.colliders is None:
            return np.zeros(nodes.size, bool)
        return self.colliders[nodes]

    def constrain_grid(self, model, ws) -> None:
        """Explicit step, after the grid update: v_rel ← v_rel − (v_rel · n) n at the held nodes with mass
        (in the wall band of their face, or inside a separating collider, φ ≤ 0), in place on ``ws.G``."""
        from solver.state import BOUNDARY_KINDS

        g = model.grid
        d = g.dim
        G = ws.G.reshape(-1, d + 1)
        full = G[:, 0] > 0.0
        if self.walls is not None:
            wc = int(g.wall_cells)
            for a in range(d):
                for side in (0, 1):
                    sel = np.flatnonzero(self.walls[2 * a + side] & full)
                    c = np.unravel_index(sel, g.shape)[a]
                    sel = sel[c <= wc] if side == 0 else sel[c >= g.shape[a] - 1 - wc]
                    G[sel, 1 + a] = 0.0
        if self.colliders is not None and ws.node_phi.shape[0] == g.shape[0]:
            cid = ws.node_id.reshape(-1)
            kind = np.where(cid >= 0, ws.col_kind[np.maximum(cid, 0)], -1)
            sel = np.flatnonzero(self.colliders & full & (cid >= 0) & (ws.node_phi.reshape(-1) <= 0.0)
                                 & (kind == BOUNDARY_KINDS["separate"]))
            if sel.size:
                n = ws.node_n.reshape(-1, d)[sel]
                vc = ws.col_vel[cid[sel]][:, :d]
                vr = G[sel, 1:] - vc
                G[sel, 1:] -= (vr * n).sum(axis=1)[:, None] * n


def wetting_terms(wet, creep: float = 1.0e-3) -> list:
    """[:class:`Wetting`] of the wetted interface ``wet``, [:class:`WettingHysteresis`] (smoothing
    speed ``creep`` [m/s]) when it carries advancing and receding coefficients, or [] when it has no
    facet."""
    if not wet.n_surface:
        return []
    if getattr(wet, "k_adv", None) is not None:
        return [WettingHysteresis(wet, creep)]
    return [Wetting(wet)]


TERMS = {"elastic": Elastic, "viscous": Viscous, "pressure_geometric": PressureGeometric,
         "surface": SurfaceTension, "wetting": Wetting, "wetting_hysteresis": WettingHysteresis,
         "contact_hold": ContactHold, "wall_traction": WallTraction, "band_line": BandLine}


def make(name: str, *args, **kw) -> Term:
    """The term called ``name`` (one of :data:`TERMS`) built with ``args``/``kw``."""
    try:
        cls = TERMS[name]
    except KeyError:
        raise InputError(f"unknown energy term {name!r}; the terms are {', '.join(sorted(TERMS))}") from None
    return cls(*args, **kw)


def material_terms(model) -> list:
    """The bulk terms the model's materials need: elasticity always, viscosity where any η > 0."""
    terms = [Elastic()]
    if any(m.viscosity > 0 for m in model.materials):
        terms.append(Viscous())
    return terms
