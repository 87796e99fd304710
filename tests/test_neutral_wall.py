"""The neutral (90°) contact of a liquid resting on a box wall or a flat collider (issue 11).

Before: the smoothed particle level set closed the liquid with its own bottom contour just above the
wall plane (+0.05 dx for a volume-centred lowest layer ¼ dx above the plane), so no bottom facet was
dropped, the liquid–solid interface carried the full k and a zero-gravity drop beaded up and lifted
off the floor (θ = 153–158° after 0.1 s and rising, R = 10 cells). Now ghost particles mirrored across
the support (``solver.surface.surface_step.contact_ghosts``) let the contour run on through it and meet
it at 90°; the facets beyond the plane are dropped as before, except the first level-set cell of the
free surface's continuation (``CONTACT_BAND``), whose tension balances the end of the contour (without
it the cap settled at 93–95.5°). ``docs/validation/contact.md``.
"""
import math

import numba
import numpy as np
import pytest

from conftest import flat_collider, lattice
from solver import Collider, GridSpec, Material, Model, Particles
from solver.integrators import driver
from solver.surface.surface_step import SurfaceOptions, SurfaceStage, contact_ghosts, make_surface

pytestmark = pytest.mark.usefixtures("one_thread")

DX = 1.0e-3
K = 1.0


def _scene(shape="square", R=10, walls="slip", collider=False, dim=2, eta=2.0):
    """A liquid block (or half-disc) of the area of the 90° cap of radius R cells, resting on the floor
    wall (or on a collider plane 3 cells above it, box walls off), zero gravity, lowest particle
    layer at its volume-centred height ¼ dx above the support."""
    n = 3 * R + 12
    grid = GridSpec((0.0,) * dim, DX, (2 * n,) * (dim - 1) + (n,))
    floor = grid.walls_bounds()[0][-1] + (3 * DX if collider else 0.0)
    c = np.array([n * DX] * (dim - 1) + [floor])
    h = DX / 2
    if shape == "square":
        L = R * DX * (math.sqrt(math.pi / 2) if dim == 2 else (2 * math.pi / 3) ** (1 / 3))
        L = round(L / h) * h
        x = lattice(np.r_[c[:-1] - L / 2, floor], np.r_[c[:-1] + L / 2, floor + L], h)
    else:
        x = lattice(np.r_[c[:-1] - R * DX, floor], np.r_[c[:-1] + R * DX, floor + R * DX], h)
        x = x[np.linalg.norm(x - c, axis=1) < R * DX]
    cols = ()
    if collider:
        cols = (flat_collider(grid, floor, DX / 2, name="table"),)
        walls = None if walls == "slip" else walls
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=eta),), gravity=(0.0,) * dim, walls=walls,
                  colliders=cols, dt_max=2e-3)
    return model, Particles.create(x, 1000.0, vol0=h ** dim), floor


def cap_angle(model, p, floor):
    """(θ_ha, θ_fit, h, a) of a settled 2D/3D cap [deg, m]: θ_ha from tan(θ/2) = h/a with h the top
    and a the base radius of the particles padded by half their spacing; θ_fit from a least-squares
    circle/sphere through the free-surface facets more than 2 dx above the support (cos θ = −z_c/R_c)."""
    sp = DX / 2
    x = p.x
    y = x[:, -1]
    cen = (p.mass[:, None] * x).sum(0) / p.mass.sum()
    ht = y.max() - floor + sp / 2
    bot = y < max(floor, y.min()) + 1.01 * sp
    a = np.linalg.norm(x[bot, :-1] - cen[:-1], axis=1).max() + sp / 2
    th_ha = 2 * math.degrees(math.atan(ht / a))
    surf = make_surface(model, p, K, 0.0, SurfaceOptions())
    s = surf.s[surf.s[:, -1] > floor + 2 * DX]
    A = np.c_[2 * s, np.ones(len(s))]
    sol = np.linalg.lstsq(A, (s * s).sum(1), rcond=None)[0]
    cc = sol[:-1]
    Rc = math.sqrt(sol[-1] + cc @ cc)
    th_fit = math.degrees(math.acos(-(cc[-1] - floor) / Rc))
    return th_ha, th_fit, ht, a


def _settle(model, p, T, integrator="implicit"):
    driver.advance(model, p, 0.0, T, integrator=integrator, stages=[SurfaceStage(K)])


@pytest.mark.parametrize("dim,collider", [(2, False), (2, True), (3, False), (3, True)])
def test_a_volume_centred_bottom_layer_keeps_no_contact_facet(dim, collider):
    """The cause: without ghosts the level set's bottom contour of a block whose lowest layer sits ¼ dx
    above the floor lies at +0.05 dx, above the plane, so every bottom facet was kept (the whole
    liquid–solid interface carried k). With the ghosts no kept facet faces the floor and the contour
    meets the plane at 90° (the facets of the lowest level-set cell row are vertical)."""
    from solver.surface.surface_particles import sample_surface
    model, p, floor = _scene(collider=collider, dim=dim, R=10 if dim == 2 else 6)
    raw = sample_surface(p.x, DX, anchor=np.asarray(model.grid.origin), per_cell=dim == 3)
    down = raw.n[:, -1] < -0.7
    assert raw.s[down, -1].min() > floor and raw.dA[down].sum() > 0.5 * raw.dA.sum() / (2 * dim)  # the former bug
    surf = make_surface(model, p, K, 0.0, SurfaceOptions())
    assert (surf.n[:, -1] < -0.3).sum() == 0
    # kept beyond the support: only the first level-set cell of the side's continuation (h = dx/2)
    beyond = surf.s[:, -1] < floor
    assert beyond.sum() >= 2 and surf.s[:, -1].min() >= floor - DX / 2
    low = np.abs(surf.s[:, -1] - floor) < DX / 2
    assert np.abs(surf.n[low, -1]).max() < 0.1
    b = 2 * p.x[surf.parent] - surf.s
    assert b[:, -1].min() >= floor
    # the free surface away from the support is unchanged (to round-off: 3D marching cubes on a larger grid)
    top = raw.s[:, -1] > floor + 3 * DX
    assert surf.dA[surf.s[:, -1] > floor + 3 * DX].sum() == pytest.approx(raw.dA[top].sum(), rel=1e-6)
    # lifted off the support: no ghost, the same facets as before
    q = p.copy()
    q.x[:, -1] += 5 * DX
    assert contact_ghosts(model, q.x, 2 * DX, 0.0).shape[0] == 0


@pytest.mark.parametrize("shape,walls", [("square", "slip"), ("half", "slip"), ("square", "separate")])
def test_2d_drop_on_the_floor_settles_at_90_degrees(shape, walls):
    """Zero gravity, k = 1 N/m, η = 2 Pa s (Oh = 0.6), R = 10 cells, implicit, 0.6 s (~30 η R / k):
    θ within 3.5° of 90° (both estimators, measured 87.3–89.6° on slip floors, 91.7° / 93.4° on the
    separating floor, whose wetted contact holds: solver.terms.ContactHold; before the fix 153–158° after
    0.1 s and the drop lifting off), the area within 1 %, the lowest particle layer still on the floor."""
    model, p, floor = _scene(shape, walls=walls)
    A0 = float((p.vol0 * p.J).sum())
    _settle(model, p, 0.6)
    th_ha, th_fit, ht, a = cap_angle(model, p, floor)
    print(f"{shape} {walls}: theta h/a {th_ha:.1f}, fit {th_fit:.1f}, h {ht / DX:.2f} a {a / DX:.2f} cells")
    assert abs(th_ha - 90) < 3.5 and abs(th_fit - 90) < 3.5
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01
    assert p.x[:, 1].min() < floor + DX / 2


def test_2d_drop_on_a_flat_collider_settles_at_90_degrees():
    """The same block on a flat slip collider (SDF grid, box walls off): ghosts x − 2φ∇φ."""
    model, p, floor = _scene("square", collider=True)
    A0 = float((p.vol0 * p.J).sum())
    _settle(model, p, 0.6)
    th_ha, th_fit, ht, a = cap_angle(model, p, floor)
    print(f"collider: theta h/a {th_ha:.1f}, fit {th_fit:.1f}, h {ht / DX:.2f} a {a / DX:.2f} cells")
    assert abs(th_ha - 90) < 3.5 and abs(th_fit - 90) < 3.5
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01


def test_the_ghosted_surface_is_the_same_bits_on_one_and_two_threads():
    model, p, floor = _scene("square")
    q = p.copy()
    _settle(model, p, 0.02)
    before = numba.get_num_threads()
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    try:
        _settle(model, q, 0.02)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(p.x, q.x)
    np.testing.assert_array_equal(p.v, q.v)


@pytest.mark.slow
def test_3d_drop_on_a_slip_floor_settles_at_90_degrees():
    """3D, R = 6 cells (3375 particles), 0.3 s: measured 87.6° (h/a) and 90.2° (sphere fit), volume
    −0.35 % (the Laplace compression 2k/(Rλ)); ~2 min on one thread."""
    model, p, floor = _scene("square", R=6, dim=3)
    V0 = float((p.vol0 * p.J).sum())
    _settle(model, p, 0.3)
    th_ha, th_fit, ht, a = cap_angle(model, p, floor)
    assert abs(th_ha - 90) < 5 and abs(th_fit - 90) < 5
    assert abs(float((p.vol0 * p.J).sum()) / V0 - 1) < 0.01


@pytest.mark.parametrize("theta,walls,shape,T", [
    (90.0, "slip", "square", 0.6), (60.0, "slip", "half", 2.4), (120.0, "slip", "half", 2.4),
    (90.0, "separate", "square", 0.6), (60.0, "separate", "half", 2.4), (120.0, "separate", "half", 2.4)])
def test_2d_drop_under_gravity_against_the_young_laplace_profile(theta, walls, shape, T):
    """Gravity 9.81 m/s², k = 1 N/m, ρ = 1000 (Bond ρ g R² / k ≈ 1 at R = 10 cells of 1 mm), η = 2 Pa s,
    slip floor with contact angle θ: the settled height and the contact line's half-width
    (``validation.caps.contact_line_radius``: the level set's footprint on the floor) against the 2D
    Young–Laplace drop of the same area and θ (:func:`validation.young_laplace.sessile_drop`) within
    5 %. 90°: the square block of the 90° cap's area, 0.6 s (h +0.5 %, a −2.1 %). 60° and 120°: the
    90° cap (half-disc R = 10 cells), 2.4 s, whose contact line spreads (60°) or recedes (120°) to the
    drop's: measured (session 15) 60° h +1.0 %, a −2.3 %; 120° +0.4 %, −0.7 % (the same on the
    separating floor: the drop does not lift). From the square block a spreading line creeps: after 0.6 s
    a is −5.2 % (60°) and −5.9 % (120°), after 4 s −4.2 % and −3.3 %; the receding line of the
    half-disc is at −1.0 % by 1.2 s and stays (docs/validation/contact.md, "Drops under gravity").
    Until session 14 the test took a from the bottom particle row, ¼ dx above the floor, which reads
    wider than the footprint for θ > 90° and jumps by a few per cent as particles enter and leave it."""
    import dataclasses
    from validation.caps import contact_line_radius
    from validation.young_laplace import sessile_drop

    model, p, floor = _scene(shape, walls=walls)
    model = dataclasses.replace(model, gravity=(0.0, -9.81), contact_angle=theta)
    A0 = float((p.vol0 * p.J).sum())
    _settle(model, p, T)
    _th_ha, _th_fit, ht, a_row = cap_angle(model, p, floor)
    a = contact_line_radius(model, p, floor)
    ref = sessile_drop(A0, theta, 1000.0, 9.81, K)
    eh, ea = ht / ref["h"] - 1, a / ref["a"] - 1
    print(f"theta {theta} {walls}: h {ht / DX:.2f} (YL {ref['h'] / DX:.2f}) a {a / DX:.2f} (YL {ref['a'] / DX:.2f}; "
          f"bottom row {a_row / DX:.2f}) cells: {eh:+.1%}, {ea:+.1%}")
    assert abs(eh) < 0.05 and abs(ea) < 0.05


@pytest.mark.parametrize("dim", [2, 3])
def test_the_young_laplace_reference_is_the_cap_without_gravity_and_flattens_with_it(dim):
    """validation.young_laplace: g = 0 gives the circular / spherical cap (h = R (1 − cos θ), a = R sin θ)
    to 1e-6; with gravity the drop of the same size is lower and wider, more so at higher Bond number."""
    from validation.young_laplace import sessile_drop
    R = 1e-2
    for th in (60.0, 90.0, 120.0):
        t = math.radians(th)
        size = (R * R * (t - math.sin(t) * math.cos(t)) if dim == 2
                else math.pi / 3 * R ** 3 * (2 - 3 * math.cos(t) + math.cos(t) ** 3))
        cap = sessile_drop(size, th, 1000.0, 0.0, 1.0, dim)
        assert cap["h"] == pytest.approx(R * (1 - math.cos(t)), rel=1e-6)
        assert cap["a"] == pytest.approx(R * math.sin(t), rel=1e-6)
        lo = sessile_drop(size, th, 1000.0, 9.81, 1.0, dim)
        lower = sessile_drop(size, th, 1000.0, 4 * 9.81, 1.0, dim)
        assert lower["h"] < lo["h"] < cap["h"] and lower["a"] > lo["a"] > cap["a"]


@pytest.mark.slow
@pytest.mark.parametrize("theta,shape,T", [(90.0, "square", 0.4), (60.0, "half", 0.9), (120.0, "half", 0.6)])
def test_3d_drop_under_gravity_against_the_young_laplace_profile(theta, shape, T):
    """3D, R = 6 cells of 1 mm, k = 1 N/m (Bond ≈ 0.35), slip floor with contact angle θ under gravity:
    height and footprint radius (``validation.caps.contact_line_radius``) against the axisymmetric
    Young–Laplace drop of the same volume within 5 %. 90°: the cube of the 90° cap's volume (3375
    particles), 0.4 s; 60° / 120°: the hemisphere (3604 particles) spreading / receding, 0.9 / 0.6 s.
    Measured (session 15): 90° h +2.3 %, a −4.8 % (the footprint; the bottom particle row, this test's
    measure before, read +1.3 %, −0.9 %); 60° +0.7 %, −1.8 % (+1.2 %, −1.9 % with session 23's averaged
    wetting share, ``surface_step.wetting_share``); 120° +0.7 %, −1.5 %; ~1 min each. From
    the cube the spreading lines creep (60°: a −5.2 % after 0.4 s; 120°: −4.5 % after 1.2 s), and the
    90° case is at the edge of the 5 %: a −5.15 % at 0.6 s, −5.3 % at 0.8 s; from the hemisphere
    instead a −1.4 % but h +3.6 … +4.0 % over 0.3–0.9 s (the drop flattens only as far as its line
    spreads; the footprint measure reads −1.1 % on the lattice hemisphere itself)."""
    import dataclasses
    from validation.caps import contact_line_radius
    from validation.young_laplace import sessile_drop

    model, p, floor = _scene(shape, R=6, dim=3)
    model = dataclasses.replace(model, gravity=(0.0, 0.0, -9.81), contact_angle=theta)
    V0 = float((p.vol0 * p.J).sum())
    _settle(model, p, T)
    _th_ha, _th_fit, ht, _a_row = cap_angle(model, p, floor)
    a = contact_line_radius(model, p, floor)
    ref = sessile_drop(V0, theta, 1000.0, 9.81, K, dim=3)
    print(f"3D {theta}: h {ht / DX:.2f} (YL {ref['h'] / DX:.2f}) a {a / DX:.2f} (YL {ref['a'] / DX:.2f}) cells")
    assert abs(ht / ref["h"] - 1) < 0.05 and abs(a / ref["a"] - 1) < 0.05


@pytest.mark.parametrize("gap", [0.5, 1.0, 1.5])
def test_a_free_surface_just_below_a_wall_it_does_not_touch_has_one_sheet(gap):
    """A liquid layer whose free surface lies `gap` cells below the box's top wall (not touching it):
    the surface particles are its free surface alone, as with the wall far away. Before the ghosts
    were limited to touching liquid (surface_step.TOUCH), the level set bridged the gap to the liquid's
    mirror image across the wall and a second, downward sheet appeared just under it (gap 1 and 1.5:
    twice the area; gap 0.5: no surface at all)."""
    dx = 0.0025

    def sheet(gap):
        grid = GridSpec.box((0, 0, 0), (0.03, 0.03, 0.02), dx)
        lo, hi = grid.walls_bounds()
        h = dx / 2
        ax = [np.arange(lo[0] + h / 2, hi[0], h), np.arange(lo[1] + h / 2, hi[1], h),
              np.arange(lo[2] + h / 2, hi[2] - gap * dx, h)]
        x = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
        model = Model(grid, materials=(Material(surface_tension=0.07),), walls="slip")
        s = make_surface(model, Particles.create(x, 1000.0, vol0=h ** 3), 0.07, 0.0, SurfaceOptions())
        return s, x[:, 2].max()

    far, _ = sheet(3.5)
    s, ztop = sheet(gap)
    assert s.n_surface == far.n_surface > 0 and (s.n[:, 2] > -0.5).all()
    np.testing.assert_allclose(s.dA.sum(), far.dA.sum(), rtol=1e-6)   # 3e-8 measured (the side walls' corners)
    assert np.abs(np.median(s.s[s.n[:, 2] > 0.5, 2]) - ztop) < dx
