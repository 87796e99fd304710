"""The simulate stage: frame-by-frame advance with per-frame checkpoints of the complete solver state.

Frame ``f`` shows the state at time ``t(f) = (f - first) / fps`` [s]; the first frame is the emitted
state. ``state.<f>.npz`` (checkpoint) holds every particle array (``solver.state.Particles.arrays``: the
core arrays and the particle fields, e.g. ``temperature``, under their own names) plus ``frame``,
``time`` and ``next_id``: loading it and advancing gives the same bits as an
uninterrupted run (the solver is deterministic for a given input state). Each checkpoint is written
atomically and listed in the stage manifest with its sha256 only afterwards; it is verified against
that checksum before it is loaded, and a mismatch stops the bake (:class:`pipeline.errors.CacheError`).

Per frame the solver gets a fresh static ``Model``: colliders at their pose of the frame start moving
with the frame's translation velocity, box walls, gravity, materials.
"""
from __future__ import annotations

import json
import logging
import time

import numpy as np

from solver.errors import InputError, StepFailure
from solver.phase.phase_stage import PhaseStage
from solver.state import Collider, GridSpec, Material, Model, Particles, StepStats
from solver.surface import contact_state
from solver.surface.surface_law import from_materials

from . import emit as emitlib
from . import scene_heat
from . import scene_phase
from . import vdb as vdbio
from .cache import load_npz_verified, npz_bytes, sha256_bytes
from .errors import CacheError, InternalError, SceneError, SimulationError, is_bug
from .geometry import SceneDesc
from .scene import Scene, SolverConfig
from .voxelize import ANGLE_GRID, collider_velocity, crop_box, dense_sdf

log = logging.getLogger(__name__)


def checkpoint_name(frame: int) -> str:
    return f"state.{frame:04d}.npz"


def get_advance(name: str):
    """``advance(model, particles, t0, t1, nthreads)`` of the scene's integrator: the solver's one
    driver (:func:`solver.integrators.driver.advance`) with that integrator name; the model's materials (and the
    particles' ``surface_tension`` field) decide which step stages run."""
    import functools

    from solver.integrators import driver

    if name not in driver.INTEGRATORS:
        raise SceneError(f"scene.integrator = {name!r} is not one of {', '.join(driver.INTEGRATORS)}")
    return functools.partial(driver.advance, integrator=name)


def grid_spec(desc: SceneDesc) -> GridSpec:
    return GridSpec.box(desc.lo, desc.hi, desc.dx)


def materials(scene: Scene) -> tuple:
    """The solver's materials (each owns its surface tension law, :class:`solver.state.Material`), with
    their heat keys and k(T, c) laws (:func:`pipeline.scene_heat.solver_materials`) and the second
    phase of each melting material appended (:func:`pipeline.scene_phase.solver_materials`)."""
    return scene_phase.solver_materials(scene.phase, scene_heat.solver_materials(scene.heat, tuple(Material(name=m.name, density=m.density, bulk=m.bulk, kind=m.kind, mu=m.mu,
                          viscosity=m.viscosity, surface_tension=m.surface_tension,
                          surface_tension_gradient=tuple(m.surface_tension_gradient),
                          surface_tension_rate=m.surface_tension_rate) for m in scene.material)))


def material_index(scene: Scene, name: str) -> int:
    return [m.name for m in scene.material].index(name)


class ColliderSet:
    """Solver colliders per frame from the voxelize stage's ``colliders.json`` and ``.vdb`` files.

    Each collider's dense SDF covers only its band's bounding box plus a margin (the solver treats
    points outside an SDF grid as far outside). Static colliders with the same boundary condition,
    friction, contact angle and heat keys are merged into one (union = pointwise min on their common
    box), computed once; a collider whose contact angle varies over it keeps its own.
    """

    PAD = 6  # voxels beyond the band kept in the dense SDF

    def __init__(self, vox_dir: str, desc: SceneDesc, fps: float, first: int, heat_key=None):
        """``heat_key``: None, or a function of a collider's name giving its heat keys (hashable; e.g.
        (T, h)), so that colliders with different heat keys are never merged into one."""
        with open(f"{vox_dir}/colliders.json") as f:
            self.entries = json.load(f)["colliders"]
        self.dir = vox_dir
        self.dx = desc.dx        # node_band is given in grid cells
        self.meshes = {m.name: m for m in desc.colliders}
        self.fps = fps
        self.first = first
        self.heat_key = heat_key
        self._static = None
        self._pose = {}

    def _grids(self, fname: str) -> dict:
        """The grids of one voxelize ``.vdb`` by name (``surface``, and ``contact_angle`` when the
        collider's angle varies over it)."""
        return vdbio.read(f"{self.dir}/{fname}")[0]

    def _cropped(self, e, files: list, angles: bool = False):
        """(dense SDF, origin, θ) of the union of the ``surface`` grids of ``files`` (grid dicts of
        :meth:`_grids`) over their cropped box; θ: None, or with ``angles`` (one file, a collider whose
        angle varies over it) its dense ``contact_angle`` grid on the same samples."""
        grids = [f["surface"] for f in files]
        ijk0, shape = crop_box(grids, tuple(e["shape"]), self.PAD)
        sdf = dense_sdf(grids[0], shape, ijk0)
        for g in grids[1:]:
            sdf = np.minimum(sdf, dense_sdf(g, shape, ijk0))
        origin = np.asarray(e["origin"]) + np.asarray(ijk0) * e["voxel"]
        ga = files[0].get(ANGLE_GRID) if angles else None
        th = None if ga is None else vdbio.to_dense(ga, ijk0, shape).astype(np.float64)
        return sdf, origin, th

    def _static_colliders(self) -> list:
        if self._static is None:
            groups = {}
            for e in self.entries:
                if not self.meshes[e["name"]].animated:
                    # a collider whose contact angle varies over it keeps its own SDF and angle grid
                    own = e["name"] if e.get("angle_pattern") else None
                    heat = self.heat_key(e["name"]) if self.heat_key else None
                    groups.setdefault((e["boundary"], e["friction"], e["voxel"], e.get("contact_angle", 90.0), own,
                                       heat, e.get("node_band", 0.0), e.get("contact_angle_advancing"),
                                       e.get("contact_angle_receding")), []).append(e)
            self._static = []
            for (boundary, friction, voxel, angle, own, _heat, band, adv, rec), es in groups.items():
                sdf, origin, th = self._cropped(es[0], [self._grids(e["files"][0]) for e in es], angles=own is not None)
                self._static.append(Collider(sdf=sdf, origin=tuple(origin.tolist()), spacing=voxel,
                                             boundary=boundary, friction=friction, contact_angle=angle,
                                             contact_angle_grid=th, name=" + ".join(e["name"] for e in es),
                                             node_band=band * self.dx,
                                             contact_angle_advancing=adv, contact_angle_receding=rec))
        return self._static

    def at(self, frame: int) -> tuple:
        """Colliders for the interval [frame, frame + 1]."""
        out = list(self._static_colliders())
        for e in self.entries:
            mesh = self.meshes[e["name"]]
            if not mesh.animated:
                continue
            k = mesh.pose_index(frame)
            fname = e["files"][min(k, len(e["files"]) - 1)]
            if fname not in self._pose:
                if len(self._pose) > 8:  # many poses: keep memory bounded
                    self._pose.clear()
                self._pose[fname] = self._cropped(e, [self._grids(fname)], angles=bool(e.get("angle_pattern")))
            sdf, origin, th = self._pose[fname]
            offset = np.asarray(e["offsets"][k] if e["offsets"] else (0.0, 0.0, 0.0))
            out.append(Collider(sdf=sdf, origin=tuple((origin + offset).tolist()), spacing=e["voxel"],
                                boundary=e["boundary"], friction=e["friction"],
                                contact_angle=e.get("contact_angle", 90.0), contact_angle_grid=th,
                                contact_angle_advancing=e.get("contact_angle_advancing"),
                                contact_angle_receding=e.get("contact_angle_receding"),
                                velocity=collider_velocity(mesh, frame, self.fps),
                                time0=(frame - self.first) / self.fps, name=e["name"],
                                node_band=e.get("node_band", 0.0) * self.dx))
        return tuple(out)


def build_model(scene: Scene, desc: SceneDesc, colliders: tuple) -> Model:
    d, s = scene.domain, scene.solver
    try:
        mats = materials(scene)
        return Model(grid=grid_spec(desc), materials=mats, gravity=tuple(d.gravity),
                     walls=None if d.walls == "none" else d.walls, wall_friction=d.wall_friction,
                     colliders=colliders, cfl=s.cfl, sound_cfl=s.sound_cfl, dt_max=s.dt_max, dt_min=s.dt_min,
                     newton_tol=s.newton_tol, newton_rtol=s.newton_rtol, hysteresis_creep=s.hysteresis_creep,
                     contact_angle=d.contact_angle if d.contact_angle else 90.0,
                     contact_angle_advancing=d.contact_angle_advancing, contact_angle_receding=d.contact_angle_receding,
                     heat=scene_heat.heat_settings(scene.heat, mats, colliders, scene.source),
                     phase=scene_phase.phase_settings(scene.phase, scene.material))
    except InputError as exc:
        raise SceneError(f"{scene.source}: {exc}") from None


CHECKPOINT_META = ("frame", "time", "next_id")
"""Checkpoint entries beyond the particle arrays (no particle field may take these names)."""


def state_arrays(p: Particles, frame: int, t: float, next_id: int) -> dict:
    """Checkpoint contents: name -> array for every particle array and field, plus ``frame``, ``time``
    [s] and ``next_id`` (a scene without particle fields gives exactly the entries it always had)."""
    a = dict(p.arrays())
    a["frame"] = np.array(frame, np.int64)
    a["time"] = np.array(t, np.float64)
    a["next_id"] = np.array(next_id, np.int64)
    return a


def particles_from(a: dict, where: str = "checkpoint") -> tuple:
    """(Particles, frame, time, next_id) from checkpoint arrays; every entry that is not a core array
    or ``frame``/``time``/``next_id`` is a particle field (:class:`CacheError` naming ``where`` when it
    is not a registered field or has the wrong length)."""
    try:
        p = Particles.from_arrays(a, extra=CHECKPOINT_META)
        n = p.n
        for k, v in p.fields.items():
            if v.shape != (n,):
                raise InputError(f"particle field '{k}' has shape {v.shape}, expected ({n},)")
    except InputError as exc:
        raise CacheError(f"{where}: {exc}. It was written by another build of Marangoni (one that registers "
                         "other particle fields) or is damaged; re-simulate with '--force simulate'") from None
    return p, int(a["frame"]), float(a["time"]), int(a["next_id"])


def load_checkpoint(sd, frame: int) -> tuple:
    """Verified load of checkpoint ``frame`` from stage dir ``sd``: (Particles, frame, time, next_id)."""
    e = sd.frame_entry(frame)
    name = checkpoint_name(frame)
    if not e or name not in e["files"]:
        raise CacheError(f"{sd.path}: no checkpoint for frame {frame}")
    return load_checkpoint_file(sd.file(name), e["files"][name], frame)


def load_checkpoint_file(path: str, sha256: str, frame: int) -> tuple:
    """Load the checkpoint at ``path`` only if its content hashes to ``sha256``."""
    hint = (f"Re-simulate from the frame before it with '--frames {frame}-END --resim', or start over "
            "with '--force simulate'")
    return particles_from(load_npz_verified(path, sha256, f"checkpoint of frame {frame}", hint),
                          f"{path} (checkpoint of frame {frame})")


class Inflow:
    """Inflow emitters (templates from the emit stage) added at the end of every frame in range.

    Their particles get the emitter's particle fields (:func:`pipeline.emit.emitter_fields`, from the
    emitter of the same name in ``desc``; an ``emit.json`` entry's own ``fields`` win when present)."""

    def __init__(self, emit_dir: str, scene: Scene, desc: SceneDesc | None = None):
        with open(f"{emit_dir}/emit.json") as f:
            self.entries = json.load(f)["inflow"]
        self.templates = {}
        if self.entries:
            with np.load(f"{emit_dir}/inflow.npz") as z:
                self.templates = {k: z[k] for k in z.files}
        self.scene = scene
        self.fields = {}
        if desc is not None:
            emitters = desc.emitters
            by_name = {m.name: m for m in emitters}
            for e in self.entries:
                m = by_name.get(e.get("name"))
                self.fields[e["key"]] = (e["fields"] if "fields" in e else
                                         emitlib.emitter_fields(scene, emitters, m) if m is not None else {})

    def add(self, p: Particles, frame: int, next_id: int) -> tuple:
        for e in self.entries:
            if not e["start"] <= frame <= (e["end"] or self.scene.frames.end):
                continue
            new = emitlib.inflow(p, self.templates[e["key"]], e["spacing"], e["density"], e["material"],
                                 e["velocity"], next_id, fields=self.fields.get(e["key"]))
            if new.n:
                p = p.concatenate(new)
                next_id += new.n
        return p, next_id


def run(sd, scene: Scene, desc: SceneDesc, emit_dir: str, vox_dir: str, last: int, resim_from: int | None,
        threads: int | None, progress=None, frame_level: int = logging.INFO) -> list:
    """Make checkpoints ``first..last`` exist in ``sd``; returns the frames computed.

    ``resim_from``: recompute frames >= this one (up to ``last``) from the checkpoint before it.
    Otherwise resume after the last complete frame (its checkpoint is verified before loading).
    """
    frames = scene.frames
    first, fps = frames.start, scene.scene.fps
    if resim_from is not None:
        sd.drop_frames(range(max(resim_from, first), last + 1))
    done = first - 1
    while done + 1 <= last and sd.frame_done(done + 1):
        done += 1
    if done < last and sd.frame_entry(done + 1):
        log.warning("simulate: the checkpoint of frame %d is missing or truncated (size differs from the "
                    "manifest); it is not loaded and is recomputed from frame %d", done + 1, done)
    if done == last:
        return []
    advance = get_advance(scene.scene.integrator)
    colliders = ColliderSet(vox_dir, desc, fps, first, heat_key=scene_heat.collider_heat_key(scene.heat))
    inflow = Inflow(emit_dir, scene, desc)
    if done < first:
        with np.load(f"{emit_dir}/particles.npz") as z:
            a = {k: z[k] for k in z.files}
        p, _, _, next_id = particles_from(a, f"{emit_dir}/particles.npz")
        p, next_id = inflow.add(p, first, next_id)
        phase = scene_phase.phase_settings(scene.phase, scene.material)
        if phase is not None and "temperature" in p.fields:
            # melt and phase fields from the first frame on (the phase stage's initial values)
            try:
                PhaseStage().begin(Model(grid=grid_spec(desc), materials=materials(scene), phase=phase), p, 0.0, 0.0)
            except InputError as exc:
                raise SceneError(f"{scene.source}: {exc}") from None
        # (a bare model: build_model runs once per simulated frame)
        _contact_state(Model(grid=grid_spec(desc), materials=materials(scene),
                             walls=None if scene.domain.walls == "none" else scene.domain.walls,
                             colliders=colliders.at(first)), p, 0.0)
        _save(sd, p, first, 0.0, next_id)
        done = first
        computed = [first]
        log.log(frame_level, "simulate frame %d: %d particles emitted", first, p.n)
        if progress:
            progress.update(1)
    else:
        computed = []
        if resim_from is not None or done > first:
            log.info("simulate: resuming from the checkpoint of frame %d", done)
    if done == last:
        return computed
    p, f0, t, next_id = load_checkpoint(sd, done)
    for f in range(done + 1, last + 1):
        try:
            p, next_id = _frame(f, p, next_id, scene, desc, colliders, inflow, advance, sd, threads, first, fps,
                                frame_level, warn=f == done + 1)
        except Exception as exc:
            if is_bug(exc):
                raise InternalError("simulate", f) from exc
            raise
        computed.append(f)
        if progress:
            progress.update(1)
    return computed


def _frame(f, p, next_id, scene, desc, colliders, inflow, advance, sd, threads, first, fps, frame_level,
           warn: bool = False):
    """Simulate frame ``f`` from the state of frame f − 1 and checkpoint it; returns (p, next_id). With
    ``warn`` (the run's first frame) log :func:`thin_wedge_warning` first, if any."""
    t0, t1 = (f - 1 - first) / fps, (f - first) / fps
    model = build_model(scene, desc, colliders.at(f - 1))
    thin = thin_wedge_warning(model) if warn else None
    if thin:
        log.warning("simulate: %s", thin)
    wall = time.perf_counter()
    p.fields.pop("wetted", None)     # an output of the frame's end, never an input of the solver
    try:
        # nothing to step before an emitter's first particles (both integrators reject an empty set)
        st = advance(model, p, t0, t1, threads) if p.n else StepStats()
    except StepFailure as exc:
        raise SimulationError(f"simulate frame {f} ({t0:.4g}-{t1:.4g} s): {exc}. Frames up to {f - 1} are "
                              "kept and exported. To get past it, change the scene and bake again: "
                              f"{step_failure_fixes(model)}") from None
    except InputError as exc:
        raise SimulationError(f"simulate frame {f}: the solver rejected its input: {exc}") from None
    if st.retries:
        ev = next(e for e in st.events if e["event"] == "retry")
        log.warning("simulate frame %d: %d step(s) failed and were retried with half the step (first at "
                    "t = %.6g s, dt = %.3g s: %s)", f, st.retries, ev["t"], ev["dt"], ev["reason"])
    p, next_id = inflow.add(p, f, next_id)
    _contact_state(model, p, t1)
    _save(sd, p, f, t1, next_id)
    log.log(frame_level, "simulate frame %d: %d steps (dt %.3g-%.3g s), %d particles, max speed %.3g m/s, %.2f s",
            f, st.steps, st.dt_min_used, st.dt_max_used, p.n, st.max_speed, time.perf_counter() - wall)
    return p, next_id


THIN_WEDGE_DEG = 50.0
"""Below this contact angle [degrees] the liquid's wedge at the contact line is thinner than the grid
resolves, and a bake logs :func:`thin_wedge_warning` once. Measured (docs/validation/contact.md,
sessions 17–22; sessile drops, zero gravity, η = 1 Pa s, contact line / fit): 3D, radius 10 cells,
60° settles at 59.64° / 59.76°, 50° reads 51.37° / 48.83° with 29 particles coming loose at up to
0.1 m/s, 45° 46.52° / 40.41°, and 30° (radius 30 cells) throws its rim particles at 0.1–0.5 m/s;
2D 45° settles within 0.5° at radius 10 cells, 40° only at 20 cells, 35° and 30° sit 2–6° high and do
not settle at 20–60 cells (30°: 31.7–36.0° over 6 s with session 23's averaged wetting share)."""


def thin_wedge_warning(model: Model) -> str | None:
    """The bake's one warning (None if none) when a support of ``model`` wets the liquid at less than
    :data:`THIN_WEDGE_DEG`: a box wall face (``[domain] contact_angle``) or a collider (its angle, or the
    least of its per-face pattern), naming the lowest one. Young's angle only: a receding angle below it
    (hysteresis, the drop's rear on ``ramps_pinned.toml``'s 60° ramp recedes at 45°) is where a held
    line may go, not where the drop settles, and is not measured here."""
    from .scene import WALL_FACES

    low = []
    if model.walls is not None:
        for face, th in enumerate(model.contact_angle):
            low.append((th, f"domain.contact_angle on the {WALL_FACES[face]} wall"))
    for c in model.colliders:
        if not c.wets:
            continue
        th = c.contact_angle
        if c.contact_angle_grid is not None:
            th = min(th, float(np.min(c.contact_angle_grid)))
        low.append((th, f"collider '{c.name}'"))
    low = [q for q in low if q[0] < THIN_WEDGE_DEG]
    if not low:
        return None
    th, where = min(low, key=lambda q: q[0])       # the first of the lowest, in face order
    return (f"the contact angle {th:g} degrees of {where} is below {THIN_WEDGE_DEG:g}: the liquid's wedge at "
            "such a contact line is thinner than the grid resolves. Expect the drop's angle to be off by several "
            "degrees and particles at its rim to come loose (measured in 3D: an 83 mm3 water drop at dx 0.5 mm "
            "on a 30 degree floor settles 7-9 degrees high with a few loose particles at up to 0.13 m/s; "
            "the viscous test drops read 40.4 at 45 degrees and throw rim particles at up to 0.5 m/s at 30; "
            "in 2D 30 degrees sits 2-6 degrees high; docs/validation/contact.md). Check the result, or use an angle of "
            f"{THIN_WEDGE_DEG:g} degrees or more")


def step_failure_fixes(model: Model) -> str:
    """What to change in the scene when a frame's steps fail (the end of the
    :class:`pipeline.errors.SimulationError` message): a smaller ``[solver] dt_max``, a larger or finer
    ``[domain]``, the units; and where the model has contact angle hysteresis with ``[solver]
    hysteresis_creep`` below its default (1e-3 m/s), a larger one first: a sharper kink of the hysteresis
    term can stall Newton (at 1e-4 m/s a 2D drop of radius 10 cells failed after 9 halvings of dt,
    docs/validation/contact.md, session 16)."""
    fixes = "a smaller [solver] dt_max, a larger or finer [domain], or check its units and velocities"
    default = SolverConfig.hysteresis_creep
    if model.hysteresis and model.hysteresis_creep < default:
        return (f"a larger [solver] hysteresis_creep (now {model.hysteresis_creep:.3g} m/s, default {default:g}: "
                f"a sharper contact angle hysteresis kink can stall Newton), {fixes}")
    return fixes


def _contact_state(model: Model, p: Particles, t: float) -> None:
    """Set the particle field ``wetted`` (:func:`solver.surface.contact_state.wetted`: liquid touching a
    wall or collider) on ``p`` at time t [s] when the scene has surface tension (a material's
    coefficient or law, or the ``surface_tension`` field); other scenes get no field."""
    own = p.fields.get("surface_tension")
    if from_materials(model.materials) is None and not (own is not None and own.size and float(own.max()) > 0.0):
        return
    p.set_field("wetted", contact_state.wetted(model, p, t))


def _save(sd, p: Particles, frame: int, t: float, next_id: int) -> None:
    from .cache import atomic_write_bytes

    data = npz_bytes(state_arrays(p, frame, t, next_id))
    name = checkpoint_name(frame)
    atomic_write_bytes(sd.file(name), data)
    sd.set_frame(frame, {name: sha256_bytes(data)})
