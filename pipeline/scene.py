"""Scene description: the TOML schema as frozen dataclasses, parsing, validation, the default scene.

A scene is one typed, frozen :class:`Scene` built at the TOML boundary and passed down to every stage.
The schema is documented in ``docs/scene-format.md``. Parsing rules:

* every table and key is optional and has a default; unknown keys are errors that name the file and
  the dotted key (``scene.toml: unknown key 'domain.dxx'``);
* wrong types are errors naming the key, the expected and the found type;
* relative asset paths are resolved against the scene file's folder;
* :func:`load_scene` also accepts a USD stage (``.usd``, ``.usda``, ``.usdc``) directly: the stage is the
  only asset, frame range and fps come from its metadata when authored, everything else is default;
* ``"default"`` (or :func:`default_scene`) is the built-in 3D dam break, no file needed;
  ``"drop"`` (:func:`drop_scene`) the built-in surface-tension example (a liquid-metal cube rounding).

Units: metres, seconds, kilograms, kelvin; Z up (gravity along -z) inside the pipeline.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
import typing
from dataclasses import dataclass, field

from .errors import SceneError
from .scene_heat import HeatScene, take_heat_keys
from .scene_heat import stage_heat as scene_heat_stage
from .scene_phase import PhaseScene, check_scene as check_phase, take_phase_keys

USD_SUFFIXES = (".usd", ".usda", ".usdc")
BOUNDARIES = ("sticky", "slip", "separate")
INTEGRATORS = ("explicit", "implicit", "midpoint")


@dataclass(frozen=True)
class FrameRange:
    """Inclusive studio frame range, e.g. ``1001-1100`` (``start <= end``, both >= 0)."""

    start: int
    end: int

    def __iter__(self):
        return iter(range(self.start, self.end + 1))

    def __len__(self):
        return self.end - self.start + 1

    def __contains__(self, f) -> bool:
        return self.start <= f <= self.end

    def __str__(self):
        return f"{self.start}-{self.end}"


_FRAMES_RE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_frames(text, where: str = "--frames") -> FrameRange:
    """Parse ``"1001-1100"`` or ``"1001"`` (or an int) into a :class:`FrameRange`.

    Raises :class:`SceneError` naming ``where`` for anything else (negative, reversed, non-numeric).
    """
    if isinstance(text, bool):
        text = repr(text)
    if isinstance(text, int):
        text = str(text)
    m = _FRAMES_RE.match(str(text))
    if not m:
        raise SceneError(f"{where}: invalid frame range {text!r}; write START-END with START <= END, "
                         "e.g. '1001-1100', or a single frame '1001'")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise SceneError(f"{where}: invalid frame range {text!r}: end {b} is before start {a}; "
                         f"did you mean '{b}-{a}'?")
    return FrameRange(a, b)


# --------------------------------------------------------------------------------------------------
# schema


@dataclass(frozen=True)
class SceneInfo:
    """[scene]: name, frames ("1001-1020"), fps, integrator ("explicit" | "implicit" | "midpoint")."""

    name: str = "fluid"
    frames: str = "1001-1020"
    fps: float = 24.0
    integrator: str = "explicit"


@dataclass(frozen=True)
class DomainConfig:
    """[domain]: the simulation box. ``lo``/``hi`` [m]; or ``from`` (TOML key; field ``from_prim``): a box or
    mesh prim on the scene's USD stage whose bounds are the box; empty = fitted to the emitters and their
    reach (see :func:`pipeline.assets.import_scene`) plus ``margin`` [m]. ``dx`` [m] grid spacing,
    0 = longest side / ``resolution`` cells. ``contact_angle`` [degrees]: Young's angle of the liquid on the
    walls, one number, 6 numbers (faces -x, +x, -y, +y, -z, +z) or a table of faces (and ``default``);
    stored as 6 numbers (None: 90° everywhere, the neutral wall). ``contact_angle_advancing`` /
    ``contact_angle_receding`` [degrees]: contact angle hysteresis, in the same forms (None: equal to
    ``contact_angle``, no hysteresis; receding <= contact_angle <= advancing on every face)."""

    lo: tuple = ()
    hi: tuple = ()
    dx: float = 0.0
    resolution: int = 32
    margin: float = 0.0
    walls: str = "separate"
    wall_friction: float = 0.0
    gravity: tuple = (0.0, 0.0, -9.81)
    from_prim: str = ""
    contact_angle: tuple | None = None   # θ [deg] per wall face -x, +x, -y, +y, -z, +z; None = 90 everywhere
    contact_angle_advancing: tuple | None = None   # θ_a [deg] per face; None = contact_angle
    contact_angle_receding: tuple | None = None    # θ_r [deg] per face; None = contact_angle


@dataclass(frozen=True)
class SolverConfig:
    """[solver]: time stepping (see ``solver.state.Model``); ``newton_tol`` [cells of position error
    per step] and ``newton_rtol`` (residual reduction) stop the implicit integrator's Newton solve;
    ``hysteresis_creep`` [m/s]: the contact angle hysteresis blend's creep speed (``Model.hysteresis_creep``)."""

    cfl: float = 0.5
    sound_cfl: float = 0.6
    dt_max: float = 1.0e-2
    dt_min: float = 1.0e-9
    newton_tol: float = 1.0e-5
    newton_rtol: float = 1.0e-3
    hysteresis_creep: float = 1.0e-3


@dataclass(frozen=True)
class MaterialConfig:
    """[[material]]: density [kg/m^3], bulk λ [Pa], shear mu [Pa], viscosity [Pa s], surface_tension
    k [N/m] of a liquid's free surface (0: none; a scene with k > 0 runs the surface-tension step),
    varying as k + surface_tension_gradient · x + surface_tension_rate · t (x [m] world position,
    t [s] since the first frame; gradient [N/m²], 3 numbers or empty; rate [N/(m s)]): a linear law
    for Marangoni flow and look development. The TOML key ``surface_tension`` may also be a table
    ``{ value = 0.07, gradient = [0, 0, -0.5], rate = 0 }`` (:func:`_material_surface_tension`)."""

    name: str = "water"
    density: float = 1000.0
    bulk: float = 2.0e5
    kind: str = "liquid"
    mu: float = 0.0
    viscosity: float = 0.0
    surface_tension: float = 0.0
    surface_tension_gradient: tuple = ()
    surface_tension_rate: float = 0.0


def surface_tension(scene: "Scene") -> float:
    """The scene's largest base surface tension coefficient k [N/m] (0: the scene has none): over the
    materials and the scene file's per-emitter ``surface_tension`` overrides (USD emitter prims'
    ``marangoni:surfaceTension`` are known only after the import stage)."""
    ks = [m.surface_tension for m in scene.material] + [e.surface_tension for e in scene.emitter
                                                        if e.surface_tension is not None]
    return max(ks, default=0.0)


def surface_tension_law(scene: "Scene"):
    """What the solver gets as k: the number when every material has the same constant coefficient
    (the same arithmetic as before per-material laws), else a :class:`solver.surface.surface_law.
    SurfaceTensionLaw` (per material index, linear in position and time)."""
    mats = scene.material
    varying = any(m.surface_tension_gradient or m.surface_tension_rate for m in mats)
    if not varying and len({m.surface_tension for m in mats}) == 1:
        return mats[0].surface_tension
    from solver.surface.surface_law import SurfaceTensionLaw

    return SurfaceTensionLaw(
        k=tuple(m.surface_tension for m in mats),
        gradient=tuple(tuple(m.surface_tension_gradient) or (0.0, 0.0, 0.0) for m in mats) if varying else None,
        rate=tuple(m.surface_tension_rate for m in mats) if varying else None)


@dataclass(frozen=True)
class ShapeConfig:
    """One collider or emitter given in the scene file: exactly one of ``box`` (lo/hi [m] corners,
    6 numbers ``[x0, y0, z0, x1, y1, z1]``), ``obj`` (file) or ``usd`` + ``prim``.

    OBJ files carry no units: ``up_axis`` ("Y" default, as DCC exporters write) and ``meters_per_unit``
    (1.0) say how to read them. Emitter keys: material, velocity [m/s], mode ("fill" | "inflow"),
    start_frame/end_frame (inflow, 0 = scene range), and the particle fields temperature [K],
    concentration [1] and surface_tension [N/m] (this emitter's coefficient, replacing its material's):
    None = not set; a field exists in a scene only when some emitter sets it
    (:func:`pipeline.emit.emitter_fields`). Collider keys: boundary,
    friction, contact_angle [deg], contact_angle_advancing / contact_angle_receding [deg] (hysteresis;
    None = contact_angle), thickness [m] (a single-sided mesh's slab, 0 = 2 grid cells; set on
    an open mesh it forces the shell reading), node_band [grid cells] (the collider's condition also at
    the nodes up to that far outside it, :attr:`solver.state.Collider.node_band`; 0 = the nodes inside
    it; 1 holds a liquid at rest in a curved glass). ``strict`` refuses a mesh that is not closed instead of
    repairing it (``bake --strict`` sets it on every entry).
    """

    name: str = ""
    box: tuple = ()
    obj: str = ""
    usd: str = ""
    prim: str = ""
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    translate: tuple = (0.0, 0.0, 0.0)
    material: str = ""
    velocity: tuple = (0.0, 0.0, 0.0)
    temperature: float | None = None
    concentration: float | None = None
    surface_tension: float | None = None
    mode: str = "fill"
    start_frame: int = 0
    end_frame: int = 0
    boundary: str = "separate"
    friction: float = 0.0
    contact_angle: float = 90.0
    contact_angle_advancing: float | None = None
    contact_angle_receding: float | None = None
    thickness: float = 0.0
    node_band: float = 0.0
    strict: bool = False


@dataclass(frozen=True)
class UsdAssetConfig:
    """[[usd]]: a USD stage scanned for colliders (``UsdPhysics.CollisionAPI``) and emitters
    (``marangoni:emitter = true``) below ``prims`` (all prims when empty)."""

    path: str = ""
    prims: tuple = ()
    strict: bool = False


@dataclass(frozen=True)
class VoxelizeConfig:
    """[voxelize]: colliders to level sets. ``oversample`` voxels per grid cell; ``half_width`` [voxels]
    of the written VDB band (the dense SDF handed to the solver is extended beyond it by a distance
    transform, see :mod:`pipeline.voxelize`)."""

    oversample: int = 1
    half_width: float = 3.0


@dataclass(frozen=True)
class EmitConfig:
    """[emit]: jittered lattice. ``particles_per_cell`` must be a cube (1, 8, 27, 64); ``jitter`` in
    [0, 1] is the fraction of the lattice spacing; ``seed`` makes it deterministic."""

    particles_per_cell: int = 8
    jitter: float = 0.5
    seed: int = 0


@dataclass(frozen=True)
class SurfaceConfig:
    """[surface]: particles to level set. ``voxel_scale`` voxel = dx * scale; ``radius_scale`` sphere
    radius in particle spacings; ``smooth`` Gaussian sigma [voxels] (0 = off); ``half_width`` [voxels];
    ``velocity`` writes the ``vel`` grid; ``half_float`` stores it as 16-bit."""

    enabled: bool = True
    voxel_scale: float = 0.5
    radius_scale: float = 1.0
    smooth: float = 0.75
    half_width: float = 3.0
    velocity: bool = True
    half_float: bool = False


@dataclass(frozen=True)
class ExportConfig:
    """[export]: USD output. ``points`` writes the per-frame ``UsdGeom.Points`` cache; ``volume``
    references the VDB sequence; ``name`` is the top-level file and prim name. ``up_axis`` ("Z" or
    "Y") and ``meters_per_unit`` set the top-level stage's convention: the data stay Z-up metres and
    ``/fluid`` carries the rotation/scale to the stage's axes and units (Houdini/Maya: "Y", 0.01)."""

    points: bool = True
    volume: bool = True
    name: str = ""
    up_axis: str = "Z"
    meters_per_unit: float = 1.0


@dataclass(frozen=True)
class Scene:
    """The whole scene (frozen). ``source`` is the file it came from ("<default>" for the built-in)."""

    scene: SceneInfo = field(default_factory=SceneInfo)
    domain: DomainConfig = field(default_factory=DomainConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    material: tuple = (MaterialConfig(),)
    emitter: tuple = ()
    collider: tuple = ()
    usd: tuple = ()
    voxelize: VoxelizeConfig = field(default_factory=VoxelizeConfig)
    emit: EmitConfig = field(default_factory=EmitConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    heat: HeatScene = field(default_factory=HeatScene)   # [heat], [[heat_source]], material heat keys
    phase: PhaseScene = field(default_factory=PhaseScene)   # material melting_point / latent_heat (scene_phase)
    source: str = "<default>"

    @property
    def frames(self) -> FrameRange:
        return parse_frames(self.scene.frames, f"{self.source}: scene.frames")

    @property
    def name(self) -> str:
        return self.export.name or self.scene.name

    def section(self, name: str) -> dict:
        """JSON-able dict of one section (for cache keys)."""
        return to_dict(getattr(self, name))


# tables whose entries are lists of sub-tables
_ARRAY_TABLES = {"material": MaterialConfig, "emitter": ShapeConfig, "collider": ShapeConfig,
                 "usd": UsdAssetConfig}


def to_dict(obj):
    """Plain JSON-able structure (dicts, lists, numbers, strings) of a config dataclass or tuple.
    Optional keys that are not set (None) are left out, as in the TOML they came from."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if getattr(obj, f.name) is not None}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------------
# parsing


def _type_name(v) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _convert(value, default, where: str):
    """Convert a TOML value to the type of the dataclass default ``default``."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SceneError(f"{where}: expected true or false, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where}: expected a number, got {_type_name(value)} {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{where}: expected an integer, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise SceneError(f"{where}: expected an array, got {_type_name(value)} {value!r}")
        return tuple(value)
    raise SceneError(f"{where}: unsupported value {value!r}")  # pragma: no cover


def _build(cls, table, where: str, file: str):
    if not isinstance(table, dict):
        raise SceneError(f"{file}: '{where}' must be a table, got {_type_name(table)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kw = {}
    for key, value in table.items():
        dotted = f"{where}.{key}" if where else key
        if key == "from" and "from_prim" in fields:  # TOML key 'from' (a Python keyword)
            key = "from_prim"
            kw[key] = _convert(value, "", f"{file}: {dotted}")
            continue
        if key not in fields or key in ("source", "from_prim"):
            known = ", ".join(sorted(k for k in fields if k not in ("source", "from_prim")))
            if "from_prim" in fields:
                known += "; from (a USD box or mesh prim)"
            raise SceneError(f"{file}: unknown key '{dotted}' (known keys in [{where}]: {known})")
        if cls is DomainConfig and key in ("contact_angle", "contact_angle_advancing", "contact_angle_receding"):
            kw[key] = _face_angles(value, dotted, file)
            continue
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is None:  # an optional number (None = not set)
            default = 0.0
        kw[key] = _convert(value, default, f"{file}: {dotted}")
    return cls(**kw)


WALL_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")


def _face_angles(value, where: str, file: str) -> tuple:
    """[domain] contact_angle as 6 numbers [degrees] in the face order :data:`WALL_FACES`: from one
    number, a list of 6, or a table of faces (``"-z" = 60``) with an optional ``default`` (90)."""
    example = 'contact_angle = 60, = [90, 90, 90, 90, 60, 90] or = { "-z" = 60, default = 90 }'

    def num(v, w):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(f"{file}: {w}: expected a number of degrees, got {_type_name(v)} {v!r}; write e.g. "
                             f"{example}")
        return float(v)

    if isinstance(value, dict):
        unknown = sorted(set(value) - set(WALL_FACES) - {"default"})
        if unknown:
            raise SceneError(f"{file}: unknown key '{where}.{unknown[0]}' (the faces are {', '.join(WALL_FACES)}, "
                             f"and default; quote them in TOML); write e.g. {example}")
        base = num(value.get("default", 90.0), f"{where}.default")
        return tuple(num(value[f], f"{where}.{f}") if f in value else base for f in WALL_FACES)
    if isinstance(value, list):
        if len(value) != len(WALL_FACES):
            raise SceneError(f"{file}: {where}: expected one number or 6 (faces {', '.join(WALL_FACES)}), got "
                             f"{len(value)}: {value!r}")
        return tuple(num(v, f"{where}[{i}]") for i, v in enumerate(value))
    return (num(value, where),) * len(WALL_FACES)


def _check_angle(th: float, where: str, file: str) -> None:
    if not (math.isfinite(th) and 0.0 < th < 180.0):
        raise SceneError(f"{file}: {where} must lie strictly between 0 and 180 degrees, got {th:g} (0 and 180 "
                         "are total wetting and non-wetting, with no equilibrium contact line; use e.g. 5 or 175)")


HYSTERESIS_FIX = ("the receding angle is the smallest a contact line holds before it recedes, the advancing "
                  "angle the largest before it advances (docs/scene-format.md, Contact angle hysteresis)")


def _check_hysteresis(th: float, adv, rec, where: str, file: str) -> tuple:
    """(θ_a, θ_r) of a support of Young angle θ = ``th`` with the keys ``{where}_advancing`` /
    ``{where}_receding`` (None: θ); a :class:`SceneError` naming the file, key and fix unless both lie in
    (0, 180) and θ_r <= θ <= θ_a."""
    a = th if adv is None else float(adv)
    r = th if rec is None else float(rec)
    ka, kr = f"{where}_advancing", f"{where}_receding"
    if ka.endswith(")_advancing"):     # "domain.contact_angle (-z)" → "domain.contact_angle_advancing (-z)"
        base, face = where.rsplit(" ", 1)
        ka, kr = f"{base}_advancing {face}", f"{base}_receding {face}"
    _check_angle(a, ka, file)
    _check_angle(r, kr, file)
    if r > a:
        raise SceneError(f"{file}: {kr} = {r:g} exceeds {ka} = {a:g}: {HYSTERESIS_FIX}; swap the two values")
    if not r <= th <= a:
        raise SceneError(f"{file}: {where} = {th:g} lies outside [{kr}, {ka}] = [{r:g}, {a:g}]: "
                         f"{HYSTERESIS_FIX}, and contact_angle (default 90) must lie between them; set "
                         f"{where} to a value in [{r:g}, {a:g}]")
    return a, r


def scene_hysteresis(scene) -> bool:
    """True when a wall face or a collider entry of the (validated) scene has θ_a != θ_r."""
    d = scene.domain
    walls = d.contact_angle_advancing is not None and d.contact_angle_advancing != d.contact_angle_receding
    return walls or any(c.contact_angle_advancing != c.contact_angle_receding for c in scene.collider)


def _contact_angles_usable(scene, file: str) -> None:
    """Contact angles other than 90° (or with hysteresis) need a held support (slip), a wall to act on
    and a liquid; hysteresis needs the implicit integrator."""
    from solver.state import STICKY_WHY
    d = scene.domain
    faces = [(f"domain.contact_angle ({f})", th) for f, th in zip(WALL_FACES, d.contact_angle or ()) if th != 90.0]
    if d.contact_angle_advancing is not None:
        faces += [(f"domain.contact_angle_advancing ({f})", a) for f, a, r in
                  zip(WALL_FACES, d.contact_angle_advancing, d.contact_angle_receding) if a != r]
    cols = [(f"collider[{i}].contact_angle", c.contact_angle, c.boundary) for i, c in enumerate(scene.collider)
            if c.contact_angle != 90.0]
    cols += [(f"collider[{i}].contact_angle_advancing", c.contact_angle_advancing, c.boundary)
             for i, c in enumerate(scene.collider) if c.contact_angle_advancing != c.contact_angle_receding]
    hyst = [q[0] for q in faces + cols if "_advancing" in q[0]]
    if hyst and scene.scene.integrator == "explicit":
        raise SceneError(f"{file}: {hyst[0]} sets contact angle hysteresis, which needs the implicit integrator "
                         "(a pinned contact line is the minimiser of the implicit step at a kink of the wetting "
                         "energy; an explicit force cannot hold it): set scene.integrator = \"implicit\" or "
                         "make the advancing and receding angles equal")
    if faces and d.walls == "none":
        raise SceneError(f"{file}: {faces[0][0]} = {faces[0][1]:g} but domain.walls = \"none\" (no wall to wet); "
                         "remove domain.contact_angle or set domain.walls = \"slip\"")
    if faces and d.walls == "sticky":
        raise SceneError(f"{file}: {faces[0][0]} = {faces[0][1]:g} on sticky walls: {STICKY_WHY} "
                         "(domain.walls = \"slip\")")
    for where, th, b in cols:
        if b == "sticky":
            raise SceneError(f"{file}: {where} = {th:g} on a sticky collider: {STICKY_WHY} (boundary = \"slip\")")
    if (faces or cols) and not any(m.kind == "liquid" for m in scene.material):
        where = (faces or cols)[0][0]
        raise SceneError(f"{file}: {where} is set but the scene has no liquid (contact angles act on a liquid's "
                         "surface, k_w = -k cos θ); remove the contact angle or add a liquid [[material]]")
    if (faces or cols) and not any(m.surface_tension > 0 for m in scene.material) and not any(
            e.surface_tension for e in scene.emitter):
        where = (faces or cols)[0][0]
        raise SceneError(f"{file}: {where} is set but no liquid has surface tension (the wetting coefficient is "
                         "k_w = -k cos θ); give the liquid [[material]] a surface_tension [N/m] or remove the "
                         "contact angle")


SURFACE_TENSION_TABLE = {"value": "surface_tension", "gradient": "surface_tension_gradient",
                         "rate": "surface_tension_rate"}
"""Keys of the table form of a material's ``surface_tension`` -> the MaterialConfig fields they set."""


def _material_surface_tension(table, where: str, file: str):
    """A [[material]] TOML table with ``surface_tension = { value, gradient, rate }`` rewritten to the
    flat keys (``surface_tension``, ``surface_tension_gradient``, ``surface_tension_rate``); any other
    table is returned unchanged. Errors name the file, the dotted key and the fix."""
    if not isinstance(table, dict) or not isinstance(table.get("surface_tension"), dict):
        return table
    st = table["surface_tension"]
    key = f"{where}.surface_tension"
    example = "surface_tension = { value = 0.07, gradient = [0, 0, -0.5], rate = 0 }"
    unknown = sorted(set(st) - set(SURFACE_TENSION_TABLE))
    if unknown:
        raise SceneError(f"{file}: unknown key '{key}.{unknown[0]}' (the surface_tension table takes "
                         f"{', '.join(SURFACE_TENSION_TABLE)}); write e.g. {example}")
    both = [k for k in ("surface_tension_gradient", "surface_tension_rate") if k in table]
    if both:
        raise SceneError(f"{file}: {where}: '{both[0]}' and the table form of 'surface_tension' both set the "
                         f"law; give it once, e.g. {example}")
    if "value" not in st:
        raise SceneError(f"{file}: {key}: the table needs 'value' (the coefficient k [N/m] at x = 0, t = 0); "
                         f"write e.g. {example}")
    v = st["value"]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(f"{file}: {key}.value: expected a number [N/m], got {_type_name(v)} {v!r}")
    if not (math.isfinite(v) and v >= 0):
        raise SceneError(f"{file}: {key}.value must be a finite number >= 0 N/m (0 = no surface tension), got "
                         f"{v}; e.g. water is 0.072")
    out = {k: val for k, val in table.items() if k != "surface_tension"}
    for k, val in st.items():
        out[SURFACE_TENSION_TABLE[k]] = val
    return out


def _vec(values, n, where, file, allow_empty=True):
    if allow_empty and len(values) == 0:
        return ()
    if len(values) != n or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
        raise SceneError(f"{file}: {where}: expected {n} numbers, got {list(values)!r}")
    return tuple(float(v) for v in values)


def parse_scene(data: dict, file: str = "<scene>", base_dir: str = ".") -> Scene:
    """Build a validated :class:`Scene` from a parsed TOML dict (``file`` is used in messages,
    ``base_dir`` resolves relative asset paths)."""
    data, heat = take_heat_keys(data, file)     # pipeline.scene_heat: heat and concentration keys
    data, phase = take_phase_keys(data, file)   # pipeline.scene_phase: melting keys
    top = {f.name for f in dataclasses.fields(Scene) if f.name not in ("source", "heat", "phase")}
    kw = {"heat": heat, "phase": phase}
    for key, value in data.items():
        if key not in top:
            known = ", ".join(sorted(top | {"heat", "heat_source"}))
            raise SceneError(f"{file}: unknown table or key '{key}' (known: {known})")
        if key in _ARRAY_TABLES:
            if isinstance(value, dict):
                value = [value]
            if not isinstance(value, list):
                raise SceneError(f"{file}: '{key}' must be an array of tables ([[{key}]]), "
                                 f"got {_type_name(value)}")
            if key == "material":
                value = [_material_surface_tension(v, f"{key}[{i}]", file) for i, v in enumerate(value)]
            kw[key] = tuple(_build(_ARRAY_TABLES[key], v, f"{key}[{i}]", file) for i, v in enumerate(value))
        else:
            cls = typing.get_type_hints(Scene)[key]
            kw[key] = _build(cls, value, key, file)
    scene = _resolve_paths(Scene(source=file, **kw), base_dir)
    stages = list(dict.fromkeys([u.path for u in scene.usd] + [e.usd for e in scene.emitter + scene.collider
                                                                if e.usd]))
    found = [m for p in stages if os.path.isfile(p) for m in stage_materials(p)]
    if found:
        own = list(scene.material) if "material" in data else []
        names = {m.name for m in own}
        scene = dataclasses.replace(scene, material=tuple(own + [m for m in found if m.name not in names]))
    info = data.get("scene", {}) if isinstance(data.get("scene", {}), dict) else {}
    if len(scene.usd) == 1 and os.path.isfile(scene.usd[0].path) and not ("frames" in info and "fps" in info):
        st = _stage_info(scene.usd[0].path)  # a TOML scene over one USD shot: its frame range and rate
        keep = {k: v for k, v in st.items() if k not in info}
        scene = dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, **keep))
    scene = scene_heat_stage(scene, data, base_dir)   # mesh heat sources, the stages' heat tags
    return validate(scene, file)


MATERIAL_ATTRS = {"density": "density", "bulk": "bulk", "kind": "kind", "mu": "mu", "viscosity": "viscosity",
                  "surfaceTension": "surface_tension"}


def stage_materials(path: str) -> list:
    """Materials defined on the USD stage at ``path``: every prim with an authored ``marangoni:density``
    is a ``[[material]]`` named after the prim (``marangoni:materialName`` overrides), with optional
    ``marangoni:bulk``, ``marangoni:kind`` (token liquid/solid), ``marangoni:mu``,
    ``marangoni:viscosity``, ``marangoni:surfaceTension`` (SI units)."""
    from pxr import Usd

    stage = Usd.Stage.Open(os.path.abspath(path))
    out = []
    for p in stage.Traverse():
        a = p.GetAttribute("marangoni:density")
        if not a or not a.HasAuthoredValue():
            continue
        kw = {}
        for usd_name, key in MATERIAL_ATTRS.items():
            at = p.GetAttribute("marangoni:" + usd_name)
            if at and at.HasAuthoredValue():
                v = at.Get()
                kw[key] = str(v) if key == "kind" else float(v)
        nm = p.GetAttribute("marangoni:materialName")
        name = str(nm.Get()) if nm and nm.HasAuthoredValue() else p.GetName()
        out.append(MaterialConfig(name=name, **kw))
    return out


def _stage_info(path: str) -> dict:
    """frames/fps of a USD stage when authored."""
    from pxr import Usd

    stage = Usd.Stage.Open(os.path.abspath(path))
    out = {}
    if stage.HasAuthoredTimeCodeRange():
        a, b = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
        if b > a:
            out["frames"] = f"{a}-{b}"
    if stage.HasAuthoredMetadata("framesPerSecond"):
        out["fps"] = float(stage.GetFramesPerSecond())
    return out


def safe_identifier(text: str, fallback: str = "fluid") -> str:
    """A scene/output name from a file name: ``08 no-units.usda`` -> ``_08_no_units``."""
    name = re.sub(r"\W+", "_", text).strip("_") or fallback
    return name if re.match(r"^[A-Za-z_]", name) else "_" + name


def _abspath(p: str, base_dir: str) -> str:
    if not p:
        return p
    p = os.path.expanduser(p)
    return p if os.path.isabs(p) else os.path.normpath(os.path.join(base_dir, p))


def _resolve_paths(scene: Scene, base_dir: str) -> Scene:
    def shape(s):
        return dataclasses.replace(s, obj=_abspath(s.obj, base_dir), usd=_abspath(s.usd, base_dir))

    return dataclasses.replace(
        scene, emitter=tuple(shape(s) for s in scene.emitter), collider=tuple(shape(s) for s in scene.collider),
        usd=tuple(dataclasses.replace(u, path=_abspath(u.path, base_dir)) for u in scene.usd))


def validate(scene: Scene, file: str) -> Scene:
    """Check values (ranges, enums, vector lengths, referenced files); return the normalised scene."""
    s = scene.scene
    parse_frames(s.frames, f"{file}: scene.frames")
    if not s.fps > 0:
        raise SceneError(f"{file}: scene.fps must be positive, got {s.fps}")
    if s.integrator not in INTEGRATORS:
        raise SceneError(f"{file}: scene.integrator must be one of {', '.join(INTEGRATORS)}, got {s.integrator!r}")
    if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", scene.name):
        raise SceneError(f"{file}: scene.name {scene.name!r} must be a valid identifier (letters, digits, _)")
    d = scene.domain
    lo = _vec(d.lo, 3, "domain.lo", file)
    hi = _vec(d.hi, 3, "domain.hi", file)
    if d.from_prim and (lo or not d.from_prim.startswith("/")):
        raise SceneError(f"{file}: domain.from must be an absolute prim path like '/World/sim_box' and not be "
                         f"combined with domain.lo/hi, got {d.from_prim!r}")
    if bool(lo) != bool(hi):
        raise SceneError(f"{file}: domain.lo and domain.hi must be given together (or neither, to fit "
                         "the domain to the geometry)")
    if lo and any(b <= a for a, b in zip(lo, hi)):
        raise SceneError(f"{file}: domain.hi {list(hi)} must be above domain.lo {list(lo)} on every axis")
    grav = _vec(d.gravity, 3, "domain.gravity", file, allow_empty=False)
    if d.dx < 0 or (d.dx == 0 and d.resolution < 8):
        raise SceneError(f"{file}: domain.dx must be > 0 (or 0 with domain.resolution >= 8), got dx={d.dx}, "
                         f"resolution={d.resolution}")
    if d.walls not in BOUNDARIES + ("none",):
        raise SceneError(f"{file}: domain.walls must be one of {', '.join(BOUNDARIES + ('none',))}, got {d.walls!r}")
    if d.margin < 0 or d.wall_friction < 0:
        raise SceneError(f"{file}: domain.margin and domain.wall_friction must be >= 0")
    for f, th in zip(WALL_FACES, d.contact_angle or ()):
        _check_angle(th, f"domain.contact_angle ({f})", file)
    hk = {}
    if d.contact_angle_advancing is not None or d.contact_angle_receding is not None:
        ca = d.contact_angle or (90.0,) * len(WALL_FACES)
        none = (None,) * len(WALL_FACES)
        ar = [_check_hysteresis(th, a, r, f"domain.contact_angle ({f})", file) for f, th, a, r in
              zip(WALL_FACES, ca, d.contact_angle_advancing or none, d.contact_angle_receding or none)]
        hk = {"contact_angle_advancing": tuple(q[0] for q in ar), "contact_angle_receding": tuple(q[1] for q in ar)}
    dom = dataclasses.replace(d, lo=lo, hi=hi, gravity=grav, **hk)
    names = [m.name for m in scene.material]
    if not names:
        raise SceneError(f"{file}: at least one [[material]] is needed")
    if len(set(names)) != len(names):
        raise SceneError(f"{file}: material names must be unique, got {names}")
    mats = []
    for i, m in enumerate(scene.material):
        if not (m.density > 0 and m.bulk > 0):
            raise SceneError(f"{file}: material[{i}] ('{m.name}'): density and bulk must be positive")
        if m.kind not in ("liquid", "solid"):
            raise SceneError(f"{file}: material[{i}].kind must be 'liquid' or 'solid', got {m.kind!r}")
        if not (math.isfinite(m.surface_tension) and m.surface_tension >= 0):
            raise SceneError(f"{file}: material[{i}] ('{m.name}'): surface_tension must be >= 0 N/m, got "
                             f"{m.surface_tension}")
        if m.surface_tension > 0 and m.kind != "liquid":
            raise SceneError(f"{file}: material[{i}] ('{m.name}'): surface_tension is for liquids; "
                             f"this material is a {m.kind}")
        where = f"{file}: material[{i}] ('{m.name}')"
        grad = _vec(m.surface_tension_gradient, 3, "surface_tension_gradient", where)
        if not math.isfinite(m.surface_tension_rate):
            raise SceneError(f"{where}: surface_tension_rate must be finite N/(m s), got {m.surface_tension_rate}")
        if (grad or m.surface_tension_rate) and m.surface_tension <= 0:
            raise SceneError(f"{where}: surface_tension_gradient / surface_tension_rate vary the surface "
                             "tension around its value: set surface_tension > 0 N/m (the value at x = 0, t = 0)")
        if grad and lo:   # a linear law is smallest at a corner of the domain
            lo_k = m.surface_tension + sum(min(g * a, g * b) for g, a, b in zip(grad, lo, hi))
            if lo_k < 0:
                raise SceneError(f"{where}: surface_tension {m.surface_tension} N/m with gradient {list(grad)} "
                                 f"N/m² falls to {lo_k:.4g} N/m inside the domain {list(lo)}..{list(hi)}; "
                                 "reduce the gradient or raise surface_tension")
        mats.append(dataclasses.replace(m, surface_tension_gradient=grad))
    emitters = tuple(_check_shape(e, f"emitter[{i}]", file, names, emitter=True) for i, e in enumerate(scene.emitter))
    colliders = tuple(_check_shape(c, f"collider[{i}]", file, names, emitter=False)
                      for i, c in enumerate(scene.collider))
    for i, u in enumerate(scene.usd):
        if not u.path:
            raise SceneError(f"{file}: usd[{i}].path is required")
        _check_file(u.path, f"usd[{i}].path", file)
        if any(not isinstance(p, str) or not p.startswith("/") for p in u.prims):
            raise SceneError(f"{file}: usd[{i}].prims must be absolute prim paths like '/World/tank', got "
                             f"{list(u.prims)!r}")
    e = scene.emit
    ppc_root = round(e.particles_per_cell ** (1 / 3))
    if e.particles_per_cell < 1 or ppc_root ** 3 != e.particles_per_cell:
        raise SceneError(f"{file}: emit.particles_per_cell must be a cube number (1, 8, 27, 64), "
                         f"got {e.particles_per_cell}")
    if not 0 <= e.jitter <= 1:
        raise SceneError(f"{file}: emit.jitter must be in [0, 1], got {e.jitter}")
    su = scene.surface
    if not (su.voxel_scale > 0 and su.radius_scale > 0 and su.half_width >= 1 and su.smooth >= 0):
        raise SceneError(f"{file}: surface.voxel_scale and radius_scale must be > 0, half_width >= 1, smooth >= 0")
    ex = scene.export
    if ex.up_axis not in ("Y", "Z") or not ex.meters_per_unit > 0:
        raise SceneError(f"{file}: export.up_axis must be 'Y' or 'Z' and export.meters_per_unit positive, got "
                         f"{ex.up_axis!r}, {ex.meters_per_unit}")
    v = scene.voxelize
    if v.oversample < 1 or v.half_width < 1:
        raise SceneError(f"{file}: voxelize.oversample must be >= 1 and voxelize.half_width >= 1")
    for k in ("cfl", "sound_cfl", "dt_max", "dt_min", "newton_tol", "hysteresis_creep"):
        if not getattr(scene.solver, k) > 0:
            raise SceneError(f"{file}: solver.{k} must be positive")
    if not 0 < scene.solver.newton_rtol < 1:
        raise SceneError(f"{file}: solver.newton_rtol must be in (0, 1), got {scene.solver.newton_rtol}")
    out = dataclasses.replace(scene, domain=dom, emitter=emitters, collider=colliders, material=tuple(mats))
    _contact_angles_usable(out, file)
    check_phase(out, file)
    return out


def _check_file(path: str, key: str, file: str) -> None:
    if not os.path.isfile(path):
        raise SceneError(f"{file}: {key}: file not found: {path} (paths are relative to the scene file)")


def _check_shape(s: ShapeConfig, where: str, file: str, materials, emitter: bool) -> ShapeConfig:
    sources = [k for k in ("box", "obj", "usd") if getattr(s, k)]
    if len(sources) != 1:
        raise SceneError(f"{file}: {where} needs exactly one of 'box', 'obj' or 'usd' (+ 'prim'), got "
                         f"{sources or 'none'}")
    box = _vec(s.box, 6, f"{where}.box", file)
    if box and any(box[i + 3] <= box[i] for i in range(3)):
        raise SceneError(f"{file}: {where}.box must be [x0, y0, z0, x1, y1, z1] with x1 > x0 etc., got {list(box)}")
    if s.obj:
        _check_file(s.obj, f"{where}.obj", file)
    if s.usd:
        _check_file(s.usd, f"{where}.usd", file)
        if not s.prim.startswith("/"):
            raise SceneError(f"{file}: {where}.prim must be an absolute prim path like '/World/box' when "
                             f"'usd' is given, got {s.prim!r}")
    if s.up_axis not in ("Y", "Z"):
        raise SceneError(f"{file}: {where}.up_axis must be 'Y' or 'Z', got {s.up_axis!r}")
    if not s.meters_per_unit > 0:
        raise SceneError(f"{file}: {where}.meters_per_unit must be positive")
    vel = _vec(s.velocity, 3, f"{where}.velocity", file, allow_empty=False)
    tr = _vec(s.translate, 3, f"{where}.translate", file, allow_empty=False)
    if s.mode not in ("fill", "inflow"):
        raise SceneError(f"{file}: {where}.mode must be 'fill' or 'inflow', got {s.mode!r}")
    if s.boundary not in BOUNDARIES:
        raise SceneError(f"{file}: {where}.boundary must be one of {', '.join(BOUNDARIES)}, got {s.boundary!r}")
    if emitter and s.material and s.material not in materials:
        raise SceneError(f"{file}: {where}.material {s.material!r} is not a [[material]] (have {list(materials)})")
    if not (math.isfinite(s.thickness) and s.thickness >= 0):
        raise SceneError(f"{file}: {where}.thickness must be >= 0 m (0 = the default, 2 grid cells, for a "
                         f"single-sided mesh), got {s.thickness}")
    if emitter and s.thickness:
        raise SceneError(f"{file}: {where}.thickness is for colliders (an emitter fills what it encloses)")
    if not (math.isfinite(s.node_band) and 0 <= s.node_band <= 4):
        raise SceneError(f"{file}: {where}.node_band must be between 0 and 4 grid cells, got {s.node_band}")
    if emitter and s.node_band:
        raise SceneError(f"{file}: {where}.node_band is for colliders (the nodes that get its condition)")
    for k, ok, rule in (("temperature", lambda v: v > 0, "> 0 K"), ("concentration", lambda v: v >= 0, ">= 0"),
                        ("surface_tension", lambda v: v >= 0, ">= 0 N/m")):
        v = getattr(s, k)
        if v is None:
            continue
        if not emitter:
            raise SceneError(f"{file}: {where}.{k} is for emitters (it sets a particle field of the liquid "
                             "they emit); remove it from the collider")
        if not (math.isfinite(v) and ok(v)):
            raise SceneError(f"{file}: {where}.{k} must be a finite number {rule}, got {v}; fix the value, or "
                             "leave the key out (the particles then carry no such field, unless another "
                             "emitter sets it: see docs/scene-format.md, Particle fields)")
    _check_angle(s.contact_angle, f"{where}.contact_angle", file)
    if emitter and (s.contact_angle_advancing is not None or s.contact_angle_receding is not None):
        raise SceneError(f"{file}: {where}.contact_angle_advancing / _receding are for colliders; remove them")
    if not emitter and (s.contact_angle_advancing is not None or s.contact_angle_receding is not None):
        a, r = _check_hysteresis(s.contact_angle, s.contact_angle_advancing, s.contact_angle_receding,
                                 f"{where}.contact_angle", file)
        s = dataclasses.replace(s, contact_angle_advancing=a, contact_angle_receding=r)
    name = s.name or (os.path.splitext(os.path.basename(s.obj))[0] if s.obj else
                      s.prim.rsplit("/", 1)[-1] if s.usd else where.replace("[", "").replace("]", ""))
    return dataclasses.replace(s, box=box, velocity=vel, translate=tr, name=name)


def load_scene(path: str, strict: bool = False) -> Scene:
    """Load a scene TOML file, a USD stage (``.usd``/``.usda``/``.usdc``) or ``"default"``.

    ``strict`` (``bake --strict``): every collider, emitter and USD asset refuses meshes that are not
    closed, as before open meshes were repaired (it is part of the import key through the entries).
    """
    if str(path).lower().endswith(USD_SUFFIXES + (".toml",)):
        from .usd_import import collect_usd_diagnostics

        collect_usd_diagnostics()  # usd-core's material-asset noise becomes one log line (pipeline.usd_import)
    scene = _load_scene(path)
    return with_strict(scene) if strict else scene


def with_strict(scene: Scene) -> Scene:
    """``scene`` with ``strict = true`` on every asset entry."""
    def on(entries):
        return tuple(dataclasses.replace(e, strict=True) for e in entries)

    return dataclasses.replace(scene, emitter=on(scene.emitter), collider=on(scene.collider), usd=on(scene.usd))


def _load_scene(path: str) -> Scene:
    if path == "default":
        return default_scene()
    if path == "drop":
        return drop_scene()
    if not os.path.exists(path):
        raise SceneError(f"{path}: scene file not found (give a .toml scene, a USD stage, or 'default')")
    base = os.path.dirname(os.path.abspath(path))
    if path.lower().endswith(USD_SUFFIXES):
        return scene_from_usd(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML: {exc}") from None
    return parse_scene(data, file=path, base_dir=base)


def scene_from_usd(path: str) -> Scene:
    """Scene whose only asset is the USD stage ``path``; frames/fps from the stage when authored."""
    from pxr import Usd

    stage = Usd.Stage.Open(os.path.abspath(path))
    if stage is None:  # pragma: no cover - Open raises on unreadable files
        raise SceneError(f"{path}: cannot open USD stage")
    info = SceneInfo(name=safe_identifier(os.path.splitext(os.path.basename(path))[0]))
    info = dataclasses.replace(info, **_stage_info(path))
    mats = tuple(stage_materials(path)) or (MaterialConfig(),)
    scene = Scene(scene=info, usd=(UsdAssetConfig(path=os.path.abspath(path)),), source=path,
                  domain=DomainConfig(margin=0.0), material=mats)
    return validate(scene_heat_stage(scene, {}, os.path.dirname(os.path.abspath(path))), path)


def default_scene() -> Scene:
    """Built-in 3D dam break: a 0.33 x 0.32 x 0.53 m water column against the -x wall of a
    1 x 0.5 x 1 m box, dx = 1/24 m (25 x 13 x 25 nodes, about 7k particles at 8 per cell), frames
    1001-1020 at 24 fps, explicit integrator. Bakes in well under a minute on 2 cores."""
    return validate(Scene(
        scene=SceneInfo(name="dam_break", frames="1001-1020", fps=24.0, integrator="explicit"),
        domain=DomainConfig(lo=(0.0, 0.0, 0.0), hi=(1.0, 0.5, 1.0), dx=1.0 / 24, walls="separate"),
        emitter=(ShapeConfig(name="water_block", box=(0.09, 0.09, 0.09, 0.42, 0.41, 0.62), material="water"),),
        source="<default>"), "<default>")


def drop_scene() -> Scene:
    """Built-in surface-tension example: a 2 cm cube of a liquid metal (ρ = 6100 kg/m³, k = 0.7 N/m,
    gallium-like, viscosity 0.01 Pa s) in zero gravity pulls itself into a ball; dx = 2.5 mm
    (20³ nodes, 4096 particles), frames 1001-1024 at 24 fps, implicit integrator (backward Euler
    with the surface energy in the solve, up to a frame per step: 9 × the explicit capillary limit),
    Newton to 0.01 cells per step. About 15 s on 2 cores."""
    return validate(Scene(
        scene=SceneInfo(name="drop", frames="1001-1024", fps=24.0, integrator="implicit"),
        solver=SolverConfig(dt_max=1.0 / 24, newton_tol=1e-2, newton_rtol=0.1),
        domain=DomainConfig(lo=(0.0, 0.0, 0.0), hi=(0.05, 0.05, 0.05), dx=0.0025, walls="none",
                            gravity=(0.0, 0.0, 0.0)),
        material=(MaterialConfig(name="liquid_metal", density=6100.0, bulk=2.0e5, viscosity=0.01,
                                 surface_tension=0.7),),
        emitter=(ShapeConfig(name="cube", box=(0.015, 0.015, 0.015, 0.035, 0.035, 0.035),
                             material="liquid_metal"),),
        emit=EmitConfig(jitter=0.0),
        source="<drop>"), "<drop>")
