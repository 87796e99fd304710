"""Surface tension coefficients per material, linear in position and time: what a scene file sets.

    k_r = k_m + g_m · s_r + β_m t        [N/m]

for a surface particle r at s_r [m] and time t [s] whose parent particle has material m: k_m [N/m] the
material's coefficient, g_m (d,) [N/m²] its gradient over world position, β_m [N/(m s)] its rate.
Several liquids with different coefficients in one scene take their own k (a surface particle takes
its parent's material); a gradient or a rate drives Marangoni flow through the surface energy alone
(Chen et al. 2021: no curvature or surface gradient is ever estimated). Laws over temperature or
concentration plug in at the same place (:func:`solver.surface.surface_step.make_surface`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import InputError


@dataclass(frozen=True)
class SurfaceTensionLaw:
    """k per material index (M,) [N/m]; gradient (M, d) [N/m²] or None; rate (M,) [N/(m s)] or None."""

    k: tuple
    gradient: tuple | None = None
    rate: tuple | None = None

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

    def __call__(self, s: np.ndarray, t: float, material: np.ndarray) -> np.ndarray:
        """k_r (R,) [N/m] at positions s (R, d) [m], time t [s], parent materials (R,) int. Raises
        :class:`InputError` where the law gives a negative coefficient."""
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
            if k == 0.0 and self.gradient is None and self.rate is None:
                continue
            v = float(k)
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
        if self.gradient is None and self.rate is None and len(ks) == 1:
            return ks.pop()
        return None


def from_materials(materials) -> "float | SurfaceTensionLaw | None":
    """What the surface stage gets as k from the materials' own ``surface_tension`` [N/m],
    ``surface_tension_gradient`` (d,) [N/m²] and ``surface_tension_rate`` [N/(m s)]: None when no
    material has surface tension; the number when every material has the same constant coefficient
    (the arithmetic of a single k); else a :class:`SurfaceTensionLaw` per material index."""
    ks = [float(getattr(m, "surface_tension", 0.0)) for m in materials]
    grads = [tuple(getattr(m, "surface_tension_gradient", ()) or ()) for m in materials]
    rates = [float(getattr(m, "surface_tension_rate", 0.0)) for m in materials]
    varying = any(any(g) for g in grads) or any(rates)
    if not varying and max(ks, default=0.0) == 0.0:
        return None
    if not varying and len(set(ks)) == 1:
        return ks[0]
    d = max((len(g) for g in grads), default=3) or 3
    return SurfaceTensionLaw(k=tuple(ks), gradient=tuple(g or (0.0,) * d for g in grads) if varying else None,
                             rate=tuple(rates) if varying else None)
