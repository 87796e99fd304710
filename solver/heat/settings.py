"""What a scene sets for heat and concentration beyond the materials (no numerics here).

The materials carry the bulk properties (:class:`solver.state.Material`: ``heat_capacity`` c_p
[J/(kg K)], ``conductivity`` κ [W/(m K)], ``diffusivity`` D [m²/s] of the solute); this record holds
the boundary conditions and sources of :mod:`solver.heat.heat_stage`, as ``Model.heat``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from solver.errors import InputError


def _finite(name, v, lo=None, strict=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise InputError(f"heat settings: {name} must be a finite number, got {v!r}")
    if lo is not None and (float(v) < lo or (strict and float(v) <= lo)):
        raise InputError(f"heat settings: {name} must be {'>' if strict else '>='} {lo}, got {v!r}")


@dataclass(frozen=True)
class HeatSource:
    """A heat source placed in the scene: the liquid inside the box lo..hi [m] ((d,) each) receives
    ``power`` P [W] (shared by volume among the particles inside, each step), or is held towards
    ``temperature`` T_s [K] by a volumetric exchange H (T_s − T) with ``transfer`` H [W/(m³ K)]
    (backward Euler per particle, before the step's diffusion; on the grid, as Robin points or lumped,
    FLIP's increments overshot a box held at 400 K by 17–28 K). Exactly one of power and
    temperature; name: for messages.

    A region other than a box (a mesh volume, :mod:`pipeline.scene_heat`) narrows the box lo..hi (its
    bounds) by either or both of:

    * ``sdf``: a dense signed distance [m] (shape (n_0, ..., n_{d-1}), negative inside) with its
      node ``origin`` (d,) [m] and ``spacing`` [m]; a point is inside where the multilinear value is
      <= 0 (points off the grid are outside);
    * ``predicate``: a callable, points (M, d) -> (M,) bool, asked only for the points in the box.

    ``region`` names such a region in comparisons (e.g. the mesh file's sha256): ``sdf`` and
    ``predicate`` take no part in ``==``. Without them, :meth:`inside` is the plain box test."""

    lo: tuple
    hi: tuple
    power: float | None = None
    temperature: float | None = None
    transfer: float = 1.0e7
    name: str = "heat_source"
    sdf: object = field(default=None, compare=False, repr=False)
    origin: tuple = ()
    spacing: float = 0.0
    predicate: object = field(default=None, compare=False, repr=False)
    region: str = ""

    def __post_init__(self):
        if len(self.lo) != len(self.hi) or len(self.lo) not in (2, 3):
            raise InputError(f"heat source '{self.name}': lo and hi need 2 or 3 numbers each, got {self.lo}, {self.hi}")
        for i, (a, b) in enumerate(zip(self.lo, self.hi)):
            _finite(f"heat source '{self.name}' lo[{i}]", a)
            _finite(f"heat source '{self.name}' hi[{i}]", b)
            if not b > a:
                raise InputError(f"heat source '{self.name}': hi must exceed lo on every axis, got {self.lo}, {self.hi}")
        if (self.power is None) == (self.temperature is None):
            raise InputError(f"heat source '{self.name}': give exactly one of power [W] and temperature [K]")
        if self.power is not None:
            _finite(f"heat source '{self.name}' power", self.power)
        else:
            _finite(f"heat source '{self.name}' temperature", self.temperature, 0.0, strict=True)
        _finite(f"heat source '{self.name}' transfer", self.transfer, 0.0, strict=True)
        if self.sdf is not None:
            import numpy as np
            a = np.asarray(self.sdf)
            d = len(self.lo)
            if a.ndim != d or min(a.shape) < 2 or a.dtype.kind != "f" or not np.isfinite(a).all():
                raise InputError(f"heat source '{self.name}': sdf must be a finite float array of {d} axes with at "
                                 f"least 2 nodes each, got shape {a.shape} ({a.dtype})")
            if len(self.origin) != d:
                raise InputError(f"heat source '{self.name}': origin needs {d} numbers, got {self.origin}")
            for i, o in enumerate(self.origin):
                _finite(f"heat source '{self.name}' origin[{i}]", o)
            _finite(f"heat source '{self.name}' spacing", self.spacing, 0.0, strict=True)
        if self.predicate is not None and not callable(self.predicate):
            raise InputError(f"heat source '{self.name}': predicate must be callable (points -> bool), "
                             f"got {self.predicate!r}")

    def inside(self, x):
        """(N,) bool: the points x (N, d) [m] inside the region: the box, narrowed by the SDF and the
        predicate when given (class docstring)."""
        import numpy as np
        box = ((x >= np.asarray(self.lo)) & (x <= np.asarray(self.hi))).all(axis=1)
        if self.sdf is None and self.predicate is None:
            return box
        idx = np.flatnonzero(box)
        keep = np.ones(idx.size, bool)
        if self.sdf is not None and idx.size:
            keep &= sdf_value(self.sdf, self.origin, self.spacing, x[idx]) <= 0.0
        if self.predicate is not None and idx.size:
            keep &= np.asarray(self.predicate(x[idx]), bool).reshape(-1)
        box[idx] = keep
        return box


def sdf_value(sdf, origin, spacing: float, x):
    """(M,) multilinear value of the dense grid ``sdf`` (nodes at origin + i spacing) at points x
    (M, d) [m]; +inf off the grid."""
    import itertools

    import numpy as np
    a = np.asarray(sdf, np.float64)
    d = a.ndim
    g = (np.asarray(x, np.float64).reshape(-1, d) - np.asarray(origin, np.float64)) / float(spacing)
    n = np.asarray(a.shape)
    out = np.full(g.shape[0], np.inf)
    ok = ((g >= 0.0) & (g <= n - 1)).all(axis=1)
    g = g[ok]
    i = np.minimum(np.floor(g).astype(np.int64), n - 2)
    t = g - i
    val = np.zeros(g.shape[0])
    for corner in itertools.product((0, 1), repeat=d):
        w = np.ones(g.shape[0])
        for ax, c in enumerate(corner):
            w *= t[:, ax] if c else 1.0 - t[:, ax]
        val += w * a[tuple(i[:, ax] + c for ax, c in enumerate(corner))]
    out[ok] = val
    return out


@dataclass(frozen=True)
class HeatSettings:
    """Boundary conditions and sources of the heat and concentration diffusion (SI units).

    Free surface (the liquid–air interface, by surface-particle quadrature):
    ambient_temperature T∞ [K]; surface_transfer h [W/(m² K)] (Robin, q = h (T∞ − T) into the liquid;
    0: insulated); surface_flux q [W/m²] a prescribed flux into the liquid (Neumann, added to the
    Robin flux).

    Box walls and colliders (by the particles within dx/2 of the wall, see
    :func:`solver.heat.heat_stage.contact_points`): wall_temperature [K] and wall_transfer [W/(m² K)]
    of the box walls (0: insulated); collider_temperature, collider_transfer: one entry per
    ``Model.colliders`` (empty: all insulated). A fixed wall temperature is a large coefficient
    (h ≫ κ / dx).

    source : volumetric heat source [W/m³] per material index (empty: none); regions : placed
    :class:`HeatSource` regions (a box, or a box narrowed by an SDF or a predicate; a power or a
    temperature).

    Concentration: ambient_concentration c∞ [1], concentration_transfer k_m [kg/(m² s)] (flux
    k_m (c∞ − c) into the liquid per area; 0: closed surface), concentration_flux j [kg/(m² s)].
    Evaporation is c∞ = 0 with k_m > 0 (a sink ∝ c) or a negative flux; evaporation_band [m] > 0
    limits the concentration exchange to the free surface within that distance of a box wall or a
    collider (near the contact line; 0: the whole free surface); latent_heat L [J/kg]: every kg of
    solute through the surface takes L J with it (a heat load L j dA at the same points, j the
    step's solved flux, so Σ c_p m ΔT = L Σ m Δc exactly when nothing else exchanges).

    Numerics: subgrid_relaxation c (the particles' sub-grid part relaxes at the rate c α / dx²,
    equation (3) of :mod:`solver.heat.diffusion`; π²: that of the finest grid mode); rtol, max_iter
    of the CG solve (rtol relative to the residual of the start value).
    """

    ambient_temperature: float = 293.15
    surface_transfer: float = 0.0
    surface_flux: float = 0.0
    wall_temperature: float = 293.15
    wall_transfer: float = 0.0
    collider_temperature: tuple = ()
    collider_transfer: tuple = ()
    source: tuple = ()
    regions: tuple = ()
    ambient_concentration: float = 0.0
    concentration_transfer: float = 0.0
    concentration_flux: float = 0.0
    evaporation_band: float = 0.0
    latent_heat: float = 0.0
    subgrid_relaxation: float = math.pi ** 2
    rtol: float = 1.0e-8
    max_iter: int = 2000

    def __post_init__(self):
        for k in ("ambient_temperature", "wall_temperature"):
            _finite(k, getattr(self, k), 0.0, strict=True)
        for k in ("surface_transfer", "wall_transfer", "concentration_transfer", "subgrid_relaxation",
                  "evaporation_band", "latent_heat"):
            _finite(k, getattr(self, k), 0.0)
        for k in ("surface_flux", "concentration_flux"):
            _finite(k, getattr(self, k))
        _finite("ambient_concentration", self.ambient_concentration, 0.0)
        if len(self.collider_temperature) != len(self.collider_transfer):
            raise InputError("heat settings: collider_temperature and collider_transfer need one entry per "
                             f"collider each, got {len(self.collider_temperature)} and {len(self.collider_transfer)}")
        for i, (tc, hc) in enumerate(zip(self.collider_temperature, self.collider_transfer)):
            _finite(f"collider_temperature[{i}]", tc, 0.0, strict=True)
            _finite(f"collider_transfer[{i}]", hc, 0.0)
        for i, s in enumerate(self.source):
            _finite(f"source[{i}]", s)
        for r in self.regions:
            if not isinstance(r, HeatSource):
                raise InputError(f"heat settings: regions must be HeatSource entries, got {r!r}")
        _finite("rtol", self.rtol, 0.0, strict=True)
        if int(self.max_iter) < 1:
            raise InputError(f"heat settings: max_iter must be at least 1, got {self.max_iter}")
