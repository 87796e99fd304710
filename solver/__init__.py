"""Marangoni solver: implicit, momentum-conserving MPM numerics (NumPy + Numba only).

The solver never imports file-format libraries; the pipeline hands it plain arrays.
"""
import os as _os

import numba as _numba

# Numba's TBB layer slows down steadily over a run on these machines: tools/bench_threading.py measured
# 0.23 -> 5.4 ms per step within 2 s of a small 2D scene, while OpenMP stayed at 0.09 -> 0.08 ms
# (workqueue 0.61 ms). Prefer OpenMP unless the user chose a layer.
if "NUMBA_THREADING_LAYER" not in _os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in _os.environ:
    _numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
# OpenMP threads that spin at the end of each of a step's parallel regions starve their partner when
# another job holds a core: tools/bench_transfers.py measured a 2-thread step at 71-118 ms spinning and
# 10-18 ms passive on a loaded 2-core machine, and 0-9 % slower (7-9 % less CPU) on free cores.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _source_keyed_cache_dir() -> str:
    """Numba's on-disk cache folder for this package, keyed by a hash of every ``solver/**/*.py``.

    Numba invalidates a cached kernel only when its own file changes, so a kernel that calls an edited
    function of another module would load stale machine code. Keying the whole cache by the package's
    sources makes any edit recompile everything once (the first import after an edit; about a minute
    on two cores) and never run stale code. ``NUMBA_CACHE_DIR``, when set, is the base folder."""
    import hashlib

    here = _os.path.dirname(_os.path.abspath(__file__))
    h = hashlib.sha256()
    names = []
    for folder, dirs, files in _os.walk(here):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        names += [_os.path.relpath(_os.path.join(folder, f), here) for f in files if f.endswith(".py")]
    for name in sorted(names):
        h.update(name.encode())
        with open(_os.path.join(here, name), "rb") as f:
            h.update(f.read())
    base = _os.environ.get("NUMBA_CACHE_DIR") or _os.path.join(here, "__pycache__")
    return _os.path.join(base, "numba-" + h.hexdigest()[:12])


def _prune_old_cache_dirs(current: str, age_s: float = 3600.0) -> None:
    """Delete the cache folders of earlier source versions (``numba-*`` beside ``current``) untouched
    for ``age_s`` seconds, so edits do not pile up compiled code (best effort, errors ignored)."""
    import shutil
    import time

    base = _os.path.dirname(current)
    try:
        names = _os.listdir(base)
    except OSError:
        return
    for name in names:
        path = _os.path.join(base, name)
        try:
            if (name.startswith("numba-") and path != current and _os.path.isdir(path)
                    and time.time() - _os.path.getmtime(path) > age_s):
                shutil.rmtree(path, ignore_errors=True)
        except OSError:
            pass


def _serialize_compiles(cache_dir: str) -> None:
    """Let one process at a time compile or load a kernel into the shared cache ``cache_dir``: every
    ``Dispatcher.compile`` (a cache load, or a compile and its cache save) runs under an exclusive
    ``fcntl.flock`` on ``cache_dir/.compile.lock``, taken inside Numba's own (re-entrant, in-process)
    compiler lock and held across nested compiles.

    Why: processes that compile the same parallel kernels into one cache at once can leave its files
    inconsistent, and every later run that loads them segfaults (numba/numba#4807, #10128; seen here
    after an edit of the solver's sources with bakes and tests running side by side:
    ``tests/test_pipeline_bake.py``'s bakes died with SIGSEGV in ``transfer.sort_particles`` until the
    cache folder was deleted). A farm's first run on a new checkout starts several workers on a cold
    cache. Waiting costs little: a cold compile is paid once, a warm load holds the lock for
    milliseconds. Same-host processes only (flock across NFS clients is not relied on)."""
    import fcntl

    from numba.core import dispatcher
    from numba.core.compiler_lock import global_compiler_lock

    orig = getattr(dispatcher.Dispatcher, "compile", None)
    if orig is None or getattr(orig, "_marangoni_serialized", False):
        return
    state = {"depth": 0, "fd": -1}
    path = _os.path.join(cache_dir, ".compile.lock")

    def compile(self, sig):
        with global_compiler_lock:
            if state["depth"] == 0:
                try:
                    _os.makedirs(cache_dir, exist_ok=True)
                    fd = _os.open(path, _os.O_RDWR | _os.O_CREAT, 0o666)
                    fcntl.flock(fd, fcntl.LOCK_EX)
                    state["fd"] = fd
                except OSError:
                    state["fd"] = -1          # a read-only or missing folder: compile unlocked, as Numba does
            state["depth"] += 1
            try:
                return orig(self, sig)
            finally:
                state["depth"] -= 1
                if state["depth"] == 0 and state["fd"] >= 0:
                    fcntl.flock(state["fd"], fcntl.LOCK_UN)
                    _os.close(state["fd"])
                    state["fd"] = -1

    compile._marangoni_serialized = True
    dispatcher.Dispatcher.compile = compile


_numba.config.CACHE_DIR = _source_keyed_cache_dir()
_prune_old_cache_dirs(_numba.config.CACHE_DIR)
_serialize_compiles(_numba.config.CACHE_DIR)

from solver.errors import InputError, SolverError, StepFailure
from solver.state import Collider, GridSpec, Material, Model, Particles, StepStats

__version__ = "0.1.0"

__all__ = ["Collider", "GridSpec", "InputError", "Material", "Model", "Particles", "SolverError",
           "StepFailure", "StepStats", "__version__"]
