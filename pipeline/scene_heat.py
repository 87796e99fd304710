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
  [kg/(m² s)], ``evaporation_band`` [m] (the concentration exchange only within that distance of a
  wall or collider: evaporation near the contact line), ``latent_heat`` [J/kg],
  ``subgrid_relaxation``, ``rtol``, ``max_iter`` (:class:`solver.heat.settings.
  HeatSettings`), ``source = { <material> = W/m³ }`` and ``collider = { <collider name> =
  { temperature = K, transfer = W/(m² K) } }``;
* ``[[heat_source]]`` entries: ``name``, exactly one of ``box = [x0, y0, z0, x1, y1, z1]`` [m],
  ``obj = "heater.obj"`` (a closed mesh; ``up_axis``, ``meters_per_unit``, ``translate`` as for a
  collider) and ``usd = "shot.usda"`` + ``prim = "/World/heater"`` (the meshes below the prim), and
  exactly one of ``power`` [W] and ``temperature`` [K] (with ``transfer`` H [W/(m³ K)], default 1e7)
  (:class:`solver.heat.settings.HeatSource`: a box, or for a mesh its bounds narrowed by its SDF);
* per ``[[collider]]``: ``temperature`` [K] and ``heat_transfer`` h [W/(m² K)] (default
  :data:`COLLIDER_TRANSFER`, about a fixed temperature): the collider exchanges heat with the liquid
  touching it (the same as a ``[heat] collider`` entry, which wins when both are given).

On the scene's USD stages (:func:`stage_heat`, after the paths are resolved): prims tagged
``bool marangoni:heatSource = true`` are heat sources (``float marangoni:power`` [W] or
``float marangoni:temperature`` [K], optional ``marangoni:heatTransfer`` [W/(m³ K)]); a collider prim
with ``float marangoni:temperature`` [K] (optional ``marangoni:heatTransfer`` [W/(m² K)]) exchanges
heat; a material prim (``marangoni:density``) may carry ``marangoni:heatCapacity``,
``marangoni:conductivity``, ``marangoni:diffusivity``. Scene-file values win over the stage's.

Emitter ``temperature`` / ``concentration`` are parsed by :mod:`pipeline.scene` already. Every error
is a :class:`pipeline.errors.SceneError` naming the file (or stage and prim), the dotted key and the
fix. The solver side: :func:`solver_materials` (the materials with their heat keys) and
:func:`heat_settings` (``Model.heat``; a mesh source's SDF is built there, once per process).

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
             "evaporation_band": "m", "latent_heat": "J/kg",
             "subgrid_relaxation": "1", "rtol": "1", "max_iter": "1"}
"""Plain keys of the [heat] table (besides the ``source`` and ``collider`` tables)."""

TEMPERATURES = ("ambient_temperature", "wall_temperature", "reference_temperature")
NON_NEGATIVE = ("surface_transfer", "wall_transfer", "ambient_concentration", "concentration_transfer",
                "subgrid_relaxation", "evaporation_band", "latent_heat")

COLLIDER_TRANSFER = 1.0e4
"""Default ``heat_transfer`` h [W/(m² K)] of a collider with a ``temperature``: h dx / κ = 17 for water
at dx = 1 mm, so the liquid at the wall sits near the collider's temperature."""

SOURCE_KEYS = ("name", "box", "obj", "usd", "prim", "up_axis", "meters_per_unit", "translate", "power",
               "temperature", "transfer")
"""Keys of a [[heat_source]] entry."""


@dataclass(frozen=True)
class MeshHeatSource:
    """A heat source whose region is a closed mesh: an OBJ file (``obj``, read with ``up_axis``,
    ``meters_per_unit``, ``translate``) or the meshes below a USD prim (``usd``, ``prim``, at its pose
    of the scene's first frame ``frame``, ``fps``); ``power`` [W] or ``temperature`` [K] with ``transfer``
    [W/(m³ K)]. ``sha256``: of the file (and, for USD, its layers), so the simulate key follows the
    mesh; ``where``: what messages name."""

    name: str
    obj: str = ""
    usd: str = ""
    prim: str = ""
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    translate: tuple = (0.0, 0.0, 0.0)
    power: float | None = None
    temperature: float | None = None
    transfer: float = 1.0e7
    frame: int = 0
    fps: float = 24.0
    sha256: str = ""
    where: str = ""


@dataclass(frozen=True)
class HeatScene:
    """What a scene file sets for heat and concentration.

    materials : ((name, {key: value}, law or None), ...) per [[material]] with heat keys (law: a
    :class:`solver.surface.surface_law.FieldDependence`); settings : sorted ((key, value), ...) of
    [heat]; sources : ((material name, W/m³), ...); colliders : ((name, temperature [K], transfer
    [W/(m² K)]), ...), a name starting with "/" also covering the colliders below that prim; regions :
    the box [[heat_source]] entries (:class:`solver.heat.settings.HeatSource`); meshes : the OBJ and USD
    ones (:class:`MeshHeatSource`)."""

    materials: tuple = ()
    settings: tuple = ()
    sources: tuple = ()
    colliders: tuple = ()
    regions: tuple = ()
    meshes: tuple | None = None     # MeshHeatSource entries (None when there are none: keeps old keys)

    @property
    def empty(self) -> bool:
        return not (self.materials or self.settings or self.sources or self.colliders or self.regions
                    or self.meshes)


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
    entry_cols = {}
    if isinstance(data.get("collider"), list):
        tables = []
        for i, t in enumerate(data["collider"]):
            if isinstance(t, dict):
                t, got = _collider(t, i, file)
                if got is not None:
                    entry_cols[got[0]] = got
            tables.append(t)
        data["collider"] = tables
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
    for name, got in sorted(entry_cols.items()):     # a [heat] collider entry wins over the collider's keys
        if name not in {c[0] for c in colliders}:
            colliders.append(got)
    colliders.sort()
    regions, meshes = _heat_sources(data.pop("heat_source", []), file)
    names = [t.get("name", "water") for t in data.get("material", []) if isinstance(t, dict)]
    for m, _ in sources:
        if m not in names:
            raise SceneError(f"{file}: heat.source.{m}: no [[material]] named {m!r} (have {names})")
    return data, HeatScene(materials=tuple(mats), settings=tuple(settings), sources=tuple(sources),
                           colliders=tuple(colliders), regions=regions, meshes=meshes or None)


def _collider(table: dict, i: int, file: str):
    """(table without ``temperature`` / ``heat_transfer``, (solver collider name, T [K], h [W/(m² K)]) or
    None) for [[collider]] number i; the name is the one the import gives the collider (the entry's
    ``name``, else the OBJ's base name or ``collider<i>``; for a USD entry its prim path, which covers
    every mesh below it)."""
    import os

    where = f"collider[{i}]"
    if "temperature" not in table and "heat_transfer" not in table:
        return table, None
    out = dict(table)
    if "temperature" not in out:
        raise SceneError(f"{file}: {where}.heat_transfer needs {where}.temperature [K], the collider's temperature "
                         "(e.g. temperature = 330.0)")
    T = _checked(out.pop("temperature"), f"{where}.temperature", "wall_temperature", file, "K")
    h = COLLIDER_TRANSFER
    if "heat_transfer" in out:
        h = _checked(out.pop("heat_transfer"), f"{where}.heat_transfer", "wall_transfer", file, "W/(m² K)")
    if out.get("usd"):
        name = str(out.get("prim", ""))
    else:
        name = str(out.get("name", "") or (os.path.splitext(os.path.basename(str(out["obj"])))[0] if out.get("obj")
                                           else f"collider{i}"))
    return out, (name, T, h)


def _source_power(t: dict, where: str, file: str) -> dict:
    """{"power": W} or {"temperature": K} (+ "transfer") of a [[heat_source]] table."""
    if ("power" in t) == ("temperature" in t):
        raise SceneError(f"{file}: {where} needs exactly one of power [W] and temperature [K] (e.g. power = 50.0)")
    kw = {}
    if "power" in t:
        kw["power"] = _number(t["power"], f"{where}.power", file, "W")
    else:
        kw["temperature"] = _checked(t["temperature"], f"{where}.temperature", "wall_temperature", file, "K")
    if "transfer" in t:
        kw["transfer"] = _number(t["transfer"], f"{where}.transfer", file, "W/(m³ K)")
        if not kw["transfer"] > 0.0:
            raise SceneError(f"{file}: {where}.transfer = {kw['transfer']} must be > 0 [W/(m³ K)] (leave it out "
                             "for the default 1e7)")
    return kw


def _heat_sources(entries, file: str) -> tuple:
    """(the box [[heat_source]] tables as :class:`solver.heat.settings.HeatSource`, the OBJ / USD ones
    as :class:`MeshHeatSource` with their paths as written)."""
    from solver.errors import InputError
    from solver.heat.settings import HeatSource

    if isinstance(entries, dict):
        entries = [entries]
    if not isinstance(entries, list):
        raise SceneError(f"{file}: 'heat_source' must be an array of tables ([[heat_source]])")
    out, meshes = [], []
    for i, t in enumerate(entries):
        where = f"heat_source[{i}]"
        if not isinstance(t, dict):
            raise SceneError(f"{file}: {where} must be a table")
        _unknown(t, SOURCE_KEYS, where, file)
        kinds = [k for k in ("box", "obj", "usd") if k in t]
        if len(kinds) != 1:
            raise SceneError(f"{file}: {where} needs exactly one of box = [x0, y0, z0, x1, y1, z1] [m], obj = "
                             f"\"mesh.obj\" and usd = \"shot.usda\" (+ prim = \"/World/heater\"), got {kinds or 'none'}")
        kw = _source_power(t, where, file)
        name = str(t.get("name", where))
        if "box" in t:
            box = t.get("box")
            if not (isinstance(box, list) and len(box) == 6):
                raise SceneError(f"{file}: {where}.box must be 6 numbers [x0, y0, z0, x1, y1, z1] [m], got {box!r}")
            box = [_number(v, f"{where}.box", file, "m") for v in box]
            extra = sorted(set(t) & {"prim", "up_axis", "meters_per_unit", "translate"})
            if extra:
                raise SceneError(f"{file}: {where}.{extra[0]} is for obj / usd heat sources; remove it from the box")
            try:
                out.append(HeatSource(lo=tuple(box[:3]), hi=tuple(box[3:]), name=name, **kw))
            except InputError as exc:
                raise SceneError(f"{file}: {where}: {exc}") from None
            continue
        mk = dict(kw, name=name, where=f"{file}: {where}")
        if "obj" in t:
            if not isinstance(t["obj"], str) or not t["obj"]:
                raise SceneError(f"{file}: {where}.obj must be the path of an OBJ file, got {t['obj']!r}")
            if "prim" in t:
                raise SceneError(f"{file}: {where}.prim is for usd heat sources; remove it or use usd = \"...\"")
            up = t.get("up_axis", "Y")
            if up not in ("Y", "Z"):
                raise SceneError(f"{file}: {where}.up_axis must be 'Y' or 'Z', got {up!r}")
            mpu = _number(t.get("meters_per_unit", 1.0), f"{where}.meters_per_unit", file, "m")
            if not mpu > 0.0:
                raise SceneError(f"{file}: {where}.meters_per_unit must be > 0 (0.01: the OBJ is in centimetres)")
            tr = t.get("translate", [0.0, 0.0, 0.0])
            if not (isinstance(tr, list) and len(tr) == 3):
                raise SceneError(f"{file}: {where}.translate must be 3 numbers [m], got {tr!r}")
            mk.update(obj=t["obj"], up_axis=up, meters_per_unit=mpu,
                      translate=tuple(_number(v, f"{where}.translate", file, "m") for v in tr))
        else:
            prim = t.get("prim", "")
            if not isinstance(t["usd"], str) or not t["usd"]:
                raise SceneError(f"{file}: {where}.usd must be the path of a USD stage, got {t['usd']!r}")
            if not (isinstance(prim, str) and prim.startswith("/")):
                raise SceneError(f"{file}: {where}.prim must be an absolute prim path like '/World/heater' when "
                                 f"'usd' is given, got {prim!r}")
            extra = sorted(set(t) & {"up_axis", "meters_per_unit", "translate"})
            if extra:
                raise SceneError(f"{file}: {where}.{extra[0]} is for OBJ heat sources (a USD stage has its own "
                                 "metersPerUnit and upAxis); remove it")
            mk.update(usd=t["usd"], prim=prim)
        meshes.append(MeshHeatSource(**mk))
    return tuple(out), tuple(meshes)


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

    if not (heat.settings or heat.sources or heat.colliders or heat.regions or heat.meshes):
        return None
    kw = dict(heat.settings)
    if heat.regions or heat.meshes:
        kw["regions"] = tuple(heat.regions) + tuple(mesh_region(m) for m in heat.meshes or ())
    if "max_iter" in kw:
        kw["max_iter"] = int(kw["max_iter"])
    names = [m.name for m in materials]
    if heat.sources:
        src = dict(heat.sources)
        kw["source"] = tuple(src.get(n, 0.0) for n in names)
    if heat.colliders:
        cnames = [c.name for c in colliders]
        used, temps, transfers = set(), [], []
        for cn in cnames:
            # a static collider can be several merged into one (pipeline.simulate.ColliderSet: " + ")
            got = [(part, _collider_heat(heat.colliders, part)) for part in cn.split(" + ")]
            used.update(rec[0] for _, rec in got if rec is not None)
            vals = {None if rec is None else rec[1:] for _, rec in got}
            if len(vals) > 1:
                raise SceneError(f"{file}: colliders {[part for part, _ in got]} share their boundary, friction and "
                                 "contact angle, so the simulation merges them into one, but their temperature or "
                                 "heat_transfer differ; give them the same heat keys, or a slightly different "
                                 "friction to keep them apart")
            T, h = vals.pop() or (293.15, 0.0)
            temps.append(T)
            transfers.append(h)
        for name, _, _ in heat.colliders:
            if name not in used:
                raise SceneError(f"{file}: heat.collider.{name}: no collider named {name!r} (have {cnames})")
        kw["collider_temperature"] = tuple(temps)
        kw["collider_transfer"] = tuple(transfers)
    try:
        return HeatSettings(**kw)
    except InputError as exc:
        raise SceneError(f"{file}: [heat]: {exc}") from None


def collider_heat_key(heat: HeatScene):
    """For :class:`pipeline.simulate.ColliderSet`: None without collider heat keys, else a function of a
    collider's name giving its (T, h) (None without keys), so that colliders with different heat keys
    are simulated apart."""
    if not heat.colliders:
        return None

    def key(name: str):
        rec = _collider_heat(heat.colliders, name)
        return None if rec is None else tuple(rec[1:])
    return key


def _collider_heat(records, name: str):
    """The (name, T, h) record of ``records`` for the collider ``name``: the one of that name, else the
    one of the nearest prim above it (a record named "/World/glass" covers "/World/glass/mesh")."""
    best = None
    for rec in records:
        if rec[0] == name:
            return rec
        if (rec[0].startswith("/") and name.startswith(rec[0].rstrip("/") + "/")
                and (best is None or len(rec[0]) > len(best[0]))):
            best = rec
    return best


_REGIONS: dict = {}
"""Built mesh regions by what determines them (the SDF is made once per process)."""

_MESHES: dict = {}
"""Imported, repaired and checked heat-source meshes (points, triangles) by the same key."""


def _mesh_key(src: MeshHeatSource) -> tuple:
    return (src.sha256, src.obj, src.usd, src.prim, src.up_axis, src.meters_per_unit, tuple(src.translate),
            src.frame, src.fps)


def mesh_triangles(src: MeshHeatSource):
    """(points (P, 3) [m], triangles (T, 3) int64) of a mesh heat source: its OBJ, or the USD meshes
    below its prim at the first frame's pose, in metres, Z up, repaired and checked by
    :func:`pipeline.geometry.prepare_mesh`, which must find every part closed. Called when the scene
    loads (:func:`stage_heat`), so a bad mesh stops the load, not the first frame; cached per process.
    Raises :class:`pipeline.errors.AssetError` naming the scene file and key (or the stage and prim),
    the mesh and the fix."""
    import numpy as np

    from .errors import AssetError
    from .geometry import prepare_mesh

    key = _mesh_key(src)
    if key in _MESHES:
        return _MESHES[key]
    what = (f"{src.where}.obj" if src.obj else src.where if src.where.endswith("'") else f"{src.where}.prim")
    if src.obj:
        from .obj_import import import_obj
        found = [import_obj(src.obj, src.name, "heat source", {}, src.up_axis, src.meters_per_unit, src.translate)]
    else:
        from .usd_import import import_usd
        found = import_usd(src.usd, [src.frame], roots=(src.prim,), role="collider", fps=src.fps)
        if not found:
            raise AssetError(f"{what}: prim '{src.prim}' of {src.usd} has no UsdGeom.Mesh below it to use "
                             f"as the region of heat source '{src.name}'; point it at a closed mesh")
    pts, tris, n = [], [], 0
    for m in found:
        m.role = "heat source"
        prepare_mesh(m)
        if m.attrs.get("topology") != "closed":
            raise AssetError(f"{what}: heat source '{src.name}': the mesh '{m.name}' ({m.source}) is not "
                             f"closed (read as {m.attrs.get('topology')}: it has holes or open edges that the "
                             "repair could not close); a heat source heats the liquid inside its volume, so "
                             "close the mesh (fill its holes) in the modelling tool, or use a box = [...] source")
        p, t = m.world_mesh()
        pts.append(p)
        tris.append(np.asarray(t, np.int64) + n)
        n += len(p)
    _MESHES[key] = (np.concatenate(pts), np.concatenate(tris))
    return _MESHES[key]


def mesh_region(src: MeshHeatSource):
    """The :class:`solver.heat.settings.HeatSource` of a mesh heat source: its mesh
    (:func:`mesh_triangles`) as a dense signed distance (OpenVDB level set, interior flood-filled) at a
    voxel of 1/48 of its largest side (at most 1/6 of its smallest), over its bounds plus 4 voxels.
    Raises :class:`pipeline.errors.AssetError`."""
    from solver.errors import InputError
    from solver.heat.settings import HeatSource

    from . import vdb as vdbio
    from .errors import AssetError

    key = _mesh_key(src)
    if key not in _REGIONS:
        import numpy as np
        pts, tris = mesh_triangles(src)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        ext = hi - lo
        voxel = float(min(ext.max() / 48.0, ext.min() / 6.0)) if ext.min() > 0 else float(ext.max() / 48.0)
        voxel = max(voxel, float(ext.max()) / 400.0)
        g = vdbio.level_set_from_mesh(pts, tris, lo, voxel, half_width=3.0)
        ilo = np.full(3, -4)
        shape = np.ceil(ext / voxel).astype(int) + 9
        phi = vdbio.to_dense(g, ilo, shape).astype(np.float64)
        if not (phi < 0).any():
            raise AssetError(f"{src.where}: heat source '{src.name}' encloses no volume at a voxel of {voxel:.3g} m "
                             "(the mesh is flat or inside out); give it a closed volume")
        _REGIONS[key] = (tuple(lo.tolist()), tuple(hi.tolist()), phi, tuple((lo + ilo * voxel).tolist()), voxel)
    lo, hi, phi, origin, voxel = _REGIONS[key]
    kw = {"power": src.power} if src.power is not None else {"temperature": src.temperature}
    try:
        return HeatSource(lo=lo, hi=hi, name=src.name, transfer=src.transfer, sdf=phi, origin=origin, spacing=voxel,
                          region=src.sha256 or src.obj or f"{src.usd}:{src.prim}", **kw)
    except InputError as exc:
        raise SceneError(f"{src.where}: {exc}") from None


def _toml_materials(data: dict) -> set:
    mats = data.get("material", [])
    mats = [mats] if isinstance(mats, dict) else mats if isinstance(mats, list) else []
    return {t.get("name", "water") for t in mats if isinstance(t, dict)}


USD_MATERIAL_KEYS = {"heatCapacity": "heat_capacity", "conductivity": "conductivity", "diffusivity": "diffusivity"}
"""Heat attributes of a USD material prim (``marangoni:<name>``) and their [[material]] keys."""
USD_LAW_KEYS = {"temperatureCoefficient": "temperature_coefficient", "referenceTemperature": "reference_temperature",
                "concentrationCoefficient": "concentration_coefficient", "szyszkowskiB": "szyszkowski_b",
                "szyszkowskiA": "szyszkowski_a"}
"""k(T, c) law attributes of a USD material prim and their ``surface_tension`` table keys."""


def _stage_materials(path: str, skip: set) -> list:
    """(name, {key: value}, law) of the material prims (``marangoni:density``) on the stage at ``path``
    that carry heat attributes, except those named in ``skip`` (a [[material]] of the scene file wins)."""
    from pxr import Usd

    from solver.errors import InputError
    from solver.surface.surface_law import FieldDependence

    from .errors import AssetError
    from .usd_import import open_stage

    out = []
    stage = open_stage(path)
    for p in stage.Traverse(Usd.TraverseInstanceProxies()):
        a = p.GetAttribute("marangoni:density")
        if not a or not a.HasAuthoredValue():
            continue
        nm = p.GetAttribute("marangoni:materialName")
        name = str(nm.Get()) if nm and nm.HasAuthoredValue() else p.GetName()
        if name in skip:
            continue
        where = f"{path}: prim '{p.GetPath()}'"
        vals, law = {}, {}
        for table, into in ((USD_MATERIAL_KEYS, vals), (USD_LAW_KEYS, law)):
            for usd_name, key in table.items():
                at = p.GetAttribute("marangoni:" + usd_name)
                if not (at and at.HasAuthoredValue()):
                    continue
                v = at.Get()
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                    raise AssetError(f"{where}: marangoni:{usd_name} must be a finite float, got {v!r}; fix the "
                                     "attribute")
                v = float(v)
                if into is vals and not v > 0.0:
                    raise AssetError(f"{where}: marangoni:{usd_name} = {v:g} must be > 0 [{MATERIAL_KEYS[key]}]; "
                                     "remove the attribute for a material without it")
                if key in TEMPERATURES and not v > 0.0:
                    raise AssetError(f"{where}: marangoni:{usd_name} = {v:g} K is below absolute zero or zero; "
                                     "give a temperature in kelvin")
                into[key] = v
        if "conductivity" in vals and "heat_capacity" not in vals:
            raise AssetError(f"{where}: marangoni:conductivity needs marangoni:heatCapacity [J/(kg K)] (e.g. 4181 "
                             "for water); author it")
        f = None
        if law:
            try:
                f = FieldDependence(**law)
            except InputError as exc:
                raise AssetError(f"{where}: the surface tension law: {exc}") from None
        if vals or f is not None:
            out.append((name, vals, f))
    return out


def stage_heat(scene, data: dict, base_dir: str):
    """``scene`` (a :class:`pipeline.scene.Scene` with resolved asset paths) with its heat keys
    completed (module docstring): the mesh heat sources' paths resolved against ``base_dir``, checked,
    hashed, and their meshes imported and checked closed (:func:`mesh_triangles`), and the heat tags of its USD stages added (heat sources, collider temperatures, material
    heat attributes; the scene file's values win). ``data``: the scene file's TOML (its [[material]]
    names win over the stage's). Called by :func:`pipeline.scene.parse_scene`."""
    import os

    from .cache import sha256_bytes, sha256_file
    from .errors import AssetError
    from .usd_import import heat_prims

    heat = scene.heat
    first, fps = _first_frame(scene), float(scene.scene.fps)

    def digest(paths):
        return sha256_bytes("".join(sha256_file(q) for q in paths).encode()) if paths else ""

    def layers(path):
        try:
            from pxr import UsdUtils
            got, _, _ = UsdUtils.ComputeAllDependencies(path)
            return sorted({os.path.abspath(lyr.realPath) for lyr in got if lyr.realPath} | {os.path.abspath(path)})
        except Exception:  # noqa: BLE001 (an unreadable stage is reported when it is opened)
            return [path]

    meshes = []
    for m in heat.meshes or ():
        key = "obj" if m.obj else "usd"
        path = os.path.expanduser(getattr(m, key))
        path = path if os.path.isabs(path) else os.path.normpath(os.path.join(base_dir, path))
        if not os.path.isfile(path):
            raise SceneError(f"{m.where}.{key}: file not found: {path} (paths are relative to the scene file)")
        if m.usd:
            from .usd_import import open_stage
            try:
                stage = open_stage(path)     # kept alive while its prim is tested
            except AssetError as exc:
                raise SceneError(f"{m.where}.usd: {exc}") from None
            prim = stage.GetPrimAtPath(m.prim)
            if not prim or not prim.IsValid():
                raise SceneError(f"{m.where}.prim: prim '{m.prim}' is not on the stage {path}; check the prim path")
        meshes.append(dataclasses.replace(m, frame=first, fps=fps, **{key: path},
                                          sha256=digest([path] if m.obj else layers(path))))
    have = {(m.usd, m.prim) for m in meshes if m.usd}
    colliders = {c[0]: c for c in heat.colliders}
    stage_mats = []
    toml_mats = _toml_materials(data) | {name for name, _, _ in heat.materials}
    stages = [(u.path, tuple(u.prims), False) for u in scene.usd]
    stages += [(c.usd, (c.prim,), True) for c in scene.collider if c.usd]
    for path, roots, below in stages:
        if not os.path.isfile(path):
            continue    # validate() names the missing file
        try:
            found, cols = heat_prims(path, roots, colliders_below=below)
        except AssetError as exc:
            raise SceneError(str(exc)) from None
        for prim, kw in found:
            if (path, prim) in have:
                continue
            have.add((path, prim))
            meshes.append(MeshHeatSource(name=prim, usd=path, prim=prim, frame=first, fps=fps, sha256=digest(layers(path)),
                                         where=f"{path}: prim '{prim}'", **kw))
        for name, T, h in cols:
            if _collider_heat(list(colliders.values()), name) is not None:
                continue    # the scene file's [heat] collider table or [[collider]] keys win
            colliders[name] = (name, T, COLLIDER_TRANSFER if h is None else h)
        if not below:
            try:
                stage_mats += [m for m in _stage_materials(path, toml_mats)
                               if m[0] not in {x[0] for x in stage_mats}]
            except AssetError as exc:
                raise SceneError(str(exc)) from None
    for m in meshes:        # import, repair and check each mesh now: an open one stops the load
        mesh_triangles(m)
    new = dataclasses.replace(heat, meshes=tuple(meshes) or None, colliders=tuple(sorted(colliders.values())),
                              materials=tuple(heat.materials) + tuple(stage_mats))
    return dataclasses.replace(scene, heat=new) if new != heat else scene


def _first_frame(scene) -> int:
    try:
        return int(scene.frames.start)
    except (SceneError, ValueError):   # a bad frame range is reported by validate()
        return 0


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
    if heat.regions or heat.meshes:
        out = []
        for r in heat.regions:
            e = {"name": r.name, "box": list(r.lo) + list(r.hi), "transfer": r.transfer}
            e.update({"power": r.power} if r.power is not None else {"temperature": r.temperature})
            out.append(e)
        for m in heat.meshes or ():
            e = {"name": m.name, "transfer": m.transfer}
            if m.obj:
                e.update(obj=m.obj, up_axis=m.up_axis, meters_per_unit=m.meters_per_unit, translate=list(m.translate))
            else:
                e.update(usd=m.usd, prim=m.prim)
            e.update({"power": m.power} if m.power is not None else {"temperature": m.temperature})
            out.append(e)
        data["heat_source"] = out
    return data
