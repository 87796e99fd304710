"""Scene keys of heat and concentration (issue 12): parsed from the raw TOML before the scene schema.

:func:`take_heat_keys` takes the heat keys out of the parsed TOML document (a dict), so the rest goes
through :func:`pipeline.scene.parse_scene` unchanged, and returns them as a :class:`HeatScene`:

* per ``[[material]]``: ``heat_capacity`` c_p [J/(kg K)] (> 0), ``conductivity`` κ [W/(m K)] (> 0,
  needs a heat capacity), ``diffusivity`` D [m²/s] (> 0) of the concentration field; in the table
  form of ``surface_tension`` also the k(T, c) law: ``temperature_coefficient`` β [N/(m K)] and
  ``reference_temperature`` T₀ [K] (k = k₀ − β (T − T₀)), ``concentration_coefficient`` γ [N/m]
  (k −= γ c), ``szyszkowski_b`` B and ``szyszkowski_a`` a (k₀ → k₀ (1 − B ln(1 + c/a)));
* a ``[heat]`` table: ``ambient_temperature`` [K], ``surface_transfer`` h [W/(m² K)],
  ``surface_flux`` [W/m²], ``wall_temperature`` [K], ``wall_transfer`` [W/(m² K)],
  ``ambient_concentration``, ``concentration_transfer`` [kg/(m² s)], ``concentration_flux``
  [kg/(m² s)], ``subgrid_relaxation``, ``rtol``, ``max_iter`` (:class:`solver.heat.settings.
  HeatSettings`), ``source = { <material> = W/m³ }`` and ``collider = { <collider name> =
  { temperature = K, transfer = W/(m² K) } }``;
* ``[[heat_source]]`` entries: ``name``, ``box = [x0, y0, z0, x1, y1, z1]`` [m] and exactly one of
  ``power`` [W] and ``temperature`` [K] (with ``transfer`` H [W/(m³ K)], default 1e7)
  (:class:`solver.heat.settings.HeatSource`; OBJ and USD-prim sources are not built).

Emitter ``temperature`` / ``concentration`` are parsed by :mod:`pipeline.scene` already. Every error
is a :class:`pipeline.errors.SceneError` naming the file, the dotted key and the fix. The solver side:
:func:`solver_materials` (the materials with their heat keys) and :func:`heat_settings` (``Model.heat``).

Example::

    [[material]]
    name = "water"
    heat_capacity = 4181.0
    conductivity = 0.6
    surface_tension = { value = 0.072, temperature_coefficient = 1.5e-4, reference_temperature = 293.15 }

    [heat]
    ambient_temperature = 293.15
    surface_transfer = 10.0
    collider = { glass = { temperature = 330.0, transfer = 500.0 } }
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .errors import SceneError

MATERIAL_KEYS = {"heat_capacity": "J/(kg K)", "conductivity": "W/(m K)", "diffusivity": "m²/s"}
"""[[material]] keys this module takes, with their units (each > 0 when given)."""

LAW_KEYS = {"temperature_coefficient": "N/(m K)", "reference_temperature": "K", "concentration_coefficient": "N/m",
            "szyszkowski_b": "1", "szyszkowski_a": "1"}
"""Keys of the k(T, c) law in a material's ``surface_tension`` table (:class:`FieldDependence`)."""

HEAT_KEYS = {"ambient_temperature": "K", "surface_transfer": "W/(m² K)", "surface_flux": "W/m²",
             "wall_temperature": "K", "wall_transfer": "W/(m² K)", "ambient_concentration": "1",
             "concentration_transfer": "kg/(m² s)", "concentration_flux": "kg/(m² s)",
             "subgrid_relaxation": "1", "rtol": "1", "max_iter": "1"}
"""Plain keys of the [heat] table (besides the ``source`` and ``collider`` tables)."""

TEMPERATURES = ("ambient_temperature", "wall_temperature", "reference_temperature")
NON_NEGATIVE = ("surface_transfer", "wall_transfer", "ambient_concentration", "concentration_transfer",
                "subgrid_relaxation")


@dataclass(frozen=True)
class HeatScene:
    """What a scene file sets for heat and concentration.

    materials : ((name, {key: value}, law or None), ...) per [[material]] with heat keys (law: a
    :class:`solver.surface.surface_law.FieldDependence`); settings : sorted ((key, value), ...) of
    [heat]; sources : ((material name, W/m³), ...); colliders : ((name, temperature [K], transfer
    [W/(m² K)]), ...); regions : the [[heat_source]] entries (:class:`solver.heat.settings.HeatSource`)."""

    materials: tuple = ()
    settings: tuple = ()
    sources: tuple = ()
    colliders: tuple = ()
    regions: tuple = ()

    @property
    def empty(self) -> bool:
        return not (self.materials or self.settings or self.sources or self.colliders or self.regions)


def _number(v, key: str, file: str, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise SceneError(f"{file}: {key}: expected a finite number [{unit}], got {type(v).__name__} {v!r}")
    return float(v)


def _checked(v, key: str, name: str, file: str, unit: str) -> float:
    """The number at ``key`` with the rule of its name (temperatures > 0 K, transfer coefficients and
    ambient values >= 0)."""
    x = _number(v, key, file, unit)
    if name in TEMPERATURES and not x > 0.0:
        raise SceneError(f"{file}: {key} = {x} K is below absolute zero or zero; give a temperature in kelvin "
                         "(e.g. 293.15 for 20 °C)")
    if name in NON_NEGATIVE and x < 0.0:
        raise SceneError(f"{file}: {key} = {x} must be >= 0 [{unit}] (0: none)")
    return x


def _unknown(table: dict, known, where: str, file: str, extra: str = "") -> None:
    bad = sorted(set(table) - set(known))
    if bad:
        raise SceneError(f"{file}: unknown key '{where}.{bad[0]}' (known keys in [{where}]: "
                         f"{', '.join(sorted(known))}{extra})")


def _material(table: dict, i: int, file: str):
    """(table without the heat keys, (name, {key: value}, law) or None) for [[material]] number i."""
    from solver.errors import InputError
    from solver.surface.surface_law import FieldDependence

    where = f"material[{i}]"
    name = table.get("name", "water")
    vals = {}
    out = dict(table)
    for key, unit in MATERIAL_KEYS.items():
        if key not in out:
            continue
        v = _number(out.pop(key), f"{where}.{key}", file, unit)
        if not v > 0.0:
            raise SceneError(f"{file}: {where}.{key} = {v} must be > 0 [{unit}]; leave the key out for a material "
                             f"without it (no {'heat diffusion' if key != 'diffusivity' else 'diffusion of c'})")
        vals[key] = v
    if "conductivity" in vals and "heat_capacity" not in vals:
        raise SceneError(f"{file}: {where}.conductivity needs {where}.heat_capacity [J/(kg K)] (e.g. 4181 for water)")
    law = None
    st = out.get("surface_tension")
    if isinstance(st, dict) and set(st) & set(LAW_KEYS):
        st = dict(st)
        kw = {k: _checked(st.pop(k), f"{where}.surface_tension.{k}", k, file, unit)
              for k, unit in LAW_KEYS.items() if k in st}
        try:
            law = FieldDependence(**kw)
        except InputError as exc:
            raise SceneError(f"{file}: {where}.surface_tension: {exc}") from None
        out["surface_tension"] = st
    elif isinstance(st, dict):
        from .scene import SURFACE_TENSION_TABLE
        _unknown(st, set(SURFACE_TENSION_TABLE) | set(LAW_KEYS), f"{where}.surface_tension", file,
                 "; write e.g. surface_tension = { value = 0.07, gradient = [0, 0, -0.5], rate = 0 }")
    if not vals and law is None:
        return out, None
    return out, (name, vals, law)


def take_heat_keys(data: dict, file: str) -> tuple:
    """(the TOML document without the heat keys, :class:`HeatScene`) for the parsed document ``data``
    of scene file ``file`` (module docstring); ``data`` itself is not changed."""
    data = dict(data)
    mats = []
    if isinstance(data.get("material"), list):
        tables = []
        for i, t in enumerate(data["material"]):
            if isinstance(t, dict):
                t, got = _material(t, i, file)
                if got is not None:
                    mats.append(got)
            tables.append(t)
        data["material"] = tables
    heat = data.pop("heat", None)
    settings, sources, colliders = [], [], []
    if heat is not None:
        if not isinstance(heat, dict):
            raise SceneError(f"{file}: 'heat' must be a table ([heat]), got {type(heat).__name__}")
        _unknown(heat, set(HEAT_KEYS) | {"source", "collider"}, "heat", file,
                 "; source = { <material> = W/m³ }, collider = { <name> = { temperature, transfer } }")
        for key, unit in HEAT_KEYS.items():
            if key in heat:
                settings.append((key, _checked(heat[key], f"heat.{key}", key, file, unit)))
        src = heat.get("source", {})
        if not isinstance(src, dict):
            raise SceneError(f"{file}: heat.source must be a table {{ <material name> = W/m³ }}, got {src!r}")
        for m, v in sorted(src.items()):
            sources.append((m, _number(v, f"heat.source.{m}", file, "W/m³")))
        col = heat.get("collider", {})
        if not isinstance(col, dict):
            raise SceneError(f"{file}: heat.collider must be a table {{ <collider name> = {{ temperature = K, "
                             f"transfer = W/(m² K) }} }}, got {col!r}")
        for name, t in sorted(col.items()):
            where = f"heat.collider.{name}"
            if not isinstance(t, dict):
                raise SceneError(f"{file}: {where} must be a table {{ temperature = K, transfer = W/(m² K) }}")
            _unknown(t, ("temperature", "transfer"), where, file)
            if "temperature" not in t or "transfer" not in t:
                raise SceneError(f"{file}: {where} needs both temperature [K] and transfer [W/(m² K)]")
            T = _checked(t["temperature"], f"{where}.temperature", "wall_temperature", file, "K")
            h = _checked(t["transfer"], f"{where}.transfer", "wall_transfer", file, "W/(m² K)")
            colliders.append((name, T, h))
    regions = _heat_sources(data.pop("heat_source", []), file)
    names = [t.get("name", "water") for t in data.get("material", []) if isinstance(t, dict)]
    for m, _ in sources:
        if m not in names:
            raise SceneError(f"{file}: heat.source.{m}: no [[material]] named {m!r} (have {names})")
    return data, HeatScene(materials=tuple(mats), settings=tuple(settings), sources=tuple(sources),
                           colliders=tuple(colliders), regions=regions)


def _heat_sources(entries, file: str) -> tuple:
    """The [[heat_source]] tables as :class:`solver.heat.settings.HeatSource` boxes."""
    from solver.errors import InputError
    from solver.heat.settings import HeatSource

    if isinstance(entries, dict):
        entries = [entries]
    if not isinstance(entries, list):
        raise SceneError(f"{file}: 'heat_source' must be an array of tables ([[heat_source]])")
    out = []
    for i, t in enumerate(entries):
        where = f"heat_source[{i}]"
        if not isinstance(t, dict):
            raise SceneError(f"{file}: {where} must be a table")
        _unknown(t, ("name", "box", "power", "temperature", "transfer"), where, file)
        box = t.get("box")
        if not (isinstance(box, list) and len(box) == 6):
            raise SceneError(f"{file}: {where}.box must be 6 numbers [x0, y0, z0, x1, y1, z1] [m], got {box!r}")
        box = [_number(v, f"{where}.box", file, "m") for v in box]
        if ("power" in t) == ("temperature" in t):
            raise SceneError(f"{file}: {where} needs exactly one of power [W] and temperature [K] (e.g. power = 50.0)")
        kw = {"name": str(t.get("name", where))}
        if "power" in t:
            kw["power"] = _number(t["power"], f"{where}.power", file, "W")
        else:
            kw["temperature"] = _checked(t["temperature"], f"{where}.temperature", "wall_temperature", file, "K")
        if "transfer" in t:
            kw["transfer"] = _number(t["transfer"], f"{where}.transfer", file, "W/(m³ K)")
        try:
            out.append(HeatSource(lo=tuple(box[:3]), hi=tuple(box[3:]), **kw))
        except InputError as exc:
            raise SceneError(f"{file}: {where}: {exc}") from None
    return tuple(out)


def solver_materials(heat: HeatScene, materials: tuple) -> tuple:
    """The solver's materials (:class:`solver.state.Material`, one per [[material]]) with their heat
    keys and k(T, c) law from ``heat``."""
    by_name = {name: (vals, law) for name, vals, law in heat.materials}
    out = []
    for m in materials:
        vals, law = by_name.get(m.name, ({}, None))
        kw = dict(vals)
        if law is not None:
            kw["surface_tension_law"] = law
        out.append(dataclasses.replace(m, **kw) if kw else m)
    return tuple(out)


def heat_settings(heat: HeatScene, materials: tuple, colliders: tuple, file: str = "scene"):
    """``Model.heat`` (:class:`solver.heat.settings.HeatSettings`) for the solver's ``materials`` and
    ``colliders`` (their ``name`` matches ``heat.collider`` entries), or None when the scene sets no
    [heat] table and no [[heat_source]]."""
    from solver.errors import InputError
    from solver.heat.settings import HeatSettings

    if not (heat.settings or heat.sources or heat.colliders or heat.regions):
        return None
    kw = dict(heat.settings)
    if heat.regions:
        kw["regions"] = heat.regions
    if "max_iter" in kw:
        kw["max_iter"] = int(kw["max_iter"])
    names = [m.name for m in materials]
    if heat.sources:
        src = dict(heat.sources)
        kw["source"] = tuple(src.get(n, 0.0) for n in names)
    if heat.colliders:
        cnames = [c.name for c in colliders]
        for name, _, _ in heat.colliders:
            if name not in cnames:
                raise SceneError(f"{file}: heat.collider.{name}: no collider named {name!r} (have {cnames})")
        got = {name: (T, h) for name, T, h in heat.colliders}
        kw["collider_temperature"] = tuple(got.get(n, (293.15, 0.0))[0] for n in cnames)
        kw["collider_transfer"] = tuple(got.get(n, (293.15, 0.0))[1] for n in cnames)
    try:
        return HeatSettings(**kw)
    except InputError as exc:
        raise SceneError(f"{file}: [heat]: {exc}") from None


def toml_keys(heat: HeatScene, data: dict) -> dict:
    """The TOML form of ``heat`` put back into a scene's TOML-shaped dict ``data`` (the inverse of
    :func:`take_heat_keys`, for :func:`pipeline.farm.scene_data`): the material keys into their
    ``[[material]]`` tables (a k(T, c) law turns the material's ``surface_tension`` into the table form,
    with its gradient and rate), ``[heat]`` with its ``source`` and ``collider`` tables, and the
    ``[[heat_source]]`` entries. Returns ``data`` (changed in place)."""
    if heat.empty:
        return data
    mats = {t.get("name"): t for t in data.get("material", []) if isinstance(t, dict)}
    for name, vals, law in heat.materials:
        t = mats.get(name)
        if t is None:
            continue
        t.update(vals)
        if law is not None:
            st = {"value": t.pop("surface_tension", 0.0)}
            grad = t.pop("surface_tension_gradient", None)
            rate = t.pop("surface_tension_rate", None)
            if grad:
                st["gradient"] = list(grad)
            if rate:
                st["rate"] = rate
            st.update({k: getattr(law, k) for k in LAW_KEYS})
            t["surface_tension"] = st
    table = dict(heat.settings)
    if heat.sources:
        table["source"] = dict(heat.sources)
    if heat.colliders:
        table["collider"] = {n: {"temperature": T, "transfer": h} for n, T, h in heat.colliders}
    if table:
        data["heat"] = table
    if heat.regions:
        out = []
        for r in heat.regions:
            e = {"name": r.name, "box": list(r.lo) + list(r.hi), "transfer": r.transfer}
            e.update({"power": r.power} if r.power is not None else {"temperature": r.temperature})
            out.append(e)
        data["heat_source"] = out
    return data
