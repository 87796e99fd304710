"""Shared fixtures and helpers: small particle blocks in 2D and 3D."""
import pytest

from solver import Particles
from validation.caps import flat_collider  # noqa: F401  (the tests import it from here)
from validation.drop import lattice  # noqa: F401  (the tests import it from here)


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
