"""The parallel surface-sampling kernels (solver/surface/surface_particles.py) give the same bits for 1 and 2
Numba threads and the same bits as the former serial kernels (validation/surface_serial_reference.py, a
frozen copy of the module before they ran in parallel): level sets, marching squares / tetrahedra,
the per-cell merge, the nearest-particle search and sample_surface as a whole; and one explicit
surface-tension step repeats bit for bit across thread counts."""

import numba
import numpy as np
import pytest

from conftest import lattice
from solver.surface import surface_particles as sp

from validation import surface_serial_reference as ref

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")


def same(a, b):
    """Bitwise equality of two arrays or tuples of arrays (shape, dtype and every bit, -0.0 included)."""
    if isinstance(a, tuple):
        return len(a) == len(b) and all(same(u, v) for u, v in zip(a, b))
    a = np.asarray(a)
    b = np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def at_threads(f, *threads):
    before = numba.get_num_threads()
    try:
        out = []
        for t in threads:
            numba.set_num_threads(t)
            out.append(f())
        return out
    finally:
        numba.set_num_threads(before)


def blob(dim, cells=6, dx=1.0 / 32, seed=1):
    """Particles of a jittered ball (radius ``cells`` dx) with a cube-shaped bump, 2 per cell per axis."""
    c = np.full(dim, 0.5)
    R = cells * dx
    x = lattice(c - R, c + R, dx / 2, jitter=0.3, seed=seed)
    rel = x - c
    keep = (np.linalg.norm(rel, axis=1) < R) | (np.abs(rel - 0.5 * R).max(axis=1) < 0.4 * R)
    return np.ascontiguousarray(x[keep]), dx


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ["smooth", "union"])
def test_level_set_bits_match_serial_for_1_and_2_threads(dim, method):
    x, dx = blob(dim)
    args = (x, 0.5 * dx, 0.5 * dx)
    kw = dict(method=method, anchor=np.zeros(dim))
    old = ref.particle_level_set(*args, **kw)
    one, two = at_threads(lambda: sp.particle_level_set(*args, **kw), 1, 2)
    assert same(one, old) and same(two, old)


def test_marching_squares_and_tetrahedra_bits_match_serial():
    x2, dx = blob(2)
    phi2, o2 = ref.particle_level_set(x2, 0.5 * dx, 0.5 * dx)
    old = ref.marching_squares(phi2, o2, 0.5 * dx)
    assert old[0].shape[0] > 50
    one, two = at_threads(lambda: sp.marching_squares(phi2, o2, 0.5 * dx), 1, 2)
    assert same(one, old) and same(two, old)
    x3, dx = blob(3)
    phi3, o3 = ref.particle_level_set(x3, 0.5 * dx, 0.5 * dx)
    old = ref.marching_tetrahedra(phi3, o3, 0.5 * dx)
    assert old[0].shape[0] > 500
    one, two = at_threads(lambda: sp.marching_tetrahedra(phi3, o3, 0.5 * dx), 1, 2)
    assert same(one, old) and same(two, old)
    # a level set with no zero crossing: empty outputs of the right shapes
    empty = at_threads(lambda: sp.marching_tetrahedra(np.ones((5, 5, 5)), o3, 0.5 * dx), 2)[0]
    assert same(empty, ref.marching_tetrahedra(np.ones((5, 5, 5)), o3, 0.5 * dx))


@pytest.mark.parametrize("iso", ["marching_cubes", "marching_tetrahedra"])
def test_per_cell_merge_and_nearest_particle_bits_match_serial(iso):
    x, dx = blob(3)
    h = 0.5 * dx
    phi, o = ref.particle_level_set(x, 0.5 * dx, h)
    s, n, dA = ref.isocontour(phi, o, h, method=iso)
    old = ref.merge_facets_per_cell(s, n, dA, o, h)
    one, two = at_threads(lambda: sp.merge_facets_per_cell(s, n, dA, o, h), 1, 2)
    assert same(one, old) and same(two, old)
    old_p = ref.nearest_particle(x, old[0], h)
    one, two = at_threads(lambda: sp.nearest_particle(x, old[0], h), 1, 2)
    assert same(one, old_p) and same(two, old_p)


@pytest.mark.parametrize("dim,per_cell", [(2, False), (3, True), (3, False)])
def test_sample_surface_bits_match_serial(dim, per_cell):
    x, dx = blob(dim, seed=2)
    kw = dict(k=0.07, anchor=np.zeros(dim), per_cell=per_cell)
    old = ref.sample_surface(x, dx, **kw)
    for new in at_threads(lambda: sp.sample_surface(x, dx, **kw), 1, 2):
        assert all(same(getattr(new, f), getattr(old, f)) for f in ("s", "n", "dA", "parent", "k"))


def test_explicit_surface_step_bits_match_across_threads():
    """Two explicit surface-tension steps of a small 3D drop: every particle array repeats bit for bit
    on 1 and 2 threads (the whole step, transfers included)."""
    from solver import GridSpec, Material, Model, Particles
    from solver.surface.surface_step import step

    dx = 1.5e-3
    grid = GridSpec((0.0,) * 3, dx, (16,) * 3)
    x, _ = blob(3, cells=4, dx=dx)
    x = x - 0.5 + 8 * dx
    p0 = Particles.create(x, 1000.0, vol0=(dx / 2) ** 3)
    model = Model(grid, materials=(Material(bulk=2e4, viscosity=1e-3),))

    def run():
        p = p0.copy()
        for i in range(2):
            p, info = step(model, p, 2e-4, i * 2e-4, 0.072)
        return tuple(getattr(p, k) for k in ("x", "v", "C", "J", "mass", "vol0"))

    one, two = at_threads(run, 1, 2)
    assert np.abs(one[1]).max() > 0
    assert same(one, two)
