"""Surface tension coefficients per material, linear in position and time: what a scene file sets.

    k_r = k_m + g_m · s_r + β_m t        [N/m]

for a surface particle r at s_r [m] and time t [s] whose parent particle has material m: k_m [N/m] the
material's coefficient, g_m (d,) [N/m²] its gradient over world position, β_m [N/(m s)] its rate.
Several liquids with different coefficients in one scene take their own k (a surface particle takes
its parent's material); a gradient or a rate drives Marangoni flow through the surface energy alone
(Chen et al. 2021: no curvature or surface gradient is ever estimated). A material may also make its k depend on the parent particle's temperature T [K] and
concentration c [1] (:class:`FieldDependence`, ``Material.surface_tension_law``):

    k_r = k_m (1 − B_m ln(1 + c/a_m)) − γ_m c − β_m (T − T0_m) + g_m · s_r + β'_m t

(linear in T, k = k₀ − β (T − T₀); linear in c, and the Szyszkowski law for surfactants,
k = k₀ (1 − B ln(1 + c/a))), with T and c those of the surface particle's parent p(r) at the start
of the step: lagged, constant inside the step's Newton solve (T and c change only in the heat
stage, after the solve). Two ways in: :meth:`SurfaceTensionLaw.__call__` takes the parents' fields
(``fields``), and :meth:`SurfaceTensionLaw.field_coefficient` gives the per-particle part
k_m (1 − B ln(1 + c/a)) − γ c − β (T − T0), which the heat stage
(:class:`solver.heat.heat_stage.HeatStage`) hands to the surface stage as the per-particle
``surface_tension`` field for the step, so that :func:`solver.surface.surface_step.make_surface`
adds the position and time part to it and each surface particle takes its parent's value.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import InputError


@dataclass(frozen=True)
class FieldDependence:
    """How one material's k depends on temperature and concentration (module docstring).

    temperature_coefficient β [N/(m K)] (k = k₀ − β (T − T₀); water ≈ 1.5e-4), reference_temperature
    T₀ [K]; concentration_coefficient γ [N/m] (k −= γ c, c the mass fraction); szyszkowski_b B [1] and
    szyszkowski_a a [1] (k₀ → k₀ (1 − B ln(1 + c/a)); B = 0: off)."""

    temperature_coefficient: float = 0.0
    reference_temperature: float = 293.15
    concentration_coefficient: float = 0.0
    szyszkowski_b: float = 0.0
    szyszkowski_a: float = 1.0

    def __post_init__(self):
        for name in ("temperature_coefficient", "reference_temperature", "concentration_coefficient",
                     "szyszkowski_b", "szyszkowski_a"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(float(v)):
                raise InputError(f"surface tension law: {name} must be a finite number, got {v!r}")
        if self.reference_temperature <= 0.0:
            raise InputError(f"surface tension law: reference_temperature must be > 0 K, got "
                             f"{self.reference_temperature!r}")
        if self.szyszkowski_a <= 0.0:
            raise InputError(f"surface tension law: szyszkowski_a must be > 0 (a concentration scale), got "
                             f"{self.szyszkowski_a!r}")

    @property
    def active(self) -> bool:
        """True when k depends on T or c at all."""
        return bool(self.temperature_coefficient or self.concentration_coefficient or self.szyszkowski_b)

    def factor(self, c):
        """The Szyszkowski factor 1 − B ln(1 + c/a) (c (R,) [1])."""
        if not self.szyszkowski_b:
            return np.ones(np.shape(c))
        return 1.0 - self.szyszkowski_b * np.log1p(np.maximum(np.asarray(c, np.float64), 0.0) / self.szyszkowski_a)

    def extra(self, T, c):
        """The additive part −γ c − β (T − T₀) [N/m] (T, c (R,) or None: T₀ and 0)."""
        out = 0.0
        if self.temperature_coefficient and T is not None:
            out = out - self.temperature_coefficient * (np.asarray(T, np.float64) - self.reference_temperature)
        if self.concentration_coefficient and c is not None:
            out = out - self.concentration_coefficient * np.asarray(c, np.float64)
        return out


@dataclass(frozen=True)
class SurfaceTensionLaw:
    """k per material index (M,) [N/m]; gradient (M, d) [N/m²] or None; rate (M,) [N/(m s)] or None;
    fields (M,) :class:`FieldDependence` or None per material, or None; temperature_range (lo, hi) [K]
    and concentration_range (lo, hi) [1]: the values T and c can take over an advance, used only for
    :meth:`k_max` (the step bound); the defaults are safe: 0 K .. 10⁴ K, c in [0, 1]."""

    k: tuple
    gradient: tuple | None = None
    rate: tuple | None = None
    fields: tuple | None = None
    temperature_range: tuple = (0.0, 1.0e4)
    concentration_range: tuple = (0.0, 1.0)

    def __post_init__(self):
        k = np.asarray(self.k, np.float64)
        if k.ndim != 1 or not np.isfinite(k).all() or (k < 0).any():
            raise InputError(f"surface tension per material must be finite and >= 0 N/m, got {self.k}")
        if self.gradient is not None:
            g = np.asarray(self.gradient, np.float64)
            if g.ndim != 2 or g.shape[0] != k.size or not np.isfinite(g).all():
                raise InputError(f"surface tension gradient must be ({k.size}, d) finite N/m², got {self.gradient}")
        if self.rate is not None:
            r = np.asarray(self.rate, np.float64)
            if r.shape != k.shape or not np.isfinite(r).all():
                raise InputError(f"surface tension rate must be ({k.size},) finite N/(m s), got {self.rate}")
        if self.fields is not None:
            if len(self.fields) != k.size or not all(f is None or isinstance(f, FieldDependence)
                                                     for f in self.fields):
                raise InputError(f"surface tension fields must be {k.size} FieldDependence entries (or None), got "
                                 f"{self.fields}")

    @property
    def field_dependent(self) -> bool:
        """True when some material's k depends on temperature or concentration."""
        return self.fields is not None and any(f is not None and f.active for f in self.fields)

    def field_coefficient(self, material: np.ndarray, fields: dict, base=None) -> np.ndarray:
        """The per-particle part of k (N,) [N/m] for particles of ``material`` (N,) with particle
        ``fields`` (name -> (N,); "temperature" [K] and "concentration" [1] are read, a missing one
        counts as T₀ and c = 0): k₀ (1 − B ln(1 + c/a)) − γ c − β (T − T₀), with k₀ the material's
        coefficient or ``base`` (N,) (a per-particle override). Without the position and time part
        (:meth:`__call__` adds it). Raises :class:`InputError` where it is negative."""
        material = np.asarray(material)
        k = (np.asarray(self.k, np.float64)[material] if base is None else np.asarray(base, np.float64)).copy()
        T = fields.get("temperature")
        c = fields.get("concentration")
        for m, f in enumerate(self.fields or ()):
            if f is None or not f.active:
                continue
            sel = np.flatnonzero(material == m)
            if not sel.size:
                continue
            Ts = None if T is None else T[sel]
            cs = None if c is None else c[sel]
            k[sel] = k[sel] * (f.factor(cs) if cs is not None else 1.0) + f.extra(Ts, cs)
        if k.size and k.min() < 0.0:
            i = int(np.argmin(k))
            tv = "" if T is None else f", T = {T[i]:.6g} K"
            cv = "" if c is None else f", c = {c[i]:.6g}"
            raise InputError(f"the surface tension law gives k = {k[i]:.4g} N/m < 0 for a particle of material "
                             f"{int(material[i])}{tv}{cv}; reduce the law's temperature or concentration "
                             "coefficient (or keep T and c in the law's range)")
        return np.ascontiguousarray(k)

    def __call__(self, s: np.ndarray, t: float, material: np.ndarray, fields: dict | None = None) -> np.ndarray:
        """k_r (R,) [N/m] at positions s (R, d) [m], time t [s], parent materials (R,) int, and, when
        given, the parents' fields (name -> (R,): "temperature", "concentration"; module docstring).
        Raises :class:`InputError` where the law gives a negative coefficient."""
        if fields is not None and self.field_dependent:
            k = self.field_coefficient(material, fields)
        else:
            k = np.asarray(self.k, np.float64)[material]
        if self.gradient is not None:
            k = k + (np.asarray(self.gradient, np.float64)[material] * s).sum(axis=1)
        if self.rate is not None:
            k = k + np.asarray(self.rate, np.float64)[material] * t
        if k.size and k.min() < 0.0:
            i = int(np.argmin(k))
            raise InputError(f"the surface tension law gives k = {k[i]:.4g} N/m < 0 at {s[i].tolist()} m, "
                             f"t = {t:.4g} s (material {int(material[i])}); reduce its gradient or rate")
        return np.ascontiguousarray(k)

    def k_max(self, lo, hi, t0: float, t1: float) -> float:
        """The largest k [N/m] any material reaches in the box lo..hi [m] over [t0, t1] [s] (a linear
        law peaks at a corner), for the capillary step bound."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        out = 0.0
        for m, k in enumerate(np.asarray(self.k, np.float64)):
            f = None if self.fields is None else self.fields[m]
            if k == 0.0 and self.gradient is None and self.rate is None and (f is None or not f.active):
                continue
            v = float(k)
            if f is not None and f.active:   # the largest over the T and c ranges (monotone in each)
                cs = np.asarray(self.concentration_range, np.float64)
                Ts = np.asarray(self.temperature_range, np.float64)
                v = max(float(k * f.factor(cc) + f.extra(TT, cc)) for cc in cs for TT in Ts)
            if self.gradient is not None:
                g = np.asarray(self.gradient, np.float64)[m]
                v += float(np.where(g > 0, g * hi, g * lo).sum())
            if self.rate is not None:
                v += max(float(self.rate[m]) * t0, float(self.rate[m]) * t1)
            out = max(out, v)
        return out

    @property
    def uniform(self) -> float | None:
        """The single coefficient when the law is one constant for every liquid with k > 0, else None."""
        ks = {float(k) for k in self.k if k > 0}
        if self.gradient is None and self.rate is None and not self.field_dependent and len(ks) == 1:
            return ks.pop()
        return None


def from_materials(materials) -> "float | SurfaceTensionLaw | None":
    """What the surface stage gets as k from the materials' own ``surface_tension`` [N/m],
    ``surface_tension_gradient`` (d,) [N/m²], ``surface_tension_rate`` [N/(m s)] and
    ``surface_tension_law`` (:class:`FieldDependence`, over T and c): None when no
    material has surface tension; the number when every material has the same constant coefficient
    (the arithmetic of a single k); else a :class:`SurfaceTensionLaw` per material index."""
    ks = [float(getattr(m, "surface_tension", 0.0)) for m in materials]
    grads = [tuple(getattr(m, "surface_tension_gradient", ()) or ()) for m in materials]
    rates = [float(getattr(m, "surface_tension_rate", 0.0)) for m in materials]
    laws = [getattr(m, "surface_tension_law", None) for m in materials]
    dep = any(f is not None and f.active for f in laws)
    varying = any(any(g) for g in grads) or any(rates)
    if not varying and not dep and max(ks, default=0.0) == 0.0:
        return None
    if not varying and not dep and len(set(ks)) == 1:
        return ks[0]
    d = max((len(g) for g in grads), default=3) or 3
    return SurfaceTensionLaw(k=tuple(ks), gradient=tuple(g or (0.0,) * d for g in grads) if varying else None,
                             rate=tuple(rates) if varying else None,
                             fields=tuple(f if f is not None and f.active else None for f in laws) if dep else None)
