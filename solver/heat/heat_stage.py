"""Heat and concentration as a stage of the step driver (:func:`solver.integrators.driver.step`).

Operator splitting: the particles carry T and c through the step (advection is Lagrangian, free),
and the stage diffuses them once per step on the MPM grid at the *start-of-step* configuration
(positions x^n, volumes J^n V⁰, the free surface of x^n), by backward Euler
(:func:`solver.heat.diffusion.diffuse`):

* temperature: weights w_p = m_p c_p [J/K] (``Material.heat_capacity`` c_p [J/(kg K)]), conductances
  g_p = J_p V⁰_p κ_p (``Material.conductivity`` κ [W/(m K)]); particles of a material with c_p = 0
  take no part (their T is carried, never changed);
* concentration: w_p = m_p [kg], g_p = m_p D_p (``Material.diffusivity`` D [m²/s]: the flux is
  ρ D ∇c), materials with D = 0 take no part.

Boundary points (:class:`solver.heat.settings.HeatSettings`, ``Model.heat``):

* the free surface: the surface particles s_r, dA_r of this step — those of the surface stage when
  the scene has surface tension (the driver hands them over, :attr:`HeatContext.surface`), else the
  stage makes them itself with :func:`solver.surface.surface_step.make_surface` (contact facets
  dropped, and here also every point beyond a box wall or inside a collider): Robin β_r = h dA_r
  with T∞, plus the Neumann flux q dA_r;
* box walls and colliders (:func:`contact_points`): every taking-part particle within δ = dx/2 of a
  wall plane (of a collider's surface, φ ∈ [0, δ)) gives one point on the wall, its projection, with
  area V_p / δ (exact for the emitters' lattice of 2 particles per cell per axis: the first layer's
  V_p / (dx/2) is its share of the wall), β = h_w area with the wall's temperature;
* volumetric sources V_p s_p [W] per material, and placed sources (:class:`solver.heat.settings.
  HeatSource`: a box with a power shared by the particles inside, or a temperature they are held
  towards by a volumetric exchange H V_p (T_s − T), backward Euler per particle before the
  diffusion: bounded by T_s);
* evaporation: the concentration's exchange (c∞, k_m, a flux) optionally only near the contact line
  (:func:`near_support`, ``evaporation_band``), and its latent heat L j dA as a heat load at the same
  points (c is diffused first; ``latent_heat``).

The diffusion uses the start-of-step configuration but runs in :meth:`HeatStage.after` (on the
step's result, whose rows are those of the start state): T and c do not enter the momentum solve of
the same step (a k(T, c) law is evaluated from the start-of-step fields, lagged: constant inside the
step's Newton solve), so diffusing before or after is the same arithmetic, and after the surface
stage's ``before`` its surface particles of x^n exist. Insulated, Σ c_p m T (Σ m c) is conserved to
round-off (:mod:`solver.heat.diffusion`, equation (2)); the split and merge of the surface stage
keep it (children copy T, the merge takes the mass average).

G2P is bounded (``bounds`` of :func:`solver.heat.diffusion.diffuse`) for every field without a
volumetric source: each particle stays within the range of the old values and the exchange values
(u∞ of the Robin points, wall, collider and held temperatures; a prescribed flux or the latent
heat's load opens its side), the excess balanced conservatively, so c stays within
[min c⁰, max c⁰] without exchange and ≥ 0 under an evaporation sink
(plain FLIP increments drove c to −0.02 and 0.4 % above its initial maximum in a 2D drop, 60 steps).
The step event carries what each field gained through its boundary and sources ("heat_exchange",
:meth:`HeatStage.report`): summed, it is the change of Σ m c (Σ c_p m T) to round-off.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.heat import diffusion
from solver.heat.settings import HeatSettings
from solver.state import Model, Particles

CONTACT_BAND = 0.5
"""δ / dx: the particles within this distance of a wall or collider exchange heat with it."""

MARANGONI_TOL = 1.0e-3
"""ε of the Newton tolerance cap ε U_M [m/s] of a step with a k(T, c) law (:func:`marangoni_velocity`).
Measured on a 2D soap layer (dx = 2.5 mm, μ = 3 mPa s, dt = 1/240 s, U_M = 0.022 m/s) after 30 steps,
the top layer's outward displacement against a tight solve at tolerances of 6e-3 / 6e-4 / 1.8e-4 /
6e-5 m/s: 52 / 70 / 81 / 94 % (docs/validation/heat.md)."""

MARANGONI_FLOOR = 1.0e-3
"""The cap never goes below this share of newton_tol dx/dt: a k uniform up to round-off (a control run
without evaporation: c at 0.11 ± an ulp) gave U_M ~ 1e-17 m/s, a tolerance no Newton solve reaches,
and the bake stopped."""


def marangoni_velocity(model: Model, x: np.ndarray, k: np.ndarray, mass: np.ndarray, vol: np.ndarray,
                       dt: float) -> float:
    """U_M = |∇k|_max dt / (ρ dx) [m/s]: the velocity a surface-tension gradient gives the first cell
    of liquid below the surface in one step (traction |∇k| [N/m²] on a layer dx thick). |∇k|_max is
    estimated from the per-particle coefficients k (N,) [N/m] at x (N, d) [m]: the largest range of k
    over a 3^d block of cells, over 2 dx (an upper bound for a gradient resolved over a cell); ρ the
    smallest particle density m/V [kg/m³]. 0 when k is uniform."""
    from scipy import ndimage

    if k.size == 0:
        return 0.0
    g = model.grid
    dx = float(g.dx)
    cell = np.floor((x - np.asarray(g.origin)) / dx).astype(np.int64)
    cell -= cell.min(axis=0)          # over the particles' bounding box of cells only
    shape = tuple(int(n) for n in cell.max(axis=0) + 1)
    flat = np.ravel_multi_index(tuple(cell.T), shape)
    kmax = np.full(int(np.prod(shape)), -np.inf)
    kmin = np.full(int(np.prod(shape)), np.inf)
    np.maximum.at(kmax, flat, k)
    np.minimum.at(kmin, flat, k)
    hi = ndimage.maximum_filter(kmax.reshape(shape), size=3, mode="constant", cval=-np.inf)
    lo = ndimage.minimum_filter(kmin.reshape(shape), size=3, mode="constant", cval=np.inf)
    has = np.isfinite(kmax.reshape(shape))
    grad = float((hi - lo)[has].max()) / (2.0 * dx)
    rho = float((mass / vol).min())
    return grad * dt / (rho * dx)


@dataclass
class HeatContext:
    """What :meth:`HeatStage.before` keeps for :meth:`HeatStage.after`: the start-of-step positions x
    (N, d) [m] and volume ratios J (N,), the step dt [s] and t [s], the free-surface particles
    (:class:`solver.surface.surface_particles.SurfaceParticles`, None until the driver or the stage
    sets them), and the temporary fields the stage put on the state (removed in ``after``)."""

    x: np.ndarray
    J: np.ndarray
    dt: float
    t: float
    surface: object = None
    own_surface: bool = False
    restore: dict | None = None
    velocity_tol: float | None = None


def _material_column(model: Model, name: str) -> np.ndarray:
    return np.array([float(getattr(m, name, 0.0)) for m in model.materials], np.float64)


def heat_fields(model: Model, p: Particles) -> tuple:
    """The fields the scene diffuses: "temperature" when the particles carry it and a material has a
    heat capacity, "concentration" when they carry it and a material has a diffusivity (a tuple)."""
    out = []
    if "temperature" in p.fields and (_material_column(model, "heat_capacity") > 0).any():
        out.append("temperature")
    if "concentration" in p.fields and (_material_column(model, "diffusivity") > 0).any():
        out.append("concentration")
    return tuple(out)


def surface_points(model: Model, surf, t: float) -> tuple:
    """The free-surface points of ``surf`` that exchange with the ambient: (index (B,) into surf, ...)
    without the points beyond a box wall plane or inside a collider (the contact band the surface
    stage keeps for its contour). Returns the kept indices (B,) int64."""
    s = surf.s
    keep = np.ones(s.shape[0], bool)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        keep &= ((s >= lo) & (s <= hi)).all(axis=1)
    if model.colliders and s.shape[0]:
        from solver.surface.surface_step import _sdf_sample
        for c in model.colliders:
            phi, _ = _sdf_sample(c, s, t)
            keep &= phi >= 0.0
    return np.flatnonzero(keep)


def near_support(model: Model, s: np.ndarray, band: float, t: float) -> np.ndarray:
    """(B,) bool: the points s (B, d) [m] within ``band`` [m] of a box wall plane or a collider's
    surface (the contact-line region of :attr:`HeatSettings.evaporation_band`)."""
    near = np.zeros(s.shape[0], bool)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        near |= (np.minimum(s - lo, hi - s) < band).any(axis=1)
    if model.colliders and s.shape[0]:
        from solver.surface.surface_step import _sdf_sample
        for c in model.colliders:
            phi, _ = _sdf_sample(c, s, t)
            near |= np.abs(phi) < band
    return near


def contact_points(model: Model, x: np.ndarray, vol: np.ndarray, part: np.ndarray, t: float) -> list:
    """Wall and collider contact quadrature: a list of (points (B, d) [m], area (B,) [m²], support)
    with support −1 for the box walls and the collider index otherwise (module docstring). ``part``
    (N,) bool: the particles that take part; vol (N,) their current volumes [m³]."""
    dx = model.grid.dx
    delta = CONTACT_BAND * dx
    out = []
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        for a in range(model.dim):
            for plane, side in ((lo[a], 1.0), (hi[a], -1.0)):
                dist = side * (x[:, a] - plane)
                near = np.flatnonzero(part & (dist >= 0.0) & (dist < delta))
                if near.size:
                    y = x[near].copy()
                    y[:, a] = plane
                    out.append((y, vol[near] / delta, -1))
    if model.colliders:
        from solver.surface.surface_step import _sdf_sample
        for ci, c in enumerate(model.colliders):
            phi, n = _sdf_sample(c, x, t)
            near = np.flatnonzero(part & (phi >= 0.0) & (phi < delta))
            if near.size:
                out.append((x[near] - phi[near, None] * n[near], vol[near] / delta, ci))
    return out


class HeatStage:
    """Diffusion of temperature and concentration as a step stage (module docstring).

    settings : the boundary conditions and sources (default ``Model.heat``, else insulated);
    own_surface : make the free-surface particles here (True when the scene has no surface stage);
    surface_opts : how (:class:`solver.surface.surface_step.SurfaceOptions`); law : a
    :class:`solver.surface.surface_law.SurfaceTensionLaw` whose k depends on T or c (then ``before``
    hands the surface stage the per-particle coefficient, see :meth:`before`), or None.

    ``last`` holds the report of the latest step: per field {"cg", "residual", "nodes", "points"}.
    """

    name = "heat"

    def __init__(self, settings: HeatSettings | None = None, own_surface: bool = True, surface_opts=None,
                 law=None):
        self.settings = settings
        self.own_surface = bool(own_surface)
        if surface_opts is None:
            from solver.surface.surface_step import SurfaceOptions
            surface_opts = SurfaceOptions()
        self.surface_opts = surface_opts
        self.law = law
        self.fields = ()
        self.last: dict = {}

    def _settings(self, model: Model) -> HeatSettings:
        s = self.settings if self.settings is not None else getattr(model, "heat", None)
        return s if s is not None else HeatSettings()

    def begin(self, model: Model, p: Particles, t0: float, t1: float) -> None:
        """Once per advance: which fields are diffused (:func:`heat_fields`); placed sources must have
        the model's dimension."""
        self.fields = heat_fields(model, p)
        for reg in self._settings(model).regions:
            if len(reg.lo) != model.dim:
                from solver.errors import InputError
                raise InputError(f"heat source '{reg.name}' has {len(reg.lo)} coordinates per corner but the "
                                 f"grid is {model.dim}D")

    def bound(self, model: Model, integrator: str) -> float:
        """No step limit: backward Euler is unconditionally stable."""
        return math.inf

    def before(self, model: Model, p: Particles, dt: float, t: float, ws, integrator: str):
        """(state, no terms, :class:`HeatContext`). With a k(T, c) law the state is ``p`` with the
        ``surface_tension`` field set to the law's per-particle value from the start-of-step T and c
        (:meth:`solver.surface.surface_law.SurfaceTensionLaw.field_coefficient`), so the surface stage
        takes each surface particle's k from its parent; ``after`` removes it again. With the implicit
        integrator the step's Newton tolerance is then capped at max(ε U_M, 1e-3 newton_tol dx/dt)
        (``ws.velocity_tol``, :data:`MARANGONI_TOL`, :data:`MARANGONI_FLOOR`,
        :func:`marangoni_velocity`), so the Marangoni motion is resolved whatever ``newton_tol``;
        ``after`` lifts the cap."""
        ctx = HeatContext(x=p.x.copy(), J=p.J.copy(), dt=float(dt), t=float(t))
        if self.own_surface and self._needs_surface(model):
            from solver.surface.surface_step import make_surface
            ctx.surface = make_surface(model, p, 0.0, t, self.surface_opts)
            ctx.own_surface = True
        q = p
        if self.law is not None and getattr(self.law, "field_dependent", False):
            own = p.fields.get("surface_tension")
            k = self.law.field_coefficient(p.material, p.fields, own)
            q = Particles(**{a: getattr(p, a) for a in Particles.ARRAYS},
                          fields={**p.fields, "surface_tension": k})
            ctx.restore = {"surface_tension": own}
            if integrator != "explicit" and hasattr(ws, "velocity_tol"):
                # the Newton tolerance must resolve the Marangoni motion: at newton_tol = 1e-2 cells
                # (the drop scene's) the RMS residual over all nodes hid it and half the flow was lost
                um = marangoni_velocity(model, p.x, k, p.mass, p.J * p.vol0, dt)
                atol = model.newton_tol * model.grid.dx / dt
                cap = max(MARANGONI_TOL * um, MARANGONI_FLOOR * atol)
                ws.velocity_tol = cap if cap < atol else None
                ctx.velocity_tol = ws.velocity_tol
        return q, [], ctx

    def _needs_surface(self, model: Model) -> bool:
        st = self._settings(model)
        return bool(st.surface_transfer or st.surface_flux or st.concentration_transfer or st.concentration_flux)

    def after(self, model: Model, q: Particles, ctx: HeatContext, ws) -> Particles:
        """Diffuse the fields of ``q`` (the step's result, rows of the start state) over the start-of-step
        configuration of ``ctx``; returns the state without the stage's temporary fields."""
        r = q
        if hasattr(ws, "velocity_tol"):
            ws.velocity_tol = None
        if ctx.restore is not None:
            fields = {k: a for k, a in q.fields.items() if k not in ctx.restore}
            for k, a in ctx.restore.items():
                if a is not None:
                    fields[k] = a
            r = Particles(**{a: getattr(q, a) for a in Particles.ARRAYS}, fields=fields)
        self.last = {}
        latent = None
        for name in sorted(self.fields):        # concentration first: its surface flux carries latent heat
            info = self.diffuse_field(model, r, ctx, name, latent)
            if name == "concentration":
                latent = info.pop("latent", None)
            info.pop("point_flux", None)
            self.last[name] = info
        return r

    def diffuse_field(self, model: Model, r: Particles, ctx: HeatContext, name: str, latent=None) -> dict:
        """One backward-Euler step of field ``name`` of ``r`` in place (module docstring). ``latent``:
        (points (B, d), heat loads (B,) [W]) the concentration step's latent heat, added to the
        temperature's right side; the concentration step returns its own under "latent"."""
        st = self._settings(model)
        mat = r.material
        dx = model.grid.dx
        vol = ctx.J * r.vol0
        if name == "temperature":
            cap = _material_column(model, "heat_capacity")[mat]
            kap = _material_column(model, "conductivity")[mat]
            weight = r.mass * cap
            cond = vol * kap
            h_s, u_inf, q_s = st.surface_transfer, st.ambient_temperature, st.surface_flux
            diff = np.where(cap > 0.0, kap / np.where(cap > 0.0, cap * r.mass / vol, 1.0), 0.0)
        else:
            D = _material_column(model, "diffusivity")[mat]
            weight = np.where(D > 0.0, r.mass, 0.0)
            cond = r.mass * D
            h_s, u_inf, q_s = st.concentration_transfer, st.ambient_concentration, st.concentration_flux
            diff = D
        part = weight > 0.0
        pts, beta, load = [], [], []
        ext = []        # the exchange values the solution can reach (for the bounded G2P)
        surf = ctx.surface
        if surf is not None and surf.n_surface and (h_s or q_s):
            keep = surface_points(model, surf, ctx.t)
            keep = keep[part[surf.parent[keep]]]
            if name == "concentration" and st.evaporation_band > 0.0:
                keep = keep[near_support(model, surf.s[keep], st.evaporation_band, ctx.t)]
            dA = surf.dA[keep]
            if keep.size:
                ext += [u_inf] if h_s else []
                ext += [math.copysign(math.inf, q_s)] if q_s else []
            pts.append(surf.s[keep])
            beta.append(h_s * dA)
            load.append(h_s * dA * u_inf + q_s * dA)
        if name == "temperature" and (st.wall_transfer > 0 or any(h > 0 for h in st.collider_transfer)):
            for y, area, sup in contact_points(model, ctx.x, vol, part, ctx.t):
                if sup < 0:
                    h, tw = st.wall_transfer, st.wall_temperature
                elif sup < len(st.collider_transfer):
                    h, tw = st.collider_transfer[sup], st.collider_temperature[sup]
                else:
                    continue
                if h > 0:
                    ext.append(tw)
                    pts.append(y)
                    beta.append(h * area)
                    load.append(h * area * tw)
        if name == "temperature" and latent is not None and latent[0].shape[0]:
            ext += [math.copysign(math.inf, float(latent[1].sum()))]
            pts.append(latent[0])
            beta.append(np.zeros(latent[0].shape[0]))
            load.append(latent[1])
        source = None
        if name == "temperature" and st.source and any(st.source):
            s = np.zeros(len(model.materials))
            s[:len(st.source)] = st.source[:len(model.materials)]
            source = vol * s[mat]
        if name == "temperature":
            for reg in st.regions:
                inside = np.flatnonzero(part & reg.inside(ctx.x))
                if not inside.size:
                    continue
                if reg.power is not None:      # P shared by volume: V_p P / Σ V
                    source = np.zeros(r.n) if source is None else source
                    source[inside] += vol[inside] * (reg.power / float(vol[inside].sum()))
                else:   # held towards T_s: H V_p (T_s − T) per particle, backward Euler (bounded by T_s)
                    ext.append(reg.temperature)
                    a = ctx.dt * reg.transfer * vol[inside] / weight[inside]
                    u = r.fields[name]
                    u[inside] = (u[inside] + a * reg.temperature) / (1.0 + a)
        d = model.dim
        P = np.concatenate(pts) if pts else np.zeros((0, d))
        B = np.concatenate(beta) if beta else np.zeros(0)
        L = np.concatenate(load) if load else np.zeros(0)
        phi = -np.expm1(-st.subgrid_relaxation * diff * ctx.dt / (dx * dx))
        u = r.fields[name]
        # bounded G2P (the maximum principle) within the old values and the exchange values; a
        # volumetric source or an outward (inward) prescribed flux leaves that side unbounded
        bounds = None if source is not None else (min(ext, default=math.inf), max(ext, default=-math.inf))
        info = diffusion.diffuse(model.grid, ctx.x, weight, cond, u, ctx.dt, P, B, L, source, phi, st.rtol,
                                 st.max_iter, bounds=bounds)
        info["points"] = int(P.shape[0])
        if name == "concentration" and st.latent_heat > 0.0 and P.shape[0]:
            info["latent"] = (P, st.latent_heat * info["point_flux"])   # kg/s in -> L kg/s W in
        return info

    def report(self) -> dict:
        """The latest step's figures for the driver's step event: {"heat_cg": {field: CG iterations},
        "heat_exchange": {field: what Σ_p w_p u_p gained in the step, J for temperature, kg for
        concentration (negative: evaporated)}, "heat_limited": {field: particles whose G2P update was
        limited}} (empty when nothing was diffused). Summed over the step events, "heat_exchange"
        is the change of Σ c_p m T (Σ m c) to round-off."""
        if not self.last:
            return {}
        return {"heat_cg": {k: v["cg"] for k, v in self.last.items()},
                "heat_exchange": {k: v["exchanged"] for k, v in self.last.items()},
                "heat_limited": {k: v["limited"] for k, v in self.last.items()}}


def _field_range(values, extra, pad=0.1):
    lo = min([float(values.min())] + list(extra))
    hi = max([float(values.max())] + list(extra))
    span = hi - lo
    return (lo - pad * span, hi + pad * span)


def scene_heat_stage(model: Model, p: Particles | None, law, surface: bool):
    """(the heat stage the scene needs or None, the surface tension law to use).

    A heat stage when the particles carry a field a material diffuses (:func:`heat_fields`), or a
    k(T, c) law (:attr:`solver.surface.surface_law.SurfaceTensionLaw.field_dependent`) reads a field
    they carry; ``surface``: the scene has a surface stage (whose surface particles the heat stage
    then uses). The law comes back with the T and c ranges of its step bound narrowed to what this
    advance can reach (the particles' values and the boundary values, 10 % margin; without sources
    backward Euler keeps T within them up to the scheme's small overshoots)."""
    from solver.surface.surface_law import SurfaceTensionLaw

    if p is None:
        return None, law
    fields = heat_fields(model, p)
    dep = (isinstance(law, SurfaceTensionLaw) and law.field_dependent
           and ("temperature" in p.fields or "concentration" in p.fields))
    if not fields and not dep:
        return None, law
    if dep and p.n:
        st = model.heat if model.heat is not None else HeatSettings()
        kw = {}
        T = p.fields.get("temperature")
        powered = any(r.power for r in st.regions)
        if T is not None and not (st.source and any(st.source)) and not st.surface_flux and not powered:
            ext = [st.ambient_temperature] if st.surface_transfer else []
            ext += [r.temperature for r in st.regions if r.temperature is not None]
            ext += [st.wall_temperature] if st.wall_transfer else []
            ext += [tc for tc, hc in zip(st.collider_temperature, st.collider_transfer) if hc]
            lo, hi = _field_range(T, ext)
            kw["temperature_range"] = (max(lo, 0.0), hi)
        c = p.fields.get("concentration")
        if c is not None and not st.concentration_flux:
            ext = [st.ambient_concentration] if st.concentration_transfer else []
            lo, hi = _field_range(c, ext)
            kw["concentration_range"] = (max(lo, 0.0), hi)
        if kw:
            import dataclasses
            law = dataclasses.replace(law, **kw)
    return HeatStage(own_surface=not surface, law=law if dep else None), law
