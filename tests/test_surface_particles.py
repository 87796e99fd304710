"""Surface particles: particle level set, marching squares / tetrahedra (against scikit-image and
analytic circles and spheres), nearest interior particle, per-particle k."""
import numpy as np
import pytest

from conftest import lattice
from solver import InputError
from solver.surface import surface_particles as sp

skimage_measure = pytest.importorskip("skimage.measure")


def _sdf_grid(dim, R, h, half):
    ax = np.arange(-int(half / h), int(half / h) + 1) * h
    X = np.stack(np.meshgrid(*[ax] * dim, indexing="ij"), -1)
    return np.linalg.norm(X, axis=-1) - R, np.full(dim, ax[0])


def test_marching_squares_matches_skimage_and_the_circle():
    dx = 0.01
    R = 10 * dx
    h = dx
    phi, origin = _sdf_grid(2, R, h, 0.14)
    s, n, dA = sp.marching_squares(phi, origin, h)
    # the same linear edge interpolation as skimage.measure.find_contours: identical total length
    ref = sum(np.linalg.norm(np.diff(c, axis=0), axis=1).sum() for c in skimage_measure.find_contours(phi, 0.0))
    assert dA.sum() / h == pytest.approx(ref, rel=1e-12)
    assert dA.sum() == pytest.approx(2 * np.pi * R, rel=1e-3)
    r = np.linalg.norm(s, axis=1)
    assert np.abs(r - R).max() < 0.05 * h
    assert (np.sum(n * s, axis=1) / r > 0.99).all()           # outward normals
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_marching_squares_saddle_and_nodes_on_the_contour():
    # a saddle cell: diagonal corners inside; the centre average decides the connection
    phi = np.array([[-1.0, 1.0], [1.0, -1.0]])
    s, n, dA = sp.marching_squares(phi, np.zeros(2), 1.0)
    assert s.shape == (2, 2) and np.allclose(dA, np.sqrt(0.5))
    # contour through a node: no zero-length segments
    phi = np.array([[0.0, 1.0, 1.0], [-1.0, 0.0, 1.0], [-1.0, -1.0, 0.0]])
    s, n, dA = sp.marching_squares(phi, np.zeros(2), 1.0)
    assert (dA > 0).all()


@pytest.mark.parametrize("h_over_dx", [1.0, 0.5])
def test_marching_tetrahedra_area_against_the_sphere_and_skimage(h_over_dx):
    """Measured: marching tetrahedra (6 Freudenthal tetrahedra per cube) gives the sphere's area to
    −0.26 % (h = dx) / −0.06 % (h = dx/2) at R = 10 dx, vs −0.32 % / −0.08 % for skimage's marching
    cubes, with about 2.9x as many triangles."""
    dx = 0.01
    R = 10 * dx
    h = h_over_dx * dx
    phi, origin = _sdf_grid(3, R, h, 0.12)
    s, n, dA, tri = sp.marching_tetrahedra(phi, origin, h)
    exact = 4 * np.pi * R * R
    assert dA.sum() == pytest.approx(exact, rel=3e-3)
    v, f, _, _ = skimage_measure.marching_cubes(phi, 0.0, spacing=(h, h, h))
    assert dA.sum() == pytest.approx(skimage_measure.mesh_surface_area(v, f), rel=2e-3)
    r = np.linalg.norm(s, axis=1)
    assert (np.sum(n * s, axis=1) / r > 0.99).all()
    # normals are the oriented triangle normals, areas half the cross product, s the centroids
    c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.allclose(0.5 * np.linalg.norm(c, axis=1), dA)
    assert np.allclose(c / np.linalg.norm(c, axis=1)[:, None], n)
    assert np.allclose(tri.mean(axis=1), s)
    # the triangulation is closed: every edge is shared by exactly two triangles
    key = np.round(tri / h * 1e6).astype(np.int64)
    edges = np.concatenate([np.stack([key[:, a], key[:, (a + 1) % 3]], 1) for a in range(3)])
    edges = np.sort(edges.view([("", np.int64)] * 3).reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()


@pytest.mark.parametrize("h_over_dx", [1.0, 0.5])
def test_marching_cubes_facets_give_the_sphere_with_outward_normals(h_over_dx):
    """The default 3D isosurface (scikit-image marching cubes, ``isocontour(method="auto")``): area
    within 0.4 % of 4πR² at R = 10 dx (measured −0.32 % / −0.08 %), the same surface as marching
    tetrahedra to 0.3 %, every normal outward, centroids within 0.1 h of the sphere."""
    dx = 0.01
    R = 10 * dx
    h = h_over_dx * dx
    phi, origin = _sdf_grid(3, R, h, 0.12)
    s, n, dA = sp.isocontour(phi, origin, h)
    assert dA.sum() == pytest.approx(4 * np.pi * R * R, rel=4e-3)
    assert dA.sum() == pytest.approx(sp.marching_tetrahedra(phi, origin, h)[2].sum(), rel=3e-3)
    r = np.linalg.norm(s, axis=1)
    assert (np.sum(n * s, axis=1) / r > 0.99).all() and (dA > 0).all()
    assert np.abs(r - R).max() < 0.1 * h
    t = sp.isocontour(phi, origin, h, method="marching_tetrahedra")
    assert t[0].shape[0] > 2 * s.shape[0]
    with pytest.raises(InputError, match="isosurface method must be one of"):
        sp.isocontour(phi, origin, h, method="dual")


def _filled_ball(dim, R, dx, shift=0.1234):
    c = np.full(dim, 0.5) + shift * dx
    pts = lattice(c - R - dx - shift * dx, c + R + dx - shift * dx, dx / 2)
    return pts[np.linalg.norm(pts - c, axis=1) < R], c


@pytest.mark.parametrize("dim", [2, 3], ids=["2d", "3d"])
def test_surface_of_a_particle_disc_or_ball(dim):
    """Particles filling a disc/ball of radius R = 10 dx at 2 per cell per axis: the smoothed level
    set's contour has the length/area of a circle/sphere of its mean radius R̄ within 1 % and R̄ is
    within 1.5 % of R; the union of spheres (r = dx/2) is bumpy: several % excess area."""
    dx = 0.01
    R = 10 * dx
    x, c = _filled_ball(dim, R, dx)
    out = {}
    for method in ("smooth", "union"):
        S = sp.sample_surface(x, dx, k=0.07, method=method)
        r = np.linalg.norm(S.s - c, axis=1)
        Rm = np.average(r, weights=S.dA)
        ideal = 2 * np.pi * Rm if dim == 2 else 4 * np.pi * Rm ** 2
        out[method] = (S.total_area() / ideal - 1, Rm / R - 1)
        assert (np.sum(S.n * (S.s - c), axis=1) > 0).mean() > 0.99
        # parents are the nearest particles
        sub = slice(None, None, max(1, S.n_surface // 200))
        d_parent = np.linalg.norm(S.s[sub] - x[S.parent[sub]], axis=1)
        d_all = np.min(np.linalg.norm(S.s[sub][:, None, :] - x[None, :, :], axis=-1), axis=1)
        assert np.allclose(d_parent, d_all, rtol=0, atol=1e-15)
    print(f"{dim}D area excess over the circle/sphere of mean radius, mean radius / R − 1: {out}")
    assert abs(out["smooth"][0]) < 0.01 and abs(out["smooth"][1]) < 0.015
    assert out["union"][0] > 0.02


def test_nearest_particle_matches_brute_force(dim):
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 1, (500, dim))
    x[:50] = x[50:100]                                     # duplicates: ties go to the lower index
    s = rng.uniform(-0.2, 1.2, (300, dim))
    got = sp.nearest_particle(x, s, 0.05)
    d = np.linalg.norm(s[:, None, :] - x[None, :, :], axis=-1)
    assert np.array_equal(got, np.argmin(d, axis=1))


def test_k_from_a_callable_of_position_and_time():
    s = np.array([[0.0, 0.0], [1.0, 2.0]])
    assert np.allclose(sp.evaluate_k(0.07, s), [0.07, 0.07])
    assert np.allclose(sp.evaluate_k(lambda s, t: 0.07 - 0.01 * s[:, 1] * t, s, 2.0), [0.07, 0.03])
    with pytest.raises(InputError):
        sp.evaluate_k(lambda s, t: np.full(len(s), np.nan), s)
    with pytest.raises(InputError):
        sp.sample_surface(np.zeros((3, 2)), 0.1, h=0.2)


def test_one_surface_particle_per_cell_keeps_the_area():
    """Ball of R = 10 dx, h = dx/2: merging the facets of each cut cube into one surface particle
    cuts the count 2x against marching cubes (measured 14828 -> 7418) and 6x against marching
    tetrahedra (44676 -> 7418) with the same total area and outward normals."""
    dx = 0.01
    x, c = _filled_ball(3, 10 * dx, dx)
    S1 = sp.sample_surface(x, dx)
    S2 = sp.sample_surface(x, dx, per_cell=True)
    assert S2.n_surface * 1.8 < S1.n_surface
    assert S2.total_area() == pytest.approx(S1.total_area(), rel=1e-12)
    assert np.allclose(np.linalg.norm(S2.n, axis=1), 1.0)
    r = np.linalg.norm(S2.s - c, axis=1)
    assert (np.sum(S2.n * (S2.s - c), axis=1) / r > 0.95).all()


def test_cell_normals_keep_each_facet_with_its_cells_merged_normal():
    """Ball of R = 10 dx, h = dx/2: ``cell_normal`` keeps every facet (its position and area) and gives
    it the normal of its level-set cell's merged surface particle (:func:`merge_facets_per_cell`), so
    per cell Σ dA_f (I − n nᵀ) is the merged particle's A (I − n nᵀ), spread over the facets."""
    dx = 0.01
    x, c = _filled_ball(3, 10 * dx, dx)
    S1 = sp.sample_surface(x, dx)
    S2 = sp.sample_surface(x, dx, cell_normal=True)
    S3 = sp.sample_surface(x, dx, per_cell=True)
    assert np.array_equal(S2.s, S1.s) and np.array_equal(S2.dA, S1.dA)
    assert np.allclose(np.linalg.norm(S2.n, axis=1), 1.0)
    assert not np.allclose(S2.n, S1.n)
    h = dx / 2
    o, _ = sp.level_set_grid(x, 2 * dx, h, 2 * h)          # the smoothed level set's grid (support 4 r)
    cell = np.floor((S2.s - o) / h).astype(np.int64)
    cm = np.floor((S3.s - o) / h).astype(np.int64)
    lut = {tuple(v): i for i, v in enumerate(cm)}
    j = np.array([lut[tuple(v)] for v in cell])
    assert np.allclose(S2.n, S3.n[j], atol=1e-12)
    assert np.bincount(j, S2.dA) == pytest.approx(S3.dA, rel=1e-12)
