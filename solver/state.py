"""Static model and per-step state of the MPM solver (no numerics here).

The split follows warp's Model/State and JAX-MD's state + step function:

* :class:`Particles` — the mutable per-step state, structure of arrays, SI units;
* :class:`GridSpec`, :class:`Material`, :class:`Collider`, :class:`Model` — the static description
  of a scene (frozen dataclasses, built once at the pipeline boundary);
* the step functions live in :mod:`solver.integrators.explicit` (and later the implicit integrator).

Shapes use ``d`` for the spatial dimension (2 or 3) and ``N`` for the particle count.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from solver import fields as fieldreg
from solver.errors import InputError

BOUNDARY_KINDS = {"sticky": 0, "slip": 1, "separate": 2}
"""Boundary conditions, as integer codes handed to the kernels.

sticky: the velocity relative to the wall is zero; slip: its normal component is zero;
separate: the normal component is clamped only when it points into the wall (the liquid may leave).
"""


@dataclass
class Particles:
    """Particle state, structure of arrays (all float64 unless stated; SI units).

    Attributes
    ----------
    x : (N, d) positions [m]
    v : (N, d) velocities [m/s]
    C : (N, d, d) APIC affine velocity matrices [1/s] (B_p D_p^-1 of Jiang et al. 2015)
    J : (N,) volume ratio det F (liquids are J-based)
    mass : (N,) particle masses [kg]
    vol0 : (N,) rest volumes V_p^0 [m^3]
    material : (N,) int32 index into ``Model.materials``
    ids : (N,) int64 persistent particle ids (stable across sorting, emission and export)
    F : (N, d, d) deformation gradient, or None when no material in the scene needs it (solids)
    fields : name -> (N,) optional per-particle fields registered in :data:`solver.fields.FIELDS`
        (temperature [K], concentration, phase, surface_tension [N/m], ...); empty by default. Every
        method below carries them (sorting, copies, joins, checkpoints through :meth:`arrays`), and
        :mod:`solver.surface.resample` splits and merges them by their spec's merge rule.
    """

    x: np.ndarray
    v: np.ndarray
    C: np.ndarray
    J: np.ndarray
    mass: np.ndarray
    vol0: np.ndarray
    material: np.ndarray
    ids: np.ndarray
    F: np.ndarray | None = None
    fields: dict = dataclasses.field(default_factory=dict)

    ARRAYS = ("x", "v", "C", "J", "mass", "vol0", "material", "ids", "F")
    """Names of the core arrays (the fields are not among them)."""

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    @classmethod
    def create(cls, x, density, material=0, v=None, first_id=0, vol0=None, with_F=False,
               dtype=np.float64) -> "Particles":
        """Particles at rest positions ``x`` (N, d) with volume ``vol0`` each (default: equal share).

        ``density`` [kg/m^3] sets mass = density * vol0. ``vol0`` may be a scalar or (N,).
        """
        x = np.ascontiguousarray(x, dtype=dtype)
        if x.ndim != 2 or x.shape[1] not in (2, 3):
            raise InputError(f"particle positions must have shape (N, 2) or (N, 3), got {x.shape}")
        n, d = x.shape
        if vol0 is None:
            raise InputError("Particles.create needs vol0 (rest volume per particle, m^3)")
        vol = np.broadcast_to(np.asarray(vol0, dtype=dtype), (n,)).copy()
        vel = np.zeros((n, d), dtype) if v is None else np.ascontiguousarray(
            np.broadcast_to(np.asarray(v, dtype=dtype), (n, d))).copy()
        F = None
        if with_F:
            F = np.ascontiguousarray(np.broadcast_to(np.eye(d, dtype=dtype), (n, d, d))).copy()
        return cls(
            x=x.copy(), v=vel, C=np.zeros((n, d, d), dtype), J=np.ones(n, dtype),
            mass=vol * dtype(density), vol0=vol,
            material=np.full(n, material, np.int32),
            ids=np.arange(first_id, first_id + n, dtype=np.int64), F=F)

    def copy(self) -> "Particles":
        return dataclasses.replace(self, **{k: (None if getattr(self, k) is None else getattr(self, k).copy())
                                            for k in self.ARRAYS},
                                   fields={k: a.copy() for k, a in self.fields.items()})

    def field(self, name: str) -> np.ndarray | None:
        """The (N,) array of field ``name``, or None when these particles do not carry it.

        Raises :class:`InputError` for a name that is not registered (:data:`solver.fields.FIELDS`)."""
        fieldreg.spec(name)
        return self.fields.get(name)

    def set_field(self, name: str, values) -> np.ndarray:
        """Set field ``name`` to ``values`` (a number for every particle, or an (N,) array), converted to
        the field's dtype; returns the stored array. :class:`InputError` for an unregistered name, a
        wrong length, NaN/inf or a non-integer label."""
        a = fieldreg.spec(name).coerce(values, self.n)
        if a is values:
            a = a.copy()
        self.fields[name] = a
        return a

    def permute(self, order: np.ndarray) -> None:
        """Reorder every array (fields included) in place by ``order`` (N,) int64 (a permutation)."""
        for k in self.ARRAYS:
            a = getattr(self, k)
            if a is not None:
                setattr(self, k, np.ascontiguousarray(a[order]))
        for k, a in self.fields.items():
            self.fields[k] = np.ascontiguousarray(a[order])

    def concatenate(self, other: "Particles") -> "Particles":
        """A new state holding ``self`` followed by ``other`` (used by emitters).

        A field that only one side carries is filled with its default on the other side (an
        :class:`InputError` when the field has no default and that side has particles)."""
        if (self.F is None) != (other.F is None):
            raise InputError("cannot join particle sets with and without deformation gradients")
        kw = {}
        for k in self.ARRAYS:
            a, b = getattr(self, k), getattr(other, k)
            kw[k] = None if a is None else np.concatenate([a, b])
        fields = {}
        for name in sorted(set(self.fields) | set(other.fields)):
            sp = fieldreg.spec(name)
            parts = []
            for side in (self, other):
                a = side.fields.get(name)
                if a is None:
                    if side.n and sp.default is None:
                        raise InputError(f"cannot join particle sets: field '{name}' [{sp.unit}] has no default "
                                         f"and {side.n} particle(s) lack it; set it on every particle set "
                                         "(every emitter) or on none")
                    a = sp.full(side.n) if side.n else np.zeros(0, sp.dtype)
                parts.append(a)
            fields[name] = np.concatenate(parts).astype(sp.dtype, copy=False)
        return Particles(**kw, fields=fields)

    def arrays(self) -> dict:
        """Name -> array for every array present (for checkpoints): the core arrays, then the fields
        under their own names in sorted order (so a checkpoint's contents do not depend on the order
        fields were added in)."""
        out = {k: getattr(self, k) for k in self.ARRAYS if getattr(self, k) is not None}
        for k in sorted(self.fields):
            out[k] = self.fields[k]
        return out

    @classmethod
    def from_arrays(cls, a: dict, extra=()) -> "Particles":
        """Inverse of :meth:`arrays`: core arrays by name, every other entry a registered field.

        ``extra``: names in ``a`` that are neither (e.g. a checkpoint's ``frame``, ``time``,
        ``next_id``) and are skipped. Raises :class:`InputError` naming an unknown entry."""
        core = {k: a[k] for k in cls.ARRAYS if k in a}
        missing = [k for k in cls.ARRAYS if k != "F" and k not in core]
        if missing:
            raise InputError(f"particle arrays {missing} are missing (have {sorted(a)})")
        fields = {}
        for k in sorted(set(a) - set(cls.ARRAYS) - set(extra)):
            fieldreg.spec(k)
            fields[k] = np.asarray(a[k])
        return cls(**core, fields=fields)

    def validate(self, grid: "GridSpec | None" = None) -> None:
        """Raise :class:`InputError` on inconsistent shapes, NaN/inf, or particles outside ``grid``."""
        n, d = self.x.shape
        shapes = {"v": (n, d), "C": (n, d, d), "J": (n,), "mass": (n,), "vol0": (n,), "material": (n,),
                  "ids": (n,)}
        if self.F is not None:
            shapes["F"] = (n, d, d)
        for k, s in shapes.items():
            a = getattr(self, k)
            if a.shape != s:
                raise InputError(f"particle array '{k}' has shape {a.shape}, expected {s}")
        for name, a in self.fields.items():
            sp = fieldreg.spec(name)
            if not isinstance(a, np.ndarray) or a.shape != (n,):
                raise InputError(f"particle field '{name}' has shape {np.shape(a)}, expected ({n},)")
            if a.dtype != sp.dtype:
                raise InputError(f"particle field '{name}' has dtype {a.dtype}, expected {np.dtype(sp.dtype)} "
                                 "(use Particles.set_field)")
        for k in ("x", "v", "C", "J", "mass", "vol0") + (("F",) if self.F is not None else ()):
            a = getattr(self, k)
            bad = ~np.isfinite(a.reshape(n, -1)).all(axis=1) if n else np.zeros(0, bool)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputError(f"particle '{k}' is not finite for {int(bad.sum())} particle(s), "
                                 f"first id {int(self.ids[i])}: {a[i]}")
        for name, a in self.fields.items():
            if a.dtype.kind == "f" and n and not np.isfinite(a).all():
                bad = ~np.isfinite(a)
                i = int(np.flatnonzero(bad)[0])
                raise InputError(f"particle field '{name}' is not finite for {int(bad.sum())} particle(s), "
                                 f"first id {int(self.ids[i])}: {a[i]}")
        if n and (self.mass <= 0).any():
            i = int(np.flatnonzero(self.mass <= 0)[0])
            raise InputError(f"particle mass must be positive; id {int(self.ids[i])} has {self.mass[i]}")
        if grid is not None:
            if d != grid.dim:
                raise InputError(f"particles are {d}D but the grid is {grid.dim}D")
            i = grid.outside(self.x)
            if i.size:
                p = int(i[0])
                lo, hi = grid.interior_bounds()
                raise InputError(
                    f"{i.size} particle(s) outside the simulation domain, first id {int(self.ids[p])} at "
                    f"{self.x[p].tolist()} m; the domain interior is {lo.tolist()} .. {hi.tolist()} m "
                    "(enlarge the domain or move the emitter)")


FACES = ("-x", "+x", "-y", "+y", "-z", "+z")
"""The box wall faces in the order of :attr:`Model.contact_angle` (2D: the first four)."""

STICKY_WHY = ("a sticky support holds the liquid touching it at rest, so its contact line cannot move and an "
              "angle other than 90° would only strain the pinned layer; use boundary \"slip\" (or "
              "\"separate\") for a wetting support, or set the contact angle to 90")


def check_contact_angle(value, what: str) -> float:
    """θ [degrees] as a float, or an :class:`InputError` naming ``what`` when it is not a number in the
    open interval (0°, 180°) (0 and 180 are total wetting and total non-wetting: no equilibrium cap)."""
    try:
        th = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number of degrees in (0, 180), got {value!r}") from None
    if not (0.0 < th < 180.0):
        raise InputError(f"{what} must lie strictly between 0 and 180 degrees, got {value!r} (0 and 180 are "
                         "total wetting / non-wetting, which have no equilibrium contact line; use e.g. 5 or 175)")
    return th


HYSTERESIS_WHY = ("the receding angle θ_r is the smallest a contact line holds before it recedes and the "
                  "advancing angle θ_a the largest before it advances, so θ_r <= contact_angle <= θ_a "
                  "(contact_angle is the angle the contour continues at through the support, and both "
                  "limits default to it)")


def check_hysteresis(theta, adv, rec, what: str) -> tuple:
    """(θ_a, θ_r) [degrees] of a support whose Young angle is ``theta``: each None → ``theta``;
    :class:`InputError` naming ``what`` (e.g. "collider 'c': contact_angle") unless both lie in (0, 180)
    and θ_r <= θ <= θ_a (:data:`HYSTERESIS_WHY`)."""
    a = theta if adv is None else check_contact_angle(adv, f"{what}_advancing")
    r = theta if rec is None else check_contact_angle(rec, f"{what}_receding")
    if r > a:
        raise InputError(f"{what}_receding = {r:g}° exceeds {what}_advancing = {a:g}°; "
                         f"{HYSTERESIS_WHY}: swap them")
    if not (r <= theta <= a):
        raise InputError(f"{what} = {theta:g}° lies outside [{what}_receding, {what}_advancing] = "
                         f"[{r:g}°, {a:g}°]; {HYSTERESIS_WHY}: set {what} between them")
    return a, r


@dataclass(frozen=True)
class GridSpec:
    """Uniform background grid: nodes at ``origin + i * dx`` for ``0 <= i < shape``.

    Particles must stay at least ``1.5 dx`` inside the node box so that the quadratic B-spline stencil
    (3 nodes per axis) never leaves the grid; the box walls take ``wall_cells`` more cells.
    """

    origin: tuple
    dx: float
    shape: tuple
    wall_cells: int = 2

    def __post_init__(self):
        if len(self.origin) != len(self.shape) or len(self.shape) not in (2, 3):
            raise InputError(f"grid origin {self.origin} and shape {self.shape} must both have 2 or 3 entries")
        if not (np.isfinite(self.dx) and self.dx > 0):
            raise InputError(f"grid spacing dx must be positive and finite, got {self.dx}")
        if min(self.shape) < 2 * self.wall_cells + 4:
            raise InputError(f"grid shape {self.shape} is too small: need at least {2 * self.wall_cells + 4} "
                             "nodes per axis")

    @classmethod
    def box(cls, lo, hi, dx, wall_cells=2) -> "GridSpec":
        """Grid whose node box is [lo, hi] (rounded up to whole cells)."""
        lo = np.asarray(lo, float)
        hi = np.asarray(hi, float)
        n = np.ceil((hi - lo) / dx - 1e-9).astype(int) + 1
        return cls(tuple(lo.tolist()), float(dx), tuple(int(k) for k in n), wall_cells)

    @property
    def dim(self) -> int:
        return len(self.shape)

    @property
    def n_nodes(self) -> int:
        return int(np.prod(self.shape))

    def interior_bounds(self):
        """(lo, hi) in metres of the region particles may occupy (stencil margin 1.5 dx)."""
        o = np.asarray(self.origin, float)
        top = o + (np.asarray(self.shape) - 1) * self.dx
        return o + 1.5 * self.dx, top - 1.5 * self.dx

    def outside(self, x: np.ndarray) -> np.ndarray:
        """Indices of positions (N, d) outside :meth:`interior_bounds`."""
        lo, hi = self.interior_bounds()
        return np.flatnonzero(((x < lo) | (x > hi)).any(axis=1))

    def walls_bounds(self):
        """(lo, hi) [m] of the box wall planes, ``wall_cells`` cells inside the node box; nodes on or
        beyond a plane get the wall condition and particles are kept on its inner side."""
        o = np.asarray(self.origin, float)
        top = o + (np.asarray(self.shape) - 1) * self.dx
        return o + self.wall_cells * self.dx, top - self.wall_cells * self.dx


@dataclass(frozen=True)
class Material:
    """A material. Liquids use ψ(J) = λ/2 (J − 1)²; solids the fixed-corotated model.

    Attributes
    ----------
    name : label used by the pipeline
    density : rest density ρ [kg/m^3]
    bulk : λ [Pa], the bulk stiffness of ψ(J) (liquid) or the first Lamé parameter (solid)
    kind : "liquid" or "solid"
    mu : shear modulus μ [Pa] (solids)
    viscosity : dynamic viscosity η [Pa s]
    surface_tension : coefficient k [N/m] of the liquid's free surface (0: none); the step driver adds
        the surface stage when a material has one (:func:`solver.integrators.driver.scene_stages`)
    surface_tension_gradient : () or (d,) [N/m²], k's gradient over world position
    surface_tension_rate : [N/(m s)], k's rate over time (k = k₀ + g·x + β t, :mod:`solver.surface.surface_law`)
    surface_tension_law : None or a :class:`solver.surface.surface_law.FieldDependence`: k over the
        parent particle's temperature and concentration (linear in T, linear or Szyszkowski in c)
    heat_capacity : c_p [J/(kg K)]; 0 (default): the material takes no part in heat diffusion (its
        particles carry their temperature unchanged), :mod:`solver.heat`
    conductivity : κ [W/(m K)] (needs a heat capacity)
    diffusivity : D [m²/s] of the ``concentration`` field; 0 (default): no diffusion of c
    """

    name: str = "water"
    density: float = 1000.0
    bulk: float = 2.0e5
    kind: str = "liquid"
    mu: float = 0.0
    viscosity: float = 0.0
    surface_tension: float = 0.0
    surface_tension_gradient: tuple = ()
    surface_tension_rate: float = 0.0
    surface_tension_law: object = None
    heat_capacity: float = 0.0
    conductivity: float = 0.0
    diffusivity: float = 0.0

    def __post_init__(self):
        for k in ("density", "bulk"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val > 0):
                raise InputError(f"material '{self.name}': {k} must be positive and finite, got {val}")
        for k in ("mu", "viscosity"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val >= 0):
                raise InputError(f"material '{self.name}': {k} must be non-negative and finite, got {val}")
        if self.kind not in ("liquid", "solid"):
            raise InputError(f"material '{self.name}': kind must be 'liquid' or 'solid', got {self.kind!r}")
        if self.kind == "solid" and self.mu <= 0:
            raise InputError(f"material '{self.name}': a solid needs a positive shear modulus mu")
        k = self.surface_tension
        if not (np.isfinite(k) and k >= 0):
            raise InputError(f"material '{self.name}': surface_tension must be non-negative and finite [N/m], got {k}")
        g = np.asarray(self.surface_tension_gradient, np.float64)
        if g.ndim != 1 or g.size not in (0, 2, 3) or not np.isfinite(g).all():
            raise InputError(f"material '{self.name}': surface_tension_gradient must be 2 or 3 finite numbers "
                             f"[N/m²], got {self.surface_tension_gradient}")
        if not np.isfinite(self.surface_tension_rate):
            raise InputError(f"material '{self.name}': surface_tension_rate must be finite [N/(m s)]")
        if self.kind == "solid" and (k > 0 or g.any() or self.surface_tension_rate or self.surface_tension_law):
            raise InputError(f"material '{self.name}': a solid has no surface tension (it acts on liquid "
                             "surfaces); remove surface_tension from this material or make it kind = \"liquid\"")
        for key, unit in (("heat_capacity", "J/(kg K)"), ("conductivity", "W/(m K)"), ("diffusivity", "m²/s")):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not (np.isfinite(val) and val >= 0):
                raise InputError(f"material '{self.name}': {key} must be a non-negative finite number [{unit}], "
                                 f"got {val!r}")
        if self.conductivity > 0 and self.heat_capacity <= 0:
            raise InputError(f"material '{self.name}': conductivity = {self.conductivity} W/(m K) needs a positive "
                             "heat_capacity [J/(kg K)] (a material without one takes no part in heat diffusion)")
        if self.surface_tension_law is not None:
            from solver.surface.surface_law import FieldDependence
            if not isinstance(self.surface_tension_law, FieldDependence):
                raise InputError(f"material '{self.name}': surface_tension_law must be a "
                                 f"solver.surface.surface_law.FieldDependence, got {self.surface_tension_law!r}")

    @property
    def sound_speed(self) -> float:
        """Longitudinal wave speed sqrt((λ + 2μ)/ρ) [m/s]."""
        return float(np.sqrt((self.bulk + 2.0 * self.mu) / self.density))


@dataclass(frozen=True)
class Collider:
    """A static or translating collider given as a signed-distance grid (negative inside).

    Attributes
    ----------
    sdf : (nx, ny[, nz]) float64 signed distance [m] sampled at ``origin + i * spacing``
    origin : (d,) position of sample (0, 0[, 0]) [m]
    spacing : sample spacing [m]
    boundary : "sticky", "slip" or "separate"
    friction : Coulomb coefficient μ_f (separate/slip only; 0 = frictionless)
    velocity : (d,) translation velocity [m/s]; the SDF moves rigidly with it from ``time0``
    time0 : time [s] at which ``sdf`` is where it is sampled
    name : label used in error messages (file or prim path)
    contact_angle : Young's contact angle θ of a liquid on it [degrees], in (0, 180); 90 is neutral (the
        wetted interface carries k_w = −k cos θ, :func:`solver.surface.surface_step.wetting_facets`)
    contact_angle_grid : None, or θ [degrees] varying over the collider's surface: an array of the SDF's
        shape on the same samples (multilinear between them, read at each wetted facet); it replaces
        ``contact_angle``. Every value in (0, 180).
    node_band : [m] >= 0: the collider's condition applies at the grid nodes with φ <= node_band (default
        0: the nodes on or inside it). A wall that does not lie on a node plane (a curved glass) leaves
        the nodes just outside it free: the liquid's pressure pushes them into the wall, the particles
        that cross it are projected back onto its surface without changing J, and they pile up there
        (an 8 mm pool at rest in a round glass sank 3.5 mm in 0.5 s, ``docs/validation/heat.md``); one
        cell (node_band = dx) holds the liquid's normal velocity before the wall. Particles are still
        projected onto φ = 0.
    contact_angle_advancing, contact_angle_receding : contact angle hysteresis [degrees] (None: equal
        to ``contact_angle``, no hysteresis): a contact line on it advances at θ_a, recedes at θ_r and
        stays pinned while its angle lies between them (θ_r <= contact_angle <= θ_a;
        :class:`solver.terms.WettingHysteresis`); implicit integrator only; not with a
        ``contact_angle_grid``. Resolved: the attributes ``theta_advancing`` / ``theta_receding``
    """

    sdf: np.ndarray
    origin: tuple
    spacing: float
    boundary: str = "separate"
    friction: float = 0.0
    velocity: tuple | None = None
    time0: float = 0.0
    name: str = "collider"
    contact_angle: float = 90.0
    contact_angle_grid: np.ndarray | None = None
    node_band: float = 0.0
    contact_angle_advancing: float | None = None
    contact_angle_receding: float | None = None

    def __post_init__(self):
        sdf = np.asarray(self.sdf)
        d = len(self.origin)
        if d not in (2, 3):
            raise InputError(f"collider '{self.name}': origin must have 2 or 3 entries, got {self.origin}")
        if sdf.ndim != d:
            raise InputError(f"collider '{self.name}': SDF grid has {sdf.ndim} axes, shape {sdf.shape}, "
                             f"but its origin has {d} entries; give a {d}-axis array")
        if min(sdf.shape) < 2:
            raise InputError(f"collider '{self.name}': SDF grid shape {sdf.shape} needs at least 2 samples "
                             "per axis for trilinear lookup")
        if not np.isfinite(sdf).all():
            raise InputError(f"collider '{self.name}': SDF grid contains NaN or inf")
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise InputError(f"collider '{self.name}': spacing must be positive, got {self.spacing}")
        if self.boundary not in BOUNDARY_KINDS:
            raise InputError(f"collider '{self.name}': boundary must be one of {sorted(BOUNDARY_KINDS)}, "
                             f"got {self.boundary!r}")
        if not (np.isfinite(self.friction) and self.friction >= 0):
            raise InputError(f"collider '{self.name}': friction must be >= 0, got {self.friction}")
        if self.velocity is not None and len(self.velocity) != d:
            raise InputError(f"collider '{self.name}': velocity must have {d} entries")
        if not (np.isfinite(self.node_band) and self.node_band >= 0):
            raise InputError(f"collider '{self.name}': node_band must be >= 0 m, got {self.node_band}")
        th = check_contact_angle(self.contact_angle, f"collider '{self.name}': contact_angle")
        if th != 90.0 and self.boundary == "sticky":
            raise InputError(f"collider '{self.name}': contact_angle = {th:g}° on a sticky boundary; " + STICKY_WHY)
        object.__setattr__(self, "contact_angle", th)
        a, r = check_hysteresis(th, self.contact_angle_advancing, self.contact_angle_receding,
                                f"collider '{self.name}': contact_angle")
        if (a != th or r != th) and self.boundary == "sticky":
            raise InputError(f"collider '{self.name}': contact_angle_advancing / _receding on a sticky boundary; "
                             + STICKY_WHY)
        if (a != th or r != th) and self.contact_angle_grid is not None:
            raise InputError(f"collider '{self.name}': contact_angle_advancing / _receding with a contact angle "
                             "pattern (contact_angle_grid) are not supported; remove the pattern or the "
                             "advancing/receding angles")
        # the resolved angles (the fields keep what was given: None follows contact_angle, so that
        # dataclasses.replace(c, contact_angle=...) moves both with it)
        object.__setattr__(self, "theta_advancing", a)
        object.__setattr__(self, "theta_receding", r)
        object.__setattr__(self, "sdf", np.ascontiguousarray(sdf, dtype=np.float64))
        if self.contact_angle_grid is not None:
            ga = np.asarray(self.contact_angle_grid, dtype=np.float64)
            if ga.shape != sdf.shape:
                raise InputError(f"collider '{self.name}': contact_angle_grid has shape {ga.shape} but the SDF "
                                 f"{sdf.shape}; give θ on the SDF's samples")
            bad = ~(np.isfinite(ga) & (ga > 0.0) & (ga < 180.0))
            if bad.any():
                i = np.unravel_index(int(np.flatnonzero(bad)[0]), ga.shape)
                raise InputError(f"collider '{self.name}': contact_angle_grid{list(i)} = {ga[i]:g}; contact angles "
                                 "must lie strictly between 0 and 180 degrees (90 = neutral)")
            if self.boundary == "sticky" and (ga != 90.0).any():
                raise InputError(f"collider '{self.name}': a contact angle pattern on a sticky boundary; " + STICKY_WHY)
            object.__setattr__(self, "contact_angle_grid", np.ascontiguousarray(ga))

    @property
    def wets(self) -> bool:
        """True when some part of it has a contact angle other than 90° (it carries a wetting term)."""
        if self.contact_angle_grid is not None:
            return bool((self.contact_angle_grid != 90.0).any())
        return self.contact_angle != 90.0 or self.hysteresis

    @property
    def hysteresis(self) -> bool:
        """True when its advancing and receding angles differ."""
        return self.theta_advancing != self.theta_receding

    @property
    def dim(self) -> int:
        return len(self.origin)

    @property
    def moving(self) -> bool:
        return self.velocity is not None and any(float(c) != 0.0 for c in self.velocity)

    def offset(self, t: float) -> np.ndarray:
        """Translation [m] of the SDF at time ``t`` relative to ``time0``."""
        if self.velocity is None:
            return np.zeros(self.dim)
        return np.asarray(self.velocity, float) * (t - self.time0)


@dataclass(frozen=True)
class Model:
    """Everything static about a scene, handed to the step functions.

    Attributes
    ----------
    grid : the background grid
    materials : tuple of :class:`Material`, indexed by ``Particles.material``
    gravity : (d,) acceleration [m/s^2]
    walls : boundary kind of the box walls ("sticky", "slip", "separate") or None for no walls
    wall_friction : Coulomb coefficient on the box walls
    colliders : tuple of :class:`Collider`
    cfl : advection CFL number (dt <= cfl * dx / max|v|)
    sound_cfl : acoustic CFL number for explicit stepping (dt <= sound_cfl * dx / (c sqrt(d)))
    dt_max, dt_min : bounds on the step [s]; a step below dt_min raises :class:`StepFailure`
    newton_tol : implicit integrator only: the Newton solve has converged when the estimated velocity
        error (mass-weighted RMS of the block-Jacobi preconditioned residual, m/s; |r_i|/m_i where
        inertia dominates) is below ``newton_tol * dx / dt``, i.e.
        the position error per step is below ``newton_tol`` cells, or below ``newton_rtol`` times the
        residual of the initial guess, whichever is smaller (slow flows), but never below 1e-6 of the
        first bound (round-off)
    newton_max_iter, cg_max_iter : iteration caps of the implicit solve (Newton; CG per Newton step)
    cg_forcing : largest inexact-Newton forcing term (CG relative tolerance), in (0, 1)
    heat : None or a :class:`solver.heat.settings.HeatSettings`: the boundary conditions and sources
        of the heat and concentration diffusion (None: insulated, no sources; :mod:`solver.heat`)
    phase : None or a :class:`solver.phase.settings.PhaseSettings`: the melting materials (pairs of a
        solid and a liquid row of ``materials`` with T_m and L; :mod:`solver.phase`)
    warm_start : implicit only: start each Newton solve from v* plus the previous step's velocity
        correction carried by the particles (within one ``advance`` call, so runs stay reproducible
        from frame checkpoints)
    max_retries : a failed step (:mod:`solver.integrators.stepping`) is retried with half the step at most this
        many times in a row before the advance stops with :class:`StepFailure`
    contact_angle : Young's contact angle θ [degrees] of the liquid on the box walls, one number or one
        per face in the order of :data:`FACES` (-x, +x, -y, +y[, -z, +z]); 90 (neutral) by default; the
        wetted interface carries k_w = −k cos θ (:func:`solver.surface.surface_step.wetting_facets`)
    contact_angle_advancing, contact_angle_receding : contact angle hysteresis on the box walls
        [degrees], like ``contact_angle`` (None: equal to it); θ_r <= contact_angle <= θ_a per face
        (:class:`solver.terms.WettingHysteresis`, implicit integrator only). The resolved angles per
        face are the attributes ``theta_advancing`` / ``theta_receding``
    hysteresis_creep : the smoothing of the hysteresis term's kink as a contact-line speed u_ε [m/s]:
        the kink in the contact line's displacement x over the step is blended quadratically over
        |x| < ε = u_ε dt, so a pinned contact line creeps at most about u_ε (times the fraction of the
        band its drive uses; :mod:`solver.terms.energy_contact`; a 3D drop held at 63 % of its band crept
        at 0.51 mm/s at the default). A sharper kink can stall Newton: at 1e-4 m/s a 2D drop of radius
        10 cells failed at 0.22 s after 9 halvings of dt (docs/validation/contact.md, session 16); a bake
        whose steps fail with it below the default names a larger one as the first fix
        (:func:`pipeline.simulate.step_failure_fixes`)
    j_relax : after every step, blend the volume ratio J of the liquid particles whose stencil holds a
        held node of a slip or separating support (a box wall's or a collider's: the support rows) by
        this fraction α in [0, 1] towards its moving-least-squares average over those rows
        (:mod:`solver.grid.j_relaxation`,
        :func:`solver.integrators.driver.step`). Off (0) by default: a measurement switch. Without it a
        spreading liquid leaves its lowest rows at different J, a pressure pattern the grid cannot see
        through the held nodes, which holds the 2D 30° sessile drop at 34.6°; with it that drop holds
        within 2° of 30° for 6 s, but 3D contact lines lose particles and a hysteresis-pinned line does
        not hold (docs/validation/contact.md, "The support rows' J relaxed")
    """

    grid: GridSpec
    materials: tuple = (Material(),)
    gravity: tuple | None = None
    walls: str | None = "separate"
    wall_friction: float = 0.0
    colliders: tuple = ()
    cfl: float = 0.5
    sound_cfl: float = 0.6
    dt_max: float = 1.0e-2
    dt_min: float = 1.0e-9
    newton_tol: float = 1.0e-5
    newton_rtol: float = 1.0e-3
    newton_max_iter: int = 30
    cg_max_iter: int = 1000
    cg_forcing: float = 0.5
    warm_start: bool = True
    max_retries: int = 8
    contact_angle: float | tuple = 90.0
    contact_angle_advancing: float | tuple | None = None
    contact_angle_receding: float | tuple | None = None
    hysteresis_creep: float = 1.0e-3
    j_relax: float = 0.0
    heat: object = None
    phase: object = None

    def __post_init__(self):
        d = self.grid.dim
        ca = self.contact_angle
        ca = (ca,) * (2 * d) if np.ndim(ca) == 0 else tuple(ca)
        if len(ca) != 2 * d:
            raise InputError(f"contact_angle needs one number or {2 * d} (one per face {', '.join(FACES[:2 * d])}), "
                             f"got {len(ca)}")
        ca = tuple(check_contact_angle(v, f"contact_angle of face {f}") for v, f in zip(ca, FACES))
        object.__setattr__(self, "contact_angle", ca)
        if any(v != 90.0 for v in ca) and self.walls == "sticky":
            raise InputError(f"contact_angle {ca} on sticky box walls; " + STICKY_WHY)
        lim = []
        for key in ("contact_angle_advancing", "contact_angle_receding"):
            v = getattr(self, key)
            if v is not None:
                v = (float(v),) * (2 * d) if np.ndim(v) == 0 else tuple(v)
                if len(v) != 2 * d:
                    raise InputError(f"{key} needs one number or {2 * d} (one per face "
                                     f"{', '.join(FACES[:2 * d])}), got {len(v)}")
                object.__setattr__(self, key, v)
            lim.append((None,) * (2 * d) if v is None else v)
        ar = [check_hysteresis(th, a, r, f"contact_angle of face {f}") for th, a, r, f in zip(ca, *lim, FACES)]
        # resolved per face (the fields keep what was given: None follows contact_angle)
        object.__setattr__(self, "theta_advancing", tuple(q[0] for q in ar))
        object.__setattr__(self, "theta_receding", tuple(q[1] for q in ar))
        if self.hysteresis_walls and self.walls == "sticky":
            raise InputError("contact_angle_advancing / _receding on sticky box walls; " + STICKY_WHY)
        if not (np.isfinite(self.j_relax) and 0.0 <= self.j_relax <= 1.0):
            raise InputError(f"model.j_relax must lie in [0, 1] (the J relaxation's blend; 0 turns it off), "
                             f"got {self.j_relax}")
        if not (np.isfinite(self.hysteresis_creep) and self.hysteresis_creep > 0):
            raise InputError(f"model.hysteresis_creep must be a positive speed [m/s], got {self.hysteresis_creep}")
        if self.heat is not None:
            from solver.heat.settings import HeatSettings
            if not isinstance(self.heat, HeatSettings):
                raise InputError(f"model.heat must be a solver.heat.settings.HeatSettings or None, got {self.heat!r}")
            if len(self.heat.collider_transfer) > len(self.colliders):
                raise InputError(f"model.heat has {len(self.heat.collider_transfer)} collider temperature entries "
                                 f"but the model has {len(self.colliders)} collider(s); give one per collider")
        if self.phase is not None:
            from solver.phase.settings import PhaseSettings
            if not isinstance(self.phase, PhaseSettings):
                raise InputError(f"model.phase must be a solver.phase.settings.PhaseSettings or None, got {self.phase!r}")
            self.phase.check(self.materials)
        if self.gravity is None:
            g = [0.0] * d
            g[1 if d == 2 else 2] = -9.81
            object.__setattr__(self, "gravity", tuple(g))
        if len(self.gravity) != d:
            raise InputError(f"gravity {self.gravity} must have {d} entries for a {d}D grid")
        if self.walls is not None and self.walls not in BOUNDARY_KINDS:
            raise InputError(f"walls must be one of {sorted(BOUNDARY_KINDS)} or None, got {self.walls!r}")
        if not self.materials:
            raise InputError("the model needs at least one material")
        for c in self.colliders:
            if c.dim != d:
                raise InputError(f"collider '{c.name}' is {c.dim}D but the grid is {d}D")
        if not any(m.kind == "liquid" for m in self.materials) and (
                any(v != 90.0 for v in ca) or self.hysteresis_walls or any(c.wets for c in self.colliders)):
            raise InputError("contact angles other than 90° act on a liquid's surface (k_w = −k cos θ), but the "
                             "scene has no liquid material; remove the contact angles or add a liquid")
        for k in ("cfl", "sound_cfl", "dt_max", "dt_min"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val > 0):
                raise InputError(f"model.{k} must be positive and finite, got {val}")
        if not (np.isfinite(self.newton_tol) and self.newton_tol > 0):
            raise InputError(f"model.newton_tol must be positive and finite, got {self.newton_tol}")
        if not (0.0 < self.newton_rtol < 1.0):
            raise InputError(f"model.newton_rtol must lie in (0, 1), got {self.newton_rtol}")
        if int(self.max_retries) < 0:
            raise InputError(f"model.max_retries must be >= 0, got {self.max_retries}")
        for k in ("newton_max_iter", "cg_max_iter"):
            if int(getattr(self, k)) < 1:
                raise InputError(f"model.{k} must be at least 1, got {getattr(self, k)}")
        if not (0.0 < self.cg_forcing < 1.0):
            raise InputError(f"model.cg_forcing must lie in (0, 1), got {self.cg_forcing}")
        if self.dt_min >= self.dt_max:
            raise InputError(f"dt_min ({self.dt_min}) must be below dt_max ({self.dt_max})")

    @property
    def dim(self) -> int:
        return self.grid.dim

    @property
    def hysteresis_walls(self) -> bool:
        """True when some box wall face's advancing and receding angles differ."""
        return any(a != r for a, r in zip(self.theta_advancing, self.theta_receding))

    @property
    def hysteresis(self) -> bool:
        """True when some box wall face or collider has contact angle hysteresis (θ_a > θ_r)."""
        return self.hysteresis_walls or any(c.hysteresis for c in self.colliders)

    def material_table(self) -> np.ndarray:
        """(n_materials, 5) float64 rows [density, bulk λ, shear μ, kind (0 liquid, 1 solid), viscosity η]."""
        return np.array([[m.density, m.bulk, m.mu, 0.0 if m.kind == "liquid" else 1.0, m.viscosity]
                         for m in self.materials], dtype=np.float64)

    @property
    def max_sound_speed(self) -> float:
        return max(m.sound_speed for m in self.materials)

    def check_particles(self, p: Particles) -> None:
        """Validate ``p`` against this model (domain, materials, solids need F)."""
        p.validate(self.grid)
        if p.n:
            mmax = int(p.material.max())
            if p.material.min() < 0 or mmax >= len(self.materials):
                raise InputError(f"particle material index out of range 0..{len(self.materials) - 1} "
                                 f"(max found {mmax})")
            if p.F is None and any(m.kind == "solid" for m in self.materials):
                raise InputError("the scene has a solid material: particles need a deformation gradient F "
                                 "(create them with with_F=True)")


@dataclass
class StepStats:
    """What a call to ``advance`` did, for logs and benchmarks."""

    steps: int = 0
    retries: int = 0
    dt_min_used: float = np.inf
    dt_max_used: float = 0.0
    max_speed: float = 0.0
    events: list = field(default_factory=list)
