"""Stage graph, stage keys and the bake driver.

``import -> voxelize -> emit -> simulate -> surface -> export``, one :class:`Stage` record each in
:data:`PIPELINE` (the only place that lists them). Each stage's key hashes its settings (the config it
reads), its input files' content, the keys of the stages it reads and its code version
(:func:`stage_keys`); outputs live in ``CACHE/<stage>/<key[:12]>/`` (:class:`pipeline.cache.StageDir`).
A stage whose key is unchanged and whose outputs are listed in its manifest is skipped without
touching any file. Per-frame stages (simulate, surface, export) track frames individually; surface and
export frames also record the checksum of the upstream data they were made from.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import assets, cache, emit, geometry, obj_import, scene as scenemod, simulate, surface, usd_export
from . import scene_heat, scene_phase, usd_import, vdb as vdbio, voxelize
from .cache import StageDir, sha256_file
from .errors import InternalError, SceneError, SimulationError, is_bug
from .scene import FrameRange, Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BakeOptions:
    """What ``marangoni bake`` was asked to do.

    cache : cache root folder; frames : output frames (None = the scene's range); resim : recompute
    ``frames`` from the checkpoint before them; threads : solver threads (None = Numba default);
    force : stage names to recompute (with everything downstream); progress : show tqdm bars;
    jobs : worker processes for the per-frame surface and export stages (1 = in this process).
    """

    cache: str = "cache"
    frames: FrameRange | None = None
    resim: bool = False
    threads: int | None = None
    force: tuple = ()
    progress: bool = False
    jobs: int = 1


# ------------------------------------------------------------------------------------------------ keys


def _versions() -> dict:
    import numba
    import solver
    from pxr import Usd

    return {"numpy": np.__version__, "numba": numba.__version__, "openvdb": vdbio.library_version(),
            "usd": ".".join(map(str, Usd.GetVersion())), "solver": solver.__version__}


def _solver_modules(integrator: str = "", surface_tension: bool = False, heat: bool = False):
    """The solver modules a simulation runs: :mod:`solver.integrators.driver` (the one advance, for either
    integrator, with the step stages the materials need) and everything it imports from the
    ``solver`` package, transitively (so work on unrelated modules such as tools' references does not
    invalidate bakes), without :mod:`solver.heat` unless ``heat`` (the scene sets heat or
    concentration keys: other scenes never run it, so its edits leave their keys alone). The first
    two arguments are kept for callers; every scene runs the same driver."""
    import importlib
    import inspect

    import solver

    try:
        top = importlib.import_module("solver.integrators.driver")
    except ImportError:
        return [solver]
    seen = {solver.__name__: solver, top.__name__: top}
    todo = [top]
    while todo:
        mod = todo.pop()
        for v in vars(mod).values():
            m = v if inspect.ismodule(v) else sys.modules.get(getattr(v, "__module__", None) or "")
            if (m is not None and m.__name__.split(".")[0] == "solver" and m.__name__ not in seen
                    and (heat or not m.__name__.startswith("solver.heat"))):
                seen[m.__name__] = m
                todo.append(m)
    return [seen[k] for k in sorted(seen)]


def input_files(scene: Scene) -> list:
    """Every file the import stage reads (USD stages with all their layer dependencies, OBJ files)."""
    files = set()
    usd = [u.path for u in scene.usd] + [e.usd for e in scene.emitter + scene.collider if e.usd]
    for path in usd:
        files.add(os.path.abspath(path))
        try:
            from pxr import UsdUtils

            layers, assets_, _ = UsdUtils.ComputeAllDependencies(path)
            files.update(os.path.abspath(lyr.realPath) for lyr in layers if lyr.realPath)
            files.update(os.path.abspath(a) for a in assets_ if os.path.isfile(a))
        except Exception:  # unreadable stages are reported by the import stage itself
            pass
    files.update(os.path.abspath(e.obj) for e in scene.emitter + scene.collider if e.obj)
    return sorted(files)


def has_time_samples(paths) -> bool:
    """True when any USD layer among ``paths`` holds time samples (animated transforms or points)."""
    from pxr import Sdf

    for p in paths:
        if p.lower().endswith((".usd", ".usda", ".usdc")):
            layer = Sdf.Layer.FindOrOpen(p)
            if layer is not None and layer.ListAllTimeSamples():
                return True
    return False


def stage_keys(scene: Scene) -> dict:
    """stage -> (key, key document), computed without running anything.

    A key hashes the stage's :attr:`Stage.settings`, the content of the input files (import only),
    the keys of its :attr:`Stage.upstream` stages and the source of :mod:`pipeline.cache`,
    :mod:`pipeline.scene` and its :attr:`Stage.code` modules with the library versions.
    """
    versions = _versions()
    inputs = {p: sha256_file(p) for p in input_files(scene) if os.path.isfile(p)}
    keys = {}
    for st in PIPELINE:
        code = cache.code_version([cache, scenemod] + list(st.code(scene)), versions)
        ups = {u: keys[u][0] for u in st.upstream}
        keys[st.name] = cache.stage_key(st.name, st.settings(scene), inputs if st.reads_files else {}, ups, code)
    return keys


# --------------------------------------------------------------------------------------------- stages


class StageInputs:
    """What a whole stage's ``run(sd, ctx)`` reads: ``ctx.scene``, ``ctx.dirs`` (stage name ->
    :class:`StageDir` of this bake, upstream stages complete) and ``ctx.desc`` (the import stage's
    :class:`pipeline.geometry.SceneDesc`, loaded on first use)."""

    def __init__(self, scene: Scene, dirs: dict):
        self.scene, self.dirs, self._desc = scene, dirs, None

    @property
    def desc(self) -> geometry.SceneDesc:
        if self._desc is None:
            self._desc = geometry.SceneDesc.load(self.dirs["import"].path)
        return self._desc


def _file_hashes(sd: StageDir, names) -> dict:
    return {n: sha256_file(sd.file(n)) for n in names}


def run_import(sd: StageDir, ctx: StageInputs):
    scene = ctx.scene
    desc = assets.import_scene(scene)
    sd.set_complete(_file_hashes(sd, desc.save(sd.path)))
    log.info("import: %d collider(s), %d emitter(s); domain %s..%s m, dx %.4g m", len(desc.colliders),
             len(desc.emitters), _fmt(desc.lo), _fmt(desc.hi), desc.dx)


def _fmt(v):
    return "(" + ", ".join(f"{c:.3g}" for c in v) + ")"


def run_voxelize(sd: StageDir, ctx: StageInputs):
    scene, desc, key = ctx.scene, ctx.desc, sd.key
    cfg = scene.voxelize
    origin, voxel, shape = voxelize.index_space(desc.lo, desc.hi, desc.dx, cfg.oversample)
    entries, files, used = [], [], set()
    for i, m in enumerate(desc.colliders):
        base = voxelize.safe_name(m.name)
        if base in used:  # e.g. "/World/a_b" and "/World/a/b"
            base = f"{base}_{i}"
        used.add(base)
        if m.animated and not m.rigid_motion_is_translation():
            poses = [int(f) for f in m.frames]
            names = [f"{base}.{f:04d}.vdb" for f in poses]
            offsets = []
        else:
            poses = [int(m.frames[0])]
            names = [f"{base}.vdb"]
            t0 = m.matrices[0, 3, :3]
            offsets = [(mat[3, :3] - t0).tolist() for mat in m.matrices] if m.animated else []
        for f, name in zip(poses, names):
            g = voxelize.mesh_level_set(m, f, origin, voxel, cfg.half_width)
            if f == poses[0]:
                voxelize.check_resolved(g, m, shape)
            ga = voxelize.contact_angle_grid(m, f, g, m.attrs["contact_angle"])
            vdbio.write(sd.file(name), [g] + ([ga] if ga is not None else []),
                        {"frame": f, "dx": voxel, "cache_key": key[:12], "source": m.source, "prim": m.name})
        files += names
        entries.append({"name": m.name, "files": names, "offsets": offsets, "origin": origin.tolist(),
                        "voxel": voxel, "shape": list(shape), "boundary": m.attrs["boundary"],
                        "friction": m.attrs["friction"], "contact_angle": m.attrs["contact_angle"],
                        "angle_pattern": m.angles is not None,
                        **({"node_band": m.attrs["node_band"]} if m.attrs.get("node_band") else {}),
                        **{k: m.attrs[k] for k in ("contact_angle_advancing", "contact_angle_receding")
                           if m.attrs.get(k) is not None}})
    cache.atomic_write_bytes(sd.file("colliders.json"),
                             (json.dumps({"colliders": entries}, indent=1, sort_keys=True) + "\n").encode())
    sd.set_complete(_file_hashes(sd, files + ["colliders.json"]))
    log.info("voxelize: %d collider level set(s), %d file(s), voxel %.4g m", len(entries), len(files), voxel)


def run_emit(sd: StageDir, ctx: StageInputs):
    scene, desc, vox_dir = ctx.scene, ctx.desc, ctx.dirs["voxelize"].path
    cfg = scene.emit
    spacing = emit.lattice_spacing(desc.dx, cfg.particles_per_cell)
    grid = simulate.grid_spec(desc)
    wlo, whi = grid.walls_bounds() if scene.domain.walls != "none" else grid.interior_bounds()
    ilo, ihi = grid.interior_bounds()
    wlo, whi = np.maximum(wlo, ilo), np.minimum(whi, ihi)
    cols = simulate.ColliderSet(vox_dir, desc, scene.scene.fps, scene.frames.start)
    sdfs = [(c.sdf, c.origin, c.spacing) for c in cols.at(scene.frames.start)]
    with_F = any(m.kind == "solid" for m in scene.material) or not scene.phase.empty   # melting: a solid row
    p = emit.empty_particles(with_F)
    next_id = 0
    inflow, templates = [], {}
    for i, m in enumerate(desc.emitters):
        x = emit.sample_mesh(m, desc.lo, spacing, cfg.jitter, [cfg.seed, i], scene.frames.start)
        x = x[emit.keep_mask(x, wlo, whi, sdfs)]
        mat = simulate.material_index(scene, m.attrs["material"])
        dens = scene.material[mat].density
        a = m.attrs
        if a["mode"] == "inflow":
            k = f"e{i}"
            templates[k] = x
            inflow.append({"key": k, "name": m.name, "spacing": spacing, "density": dens, "material": mat,
                           "velocity": list(a["velocity"]),
                           "start": a["start_frame"] or scene.frames.start,
                           "end": a["end_frame"]})  # 0: until the scene's last frame (resolved when simulating)
            log.info("emit: inflow emitter '%s': %d particles per refill, frames %d-%s", m.name, len(x),
                     inflow[-1]["start"], a["end_frame"] or "end")
            continue
        if len(x) == 0:
            raise assets.AssetError(f"{m.source}: emitter '{m.name}' produced no particles: it is smaller than "
                                    f"the particle spacing ({spacing:.3g} m), inside a collider, or outside the "
                                    "domain walls")
        new = emit.make_particles(x, spacing, dens, mat, a["velocity"], next_id, with_F,
                                  fields=emit.emitter_fields(scene, desc.emitters, m))
        p = p.concatenate(new)
        next_id += new.n
        log.info("emit: '%s': %d particles (spacing %.4g m)", m.name, new.n, spacing)
    cache.atomic_write_bytes(sd.file("particles.npz"), cache.npz_bytes(simulate.state_arrays(p, scene.frames.start,
                                                                                            0.0, next_id)))
    cache.atomic_write_bytes(sd.file("inflow.npz"), cache.npz_bytes(templates))
    cache.atomic_write_bytes(sd.file("emit.json"), (json.dumps({"inflow": inflow}, indent=1, sort_keys=True)
                                                    + "\n").encode())
    sd.set_complete(_file_hashes(sd, ["particles.npz", "inflow.npz", "emit.json"]))


def surface_name(frame: int) -> str:
    return f"surface.{frame:04d}.vdb"


def points_name(frame: int) -> str:
    return f"points.{frame:04d}.usdc"


CORE_ARRAYS = ("x", "v", "C", "J", "mass", "vol0", "material", "ids", "F")
SCALAR_NAMES = {"T": "temperature", "c": "concentration"}


def particle_scalars(p) -> dict:
    """Per-particle float scalars beyond the core state (temperature, concentration, ... when the
    solver carries them), under their studio names (``T`` -> ``temperature``)."""
    return {SCALAR_NAMES.get(k, k): a for k, a in p.arrays().items()
            if k not in CORE_ARRAYS and a.ndim == 1 and a.dtype.kind == "f"}


@dataclass(frozen=True)
class FrameJob:
    """One frame of the surface or export stage: everything a worker process needs (picklable).

    kind : the per-frame stage's name ("surface", "export"); checkpoint, checkpoint_sha : the verified
    input; out : file to write; lo, dx : domain node origin [m] and grid spacing [m]; key : the stage key (VDB metadata).
    """

    kind: str
    frame: int
    checkpoint: str
    checkpoint_sha: str
    out: str
    scene: Scene
    lo: tuple
    dx: float
    key: str


def surface_frame(job: FrameJob) -> str:
    """The surface stage's frame: level set (and velocity, scalar) grids of one checkpoint as a VDB."""
    import solver

    p, _, t, _ = simulate.load_checkpoint_file(job.checkpoint, job.checkpoint_sha, job.frame)
    scene = job.scene
    t0 = time.perf_counter()
    grids = surface.surface_grids(p.x, p.v, p.vol0, job.lo, job.dx, scene.surface, particle_scalars(p))
    vdbio.write(job.out, grids, {"frame": job.frame, "time": t, "fps": scene.scene.fps,
                                 "dx": float(job.dx * scene.surface.voxel_scale),
                                 "solver_version": solver.__version__, "cache_key": job.key[:12],
                                 "units": "m, m/s", "up_axis": "Z"})
    return (f"{', '.join(g.name for g in grids)}, {grids[0].activeVoxelCount()} active voxels, "
            f"{time.perf_counter() - t0:.2f} s")


def export_frame(job: FrameJob) -> str:
    """The export stage's frame: one checkpoint's particles as a USD points file."""
    p, _, _, _ = simulate.load_checkpoint_file(job.checkpoint, job.checkpoint_sha, job.frame)
    usd_export.write_points(job.out, job.frame, job.scene.scene.fps, p.x, p.v, np.cbrt(p.vol0), p.ids,
                            {"J": p.J, "material": p.material, **particle_scalars(p),
                             **{k: p.fields[k] for k in ("phase", "wetted") if k in p.fields}})
    return f"{os.path.basename(job.out)}, {p.n} points"


def run_frame_job(job: FrameJob) -> tuple:
    """Write one frame's output atomically (the ``run`` of stage ``job.kind``); returns (frame, file
    name, sha256, log text)."""
    info = STAGE[job.kind].run(job)
    return job.frame, os.path.basename(job.out), sha256_file(job.out), info


def run_frame_jobs(sd: StageDir, jobs: list, n_jobs: int, progress: bool, level: int) -> None:
    """Run ``jobs`` (one stage) serially or on ``n_jobs`` worker processes; the manifest is updated
    here, in the parent, as each frame completes (so a crash keeps every finished frame)."""
    if not jobs:
        return
    bar = _Progress(progress, len(jobs), jobs[0].kind)
    src = {j.frame: j.checkpoint_sha for j in jobs}

    def done(result):
        frame, name, digest, info = result
        sd.set_frame(frame, {name: digest}, src=src[frame])
        log.log(level, "%s frame %d: %s", jobs[0].kind, frame, info)
        bar.update()

    current = None
    try:
        if n_jobs > 1 and len(jobs) > 1:
            import concurrent.futures as cf
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")  # no fork after Numba/OpenMP threads started
            with cf.ProcessPoolExecutor(max_workers=min(n_jobs, len(jobs)), mp_context=ctx) as pool:
                futures = {pool.submit(run_frame_job, j): j.frame for j in jobs}
                for fut in cf.as_completed(futures):
                    current = futures[fut]
                    done(fut.result())
        else:
            for j in jobs:
                current = j.frame
                done(run_frame_job(j))
    except Exception as exc:
        if is_bug(exc):   # a bug in surfacing or export: name the stage and frame (finished frames are kept)
            raise InternalError(jobs[0].kind, current) from exc
        raise
    finally:
        bar.close()


# ------------------------------------------------------------------------------------------ the stages


@dataclass(frozen=True)
class Stage:
    """One pipeline stage: everything the keys, the cache, ``--force`` and the bake driver know of it.

    name : its folder under ``CACHE`` and the name ``--force`` takes.
    upstream : the stages whose keys go into its key (they come earlier in :data:`PIPELINE`).
    settings : scene -> JSON-able key material: every scene setting the stage reads.
    code : scene -> the modules whose source goes into its key (besides :mod:`pipeline.cache` and
        :mod:`pipeline.scene`); a stage whose run function lives in this module lists it (``_ME``).
    run : a whole stage: ``run(sd, ctx)`` writes its outputs into ``sd`` and calls
        ``sd.set_complete`` (``ctx`` is a :class:`StageInputs`); a per-frame stage: ``run(job)``
        writes ``job.out`` from the checkpoint of :class:`FrameJob` ``job`` and returns a log text;
        None for simulate, which the driver runs itself (checkpoints, resume, ``--resim``).
    per_frame : outputs tracked frame by frame (simulate and what is made from its checkpoints);
        whole stages run, in list order, before the simulation, per-frame ones after it.
    output : frame -> the file a per-frame stage writes for that frame.
    enabled : scene -> whether a per-frame stage writes frames for this scene.
    reads_files : the content hashes of :func:`input_files` go into the key (import).
    finish : ``finish(scene, dirs, root) -> bool`` after a per-frame stage's frames (export: the
        top-level USD layers); True when it wrote something.
    """

    name: str
    upstream: tuple
    settings: Callable
    code: Callable
    run: Callable | None
    per_frame: bool = False
    output: Callable | None = None
    enabled: Callable = lambda scene: True
    reads_files: bool = False
    finish: Callable | None = None


_ME = sys.modules[__name__]


def _import_settings(scene: Scene) -> dict:
    # the frame range enters only as its first frame, plus its end when an input is animated (the
    # import samples poses over the range): extending a static scene's range continues the
    # simulation from its last checkpoint instead of starting over
    frames = scene.scene.frames if has_time_samples(input_files(scene)) else f"{scene.frames.start}-"
    return {"usd": scene.section("usd"), "emitter": scene.section("emitter"),
            "collider": scene.section("collider"), "domain": scene.section("domain"),
            "frames": frames, "materials": [m.name for m in scene.material]}


def _simulate_code(scene: Scene) -> list:
    # the simulate stage's logic lives entirely in pipeline.simulate (plus the solver), so this module
    # is not among its code modules; an edit here still reaches the simulate key through the keys of
    # import, voxelize and emit (its upstream), which list this module
    heat = not scene.heat.empty
    return ([simulate, emit, voxelize, vdbio, geometry] + ([scene_heat] if heat else [])
            + ([scene_phase] if not scene.phase.empty else [])
            + _solver_modules(scene.scene.integrator, scenemod.surface_tension(scene) > 0, heat))


PIPELINE = (
    Stage("import", (), _import_settings, lambda sc: [_ME, assets, geometry, usd_import, obj_import], run_import,
          reads_files=True),
    Stage("voxelize", ("import",), lambda sc: sc.section("voxelize"),
          lambda sc: [_ME, voxelize, vdbio, geometry], run_voxelize),
    Stage("emit", ("import", "voxelize"), lambda sc: {"emit": sc.section("emit"), "material": sc.section("material"),
                                                   **({} if sc.phase.empty else {"phase": sc.section("phase")})},
          lambda sc: [_ME, emit, geometry], run_emit),
    Stage("simulate", ("import", "voxelize", "emit"),
          lambda sc: {"solver": sc.section("solver"), "material": sc.section("material"),
                      "integrator": sc.scene.integrator, "fps": sc.scene.fps, "first_frame": sc.frames.start,
                      "domain": sc.section("domain"), **({} if sc.heat.empty else {"heat": sc.section("heat")}),
                      **({} if sc.phase.empty else {"phase": sc.section("phase")})},
          _simulate_code, None, per_frame=True),
    Stage("surface", ("simulate", "import"), lambda sc: sc.section("surface"), lambda sc: [_ME, surface, vdbio],
          surface_frame, per_frame=True, output=surface_name, enabled=lambda sc: sc.surface.enabled),
    Stage("export", ("simulate", "surface"),
          lambda sc: {"export": sc.section("export"), "name": sc.name, "fps": sc.scene.fps},
          lambda sc: [_ME, usd_export], export_frame, per_frame=True, output=points_name,
          enabled=lambda sc: sc.export.points, finish=lambda sc, dirs, root: write_top_level(sc, dirs, root)),
)
"""Every stage, in the order they run: the one list to extend (docs/architecture.md, "A pipeline stage")."""
STAGE = {st.name: st for st in PIPELINE}
STAGES = tuple(STAGE)
WHOLE_STAGES = tuple(st for st in PIPELINE if not st.per_frame)   # run before the simulation
FRAME_STAGES = tuple(st for st in PIPELINE if st.per_frame and st.run is not None)   # made from checkpoints


def run_whole_stages(dirs: dict, ctx: StageInputs, once=None) -> None:
    """Run each whole stage whose outputs are not complete and verified (``once(stage, sd, fn)``, when
    given, wraps each run: logging, bug reports)."""
    for st in WHOLE_STAGES:
        sd = dirs[st.name]
        if once is not None:
            once(st.name, sd, lambda sd, st=st: st.run(sd, ctx))
        elif not (sd.complete and sd.verify()):
            st.run(sd, ctx)


# ----------------------------------------------------------------------------------------------- bake


class _Progress:
    """tqdm bar when enabled, otherwise nothing (farm logs get one line per frame)."""

    def __init__(self, enabled: bool, total: int, desc: str):
        self.bar = None
        if enabled and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, leave=False)

    def update(self, n=1):
        if self.bar:
            self.bar.update(n)

    def close(self):
        if self.bar:
            self.bar.close()


def requested_frames(scene: Scene, opts: BakeOptions) -> FrameRange:
    full = scene.frames
    fr = opts.frames or full
    if fr.start < full.start or fr.end > full.end:
        raise SceneError(f"--frames {fr} is outside the scene's frame range {full} ({scene.source}: "
                         "scene.frames); change the scene's range to bake more frames")
    return fr


def bake(scene: Scene, opts: BakeOptions) -> dict:
    """Run every stage that is not up to date; returns a summary {stage: {key, ran, frames}}."""
    frames = requested_frames(scene, opts)
    root = os.path.abspath(opts.cache)
    with cache.CacheLock(root):
        try:
            return _bake(scene, opts, frames, root)
        except InternalError as exc:
            from .crashlog import write_crash_log

            where = f"bake of {scene.source}, stage {exc.stage}" + (
                f", frame {exc.frame}" if exc.frame is not None else "")
            exc.log_path = write_crash_log(root, exc.__cause__ or exc, where)
            raise


def _bake(scene: Scene, opts: BakeOptions, frames: FrameRange, root: str) -> dict:
    keys = stage_keys(scene)
    flvl = logging.DEBUG if opts.progress else logging.INFO  # per-frame lines, unless a bar shows them
    force = set()
    for st in opts.force:
        if st not in STAGES:
            raise SceneError(f"--force {st!r}: unknown stage; stages are {', '.join(STAGES)}")
        force.update(STAGES[STAGES.index(st):])
    dirs = {st: StageDir(root, st, keys[st][0], keys[st][1]) for st in STAGES}
    for st in force:
        dirs[st].reset()
    summary = {st: {"key": keys[st][0][:12], "ran": False, "frames": []} for st in STAGES}
    # bake.json names the latest bake's scene and keys. A new cache gets it before any stage runs, so a
    # bake that fails or crashes still leaves a cache `info` can read; an existing one is repointed
    # once the inputs have been read (import, voxelize, emit), so a bake refused for bad input leaves
    # the previous bake's pointer (and `clean` keeps its outputs)
    bake_doc = {"scene": os.path.abspath(scene.source) if os.path.exists(scene.source) else scene.source,
                "name": scene.name, "keys": {st: keys[st][0] for st in STAGES}}
    bake_json = os.path.join(root, "bake.json")

    def point_bake_json():
        cache.write_if_changed(bake_json, (json.dumps(bake_doc, indent=1, sort_keys=True) + "\n").encode())

    os.makedirs(root, exist_ok=True)
    if not os.path.exists(bake_json):
        point_bake_json()

    def once(st, sd, fn):
        if sd.complete:
            if sd.verify():
                log.info("%s: up to date (%s)", st, sd.key[:12])
                return
            log.warning("%s: an output in %s failed its checksum; recomputing the stage", st, sd.path)
        t = time.perf_counter()
        try:
            fn(sd)
        except Exception as exc:
            if is_bug(exc):
                raise InternalError(st) from exc
            raise
        summary[st]["ran"] = True
        log.debug("%s: %.2f s", st, time.perf_counter() - t)

    ctx = StageInputs(scene, dirs)
    run_whole_stages(dirs, ctx, once)
    desc = ctx.desc
    point_bake_json()

    sim = dirs["simulate"]
    resim_from = frames.start if opts.resim else None
    todo = sum(1 for f in range(scene.frames.start, frames.end + 1) if not sim.frame_done(f) or
               (resim_from is not None and f >= resim_from))
    bar = _Progress(opts.progress, todo, "simulate")
    failure = None
    try:
        done = simulate.run(sim, scene, desc, dirs["emit"].path, dirs["voxelize"].path, frames.end, resim_from,
                            opts.threads, bar, flvl)
    except (SimulationError, InternalError) as exc:  # surface and export what was simulated, then report
        failure, done = exc, []
    except Exception as exc:
        if not is_bug(exc):
            raise
        failure, done = InternalError("simulate"), []
        failure.__cause__ = exc
    finally:
        bar.close()
    summary["simulate"].update(ran=bool(done), frames=done)
    if not done and failure is None:
        log.info("simulate: up to date (%s), frames %d-%d", sim.key[:12], scene.frames.start, frames.end)
    if opts.resim:  # rewrite the re-simulated frames' downstream outputs too
        for st in FRAME_STAGES:
            dirs[st.name].drop_frames(frames)
    if failure is not None:
        last = frames.start - 1
        while last + 1 <= frames.end and sim.frame_done(last + 1):
            last += 1
        if last < frames.start:
            raise failure
        log.warning("simulation failed after frame %d; writing the surface and USD outputs of frames %d-%d "
                    "(simulated before the failure)", last, frames.start, last)
        frames = FrameRange(frames.start, last)

    def src(f):
        return sim.frame_entry(f)["files"][simulate.checkpoint_name(f)]

    def job(kind, sd, f, name):
        return FrameJob(kind=kind, frame=f, checkpoint=sim.file(simulate.checkpoint_name(f)),
                        checkpoint_sha=src(f), out=sd.file(name), scene=scene, lo=tuple(desc.lo), dx=desc.dx,
                        key=sd.key)

    for st in FRAME_STAGES:
        on = st.enabled(scene)
        if not on and st.finish is None:
            continue
        sd = dirs[st.name]
        todo = [f for f in frames if on and not sd.frame_done(f, src=src(f))]
        run_frame_jobs(sd, [job(st.name, sd, f, st.output(f)) for f in todo], opts.jobs, opts.progress, flvl)
        wrote = st.finish(scene, dirs, root) if st.finish is not None else False
        summary[st.name].update(ran=bool(todo) or wrote, frames=todo)
        if not todo and not wrote:
            log.info("%s: up to date (%s), frames %s", st.name, sd.key[:12], frames)
    if failure is not None:
        raise failure
    return summary


def write_top_level(scene: Scene, dirs: dict, root: str) -> bool:
    """(Re)write the export's top-level ``<name>.usda`` and ``CACHE/<name>.usda`` when they change."""
    edir, sdir = dirs["export"], dirs["surface"]
    first, last = scene.frames.start, scene.frames.end
    pts_frames = [f for f in edir.frames_present() if first <= f <= last] if scene.export.points else []
    vdb_frames = [f for f in sdir.frames_present() if first <= f <= last] if (
        scene.surface.enabled and scene.export.volume) else []
    frames = sorted(set(pts_frames) | set(vdb_frames))
    if not frames:
        return False
    top_path = edir.file(f"{scene.name}.usda")
    vdb_files = {f: os.path.relpath(sdir.file(surface_name(f)), edir.path) for f in vdb_frames}
    grids = ("surface", "vel") if scene.surface.velocity else ("surface",)
    ex = scene.export
    data, written = usd_export.write_top_level(top_path, scene.name, scene.scene.fps, frames,
                                               "." if pts_frames else None, vdb_files or None, grids,
                                               ex.up_axis, ex.meters_per_unit)
    written |= cache.write_if_changed(top_path, data)
    entry = usd_export.root_layer_text(scene.name, scene.scene.fps, frames[0], frames[-1],
                                       os.path.relpath(top_path, root), ex.up_axis, ex.meters_per_unit)
    written |= cache.write_if_changed(os.path.join(root, f"{scene.name}.usda"), entry)
    files = {n: sha256_file(edir.file(n)) for n in (f"{scene.name}.usda",) + (
        ("points.manifest.usda",) if pts_frames else ())}
    if edir.manifest.get("files") != files:
        edir.manifest["files"] = files
        edir.save()
    return written
