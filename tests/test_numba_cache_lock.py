"""One process at a time compiles into the shared Numba cache (``solver._serialize_compiles``):
processes compiling the same parallel kernels into one cache at once can leave it inconsistent, and
every later run segfaults (numba/numba#4807, #10128)."""
import os
import subprocess
import sys
import time

import solver

CHILD = r"""
import time, numpy as np
import solver
from solver.grid import boundary
x = np.zeros((4, 3)); v = np.ones((4, 3))
boundary.project_box(x, v, np.full(3, 0.1), np.full(3, 0.9), 1)
print(repr(time.time()), flush=True)
"""


def test_the_compile_hook_is_installed():
    from numba.core import dispatcher
    assert getattr(dispatcher.Dispatcher.compile, "_marangoni_serialized", False)


def test_a_second_process_waits_for_the_compile_lock(tmp_path):
    """While this process holds the cache folder's ``.compile.lock``, a second process that needs a kernel
    (a cold cache in ``NUMBA_CACHE_DIR``) does not get it: its kernel returns after the lock is let go."""
    import fcntl

    cache = tmp_path / os.path.basename(solver._source_keyed_cache_dir())
    cache.mkdir()
    fd = os.open(cache / ".compile.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=os.path.dirname(os.path.dirname(
        os.path.abspath(solver.__file__))))
    child = subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        time.sleep(3.0)
        assert child.poll() is None            # blocked on the lock (its import takes well under 3 s)
        released = time.time()
        fcntl.flock(fd, fcntl.LOCK_UN)
        out, err = child.communicate(timeout=300)
    finally:
        os.close(fd)
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    assert float(out.strip().splitlines()[-1]) >= released
    assert any(n.endswith(".nbi") for _, _, names in os.walk(cache) for n in names)   # and it filled the cache
