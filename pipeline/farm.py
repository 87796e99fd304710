"""``marangoni farm``: batch bakes and parameter wedges on a Dask distributed cluster.

    marangoni farm SCENE [SCENE ...] --cache DIR [--wedge KEY=V1,V2,... ...] [--frames A-B]
                   [--scheduler ADDRESS | --workers N] [--threads-per-worker T]

Every (scene, wedge combination) is a *variant*: a full scene (``DIR/<variant>/scene.toml`` when it
has overrides) baked into its own ordinary cache folder ``DIR/<variant>/`` (``marangoni info`` and
``marangoni bake`` work on it). Per variant, one Dask task runs import, voxelize, emit and the whole
simulation from its checkpoints (frames depend on each other); this process (the *farm client*) polls
the simulate manifest and submits one surface and one export task per frame as soon as that frame's
checkpoint is listed, so post-processing overlaps the simulation. Frame tasks only write their file
(atomically); the client records them in the surface/export manifests, so each manifest has exactly
one writer. At the end the client writes each variant's top-level USD and ``bake.json`` exactly as
``marangoni bake`` does: the files are bit-identical to a serial bake of the same variant.

A worker that dies (SIGKILL, OOM, lost node) takes its task with it; the scheduler reruns the task on
another worker and the simulation resumes from the last checkpoint in the manifest. ``DIR/farm.json``
(written atomically) says what every variant is doing; ``DIR/.farm.lock`` keeps a second farm off
``DIR`` and every variant's ``.lock`` keeps ``marangoni bake`` off it while the farm runs.

Exit codes: 0 every variant done, 2 bad arguments or unreachable scheduler (nothing ran), 5 another
farm holds DIR, 6 at least one variant failed (its own exit code and message are in farm.json),
130/143 interrupted/terminated (completed frames are kept: rerunning resumes).
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime
import fcntl
import itertools
import json
import logging
import math
import os
import re
import socket
import sys
import threading
import time
import tomllib
import typing
from collections import deque
from dataclasses import dataclass, field

from .errors import CacheLocked, PipelineError

log = logging.getLogger(__name__)

EXIT_OK, EXIT_INPUT, EXIT_BUSY, EXIT_FAILED = 0, 2, 5, 6
FARM_JSON = "farm.json"
LOCK_NAME = ".farm.lock"
TOPIC_TASK = "marangoni-farm-task"
TOPIC_LOG = "marangoni-farm-log"


class FarmError(PipelineError, ValueError):
    """Bad farm arguments or an unreachable scheduler (exit 2)."""

    exit_code = EXIT_INPUT


class FarmLost(PipelineError, RuntimeError):
    """The farm client lost its scheduler mid-run (exit 1); completed frames are kept."""

    exit_code = 1


class FarmBusy(CacheLocked):
    """Another farm run holds the farm folder (exit 5)."""


# ------------------------------------------------------------------------------------------- argparse


def add_farm_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``marangoni farm`` on the CLI's subparsers."""
    from .cli import add_frames_args, add_logging_args

    f = subparsers.add_parser(
        "farm", help="bake several scenes and parameter wedges on a Dask cluster (LocalCluster by default)",
        description="Bake every SCENE, times every combination of --wedge values, on a Dask distributed "
                    "cluster. Each variant gets its own cache folder under --cache; DIR/farm.json tracks them.")
    f.add_argument("scenes", nargs="+", metavar="SCENE",
                   help="scene .toml, USD stage, 'default' or 'drop' (each one is combined with every wedge)")
    f.add_argument("--cache", "-c", required=True, metavar="DIR",
                   help="farm folder: one cache folder per variant plus farm.json (must be shared with the workers)")
    f.add_argument("--wedge", "-w", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="dotted scene key and its values, e.g. emit.seed=0,1,2 or "
                        "material.water.surface_tension=0.02,0.072; several --wedge form their Cartesian product")
    add_frames_args(f, "frames to produce for every variant (default: each scene's range)")
    g = f.add_mutually_exclusive_group()
    g.add_argument("--scheduler", "-s", metavar="ADDRESS",
                   help="existing Dask scheduler, e.g. tcp://head:8786 (default: start a LocalCluster)")
    g.add_argument("--workers", "-n", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: CPU cores / --threads-per-worker)")
    f.add_argument("--threads-per-worker", "-t", type=int, default=1, metavar="T",
                   help="solver threads of each simulation (each worker runs one task at a time; default 1)")
    f.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for --scheduler before giving up with exit code 2 (default 10)")
    f.add_argument("--no-overlap", action="store_true", help=argparse.SUPPRESS)  # benchmarks: post after sim
    add_logging_args(f)
    return f


# ----------------------------------------------------------------------------------------- wedges


@dataclass(frozen=True)
class Wedge:
    """One ``--wedge KEY=V1,V2``: the dotted key and its raw (unparsed) values."""

    key: str
    values: tuple
    flag: str  # the flag as given, for messages


def _split_values(text: str) -> list:
    """Split ``a,b,[1,2,3]`` at commas outside brackets and quotes."""
    out, depth, cur, quote = [], 0, "", None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += ch
    out.append(cur.strip())
    return out


def parse_wedge(text: str) -> Wedge:
    flag = f"--wedge {text}"
    key, eq, rest = text.partition("=")
    key = key.strip()
    example = "write KEY=V1,V2,... with a dotted scene key, e.g. --wedge emit.seed=0,1,2"
    if not eq or not key:
        raise FarmError(f"{flag}: expected KEY=V1,V2,...; {example}")
    values = _split_values(rest)
    if not rest.strip() or any(v == "" for v in values):
        raise FarmError(f"{flag}: empty wedge value list for '{key}' (an empty value between commas, or "
                        f"nothing after '='); give at least one value: --wedge {key}=V1,V2,...")
    if len(set(values)) != len(values):
        dup = sorted({v for v in values if values.count(v) > 1})
        raise FarmError(f"{flag}: value(s) {', '.join(dup)} given twice for '{key}'; list each value once")
    return Wedge(key=key, values=tuple(values), flag=flag)


_TABLES = ("scene", "domain", "solver", "voxelize", "emit", "surface", "export")


def _schema():
    from . import scene as sc

    hints = typing.get_type_hints(sc.Scene)
    tables = {t: hints[t] for t in _TABLES}
    arrays = dict(sc._ARRAY_TABLES)
    return tables, arrays


def _field_names(cls) -> list:
    return sorted(f.name for f in dataclasses.fields(cls) if f.name != "source")


def _field_default(cls, name):
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def known_keys(data: dict) -> list:
    """Every dotted key ``--wedge`` accepts for a scene (``data`` = :func:`scene_data` of it)."""
    tables, arrays = _schema()
    out = [f"{t}.{k}" for t in _TABLES for k in _field_names(tables[t])]
    for t, cls in arrays.items():
        for i, entry in enumerate(data.get(t, [])):
            label = entry.get("name") or f"[{i}]"
            sep = "" if label.startswith("[") else "."
            out += [f"{t}{sep}{label}.{k}" for k in _field_names(cls)]
    return out


def resolve_key(data: dict, key: str, where: str) -> tuple:
    """(container dict, field name, default value) of dotted ``key`` in scene ``data``.

    Keys: ``table.field`` (``emit.seed``), ``material.<name>.field`` / ``material[i].field`` (also
    ``emitter``, ``collider``; ``usd[i].field``). Raises :class:`FarmError` listing the known keys.
    """
    tables, arrays = _schema()
    m = re.match(r"^([a-z_]+)(?:\[(\d+)\])?\.(.+)$", key)
    if not m:
        raise FarmError(f"{where}: '{key}' is not a dotted scene key; write TABLE.KEY (e.g. emit.seed) or "
                        f"material.NAME.KEY; tables: {', '.join(_TABLES + tuple(arrays))} (docs/scene-format.md)")
    table, index, rest = m.group(1), m.group(2), m.group(3)
    if table in tables and index is None:
        cls, container, name = tables[table], data.setdefault(table, {}), rest
    elif table in arrays:
        cls = arrays[table]
        entries = data.get(table, [])
        labels = [e.get("name") or f"[{i}]" for i, e in enumerate(entries)]
        if index is not None:
            i = int(index)
            name = rest
        else:
            label, _, name = rest.rpartition(".")
            i = labels.index(label) if label in labels else -1
        if not 0 <= i < len(entries) or not name:
            have = ", ".join(f"{table}.{lb}" if not lb.startswith("[") else f"{table}{lb}" for lb in labels)
            raise FarmError(f"{where}: no {table} '{index if index is not None else rest.rpartition('.')[0]}' "
                            f"in this scene (it has: {have or 'none'}); write {table}.NAME.KEY or "
                            f"{table}[INDEX].KEY")
        container = entries[i]
    else:
        raise FarmError(f"{where}: unknown table '{table}' in '{key}'; known tables: "
                        f"{', '.join(_TABLES + tuple(arrays))} (keys: docs/scene-format.md)")
    if name not in _field_names(cls):
        prefix = key[: len(key) - len(name)]
        raise FarmError(f"{where}: unknown key '{key}'; known keys there: "
                        f"{', '.join(prefix + k for k in _field_names(cls))}")
    return container, name, _field_default(cls, name)


def convert_value(raw: str, default, key: str, where: str):
    """Parse a wedge value to the type of the scene key (bool, int, float, string, array)."""
    def bad(kind, example):
        return FarmError(f"{where}: value {raw!r} is not {kind} ({key} is {kind}); write e.g. "
                         f"--wedge {key}={example}")

    if isinstance(default, bool):
        if raw.lower() not in ("true", "false"):
            raise bad("true or false", "true,false")
        return raw.lower() == "true"
    if isinstance(default, float) or default is None:   # None: an optional number (emitter fields)
        try:
            v = float(raw)
        except ValueError:
            raise bad("a number", "0.02,0.05") from None
        if not math.isfinite(v):
            raise bad("a finite number", "0.02,0.05")
        return v
    if isinstance(default, int):
        if not re.match(r"^[+-]?\d+$", raw):
            raise bad("an integer", "0,1,2")
        return int(raw)
    if isinstance(default, str):
        if len(raw) >= 2 and raw[0] == raw[-1] and raw[0] in "\"'":
            raw = raw[1:-1]
        return raw
    if isinstance(default, tuple):
        try:
            v = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            v = None
        if not isinstance(v, list):
            raise bad("an array", "[0,0,-9.81],[0,0,-3.7]")
        return v
    raise bad("a supported value", "1")  # pragma: no cover


def scene_data(scene) -> dict:
    """The scene as a TOML-shaped dict (every key, paths absolute); ``parse_scene`` of it gives back
    an equal :class:`pipeline.scene.Scene`."""
    from .scene import to_dict
    from .scene_heat import toml_keys
    from .scene_phase import toml_keys as phase_toml_keys

    d = to_dict(scene)
    d.pop("source", None)
    d.pop("heat", None)
    d.pop("phase", None)
    toml_keys(scene.heat, d)       # the heat keys in their TOML form
    phase_toml_keys(scene.phase, d)   # the melting keys (pipeline.scene_phase)
    dom = d.get("domain")
    if isinstance(dom, dict) and "from_prim" in dom:   # the TOML key is 'from' (a Python keyword)
        prim = dom.pop("from_prim")
        if prim:
            dom["from"] = prim
    return d


def toml_text(data: dict) -> str:
    """TOML for a :func:`scene_data` dict (tables, arrays of tables, scalars, flat arrays)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):        # an inline table (e.g. surface_tension = { value, ... })
            return "{ " + ", ".join(f"{tkey(k)} = {val(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {v!r} as TOML")  # pragma: no cover

    def tkey(k):
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)

    lines = ["# written by marangoni farm: the full scene of this variant", ""]
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{tkey(k)} = {val(v)}" for k, v in value.items()]
            lines.append("")
        elif isinstance(value, list) and value and all(isinstance(e, dict) for e in value):
            for e in value:
                lines.append(f"[[{key}]]")
                lines += [f"{tkey(k)} = {val(v)}" for k, v in e.items()]
                lines.append("")
        # an empty array of tables is the default (and cannot follow a table in TOML): left out
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------- plan


@dataclass
class Variant:
    """One bake of the farm: a scene with overrides, in cache folder ``cache``."""

    name: str
    scene_arg: str
    overrides: dict
    cache: str
    data: dict | None = None
    scene: object = None  # pipeline.scene.Scene once loaded
    status: str = "pending"
    message: str = ""
    exit_code: int | None = None
    frames_total: int = 0
    done: dict = field(default_factory=lambda: _per_frame_sets())  # per-frame stage -> frames written
    wall_s: float = 0.0
    started: float | None = None
    retries: int = 0
    submitted: float | None = None

    def completed(self) -> set:
        """Frames with every output written (checkpoint, surface VDB and USD points as enabled)."""
        from .stages import FRAME_STAGES

        out = set(self.done["simulate"])
        for st in FRAME_STAGES:
            if self.scene is not None and st.enabled(self.scene):
                out &= self.done[st.name]
        return out

    def record(self) -> dict:
        rec = {"name": self.name, "scene": self.scene_arg, "overrides": self.overrides, "cache": self.cache,
               "status": self.status, "frames_total": self.frames_total,
               "frames_completed": len(self.completed()),
               "frames": {k: _ranges(sorted(v)) for k, v in self.done.items()}, "wall_s": round(self.wall_s, 2),
               "retries": self.retries}
        if self.status == "failed":
            rec["message"] = self.message
            rec["exit_code"] = self.exit_code
        elif self.message:
            rec["message"] = self.message
        return rec


def _per_frame_sets() -> dict:
    from .stages import PIPELINE

    return {st.name: set() for st in PIPELINE if st.per_frame}


def _ranges(frames: list) -> str:
    if not frames:
        return ""
    out, start, prev = [], frames[0], frames[0]
    for f in frames[1:] + [None]:
        if f is not None and f == prev + 1:
            prev = f
            continue
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
        if f is not None:
            start = prev = f
    return ",".join(out)


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", str(text)).strip("_") or "x"


def _unbracket(key: str) -> str:
    """``emitter[0].velocity`` -> ``emitter0.velocity`` (folder names without shell glob characters)."""
    return re.sub(r"\[(\d+)\]", r"\1", key)


def _stem(arg: str) -> str:
    if arg in ("default", "drop"):
        return arg
    return _safe(os.path.splitext(os.path.basename(arg))[0])


def plan(scene_args: list, wedge_args: list, cache: str) -> list:
    """Variants for every scene x wedge combination (values checked against each scene's keys and
    types). Scene files that do not load and bad wedges raise :class:`SceneError`/:class:`FarmError`;
    a combination whose values the scene validation rejects comes back with ``status = 'failed'``."""
    from .scene import load_scene

    wedges = [parse_wedge(w) for w in wedge_args]
    seen = {}
    for w in wedges:
        if w.key in seen:
            raise FarmError(f"{w.flag}: key '{w.key}' is wedged twice (also {seen[w.key]}); put all its values "
                            "in one --wedge")
        seen[w.key] = w.flag
    root = os.path.abspath(cache)
    variants, names = [], set()
    for arg in scene_args:
        base = load_scene(arg)
        data = scene_data(base)
        typed = []
        for w in wedges:
            where = f"{w.flag} (scene {arg})"
            _, name, default = resolve_key(copy.deepcopy(data), w.key, where)
            typed.append([(w.key, convert_value(v, default, w.key, where), v) for v in w.values])
        for combo in itertools.product(*typed) if typed else [()]:
            vname = _stem(arg) + "".join(f"__{_safe(_unbracket(k))}-{_safe(raw)}" for k, _, raw in combo)
            n, i = vname, 2
            while n in names:
                n, i = f"{vname}-{i}", i + 1
            names.add(n)
            v = Variant(name=n, scene_arg=arg, overrides={k: val for k, val, _ in combo},
                        cache=os.path.join(root, n))
            if combo:
                d = copy.deepcopy(data)
                for k, val, _ in combo:
                    container, fname, _ = resolve_key(d, k, k)
                    container[fname] = val
                v.data = d
            else:
                v.scene = base
            variants.append(v)
    return variants


def load_variants(variants: list) -> None:
    """Write each wedged variant's ``scene.toml`` and load it; a rejected value marks it failed."""
    from .scene import load_scene

    for v in variants:
        if v.scene is not None:
            continue
        os.makedirs(v.cache, exist_ok=True)
        path = os.path.join(v.cache, "scene.toml")
        from .cache import write_if_changed

        write_if_changed(path, toml_text(v.data).encode())
        try:
            v.scene = load_scene(path)
        except PipelineError as exc:
            overrides = ", ".join(f"{k}={val!r}" for k, val in v.overrides.items())
            v.status, v.exit_code = "failed", exc.exit_code
            v.message = f"bad value ({overrides}): {exc}"


# ------------------------------------------------------------------------------------ cache checks


def check_writable(cache: str) -> str:
    """Create ``cache`` if needed and prove it is writable (a probe file), else :class:`FarmError`."""
    root = os.path.abspath(cache)
    fix = ("choose a folder you can write (on a shared filesystem that every worker mounts at the same "
           "path) or fix its permissions")
    try:
        os.makedirs(root, exist_ok=True)
    except OSError as exc:
        raise FarmError(f"--cache {cache}: cannot create the farm folder ({exc.strerror or exc}); {fix}") from None
    if not os.path.isdir(root):
        raise FarmError(f"--cache {cache}: exists and is not a folder; {fix}")
    probe = os.path.join(root, f".write-probe.{os.getpid()}.tmp")
    try:
        with open(probe, "wb") as f:
            f.write(b"ok")
        os.unlink(probe)
    except OSError as exc:
        raise FarmError(f"--cache {cache}: the farm folder is not writable ({exc.strerror or exc}); {fix}") from None
    return root


class FarmLock:
    """Exclusive ``flock`` on ``DIR/.farm.lock`` (holder pid, host and start time written inside).

    ``flock`` locks are released when the holder exits, however it exits. On NFS they work across
    hosts with NFSv4 (or v3 with ``lockd``); they are per-host only with ``local_lock=flock|all`` or
    ``nolock``, and CephFS/Lustre need their ``flock`` mount option (docs/farm.md).
    """

    def __init__(self, root: str):
        self.path = os.path.join(root, LOCK_NAME)
        self.fd = None

    def __enter__(self):
        fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise FarmBusy(f"--cache {os.path.dirname(self.path)}: another 'marangoni farm' is using this farm "
                           f"folder ({holder}); wait for it to finish, or give another --cache") from None
        os.ftruncate(fd, 0)
        stamp = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}, since {stamp}\n".encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc):
        try:
            os.ftruncate(self.fd, 0)
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)


# ------------------------------------------------------------------------------------ worker tasks


class _EventLog(logging.Handler):
    """Forwards the task thread's ``pipeline`` log records to the farm client (Dask events)."""

    def __init__(self, worker, variant: str, level: int):
        super().__init__(level)
        self.worker, self.variant, self.thread = worker, variant, threading.get_ident()

    def emit(self, record):
        if record.thread != self.thread or record.name == __name__:
            return
        try:
            self.worker.log_event(TOPIC_LOG, {"variant": self.variant, "level": record.levelno,
                                              "msg": record.getMessage()})
        except Exception:  # pragma: no cover - logging must never break a bake
            pass


def _task_started(kind: str, variant: str, frame=None, resume=None):
    """Tell the client which worker runs this task (a second start of one key = a retry)."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return None
    w.log_event(TOPIC_TASK, {"kind": kind, "variant": variant, "frame": frame, "worker": w.address,
                             "pid": os.getpid(), "host": socket.gethostname(), "resume": resume})
    return w


def farm_alive(lock_path: str) -> bool:
    """True while a farm client holds ``DIR/.farm.lock`` (seen from this host): a task that can take
    the lock itself knows its farm is gone, or that this filesystem does not share locks between hosts."""
    try:
        fd = os.open(lock_path, os.O_RDONLY)  # workers may run as another user than the client
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # (NFS emulates flock with fcntl locks: shared needs read only)
    except BlockingIOError:
        return True
    except OSError:  # no lock support at all on this filesystem
        return False
    finally:
        os.close(fd)  # (closing also drops a lock taken just now)
    return False


class FarmGone(PipelineError, RuntimeError):
    """The farm that submitted a simulation no longer holds its lock: the task stops (exit 5)."""

    exit_code = EXIT_BUSY


class _FrameWatch:
    """``progress`` for :func:`pipeline.simulate.run`: after every frame, stop when the farm is gone."""

    def __init__(self, lock_path: str):
        self.lock_path = lock_path

    def update(self, n=1):
        if not farm_alive(self.lock_path):
            raise FarmGone(_gone_message(self.lock_path))


def _gone_message(lock_path: str) -> str:
    return (f"{lock_path} is not held as seen from worker host {socket.gethostname()}: the farm client that "
            "submitted this simulation has exited, or the shared filesystem does not pass flock locks between "
            "hosts (NFS mounted with local_lock or nolock, CephFS/Lustre without their flock option; see "
            "docs/farm.md); the simulation stopped after its last checkpoint")


def simulate_task(scene, root: str, last: int, threads: int, keys: dict, variant: str, level: int) -> dict:
    """Worker task: import, voxelize, emit (when not cached) and simulate frames up to ``last``, from
    the last checkpoint. Returns ``{"status": "done"|"failed", "exit_code", "message", "computed"}``;
    pipeline errors come back as data (no traceback), anything else raises."""
    from . import simulate
    from .cache import StageDir
    from .errors import SimulationError
    from .stages import STAGES, WHOLE_STAGES, StageInputs, run_whole_stages, stage_keys

    import numba

    plog = logging.getLogger("pipeline")
    handler = None
    old_level = plog.level
    try:
        lock_path = os.path.join(os.path.dirname(root), LOCK_NAME)
        if not farm_alive(lock_path):  # before touching anything
            raise FarmGone(_gone_message(lock_path))
        mine = stage_keys(scene)
        bad = [st for st in STAGES if mine[st][0] != keys[st]]
        if bad:  # before creating any folder under keys the client does not know
            _task_started("simulate", variant)
            return {"status": "failed", "exit_code": 1, "computed": [],
                    "message": f"worker {socket.gethostname()} computes other stage keys than the farm client for "
                               f"{', '.join(bad)} (different Marangoni, solver or library versions); install the "
                               "same version on every worker and on the machine running 'marangoni farm'"}
        names = [s.name for s in WHOLE_STAGES] + ["simulate"]
        dirs = {st: StageDir(root, st, mine[st][0], mine[st][1]) for st in names}
        sim = dirs["simulate"]
        resume = scene.frames.start - 1
        while resume + 1 <= last and sim.frame_done(resume + 1):
            resume += 1
        worker = _task_started("simulate", variant, resume=resume if resume >= scene.frames.start else None)
        if worker is not None:
            handler = _EventLog(worker, variant, level)
            plog.addHandler(handler)
            if plog.getEffectiveLevel() > level:
                plog.setLevel(level)
        threads = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))

        ctx = StageInputs(scene, dirs)
        run_whole_stages(dirs, ctx)
        try:
            done = simulate.run(sim, scene, ctx.desc, dirs["emit"].path, dirs["voxelize"].path, last, None, threads,
                                _FrameWatch(lock_path), logging.DEBUG)
        except SimulationError as exc:
            return {"status": "failed", "exit_code": exc.exit_code, "message": str(exc), "computed": []}
        return {"status": "done", "exit_code": 0, "message": "", "computed": done}
    except PipelineError as exc:
        return {"status": "failed", "exit_code": exc.exit_code, "message": str(exc), "computed": []}
    finally:
        if handler is not None:
            plog.removeHandler(handler)
            plog.setLevel(old_level)


def frame_task(job, variant: str):
    """Worker task: one frame's surface VDB or USD points file (:func:`pipeline.stages.run_frame_job`)."""
    from .stages import run_frame_job

    _task_started(job.kind, variant, frame=job.frame)
    return run_frame_job(job)


# ------------------------------------------------------------------------------------------ client


@dataclass
class FarmOptions:
    cache: str
    frames: object = None  # FrameRange or None
    scheduler: str | None = None
    workers: int | None = None
    threads: int = 1
    connect_timeout: float = 10.0
    progress_every: float = 10.0
    overlap: bool = True  # False: submit a variant's frame tasks only after its simulation (benchmarks)
    log_level: int = logging.INFO


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def connect(opts: FarmOptions):
    """(client, cluster or None): a LocalCluster of ``opts.workers`` processes, or the scheduler at
    ``opts.scheduler`` (:class:`FarmError` after ``connect_timeout`` seconds when it does not answer)."""
    from distributed import Client

    if opts.scheduler:
        addr = opts.scheduler
        if "://" not in addr:
            addr = "tcp://" + addr
        log.info("farm: connecting to the Dask scheduler at %s", addr)
        try:
            client = Client(addr, timeout=f"{opts.connect_timeout}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise FarmError(f"--scheduler {opts.scheduler}: cannot reach a Dask scheduler within "
                            f"{opts.connect_timeout:g} s ({reason}); check the address and that 'dask scheduler' "
                            "runs there and its port is open, or leave out --scheduler to start a LocalCluster "
                            "on this machine") from None
        return client, None
    from distributed import LocalCluster

    n = opts.workers or max(1, (os.cpu_count() or 1) // opts.threads)
    env = {"NUMBA_NUM_THREADS": str(opts.threads), "OMP_NUM_THREADS": str(opts.threads)}
    log.info("farm: starting a LocalCluster of %d worker process(es), %d solver thread(s) each", n, opts.threads)
    import dask

    try:
        # Dask's statistical profiler samples every worker thread every 10 ms (66 -> 56 s CPU on a 2 x 24-frame
        # wedge with it off, docs/benchmarks.md section 9); the dashboard's task stream does not need it
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=env,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
    except (OSError, RuntimeError, TimeoutError) as exc:
        raise FarmError(f"--workers {n}: could not start a Dask LocalCluster ({type(exc).__name__}: {exc}); check "
                        "free memory and that the temporary folder is writable (set DASK_TEMPORARY_DIRECTORY), "
                        "or give --scheduler") from None
    return Client(cluster, set_as_default=False), cluster


class Farm:
    """The farm client: submits tasks, follows checkpoints, records manifests, writes farm.json."""

    def __init__(self, client, variants: list, opts: FarmOptions, root: str, where: str):
        self.client, self.variants, self.opts, self.root, self.where = client, variants, opts, root, where
        self.events = deque()
        self.started_keys = {}
        self.t0 = time.perf_counter()
        self.started_at = _now()
        self.last_json = 0.0
        self.last_progress = time.perf_counter()
        self.dirty = True
        self.run_id = f"{socket.gethostname()}:{os.getpid()}:{time.time_ns()}"

    # -------------------------------------------------------------------------------- farm.json
    def write_json(self, force: bool = False):
        now = time.perf_counter()
        if not force and (not self.dirty or now - self.last_json < 1.0):
            return
        from .cache import atomic_write_bytes

        for v in self.variants:
            if v.started is not None and v.status == "running":
                v.wall_s = now - v.started
        doc = {"version": 1, "cache": self.root, "scheduler": self.where, "started": self.started_at,
               "updated": _now(), "frames": str(self.opts.frames) if self.opts.frames else None,
               "done": sum(v.status == "done" for v in self.variants),
               "failed": sum(v.status == "failed" for v in self.variants),
               "variants": [v.record() for v in self.variants]}
        atomic_write_bytes(os.path.join(self.root, FARM_JSON), (json.dumps(doc, indent=1) + "\n").encode())
        self.last_json, self.dirty = now, False

    # -------------------------------------------------------------------------------- events
    def on_task_event(self, event):
        self.events.append(("task", event[1]))

    def on_log_event(self, event):
        self.events.append(("log", event[1]))

    def drain_events(self, by_name: dict):
        while self.events:
            kind, msg = self.events.popleft()
            tag, _, name = str(msg.get("variant", "")).partition("/")
            if tag != self.run_id:  # another farm on the same scheduler, or an earlier run
                continue
            msg = dict(msg, variant=name)
            if kind == "log":
                log.log(msg["level"], "[%s] %s", msg["variant"], msg["msg"])
                continue
            tid = (msg["kind"], msg["variant"], msg["frame"])
            name = f"{msg['kind']}[{msg['variant']}" + (f" frame {msg['frame']}]" if msg["frame"] else "]")
            prev = self.started_keys.get(tid)
            self.started_keys[tid] = msg
            v = by_name.get(msg["variant"])
            if prev is None and v is not None and msg["kind"] == "simulate" and v.status == "pending":
                v.status, v.started, self.dirty = "running", time.perf_counter(), True
            if prev is None:
                log.debug("task %s started on worker %s (pid %s on %s)", name, msg["worker"], msg["pid"], msg["host"])
                continue
            if v is not None:
                v.retries += 1
                self.dirty = True
            lost = "" if prev["worker"] == msg["worker"] else f" (its worker {prev['worker']}, pid {prev['pid']}, died)"
            resume = (f"; resuming from the checkpoint of frame {msg['resume']}" if msg.get("resume") else
                      "; starting from the first frame" if msg["kind"] == "simulate" else "")
            log.warning("task %s retried on worker %s (pid %s on %s)%s%s", name, msg["worker"], msg["pid"],
                        msg["host"], lost, resume)

    # -------------------------------------------------------------------------------- progress
    def progress(self, force: bool = False):
        now = time.perf_counter()
        if not force and now - self.last_progress < self.opts.progress_every:
            return
        self.last_progress = now
        done = sum(v.status == "done" for v in self.variants)
        failed = sum(v.status == "failed" for v in self.variants)
        parts = []
        for v in self.variants:
            if v.status == "running":
                n = v.frames_total
                parts.append(f"{v.name}: " + ", ".join(f"{k} {len(d)}" for k, d in v.done.items()) + f" of {n}")
        log.info("farm: %d/%d variant(s) done, %d failed, %d running, %d waiting, %.0f s%s", done,
                 len(self.variants), failed, sum(v.status == "running" for v in self.variants),
                 sum(v.status == "pending" for v in self.variants), now - self.t0,
                 ("; " + "; ".join(parts)) if parts else "")

    # -------------------------------------------------------------------------------- run
    def run(self) -> None:
        from distributed import as_completed

        from . import simulate
        from .cache import StageDir
        from .stages import FRAME_STAGES, FrameJob, requested_frames, stage_keys

        by_name = {v.name: v for v in self.variants}
        self.client.subscribe_topic(TOPIC_TASK, self.on_task_event)
        self.client.subscribe_topic(TOPIC_LOG, self.on_log_event)
        ac = as_completed(loop=self.client.loop)
        futures = {}
        state = {}
        for v in self.variants:
            if v.status == "failed":
                continue
            try:
                frames = requested_frames(v.scene, _BakeLike(self.opts.frames))
            except PipelineError as exc:
                v.status, v.exit_code, v.message = "failed", exc.exit_code, str(exc)
                continue
            keys = stage_keys(v.scene)
            st = {"keys": keys, "frames": frames, "desc": None, "sim_done": None, "submitted": set(),
                  "pending": 0, "src": {},
                  "sim_path": os.path.join(v.cache, "simulate", keys["simulate"][0][:12]),
                  "import_path": os.path.join(v.cache, "import", keys["import"][0][:12])}
            st["fdirs"] = {s.name: StageDir(v.cache, s.name, keys[s.name][0], keys[s.name][1]) for s in FRAME_STAGES}
            state[v.name] = st
            v.frames_total = len(frames)
            v.status, v.submitted = "pending", time.perf_counter()  # "running" once its task starts
            fut = self.client.submit(simulate_task, v.scene, v.cache, frames.end, self.opts.threads,
                                     {k: val[0] for k, val in keys.items()}, f"{self.run_id}/{v.name}",
                                     self.opts.log_level,
                                     key=f"simulate-{v.name}-{os.getpid()}-{time.time_ns()}", pure=False,
                                     priority=10)
            futures[fut.key] = ("simulate", v, None)
            ac.add(fut)
        self.dirty = True
        self.write_json(force=True)

        def follow(v, st, force=False):
            """Submit the frame tasks of every new checkpoint in the requested range (the manifest is
            re-read only when it was replaced since the last look)."""
            try:
                sig = os.stat(os.path.join(st["sim_path"], "manifest.json"))
                sig = (sig.st_ino, sig.st_mtime_ns, sig.st_size)
            except OSError:
                sig = None
            if not force and st["desc"] is not None and sig == st.get("sig"):
                return
            st["sig"] = sig
            if st["desc"] is None:
                man = _read_json(os.path.join(st["import_path"], "manifest.json"))
                if not man or not man.get("complete"):
                    return
                from .geometry import SceneDesc

                st["desc"] = SceneDesc.load(st["import_path"])
            man = _read_json(os.path.join(st["sim_path"], "manifest.json"))
            if man is None:
                return
            sim_frames = man.get("frames", {})
            now_done = {int(f) for f in sim_frames if int(f) in st["frames"]}
            if now_done != v.done["simulate"]:
                v.done["simulate"] = now_done
                self.dirty = True
            if not self.opts.overlap and st["sim_done"] is None:
                return
            for f in st["frames"]:
                if f in st["submitted"]:
                    continue
                e = sim_frames.get(str(f))
                name = simulate.checkpoint_name(f)
                if not e or name not in e["files"]:
                    break  # frames appear in order; a later one cannot be there without this one
                if not _size_ok(os.path.join(st["sim_path"], name), e, name):
                    break
                src = e["files"][name]
                st["src"][f] = src
                st["submitted"].add(f)
                for stage in FRAME_STAGES:
                    if not stage.enabled(v.scene):
                        continue
                    kind, sd, out = stage.name, st["fdirs"][stage.name], stage.output(f)
                    if sd.frame_done(f, src=src):
                        v.done[kind].add(f)
                        continue
                    job = FrameJob(kind=kind, frame=f, checkpoint=os.path.join(st["sim_path"], name),
                                   checkpoint_sha=src, out=sd.file(out), scene=v.scene, lo=tuple(st["desc"].lo),
                                   dx=st["desc"].dx, key=sd.key)
                    fut = self.client.submit(frame_task, job, f"{self.run_id}/{v.name}", pure=False, priority=0,
                                             key=f"{kind}-{v.name}-{f}-{time.time_ns()}")
                    futures[fut.key] = (kind, v, f)
                    st["pending"] += 1
                    ac.add(fut)

        def finish(v, st):
            res = st["sim_done"]
            try:
                self.finalize(v, st)
            except PipelineError as exc:
                res = {"status": "failed", "exit_code": exc.exit_code, "message": str(exc)}
            except OSError as exc:
                res = {"status": "failed", "exit_code": 1, "message": f"{v.cache}: {exc}"}
            if res["status"] == "done" and st.get("frame_error"):
                res = st["frame_error"]
            v.status = "done" if res["status"] == "done" else "failed"
            v.exit_code, v.message = res.get("exit_code", 0), res.get("message", "")
            v.wall_s = time.perf_counter() - (v.started or v.submitted)
            if v.status == "done":
                log.info("farm: %s done in %.1f s (%d frames)", v.name, v.wall_s, v.frames_total)
            else:
                log.error("farm: %s failed (exit %s): %s", v.name, v.exit_code, v.message)
            self.dirty = True
            self.progress(force=True)

        def active():
            return [v for v in self.variants if v.name in state and v.status in ("pending", "running")]

        while active():
            self.drain_events(by_name)
            for v in active():
                follow(v, state[v.name])
            for fut in ac.next_batch(block=False) if not ac.is_empty() else []:
                kind, v, f = futures.pop(fut.key)
                st = state[v.name]
                if fut.status == "finished":
                    res = fut.result()
                elif fut.status == "cancelled":
                    res = {"status": "failed", "exit_code": 1, "message": f"{kind} task cancelled by the scheduler"}
                else:
                    res = _task_error(kind, v, f, fut.exception())
                fut.release()
                if kind == "simulate":
                    st["sim_done"] = res
                    follow(v, st, force=True)  # the last checkpoints (or all of them without overlap)
                    if res and res["status"] == "failed":
                        log.warning("farm: %s: simulation failed: %s", v.name, res["message"])
                else:
                    st["pending"] -= 1
                    if isinstance(res, dict):  # a frame task failed
                        st["frame_error"] = res
                    elif res is not None:
                        frame, name, digest, info = res
                        sd = st["fdirs"][kind]
                        sd.set_frame(frame, {name: digest}, src=st["src"][frame])
                        v.done[kind].add(frame)
                        log.debug("[%s] %s frame %d: %s", v.name, kind, frame, info)
                self.dirty = True
            for v in active():
                st = state[v.name]
                if st["sim_done"] is not None and st["pending"] == 0:
                    follow(v, st, force=True)
                    if st["pending"] == 0:
                        finish(v, st)
            self.write_json()
            self.progress()
            if active():
                time.sleep(0.1)
        self.drain_events(by_name)
        self.write_json(force=True)

    def finalize(self, v, st):
        """What ``marangoni bake`` does after its per-frame stages: top-level USD, bake.json."""
        from . import cache
        from .cache import StageDir
        from .stages import FRAME_STAGES, STAGES

        keys = st["keys"]
        res = st["sim_done"]
        frames = st["frames"]
        sim = StageDir(v.cache, "simulate", keys["simulate"][0], keys["simulate"][1])
        last = frames.start - 1
        while last + 1 <= frames.end and sim.frame_done(last + 1):
            last += 1
        if res["status"] != "done" and last < frames.start and not sim.frame_done(frames.start):
            return  # nothing simulated in range: a serial bake writes nothing either
        dirs = {"simulate": sim, **st["fdirs"]}
        for stage in FRAME_STAGES:
            if stage.finish is not None:
                stage.finish(v.scene, dirs, v.cache)
        scene = v.scene
        bake_doc = {"scene": os.path.abspath(scene.source) if os.path.exists(scene.source) else scene.source,
                    "name": scene.name, "keys": {s: keys[s][0] for s in STAGES}}
        cache.write_if_changed(os.path.join(v.cache, "bake.json"),
                               (json.dumps(bake_doc, indent=1, sort_keys=True) + "\n").encode())

    def stop(self, why: str, code: int):
        for v in self.variants:
            if v.status in ("running", "pending"):
                v.status, v.exit_code = "failed", code
                v.message = f"{why}; completed frames are kept and rerunning the farm resumes after them"
                if v.started is not None:
                    v.wall_s = time.perf_counter() - (v.started or v.submitted)
        self.dirty = True
        self.write_json(force=True)


def _write_plan_only(root, variants, opts):
    f = Farm(None, variants, opts, root, "none (no variant could start)")
    f.write_json(force=True)


@dataclass(frozen=True)
class _BakeLike:
    frames: object


def _read_json(path: str):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _size_ok(path: str, entry: dict, name: str) -> bool:
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        return False
    want = entry.get("sizes", {}).get(name)
    return want is None or want == size


def _task_error(kind, v, f, err) -> dict:
    what = f"{kind} task" + (f" of frame {f}" if f is not None else "")
    try:
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover
        KilledWorker = ()
    if isinstance(err, KilledWorker):
        msg = (f"{what}: its worker died every time it ran it ({err}); completed frames are kept: look for an "
               "out-of-memory kill in the worker logs, then rerun the farm to resume")
        return {"status": "failed", "exit_code": 1, "message": msg}
    if isinstance(err, PipelineError):
        return {"status": "failed", "exit_code": err.exit_code, "message": f"{what}: {err}"}
    log.debug("%s of %s raised", what, v.name, exc_info=err)
    return {"status": "failed", "exit_code": 1,
            "message": f"{what}: unexpected error on a worker: {type(err).__name__}: {err} (run 'marangoni bake "
                       f"{v.cache}/scene.toml --cache {v.cache} -v' to see it locally, or report it)"}


def table(variants: list) -> str:
    rows = [("variant", "status", "frames", "wall", "cache / message")]
    for v in variants:
        r = v.record()
        note = v.cache if v.status == "done" else (f"exit {v.exit_code}: {v.message}" if v.status == "failed"
                                                   else v.cache)
        rows.append((v.name, v.status, f"{r['frames_completed']}/{v.frames_total}", f"{v.wall_s:.1f} s", note))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}  {r[3]:>{w[3]}}  {r[4]}" for r in rows)


def farm(scene_args: list, wedge_args: list, opts: FarmOptions) -> tuple:
    """Plan, lock, connect, run; returns (exit code, variants). Raises on bad input (nothing runs)."""
    from .cache import CacheLock

    variants = plan(scene_args, wedge_args, opts.cache)
    if opts.threads < 1:
        raise FarmError(f"--threads-per-worker must be >= 1, got {opts.threads}")
    if opts.workers is not None and opts.workers < 1:
        raise FarmError(f"--workers must be >= 1, got {opts.workers}")
    if opts.frames is not None:
        from .stages import requested_frames

        for v in variants:
            if v.scene is not None:
                requested_frames(v.scene, _BakeLike(opts.frames))
    root = check_writable(opts.cache)
    import contextlib

    with FarmLock(root), contextlib.ExitStack() as locks:
        try:
            load_variants(variants)
        except OSError as exc:
            raise FarmError(f"--cache {opts.cache}: cannot write a variant's scene file ({exc}); fix the folder's "
                            "permissions or choose another --cache") from None
        for v in variants:
            if v.status == "failed":
                continue
            try:
                locks.enter_context(CacheLock(v.cache))
            except CacheLocked as exc:
                v.status, v.exit_code, v.message = "failed", exc.exit_code, str(exc)
            except OSError as exc:
                v.status, v.exit_code = "failed", EXIT_INPUT
                v.message = f"{v.cache}: cannot lock the variant's cache folder ({exc}); fix its permissions"
        for v in variants:
            if v.status == "failed":
                log.error("farm: %s: %s", v.name, v.message)
        if all(v.status == "failed" for v in variants):
            _write_plan_only(root, variants, opts)
            return EXIT_FAILED, variants
        client, cluster = connect(opts)
        try:
            where = opts.scheduler or (client.scheduler.address if cluster is None else f"LocalCluster "
                                       f"{client.scheduler.address}")
            workers = client.scheduler_info().get("workers", {})
            log.info("farm: %d variant(s) on %s (%d worker(s) now)", len(variants), where, len(workers))
            if client.scheduler_info().get("services", {}).get("dashboard"):
                log.info("farm: dashboard %s%s", client.dashboard_link, "" if cluster is None or _bokeh() else
                         " (its status pages need 'pip install bokeh>=3.1' in this environment)")
            if not workers:
                log.warning("farm: the scheduler has no workers yet; tasks wait until workers join")
            f = Farm(client, variants, opts, root, where)
            try:
                f.run()
            except KeyboardInterrupt:
                f.stop("farm interrupted (Ctrl-C)", 130)
                raise
            except PipelineError as exc:
                f.stop(f"farm stopped: {exc}", exc.exit_code)
                raise
            except Exception as exc:
                if type(exc).__name__ == "Terminated":  # pipeline.cli's SIGTERM
                    f.stop("farm terminated (SIGTERM)", 143)
                    raise
                f.stop(f"farm stopped: {type(exc).__name__}: {exc}", 1)
                log.debug("farm client error", exc_info=True)
                raise FarmLost(f"farm: lost the Dask scheduler or a task could not be submitted ({type(exc).__name__}: "
                               f"{exc}); completed frames are kept, rerun the same command to resume") from None
            except BaseException as exc:
                f.stop(f"farm terminated ({type(exc).__name__})", 143)
                raise
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=5)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=10)
    ok = all(v.status == "done" for v in variants)
    return (EXIT_OK if ok else EXIT_FAILED), variants


def _quiet_dask(record) -> bool:
    return record.levelno >= logging.WARNING or not record.name.startswith(("distributed", "tornado"))


def run_farm(args) -> int:
    """``marangoni farm`` entry point (argparse namespace from :func:`add_farm_parser`)."""
    from .scene import parse_frames

    frames = parse_frames(args.frames, "--frames") if args.frames else None
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    opts = FarmOptions(cache=args.cache, frames=frames, scheduler=args.scheduler, workers=args.workers,
                       threads=args.threads_per_worker, connect_timeout=args.connect_timeout, log_level=level,
                       overlap=not getattr(args, "no_overlap", False))
    if not opts.connect_timeout > 0:
        raise FarmError(f"--connect-timeout must be > 0 seconds, got {args.connect_timeout}")
    if level > logging.DEBUG:  # Dask's own INFO lines (scheduler, nannies) are noise on a farm terminal
        for h in logging.getLogger().handlers:
            h.addFilter(_quiet_dask)
    code, variants = farm(args.scenes, args.wedge, opts)
    print(table(variants), file=sys.stdout, flush=True)
    print(f"farm.json: {os.path.join(os.path.abspath(args.cache), FARM_JSON)}", file=sys.stdout)
    if code != EXIT_OK:
        failed = [v.name for v in variants if v.status == "failed"]
        log.error("farm: %d of %d variant(s) failed: %s (see farm.json for messages)", len(failed), len(variants),
                  ", ".join(failed))
    return code
