"""Scene keys of melting and solidification (issue 13): parsed from the raw TOML before the scene schema.

:func:`take_phase_keys` takes the phase keys out of the parsed TOML document (after
:func:`pipeline.scene_heat.take_heat_keys`), so the rest goes through :func:`pipeline.scene.parse_scene`
unchanged, and returns them as a :class:`PhaseScene`. Per ``[[material]]``:

* ``melting_point`` T_m [K] (> 0) and ``latent_heat`` L [J/kg] (> 0): both or neither; with them the
  material melts and freezes (:mod:`solver.phase`);
* ``kind``: the phase its emitters make ("solid" for a candle, "liquid" for a melt; default liquid);
* ``mu`` [Pa] (> 0): the shear modulus of the solid phase (fixed corotated); ``bulk`` [Pa]: λ of both
  phases; ``viscosity`` [Pa s] and ``surface_tension`` (number or table, with a k(T, c) law) act on
  the liquid phase only; ``heat_capacity`` (required) and ``conductivity`` are those of both phases.

The solver gets two rows for such a material (:func:`solver_materials`): the one at the material's
own index in the phase its emitters make, the other phase appended after the scene's materials (same
name), and :func:`phase_settings` (``Model.phase``) pairs them. Its emitters must set ``temperature``
[K]. A melting point outside the scene's temperature range (emitters, [heat] ambient / wall / collider
temperatures, temperature heat sources; with no power source, volumetric source or surface flux) is
a warning: nothing will melt (or freeze). Every error is a :class:`pipeline.errors.SceneError` naming
the file, the dotted key and the fix.

Example::

    [[material]]
    name = "wax"
    kind = "solid"            # the candle is emitted solid
    density = 900.0
    bulk = 2.0e6              # λ of both phases [Pa]
    mu = 1.0e6                # the solid's shear modulus [Pa]
    viscosity = 0.05          # the liquid's [Pa s]
    surface_tension = 0.03    # the liquid's [N/m]
    heat_capacity = 2500.0
    conductivity = 0.25
    melting_point = 330.0
    latent_heat = 2.0e5
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

from .errors import SceneError

log = logging.getLogger(__name__)

PHASE_KEYS = {"melting_point": "K", "latent_heat": "J/kg"}
"""[[material]] keys this module takes, with their units (each > 0)."""


@dataclass(frozen=True)
class PhaseScene:
    """What a scene file sets for melting: materials ((name, melting point [K], latent heat [J/kg],
    the phase its emitters make "solid" / "liquid"), ...) in [[material]] order."""

    materials: tuple = ()

    @property
    def empty(self) -> bool:
        return not self.materials


def _positive(v, key: str, file: str, unit: str, example: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise SceneError(f"{file}: {key}: expected a finite number [{unit}], got {type(v).__name__} {v!r}")
    if not float(v) > 0.0:
        raise SceneError(f"{file}: {key} = {v} must be > 0 [{unit}] (e.g. {example})")
    return float(v)


def take_phase_keys(data: dict, file: str) -> tuple:
    """(the TOML document without the phase keys, :class:`PhaseScene`) for the parsed document
    ``data`` of scene file ``file`` (module docstring); ``data`` itself is not changed. A melting
    material's table keeps ``kind = "liquid"`` for the schema (its ``surface_tension`` is the liquid's)."""
    data = dict(data)
    mats = []
    if isinstance(data.get("material"), list):
        tables = []
        for i, t in enumerate(data["material"]):
            if isinstance(t, dict) and set(t) & set(PHASE_KEYS):
                where = f"material[{i}]"
                t = dict(t)
                for a, b in (("melting_point", "latent_heat"), ("latent_heat", "melting_point")):
                    if a in t and b not in t:
                        raise SceneError(f"{file}: {where}.{a} needs {where}.{b} [{PHASE_KEYS[b]}] too (a melting "
                                         f"material has both; e.g. paraffin wax: melting_point = 330.0, "
                                         f"latent_heat = 2.0e5); or remove {a}")
                tm = _positive(t.pop("melting_point"), f"{where}.melting_point", file, "K", "330.0 for paraffin wax")
                lat = _positive(t.pop("latent_heat"), f"{where}.latent_heat", file, "J/kg", "2.0e5 for paraffin wax")
                kind = t.pop("kind", "liquid")
                if kind not in ("liquid", "solid"):
                    raise SceneError(f"{file}: {where}.kind must be 'liquid' or 'solid' (the phase its emitters "
                                     f"make), got {kind!r}")
                mu = t.get("mu")
                if isinstance(mu, bool) or not isinstance(mu, (int, float)) or not (math.isfinite(mu) and mu > 0):
                    raise SceneError(f"{file}: {where}.mu: a melting material needs the shear modulus of its solid "
                                     f"phase, mu > 0 [Pa] (e.g. mu = 1.0e6), got {mu!r}")
                mats.append((t.get("name", "water"), tm, lat, kind))
            tables.append(t)
        data["material"] = tables
    return data, PhaseScene(materials=tuple(mats))


def check_scene(scene, file: str) -> None:
    """The checks that need the whole scene: a melting material has a heat capacity, its emitters set a
    temperature; a warning when its melting point is outside the scene's temperature range."""
    ph = scene.phase
    if ph.empty:
        return
    heat = {name: vals for name, vals, _ in scene.heat.materials}
    names = [m.name for m in scene.material]
    settings = dict(scene.heat.settings)
    temps = [e.temperature for e in scene.emitter if e.temperature is not None]
    for T, h in (("ambient_temperature", "surface_transfer"), ("wall_temperature", "wall_transfer")):
        if settings.get(h, 0.0) > 0.0:
            temps.append(settings.get(T, 293.15))
    temps += [T for _, T, h in scene.heat.colliders if h > 0]
    temps += [r.temperature for r in scene.heat.regions if r.temperature is not None]
    unbounded = (any(r.power for r in scene.heat.regions) or any(v for _, v in scene.heat.sources)
                 or settings.get("surface_flux", 0.0))
    for name, tm, lat, kind in ph.materials:
        where = f"material[{names.index(name)}]"
        if "heat_capacity" not in heat.get(name, {}):
            raise SceneError(f"{file}: {where}.latent_heat needs {where}.heat_capacity [J/(kg K)] (the same for "
                             "both phases; e.g. 2500.0 for paraffin wax)")
        for i, e in enumerate(scene.emitter):
            if e.material == name and e.temperature is None:
                raise SceneError(f"{file}: emitter[{i}] ('{e.name}') emits the melting material '{name}' but sets "
                                 "no temperature: add temperature = <K> to the emitter (e.g. 300.0 for a solid "
                                 f"below its melting point {tm} K)")
        if temps and not unbounded:
            lo, hi = min(temps), max(temps)
            if kind == "solid" and tm > hi:
                log.warning("%s: %s.melting_point = %g K is above every temperature of the scene (%g..%g K) and "
                            "nothing heats without bound: nothing will melt (lower melting_point or add a hotter "
                            "heat source)", file, where, tm, lo, hi)
            elif kind == "liquid" and tm < lo:
                log.warning("%s: %s.melting_point = %g K is below every temperature of the scene (%g..%g K): "
                            "nothing will freeze (raise melting_point or add a colder wall or collider)",
                            file, where, tm, lo, hi)


def solver_materials(phase: PhaseScene, materials: tuple) -> tuple:
    """The solver's material rows: ``materials`` (one :class:`solver.state.Material` per [[material]],
    a melting one built as its liquid) with each melting material's row at its own index in the phase
    its emitters make and its other phase appended (module docstring). The solid row: kind "solid",
    the material's mu and bulk, no viscosity, no surface tension; the liquid row: as declared."""
    rows = list(materials)
    extra = []
    for name, tm, lat, kind in phase.materials:
        i = [m.name for m in materials].index(name)
        liquid = rows[i]
        solid = dataclasses.replace(liquid, kind="solid", viscosity=0.0, surface_tension=0.0,
                                    surface_tension_gradient=(), surface_tension_rate=0.0, surface_tension_law=None)
        rows[i], other = (solid, liquid) if kind == "solid" else (liquid, solid)
        extra.append(other)
    return tuple(rows + extra)


def phase_settings(phase: PhaseScene, materials: tuple):
    """``Model.phase`` (:class:`solver.phase.settings.PhaseSettings`) for the rows of
    :func:`solver_materials` (``materials``: the scene's [[material]] entries), or None."""
    from solver.phase.settings import PhaseChange, PhaseSettings

    if phase.empty:
        return None
    names = [m.name for m in materials]
    changes = []
    for j, (name, tm, lat, kind) in enumerate(phase.materials):
        i, o = names.index(name), len(names) + j
        s, l = (i, o) if kind == "solid" else (o, i)
        changes.append(PhaseChange(solid=s, liquid=l, melting_point=tm, latent_heat=lat, name=name))
    return PhaseSettings(changes=tuple(changes))


def toml_keys(phase: PhaseScene, data: dict) -> dict:
    """The TOML form of ``phase`` put back into a scene's TOML-shaped dict ``data`` (the inverse of
    :func:`take_phase_keys`, for :func:`pipeline.farm.scene_data`): ``melting_point``, ``latent_heat``
    and the emitted phase ``kind`` into their ``[[material]]`` tables. Returns ``data`` (changed in place)."""
    mats = {t.get("name"): t for t in data.get("material", []) if isinstance(t, dict)}
    for name, tm, lat, kind in phase.materials:
        t = mats.get(name)
        if t is not None:
            t.update(melting_point=tm, latent_heat=lat, kind=kind)
    return data
