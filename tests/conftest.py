"""Shared fixtures and helpers: small particle blocks in 2D and 3D."""
import numpy as np
import pytest

from solver import GridSpec, Material, Model, Particles
from validation.caps import flat_collider  # noqa: F401  (the tests import it from here)


def lattice(lo, hi, spacing, jitter=0.0, seed=0):
    """Points on a cell-centred lattice filling the box [lo, hi] (d,), optionally jittered."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    axes = [lo[a] + (np.arange(int(round((hi[a] - lo[a]) / spacing))) + 0.5) * spacing for a in range(len(lo))]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))
    if jitter:
        pts += np.random.default_rng(seed).uniform(-jitter, jitter, pts.shape) * spacing
    return pts


def block(dim, lo, hi, dx, density=1000.0, ppc_axis=2, **kw):
    """Particles filling [lo, hi] at ppc_axis^d particles per cell."""
    h = dx / ppc_axis
    x = lattice(lo, hi, h)
    return Particles.create(x, density, vol0=h ** dim, **kw)


@pytest.fixture
def one_thread():
    """Numba on one thread for the test (restored after): tiny scenes on a shared 2-core machine run
    ~10x faster without OpenMP wake-ups. Use as ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import numba
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


@pytest.fixture(params=[2, 3], ids=["2d", "3d"])
def dim(request):
    return request.param
