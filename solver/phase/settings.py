"""What a scene sets for melting and solidification (no numerics here).

A melting material is two rows of ``Model.materials``: a solid row (kind "solid": fixed-corotated μ, λ)
and a liquid row (kind "liquid": J-based λ, viscosity, surface tension). Both rows must have the same
density (a particle keeps its mass m = ρ V⁰ when it switches) and the same positive heat capacity
c_p (so the enthalpy m (c_p T + L f) of a particle does not jump at the switch); the conductivity may
differ. :class:`PhaseChange` names the pair with its melting point T_m [K] and latent heat L [J/kg];
:class:`PhaseSettings` (``Model.phase``) holds them and the melt fractions at which a particle
switches rows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from solver.errors import InputError


def _number(what, v, lo=None, strict=False, hi=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise InputError(f"{what} must be a finite number, got {v!r}")
    if lo is not None and (float(v) < lo or (strict and float(v) <= lo)):
        raise InputError(f"{what} must be {'>' if strict else '>='} {lo}, got {v!r}")
    if hi is not None and float(v) > hi:
        raise InputError(f"{what} must be <= {hi}, got {v!r}")


@dataclass(frozen=True)
class PhaseChange:
    """One melting material: ``solid`` and ``liquid`` are its two row indices in ``Model.materials``,
    ``melting_point`` T_m [K] > 0, ``latent_heat`` L [J/kg] > 0; ``name``: for messages."""

    solid: int
    liquid: int
    melting_point: float
    latent_heat: float
    name: str = "material"

    def __post_init__(self):
        for k in ("solid", "liquid"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f"phase change '{self.name}': {k} must be a material index >= 0, got {v!r}")
        if self.solid == self.liquid:
            raise InputError(f"phase change '{self.name}': the solid and liquid rows must differ, both are "
                             f"{self.solid}")
        _number(f"phase change '{self.name}': melting_point [K]", self.melting_point, 0.0, strict=True)
        _number(f"phase change '{self.name}': latent_heat [J/kg]", self.latent_heat, 0.0, strict=True)


@dataclass(frozen=True)
class PhaseSettings:
    """The melting materials of a scene (``Model.phase``).

    changes : tuple of :class:`PhaseChange` (a material row in at most one);
    melt_at : a solid particle becomes liquid when its melt fraction reaches this value;
    freeze_at : a liquid particle becomes solid when its melt fraction falls to this value (and below
        melt_at). 0 ≤ freeze_at ≤ melt_at ≤ 1; between them a particle keeps its phase (hysteresis).
        Default ½ and ½: the rows then follow the thermal front Σ m f (in the one-phase Stefan run
        the switch at f = 1 put the liquid's edge 2.9 dx behind it, at ½ within 1 dx;
        docs/validation/melting.md); 1 and 0 switch only once all the latent heat is in or out.
    """

    changes: tuple = ()
    melt_at: float = 0.5
    freeze_at: float = 0.5

    def __post_init__(self):
        if not isinstance(self.changes, tuple) or not all(isinstance(c, PhaseChange) for c in self.changes):
            raise InputError(f"phase settings: changes must be a tuple of PhaseChange, got {self.changes!r}")
        _number("phase settings: melt_at", self.melt_at, 0.0, strict=True, hi=1.0)
        _number("phase settings: freeze_at", self.freeze_at, 0.0, hi=1.0)
        if self.freeze_at > self.melt_at:
            raise InputError(f"phase settings: freeze_at ({self.freeze_at}) must not exceed melt_at "
                             f"({self.melt_at})")
        rows = [r for c in self.changes for r in (c.solid, c.liquid)]
        dup = sorted({r for r in rows if rows.count(r) > 1})
        if dup:
            raise InputError(f"phase settings: material row(s) {dup} belong to more than one phase change")

    def check(self, materials) -> None:
        """:class:`InputError` unless every change's rows exist, the solid row is kind "solid", the
        liquid row kind "liquid", and both have the same density and the same positive heat capacity."""
        n = len(materials)
        for c in self.changes:
            if max(c.solid, c.liquid) >= n:
                raise InputError(f"phase change '{c.name}': material rows {c.solid}, {c.liquid} but the model "
                                 f"has {n} material(s)")
            s, l = materials[c.solid], materials[c.liquid]
            if s.kind != "solid" or l.kind != "liquid":
                raise InputError(f"phase change '{c.name}': row {c.solid} ('{s.name}') must be a solid and row "
                                 f"{c.liquid} ('{l.name}') a liquid, got {s.kind} and {l.kind}")
            if s.density != l.density:
                raise InputError(f"phase change '{c.name}': the solid and liquid rows need the same density "
                                 f"(a particle keeps its mass), got {s.density} and {l.density} kg/m³")
            if not (s.heat_capacity > 0 and s.heat_capacity == l.heat_capacity):
                raise InputError(f"phase change '{c.name}': the solid and liquid rows need the same positive "
                                 f"heat_capacity [J/(kg K)] (the enthalpy c_p T + L f must not jump at the switch), "
                                 f"got {s.heat_capacity} and {l.heat_capacity}")
