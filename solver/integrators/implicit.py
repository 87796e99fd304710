"""Implicit (backward-Euler) APIC MPM: Newton–Krylov minimisation of the incremental potential.

One step (docs/architecture.md §2; Gast et al. 2015, Hyde et al. 2020, Chen et al. 2021 eq. 8 with q̂ = v̂):

1. sort particles by coloured block; P2G of mass and APIC momentum (no force);
2. the active nodes (m_i > 0) get a compact index; the unknowns are their new velocities v̂ (n_act, d);
3. minimise over v̂ (box walls and colliders as linear constraints, see below)

       E(v̂) = Σ_i m_i/2 |v̂_i − v_i*|² + Σ_terms Ψ(v̂)      (:mod:`solver.terms`; the materials' terms
                                                        Σ_p e_p^elastic(∇v̂_p) + Σ_p dt η V_p |sym ∇v̂_p|²
                                                        plus what the step's stages add),

   v_i* = v_i + dt g (this equals the E of docs/architecture.md §2 up to a constant); elastic energies are the
   J-based liquid with linearised J and the fixed-corotated solid (:mod:`solver.terms.energy_elastic`),
   viscosity in :mod:`solver.terms.energy_viscous`;
4. G2P of v̂ (v, C, J ← J (1 + dt tr ∇v̂), F ← (I + dt ∇v̂) F, x ← x + dt v), and the same particle
   projections as the explicit core (colliders, box walls).

Solver. Newton's method with a backtracking (Armijo) line search on E; each Newton direction from
block-Jacobi preconditioned CG on the projected, definiteness-fixed (SPD) Hessian, matrix-free (one
fused, race-free gather–apply–scatter pass per product, the CG loop compiled:
:func:`solver.linalg.krylov.pcg`); the CG
tolerance is the inexact-Newton forcing term of Eisenstat & Walker (choice 2, capped at
``model.cg_forcing``, and at :data:`SURFACE_FORCING` with surface-point terms) for nonlinear problems, and the Newton tolerance itself when E is
quadratic (liquids and viscosity only: one Newton step then suffices). Convergence is measured in
physical units: the estimated velocity error, the mass-weighted RMS sqrt(Σ m_i |z_i|² / Σ m_i) [m/s]
of the block-Jacobi preconditioned residual z = D⁻¹ r (r/m where inertia dominates), must fall
below ``model.newton_tol * dx / dt`` (position error per step below ``newton_tol`` cells) or below
``model.newton_rtol`` times the residual of the initial guess v* when that is smaller (slow flows).

Initial guess: v* (P2G velocities plus gravity), plus — ``model.warm_start`` — the previous step's
velocity correction v̂ − v* carried by the particles (interpolated at the end of a step, P2G'd as
momentum at the next, scaled by the step ratio). It lives in the workspace of one ``advance`` call, so
a run restarted from a frame checkpoint repeats the uninterrupted one exactly.

Boundary conditions inside the solve. Each constrained node gets an orthogonal projector P_i onto its
free directions (sticky: P = 0; slip: the wall normal removed; several walls/colliders: Gram–Schmidt of
their normals) and the fixed part (I − P_i) v_c of the wall velocity. The iterate starts feasible and
gradients, CG residuals and search directions are projected, so every iterate stays feasible.
Separating walls are an active set: a node moving into the wall at the start is constrained; after
convergence any such node whose wall reaction g_i·n is tensile (the wall would pull) is released and
Newton continues. Coulomb friction: after the solve the wall's normal impulse j_n = |(I − P_i) ∇E_i|
[kg m/s] limits the tangential relative velocity, |v_t| ← max(0, |v_t| − μ j_n / m_i).

Robustness: a step whose solve fails (non-finite values, a singular preconditioner block, no descent
in the line search, Newton iteration cap) changes nothing; :func:`advance` retries it from the same
state with half the step and records the event in ``StepStats.events`` (:mod:`solver.integrators.stepping`).
Every step also appends a report ``{"event": "implicit_step", "t", "dt", "newton", "cg", "residual",
"tol"}``.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from solver.terms import energy_elastic as _el
from solver.integrators import implicit_constraints as _ic
from solver.grid import implicit_grid as _ig
from solver.linalg import krylov as _krylov
from solver import terms as _terms
from solver.grid import transfer
from solver.terms.energy_surface import surface_stencil
from solver.errors import InputError, StepFailure
from solver.integrators.explicit import Workspace, sample_colliders
from solver.integrators.explicit import finish as _explicit_finish
from solver.state import BOUNDARY_KINDS, Model, Particles, StepStats

log = logging.getLogger(__name__)

STICKY, SLIP, SEPARATE = BOUNDARY_KINDS["sticky"], BOUNDARY_KINDS["slip"], BOUNDARY_KINDS["separate"]


CG_FLOOR_MAX = 0.9
"""With surface-point terms, the CG target of a Newton iteration near convergence is up to this
fraction of the Newton tolerance (else half of it), when the last full Newton step's nonlinear
remainder (its residual's excess over its CG residual, scaled quadratically) leaves room: on the drop
of ``tools/bench_surface_step.py`` 38.4 → 35.1 CG iterations a step at the same 3.14 Newton iterations
(Q_end 4.50295e-4 → 4.50299e-4, inside the Newton tolerance)."""

DIVERGED = 1.0e3
"""With the exact (indefinite) surface and pressure forms (``Problem.geo_exact``), Newton is stopped as
diverging once its residual exceeds this multiple of the first one. Measured (largest residual over
the first, per solve): the 9 exact-form solves of ``tools/bench_surface_step.py --nc 8 --steps 6`` and
the 41 converging ones of the candle scene's frames 1001–1020 never rise above their first residual;
7 of the candle's 8 failing ones reached 4e3–9e6 × by their second to fifth iteration (1e116 m/s at
the fifteenth before this guard), the eighth crawled (:data:`EXACT_NEWTON_MAX`)."""

EXACT_NEWTON_MAX = 10
"""Newton iteration cap of a solve with the exact surface and pressure forms (``Problem.geo_exact``):
their solves take 2–4 iterations where they converge (``tools/bench_surface_step.py``: 2.29 a step; the
candle scene: 3–4), and the candle's failing ones crawled to the stall guard at iteration 19 (2.5 min of
a 4000-particle frame) before the convex retry that converges in 3."""

SURFACE_FORCING = 0.1
"""The largest inexact-Newton forcing term for problems with surface-point terms (``model.cg_forcing`` when
smaller). Measured on the 3D l = 2 drop of ``tools/bench_surface_step.py`` (R = 8 cells, 2.5 × the
capillary limit, one thread): cap 0.5 / 0.3 / 0.1 / 0.05 gave 4.14 / 3.86 / 3.14 / 3.00 Newton and
35.7 / 37.7 / 38.4 / 40.9 CG iterations a step, 1003 / 1005 / 895 / 951 CPU ms: the loose first solves
(2–3 CG iterations) each bought one extra Newton iteration."""


class SolveFailure(StepFailure):
    """The Newton solve of one step failed (the state is unchanged; retry with a smaller step)."""


class ImplicitWorkspace(Workspace):
    """The explicit workspace plus the dense node → compact index map (−1 = inactive)."""

    def __init__(self, model: Model, n_particles: int, dtype=np.float64):
        super().__init__(model, n_particles, dtype)
        self.node_idx = np.full(model.grid.n_nodes, -1, np.int64)
        self.warm_dv = None     # (N, d) last step's v̂ − v* at the particles (warm start), or None
        self.warm_dt = 1.0      # the step that produced warm_dv [s]
        self.velocity_tol = None    # a stage's cap on this step's Newton tolerance [m/s] (heat: Marangoni)


def _check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise InputError(f"time step dt must be a number, got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0.0):
        raise InputError(f"time step dt must be positive and finite, got {dt!r}")
    return dt


class Problem:
    """The minimisation of one step: E(v̂) = Σ_i ½ m_i |v̂_i − v*_i|² + Σ_terms Ψ(v̂) over the active nodes.

    Built from the particle state at the start of the step (nothing is modified) and a list of
    :class:`solver.terms.Term` (default :func:`solver.terms.material_terms`: the materials' elasticity
    and viscosity). Attributes: ``m`` (n_act,) node masses [kg], ``vstar`` (n_act, d) v_i + dt g [m/s],
    ``act`` flat node indices, stencil table ``idx``/``gw``, constraint data ``cnode``/``cP``/``cfix``,
    ``terms``. The bulk terms must be the ones the materials need (their fused kernels read the material
    table); other terms are free to add.
    """

    def __init__(self, model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace,
                 terms: list | None = None, project: bool = True):
        g = model.grid
        d = g.dim
        self.model, self.p, self.dt, self.t, self.ws, self.d = model, p, dt, t, ws, d
        self.project_hessian = 1 if project else 0
        self.sort = transfer.sort_particles(p.x, ws.origin, 1.0 / g.dx, ws.shape, transfer.BLOCK)
        order, starts, blocks, color_ptr = self.sort
        ws.G.fill(0.0)
        zeros = np.zeros((p.n, d, d))
        p2g = transfer.p2g_3d if d == 3 else transfer.p2g_2d
        p2g(p.x, p.v, p.C, p.mass, zeros, order, starts, blocks, color_ptr, ws.origin, g.dx, dt, ws.G)
        Gf = ws.G.reshape(-1, d + 1)
        self.act = np.flatnonzero(Gf[:, 0] > NODE_MASS_FLOOR * Gf[:, 0].max(initial=0.0))
        na = self.act.size
        self.m = Gf[self.act, 0].copy()
        self.v = Gf[self.act, 1:] / self.m[:, None]
        self.vstar = self.v + dt * ws.gravity[None, :]
        S = 3 ** d
        self.idx = np.empty((p.n, S), np.int64)
        self.gw = np.empty((p.n, S, d))
        self.w = np.empty((p.n, S))
        ws.node_idx[self.act] = np.arange(na, dtype=np.int64)
        sten = _ig.stencil_3d if d == 3 else _ig.stencil_2d
        sten(p.x, ws.origin, g.dx, ws.shape, ws.node_idx, self.idx, self.gw, self.w)
        ws.node_idx[self.act] = -1                      # leave the map clean for the next step
        self.table = ws.table
        solid = self.table[p.material, 3] >= 0.5 if p.n else np.zeros(0, bool)
        self.has_solid = bool(solid.any())
        self.has_visc = bool((self.table[:, 4] > 0).any())
        self.F = p.F if (self.has_solid and p.F is not None) else np.zeros((0, d, d))
        ns = p.n if self.has_solid else 0
        self.U = np.zeros((ns, d, d))
        self.V = np.zeros((ns, d, d))
        self.Hs = np.zeros((ns, d, d))
        self.pair = np.zeros((ns, 3, 2))
        self.c = np.zeros(p.n)
        self._L = np.empty((p.n, d, d))
        self._S = np.empty((p.n, d, d))
        self._psi_e = np.empty(p.n)
        self._psi_v = np.zeros(p.n)
        self.geo = np.zeros(0)     # per-particle coefficient of the pressure geometric term (hessp_fused)
        self.geo_exact = False     # its form: the PSD part (False) or the exact Hessian at L̂ = 0
        self._diag = None
        self.mass_total = float(self.m.sum())
        self.terms = _terms.material_terms(model) if terms is None else list(terms)
        self._check_terms()
        for term in self.terms:
            term.prepare(self)
        self.bulk = [term for term in self.terms if term.bulk]
        self.point_terms = [term for term in self.terms if not term.bulk]
        self.quadratic = all(term.quadratic for term in self.terms)
        # every particle an inviscid liquid and nothing else: the fused gradient + diagonal kernel and
        # the CG product that reads the stencil as int32 and recomputes ∇w (memory traffic)
        self.liquid_only = (not self.has_solid) and [term.name for term in self.terms] == ["elastic"]
        # inviscid liquids (other terms allowed): the fused liquid gradient + diagonal pass
        self.liquid_fast = not self.has_solid and not self.has_visc
        self.idx32 = self.idx.astype(np.int32) if self.liquid_only else np.zeros((0, S), np.int32)
        sample_colliders(model, ws, t)
        self._build_constraints()
        # warm start: the previous step's correction v̂ − v* carried by the particles, as momentum
        self.corr = None
        if model.warm_start and ws.warm_dv is not None and ws.warm_dv.shape == (p.n, d):
            mc = np.zeros((na, d))
            _ig.scatter_weighted(p.mass, ws.warm_dv, self.idx, self.w, *self.sort, mc)
            self.corr = mc / self.m[:, None] * (dt / ws.warm_dt)   # an impulse: scales with the step

    def _check_terms(self):
        for term in self.terms:
            if not isinstance(term, _terms.Term):
                raise InputError(f"an energy term must be a solver.terms.Term, got {term!r}")
        names = [term.name for term in self.terms if term.bulk]
        if "elastic" not in names:
            raise InputError("the term list needs the 'elastic' term (every material has an elastic energy)")
        if self.has_visc != ("viscous" in names):
            raise InputError("the term list must hold the 'viscous' term exactly when a material has a viscosity "
                             "(use solver.terms.material_terms(model))")
        if len(set(term.name for term in self.terms)) != len(self.terms):
            raise InputError(f"an energy term appears twice in {[term.name for term in self.terms]}")

    def stencil_at(self, s: np.ndarray) -> tuple:
        """Stencil table (idx (R, 3^d) int64 compact node or −1, gw (R, 3^d, d) ∇N_i(s_r) [1/m]) of
        quadrature points s (R, d) [m] over this problem's active nodes (for point terms)."""
        g, ws = self.model.grid, self.ws
        R = s.shape[0]
        idx = np.empty((R, 3 ** self.d), np.int64)
        gw = np.empty((R, 3 ** self.d, self.d))
        ws.node_idx[self.act] = np.arange(self.act.size, dtype=np.int64)
        surface_stencil(s, ws.origin, g.dx, ws.shape, ws.node_idx, idx, gw)
        ws.node_idx[self.act] = -1
        return idx, gw

    def correction_to_particles(self, v: np.ndarray) -> np.ndarray:
        """(N, d) particle interpolation of v − v* (the step's velocity correction), for the warm start."""
        out = np.empty((self.p.n, self.d))
        _ig.interp_nodes(v - self.vstar, self.idx, self.w, out)
        return out

    # --- constraints ---------------------------------------------------------------------------
    def _build_constraints(self):
        """Collect wall/collider constraints of active nodes (see the module docstring)."""
        model, ws, d = self.model, self.ws, self.d
        shape = np.asarray(model.grid.shape, np.int64)
        parts = []
        # the wetted contact of separating supports (a surface stage's solver.terms.ContactHold)
        hold = next((term for term in self.terms if term.name == "contact_hold"), None)
        if ws.wall_kind >= 0:
            kn, ka, ks = _ic.box_wall_constraints(self.act, shape, int(model.grid.wall_cells))
            nrm = np.zeros((kn.size, d))
            nrm[np.arange(kn.size), ka] = ks
            held = np.zeros(kn.size, bool) if hold is None else hold.wall_held(self.act[kn], ka, ks)
            parts.append((kn, nrm, np.full(kn.size, ws.wall_kind, np.int64),
                          np.full(kn.size, float(model.wall_friction)), np.zeros((kn.size, d)), held))
        if model.colliders:
            phi = ws.node_phi.reshape(-1)[self.act]
            cid = ws.node_id.reshape(-1)[self.act]
            k = np.flatnonzero((cid >= 0) & (phi <= 0.0))
            if k.size:
                held = np.zeros(k.size, bool) if hold is None else hold.collider_held(self.act[k])
                parts.append((k, ws.node_n.reshape(-1, d)[self.act[k]], ws.col_kind[cid[k]].astype(np.int64),
                              ws.col_mu[cid[k]].astype(np.float64), ws.col_vel[cid[k]].astype(np.float64), held))
        if len(parts) == 1:
            self.k_node, self.k_n, self.k_kind, self.k_mu, self.k_vel, held = parts[0]
        elif parts:
            cat = [np.concatenate([q[j] for q in parts]) for j in range(6)]
            o = np.argsort(cat[0], kind="stable")     # node order; within a node: walls, then colliders
            self.k_node, self.k_n, self.k_kind, self.k_mu, self.k_vel, held = (
                np.ascontiguousarray(a[o]) for a in cat)
        else:
            self.k_node = np.zeros(0, np.int64)
            self.k_n = np.zeros((0, d))
            self.k_kind = np.zeros(0, np.int64)
            self.k_mu = np.zeros(0)
            self.k_vel = np.zeros((0, d))
            held = np.zeros(0, bool)
        # separating constraints are active only for nodes moving into the wall, and those of a wetted
        # contact (held) always: they are never released
        sep = self.k_kind == SEPARATE
        self.k_held = sep & held
        self.k_on = np.ones(self.k_node.size, bool)
        if sep.any():
            vrel = self.vstar[self.k_node[sep]] - self.k_vel[sep]
            self.k_on[sep] = ((vrel * self.k_n[sep]).sum(axis=1) < 0.0) | self.k_held[sep]
        self._assemble_projectors()

    def _assemble_projectors(self):
        (self.cnode, self.cP, self.cfix, self.cvel, self.cmu,
         self.csticky) = _ic.assemble_projectors(self.k_node, self.k_n, self.k_kind, self.k_mu, self.k_vel,
                                                 self.k_on, STICKY)

    def project(self, r: np.ndarray) -> np.ndarray:
        """Zero the constrained components of r (n_act, d) in place and return it."""
        _ic.project_rows(self.cnode, self.cP, r)
        return r

    def feasible(self, v: np.ndarray) -> np.ndarray:
        """Replace the constrained components of v by the wall's: P v + (I − P) v_c (in place)."""
        _ic.feasible_rows(self.cnode, self.cP, self.cfix, v)
        return v

    # --- energy and derivatives ---------------------------------------------------------------
    def _eval_bulk(self, v, want) -> dict:
        """The bulk terms from one gather of L_p = ∇v̂(x_p): {name: energy [J]}; their stresses summed
        into ``self._S`` when want ≥ 1 (want 2 also caches their Hessians)."""
        _ig.gather_grad(v, self.idx, self.gw, self._L)
        if want >= 1:
            self._S.fill(0.0)
        return {term.name: term.add_stress(self, self._L, want, self._S) for term in self.bulk}

    def energy_parts(self, v: np.ndarray) -> dict:
        """{"inertia", "elastic", "viscous", <each term's name>} contributions to E(v) [J]."""
        dv = v - self.vstar
        e = {"inertia": 0.5 * float((self.m * (dv * dv).sum(axis=1)).sum())}
        e.update(self._eval_bulk(v, 0))
        e.setdefault("viscous", 0.0)          # (the order of the sum in energy() is that of this dict)
        for term in self.point_terms:
            e[term.name] = term.value(self, v)
        return e

    def energy(self, v: np.ndarray) -> float:
        return float(sum(self.energy_parts(v).values()))

    def gradient(self, v: np.ndarray, hessian: bool = False) -> np.ndarray:
        """∂E/∂v̂ (n_act, d) [kg m/s], unprojected; with hessian=True also caches the Hessian at v
        (for an inviscid liquid in one fused pass with the node-diagonal blocks,
        :func:`solver.terms.energy_elastic.liquid_grad_diag`)."""
        out = self.m[:, None] * (v - self.vstar)
        self._diag = None
        if hessian and self.liquid_fast:
            # inviscid liquids: the elastic gradient, its Hessian cache and diagonal blocks in one pass
            # (with the other bulk terms' stresses, e.g. the pressure geometric term, in the same pass)
            p, d = self.p, self.d
            D = np.zeros((self.m.size, d, d))
            others = [term for term in self.bulk if term.name != "elastic"]
            if others:
                _ig.gather_grad(v, self.idx, self.gw, self._L)
                self._S.fill(0.0)
                for term in others:
                    term.add_stress(self, self._L, 2, self._S)
                _el.liquid_stress_grad_diag(self._L, self._S, p.J, p.vol0, p.material, self.table, self.dt,
                                            self.idx, self.gw, *self.sort, out, D, self.c)
            else:
                _el.liquid_grad_diag(v, self.idx, self.gw, p.J, p.vol0, p.material, self.table, self.dt,
                                     *self.sort, out, D, self.c)
            D[:, np.arange(d), np.arange(d)] += self.m[:, None]
            self._diag = D
        else:
            self._eval_bulk(v, 2 if hessian else 1)
            _ig.scatter_stress(self._S, self.idx, self.gw, *self.sort, out)
        for term in self.point_terms:
            term.add_gradient(self, v, out, hessian)
        return out

    def hessp(self, dv: np.ndarray) -> np.ndarray:
        """H dv (n_act, d), unprojected, at the point of the last ``gradient(v, hessian=True)``: the
        bulk terms in one fused gather–apply–scatter pass (:func:`solver.terms.energy_elastic.hessp_fused`,
        the pressure geometric term through ``self.geo``), then each point term."""
        p = self.p
        out = self.m[:, None] * dv
        _el.hessp_fused(dv, self.idx, self.gw, self.F, p.vol0, p.J, p.material, self.table, self.dt,
                        self.U, self.V, self.Hs, self.pair, self.c, *self.sort, self.geo, self.geo_exact, out)
        for term in self.point_terms:
            term.add_hessp(self, dv, out)
        return out

    def hessp_unfused(self, dv: np.ndarray) -> np.ndarray:
        """As :meth:`hessp`, by separate gather, per-term and scatter kernels (cross-check in tests)."""
        _ig.gather_grad(dv, self.idx, self.gw, self._L)
        self._S.fill(0.0)
        for term in self.bulk:
            term.add_hessp_stress(self, self._L, self._S)
        out = self.m[:, None] * dv
        _ig.scatter_stress(self._S, self.idx, self.gw, *self.sort, out)
        for term in self.point_terms:
            term.add_hessp(self, dv, out)
        return out

    def block_diag(self) -> np.ndarray:
        """Node-diagonal d×d blocks of the Hessian (n_act, d, d) at the cached point."""
        if self._diag is not None:      # inertia + elastic from the fused liquid pass; the other terms here
            D = self._diag.copy()
            for term in self.terms:
                if term.name != "elastic":
                    term.add_diag(self, D)
            return D
        d = self.d
        D = np.zeros((self.m.size, d, d))
        D[:, np.arange(d), np.arange(d)] = self.m[:, None]
        for term in self.terms:
            term.add_diag(self, D)
        return D

    def residual_norm(self, r: np.ndarray) -> float:
        """Mass-weighted RMS velocity residual sqrt(Σ |r_i|²/m_i / Σ m_i) [m/s]."""
        return math.sqrt(float(((r * r).sum(axis=1) / self.m).sum()) / self.mass_total)

    def pcg(self, g, Minv, tol, maxit):
        """(P H P) x = −g by the compiled block-Jacobi PCG :func:`solver.linalg.krylov.pcg`, every term's
        product inside it (the bulk terms fused, the surface-point terms by their stencils); a term
        with neither fast path makes it the NumPy loop :func:`_pcg` through :meth:`hessp`.

        Returns (x, iterations, final velocity-error estimate [m/s]); the final residual
        r = −g − P H P x is kept as ``self.cg_residual`` (for a quadratic E, −r is the new gradient
        and E(v + x) − E(v) = ½ (g·x − r·x) exactly)."""
        pts = [term.surface_product() for term in self.point_terms]
        if any(q is None for q in pts):
            x, it, err, self.cg_residual = _pcg(self, g, Minv, tol, maxit)
            return x, it, err
        p = self.p
        s_idx, s_gw, s_n, s_H = _krylov.stack_surface_products(pts, self.d)
        x, it, err, self.cg_residual = _krylov.pcg(
            np.ascontiguousarray(g), self.m, Minv, self.cnode, self.cP, float(tol), int(maxit),
            self.mass_total, self.idx, self.gw, self.F, p.vol0, p.J, p.material, self.table, self.dt,
            self.U, self.V, self.Hs, self.pair, self.c, *self.sort, self.liquid_only, p.x, self.ws.origin,
            float(self.model.grid.dx), self.idx32, self.geo, self.geo_exact, s_idx, s_gw, s_n, s_H)
        return x, it, err

    def velocity_norm(self, z: np.ndarray) -> float:
        """Mass-weighted RMS of a velocity field z (n_act, d): sqrt(Σ m_i |z_i|² / Σ m_i) [m/s]."""
        return math.sqrt(float((self.m * (z * z).sum(axis=1)).sum()) / self.mass_total)

    def velocity_error(self, r: np.ndarray, Minv: np.ndarray) -> float:
        """Estimated velocity error [m/s] of a residual r: the mass-weighted RMS of D⁻¹ r, D the
        projected block diagonal of the Hessian (for mass-dominated nodes this is r/m; in stiff,
        pressure-dominated directions it discounts the large stiffness, unlike |r|/m)."""
        z = np.empty_like(r)
        _ig.apply_blocks(Minv, r, z)
        return self.velocity_norm(z)

    def preconditioner(self):
        """Block-Jacobi inverse of the projected Hessian diagonal, (n_act, d, d)
        (:func:`solver.integrators.implicit_constraints.block_jacobi_inverse`). Raises :class:`SolveFailure`
        when a block is singular or not finite (the step is then retried with a smaller step)."""
        Minv, n_bad, first = _ic.block_jacobi_inverse(self.block_diag(), self.cnode, self.cP)
        if n_bad:
            node = np.unravel_index(int(self.act[first]), self.model.grid.shape)
            raise SolveFailure(f"{n_bad} singular or non-finite block(s) of the Hessian diagonal, first at "
                               f"grid node {tuple(int(a) for a in node)} (mass {self.m[first]:.3g} kg)")
        return Minv


def _pcg(prob: Problem, g: np.ndarray, Minv: np.ndarray, tol: float, maxit: int):
    """NumPy PCG for P H P x = −P g through :meth:`Problem.hessp` (the fallback for a term without a
    compiled product, and the reference the tests compare :func:`solver.linalg.krylov.pcg` with); stops when
    the velocity error estimate of the residual is ≤ tol [m/s]. Returns (x, iterations, final error
    estimate [m/s], final residual)."""
    x = np.zeros_like(g)
    r = -g
    z = np.einsum("nij,nj->ni", Minv, r)
    d = z.copy()
    rz = float((r * z).sum())
    it = 0
    err = prob.velocity_norm(z)
    while it < maxit and err > tol:
        Ad = prob.project(prob.hessp(d))
        dAd = float((d * Ad).sum())
        if not (dAd > 0.0 and math.isfinite(dAd)):
            break
        a = rz / dAd
        x += a * d
        r -= a * Ad
        z = np.einsum("nij,nj->ni", Minv, r)
        rz_new = float((r * z).sum())
        d = z + (rz_new / rz) * d
        rz = rz_new
        it += 1
        err = prob.velocity_norm(z)
    return x, it, err, r


STALL_WINDOW = 8
"""Newton iterations over which :func:`_hopeless` measures the convergence rate."""


NODE_MASS_FLOOR = 1e-20
"""Nodes whose mass is below this fraction of the heaviest node's are left out of the implicit solve
(their velocity is 0, like an empty node's). A particle a rounding error inside a node's support (on a
wall or collider plane its projection puts it at a half-cell) gave that node 1.6e-38 kg, whose
Hessian block was singular: every retry of the step failed the same way and the bake stopped
(``assets/scenes/ramps_pinned.toml`` run to 0.2 s). What such a node would carry, ≤ 1e-20 of a
node's mass, is far below round-off of the conserved sums."""


def _hopeless(errs: list, tol: float, cap: int) -> bool:
    """True when the error estimates ``errs`` (one per Newton iteration so far) fall so slowly that, at
    the geometric rate of the last :data:`STALL_WINDOW` iterations, the tolerance ``tol`` is out of reach
    before the iteration cap ``cap``. Problems with surface-point terms only: a step whose Newton
    crawls (measured on a 3 mm water drop released as a jittered cube at 16 × the capillary limit: the
    error halving every ~5 iterations, 400 CG iterations each, 30 iterations and 40–60 s to the cap)
    then fails at iteration ~16 instead of 30 and is retried at dt/2 (:mod:`solver.integrators.stepping`)
    sooner. Only after half the iteration cap (and 2 windows)."""
    n = len(errs)
    if n <= max(2 * STALL_WINDOW, cap // 2):
        # judge only in the second half of the budget: hard solves often crawl through damped steps
        # before Newton's quadratic phase (the report's l = 2 drop at R = 12 cells: 1e-3 m/s after 9
        # iterations, then converging), and a guard at the 9th iteration failed them
        return False
    ratio = errs[-1] / errs[-1 - STALL_WINDOW]
    if not (ratio > 0.0):
        return False
    if ratio >= 1.0:
        return True
    rate = ratio ** (1.0 / STALL_WINDOW)
    need = math.log(tol / errs[-1]) / math.log(rate)
    return n + need > cap


def solve(prob: Problem, trace: list | None = None) -> tuple:
    """Minimise E over the feasible velocities. Returns (v̂ (n_act, d), report dict).

    ``trace``, when given, receives E at the start and at every accepted Newton iterate (tests).
    Raises :class:`SolveFailure` on non-finite values, a failed line search or the iteration cap.

    Quadratic E (``prob.quadratic``: liquids and viscosity only): the full CG step is checked without
    re-evaluating E, by the exact decrease E(v + x) − E(v) = ½ (g·x − r·x) from the CG residual r,
    and the new projected gradient is −r; the line search (and the energy evaluations) run only when
    that decrease is not negative and finite. The unprojected gradient, which the separating walls
    and friction need, is evaluated only when the scene has such constraints.
    """
    model = prob.model
    atol = model.newton_tol * model.grid.dx / prob.dt
    vcap = getattr(prob.ws, "velocity_tol", None)    # set by a stage for this step (HeatStage: Marangoni)
    if vcap is not None and vcap < atol:
        atol = vcap
    tol = None
    v = prob.feasible(prob.vstar.copy() if prob.corr is None else prob.vstar + prob.corr)
    E = None if (prob.quadratic and trace is None) else prob.energy(v)   # lazily where not needed
    if trace is not None:
        trace.append(E)
    newton = cg = 0
    err0 = err_prev = None
    # the largest forcing term: model.cg_forcing, and at most SURFACE_FORCING with surface-point terms
    eta_max = min(model.cg_forcing, SURFACE_FORCING) if prob.point_terms else model.cg_forcing
    eta_prev = eta_max
    releases = 0
    need_full = bool(prob.k_node.size) and bool((prob.k_kind == SEPARATE).any() or (prob.k_mu > 0).any())
    # the stagnation guard of the forcing terms, for problems with surface-point terms (the bulk-only
    # problems keep the plain Eisenstat–Walker rule and their bits)
    stall_guard = bool(prob.point_terms)
    gfull = None
    errs = []                    # the error estimate at every Newton iteration (the slow-convergence guard)
    full_prev = None             # the CG residual estimate of the last Newton step when it was taken in full
    # the exact (indefinite) forms get a short budget: they converge in 2–4 iterations where they work,
    # and the driver's convex retry is cheaper than a crawl to the cap
    cap = min(model.newton_max_iter, EXACT_NEWTON_MAX) if prob.geo_exact else model.newton_max_iter
    while True:
        while True:
            gfull = prob.gradient(v, hessian=True)
            g = prob.project(gfull.copy())
            Minv = prob.preconditioner()
            err = prob.velocity_error(g, Minv)
            if not math.isfinite(err):
                raise SolveFailure(f"non-finite residual after {newton} Newton iteration(s)")
            if tol is None:
                # relative part: against the velocity change of the step (the warm start's size too)
                ref = err if prob.corr is None else max(err, prob.velocity_norm(prob.corr))
                tol = max(min(atol, model.newton_rtol * ref), 1e-6 * atol)
            if err <= tol:
                break
            if newton >= cap:
                raise SolveFailure(f"Newton did not converge in {newton} iterations (residual "
                                   f"{err:.3g} m/s > tolerance {tol:.3g} m/s)" + (
                                       " with the exact surface forms" if cap < model.newton_max_iter else ""))
            errs.append(err)
            if stall_guard and _hopeless(errs, tol, cap):
                raise SolveFailure(f"Newton converges too slowly to reach the tolerance in "
                                   f"{cap} iterations (residual {err:.3g} m/s after {newton}, "
                                   f"tolerance {tol:.3g} m/s)")
            if err0 is None:
                err0 = err
            elif prob.geo_exact and err > DIVERGED * err0:
                # the exact (indefinite) pressure and surface forms: E may fall without bound along a
                # negative-curvature direction, and Newton then runs away (1e116 m/s after 15 iterations
                # in the candle scene) instead of failing; stop early, the driver retries convex
                raise SolveFailure(f"Newton diverges with the exact surface forms at iteration {newton} "
                                   f"(residual {err:.3g} m/s, {err / err0:.3g} × the first)")
            if prob.quadratic:
                cg_tol = 0.5 * tol
            else:
                eta = eta_max
                if err_prev is not None:
                    eta = min(eta_max, 0.9 * (err / err_prev) ** 2)
                    if 0.9 * eta_prev ** 2 > 0.1:
                        eta = max(eta, min(eta_max, 0.9 * eta_prev ** 2))
                    if stall_guard and err > 0.5 * err_prev:
                        # Newton stagnates: the loose forcing made CG stop after an iteration or two
                        # (steepest-descent-like steps; measured on the 100 × capillary-limit ball: 25
                        # Newton iterations of 1 CG iteration each, residual 2.2e-4 m/s, until the cap).
                        # Solve the next Newton systems ten times tighter each time.
                        eta = min(eta, 0.1 * eta_prev)
                eta_prev = eta
                floor = 0.5 * tol
                if stall_guard and full_prev is not None and err_prev is not None:
                    # the CG target's floor leaves room for the Newton step's nonlinear remainder: the
                    # excess of this residual over the last CG residual, scaled quadratically
                    excess = max(err - full_prev, 0.0) * (err / err_prev) ** 2
                    floor = max(floor, min(CG_FLOOR_MAX * tol, tol - 2.0 * excess))
                cg_tol = max(eta * err, floor)
            dv, its, cg_err = prob.pcg(g, Minv, cg_tol, model.cg_max_iter)
            cg += its
            slope = float((g * dv).sum())
            if not (slope < 0.0 and math.isfinite(slope)):
                raise SolveFailure(f"no descent direction at Newton iteration {newton} "
                                   f"(g·δ = {slope:.3g}, residual {err:.3g} m/s)")
            if prob.quadratic:
                r = prob.cg_residual
                dE = 0.5 * (slope - float((r * dv).sum()))
                if dE < 0.0 and math.isfinite(dE) and math.isfinite(cg_err):
                    v = v + dv
                    newton += 1
                    err_prev = err
                    if E is not None:
                        E += dE
                    if trace is not None:
                        trace.append(prob.energy(v))
                    if cg_err <= tol:
                        # the CG residual is the new projected gradient: converged without re-evaluating
                        err, g = cg_err, -r
                        gfull = prob.gradient(v) if need_full else None
                        break
                    continue
                if E is None:
                    E = prob.energy(v)
            alpha = 1.0
            for _ in range(40):
                vt = v + alpha * dv
                Et = prob.energy(vt)
                if math.isfinite(Et) and Et <= E + 1e-4 * alpha * slope:
                    break
                alpha *= 0.5
            else:
                if err <= 10.0 * tol:   # round-off floor of E reached: accept the iterate as converged
                    break
                raise SolveFailure(f"line search found no decrease of E at Newton iteration {newton} "
                                   f"(residual {err:.3g} m/s)")
            v, E = vt, Et
            newton += 1
            err_prev = err
            full_prev = cg_err if alpha == 1.0 else None   # a full Newton step: its CG residual
            if trace is not None:
                trace.append(E)
        # separating walls: release nodes whose wall reaction would be tensile
        if releases >= 4:
            break
        sep = np.flatnonzero(prob.k_on & (prob.k_kind == SEPARATE) & ~prob.k_held)
        if sep.size == 0:
            break
        lam = (gfull[prob.k_node[sep]] * prob.k_n[sep]).sum(axis=1)
        noise = tol * prob.m[prob.k_node[sep]]
        pull = sep[lam < -noise]
        if pull.size == 0:
            break
        prob.k_on[pull] = False
        prob._assemble_projectors()
        releases += 1
    # Coulomb friction from the wall's normal impulse
    if prob.cnode.size and (prob.cmu > 0).any():
        c = prob.cnode
        I = np.eye(prob.d)
        jn = np.linalg.norm(np.einsum("nij,nj->ni", I - prob.cP, gfull[c]), axis=1)
        vt = np.einsum("nij,nj->ni", prob.cP, v[c] - prob.cvel)
        vtn = np.linalg.norm(vt, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(vtn > 0, np.maximum(0.0, 1.0 - prob.cmu * jn / (prob.m[c] * vtn)), 1.0)
        v[c] -= (1.0 - scale)[:, None] * vt
    if not np.isfinite(v).all():
        raise SolveFailure("non-finite grid velocity after the solve")
    rep = {"newton": newton, "cg": cg, "residual": err, "tol": tol, "releases": releases,
           "momentum_residual": prob.residual_norm(g)}
    if any(term.exact_translation for term in prob.terms) and all(
            term.exact_translation for term in prob.point_terms):
        # (a point term that sees v̂ itself, the hysteresis term's contact line, rules it out) Exact minimisation along the uniform translation v̂ → v̂ + c (no wall or collider constraints):
        # only the inertia depends on it (the terms see ∇v̂ only and Σ_i ∇N_i = 0), so c = −Σ_i g_i / Σ_i m_i
        # [m/s] makes Σ_i m_i (v̂_i − v*_i) = 0: linear momentum to round-off, and E can only fall. The
        # stopping rule cannot see this error: it measures D⁻¹ g, and at large steps D_i/m_i ≫ 1 (median
        # 1.2e5 at dt = 100 × the capillary limit, dx = 1/32, λ = 1e4 Pa), so the net force Σ g was
        # 20 × tol Σ m at convergence. ``rep["translation"]`` is |c|.
        c = np.zeros(prob.d)
        if prob.cnode.size == 0:
            # the gradient at the converged v̂ is at hand (the last one the loop evaluated; without
            # constraints nothing changed v̂ since), else evaluate it
            gv = gfull if gfull is not None else prob.gradient(v)
            c = -gv.sum(axis=0) / prob.mass_total
            v = v + c[None, :]
            if trace is not None:
                trace.append(prob.energy(v))
        rep["translation"] = float(np.linalg.norm(c))
    return v, rep


def stable_dt(model: Model, max_speed: float) -> float:
    """Implicit step [s]: only the advection CFL on the speed the step can reach, the largest dt with
    (max|v| + |g| dt) dt <= cfl dx (min with dt_max; cfl dx / max|v| without gravity). With the speed
    at the step's start alone, a drop released at rest above a plate took one step of dt_max
    (8.3 ms: 2.3 cells of free fall at dx = 0.3 mm) and particles tunnelled into a 5-cell plate's flat
    middle, where the SDF has no gradient to push them out (``tests/test_contact_thin.py``)."""
    dt = model.dt_max
    g = math.sqrt(sum(gi * gi for gi in model.gravity))
    reach = model.cfl * model.grid.dx
    if g > 0.0:
        dt = min(dt, 2.0 * reach / (max_speed + math.sqrt(max_speed * max_speed + 4.0 * g * reach)))
    elif max_speed > 0:
        dt = min(dt, reach / max_speed)
    return dt


def step(model: Model, p: Particles, dt: float, t: float = 0.0, ws: ImplicitWorkspace | None = None,
         report: dict | None = None) -> float:
    """Advance ``p`` by one backward-Euler step ``dt`` [s] in place; returns the new max particle speed.

    ``report`` (a dict), when given, receives the solver report (Newton and CG iterations, final
    residual and tolerance in m/s). Raises :class:`SolveFailure` (state unchanged) when the solve fails.
    """
    dt = _check_dt(dt)
    if p.n == 0:
        raise InputError("the particle set is empty: an implicit step needs at least one particle")
    if ws is None:
        ws = ImplicitWorkspace(model, p.n, p.x.dtype)
    core(model, p, dt, t, ws, (), report)
    return finish(model, p, dt, t, ws)


def solve_dt(integrator: str, dt: float) -> float:
    """The step [s] that the implicit solve of a step dt of ``integrator`` sees: dt/2 for "midpoint"
    (:func:`core`), dt for "implicit". It is the step that chooses the surface and pressure forms."""
    return 0.5 * dt if integrator == "midpoint" else dt


def core(model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace, terms=(),
         report: dict | None = None, midpoint: bool = False) -> Problem:
    """Steps 1–4 of the module docstring on ``p`` in place, without the particle projections: the
    Problem of the materials' terms plus ``terms`` (e.g. the surface energy of a split state), its
    solve, the warm-start correction (``ws.warm_dv``, (N, d), when ``model.warm_start``) and G2P.
    Returns the Problem; raises :class:`SolveFailure` with ``p`` untouched when the solve fails.

    ``midpoint``: the implicit midpoint rule instead of backward Euler (second order, no numerical
    damping). The solve is the backward-Euler one of the half step dt/2, whose minimiser is the
    midpoint velocity v̂ = v_{n+½} = v_n + (dt/2) a(x_n + (dt/2) v̂) (every term evaluated at the
    midpoint configuration F̂ = I + (dt/2) ∇v̂); then x, J and F move over the whole step with v̂
    (x ← x + dt v̂, F ← (I + dt ∇v̂) F) and the particles' velocity and affine matrix are G2P'd from
    v_{n+1} = v̂ + P (v̂ − v_n) on the grid: 2 v̂ − v_n on the free components, the wall's v̂ on the
    constrained ones (P the constraint projector, :meth:`Problem.project`; extrapolating the constrained
    components would bounce a liquid off every wall it lands on). For y' = iωy its amplification is
    (1 + iωdt/2)/(1 − iωdt/2): |R| = 1 and the frequency 2 atan(ωdt/2)/dt, a lag of (ωdt)²/12 against
    backward Euler's (ωdt)²/3 and its decay log(1 + (ωdt)²)/(2 dt)."""
    ws.resize(p.n)
    g = model.grid
    d = g.dim
    if transfer.first_outside(p.x, ws.origin, 1.0 / g.dx, ws.shape) >= 0:
        out = g.outside(p.x)
        i = int(out[0]) if out.size else int(transfer.first_outside(p.x, ws.origin, 1.0 / g.dx, ws.shape))
        lo, hi = g.interior_bounds()
        raise StepFailure(f"{max(out.size, 1)} particle(s) left the simulation domain at t = {t:.6g} s, "
                          f"first id {int(p.ids[i])} at {p.x[i].tolist()} m (interior {lo.tolist()} .. "
                          f"{hi.tolist()}); enable walls or enlarge the domain")
    h = solve_dt("midpoint" if midpoint else "implicit", dt)     # the solve's step
    prob = Problem(model, p, h, t, ws, _terms.material_terms(model) + list(terms))
    v, rep = solve(prob)
    if report is not None:
        if report.get("want_energy"):
            rep["energy_parts"] = prob.energy_parts(v)     # one more evaluation of every term
        report.update(rep)
    ws.warm_dv = prob.correction_to_particles(v) if model.warm_start else None
    ws.warm_dt = h
    Gf = ws.G.reshape(-1, d + 1)
    F = p.F if p.F is not None else np.zeros((0, d, d), p.x.dtype)
    g2p = transfer.g2p_3d if d == 3 else transfer.g2p_2d
    if midpoint:
        # v_{n+1} at the particles' start-of-step positions (dt = 0: x, J and F are left bit for bit)
        Gf[prob.act, 1:] = v + prob.project(v - prob.v)
        g2p(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, 0.0, ws.speed2)
        v1, C1 = p.v.copy(), p.C.copy()
    Gf[prob.act, 1:] = v
    g2p(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, dt, ws.speed2)
    if midpoint:
        p.v[:] = v1
        p.C[:] = C1
        ws.speed2[:p.n] = (v1 * v1).sum(axis=1)
    return prob


def finish(model: Model, p: Particles, dt: float, t: float, ws: ImplicitWorkspace,
           speed_from_grid: bool = True) -> float:
    """The particle projections at t + dt and the max speed [m/s] (:func:`solver.integrators.explicit.finish`)."""
    return _explicit_finish(model, p, dt, t, ws, speed_from_grid)


def advance(model: Model, particles: Particles, t0: float, t1: float, nthreads: int | None = None,
            stats: StepStats | None = None) -> StepStats:
    """:func:`solver.integrators.driver.advance` with the implicit integrator (the scene's surface tension, if any,
    included): ``particles`` in place from ``t0`` to exactly ``t1`` [s], each step bounded only by
    the advection CFL (:func:`stable_dt`)."""
    from solver.integrators.driver import advance as drive

    return drive(model, particles, t0, t1, nthreads, stats, integrator="implicit")
