"""Thin colliders and the contact state.

A collider 2–3 cells thick (a plate, a ramp) has equal SDF samples through its middle, so the
interpolated gradient vanishes there. The collider sampler used to call such points "outside" (+inf):
the middle of the plate read as air, the wetted interface got facets around that pocket (inside the
plate, beyond the domain's interior), and a 3 mm water drop above a 0.9 mm plate at θ = 150° failed
its first step ("surface particles left the simulation domain"). And the ``wetted`` particle field
(:mod:`solver.surface.contact_state`), exported as a USD points primvar for shading wet patches.
"""
import math
import os

import numpy as np
import pytest

from conftest import lattice
from solver import Collider, GridSpec, Material, Model, Particles
from solver.surface import contact_state
from solver.surface.surface_step import SurfaceOptions, _sdf_sample, make_surfaces

pytestmark = pytest.mark.usefixtures("one_thread")

DX = 1e-3
K = 1.0


def plate_scene(theta, dim=3, thick=3, kind="liquid"):
    """A cap (hemisphere of R = 5 cells, 2D half-disc of R = 8) resting on a slip plate collider
    ``thick`` cells thick whose faces lie on grid nodes (its SDF sampled at dx: the samples through
    the middle of a 2- or 3-cell plate are all equal), walls off, zero gravity."""
    R = 5 if dim == 3 else 8
    n = 2 * R + 14
    grid = GridSpec((0.0,) * dim, DX, (n,) * (dim - 1) + (2 * R + 9 + thick,))
    bottom, top = 3 * DX, (3 + thick) * DX
    ax = [np.arange(grid.shape[a]) * DX for a in range(dim)]
    z = np.stack(np.meshgrid(*ax, indexing="ij"), -1)[..., -1]
    sdf = np.maximum(z - top, bottom - z)
    col = Collider(sdf, (0.0,) * dim, DX, boundary="slip", name="plate", contact_angle=theta)
    h = DX / 2
    c = np.array([n * DX / 2] * (dim - 1) + [top])
    x = lattice(np.r_[c[:-1] - R * DX, top], np.r_[c[:-1] + R * DX, top + R * DX], h)
    x = x[np.linalg.norm(x - c, axis=1) < R * DX]
    mat = Material(bulk=1e5, kind=kind, mu=1e5 if kind == "solid" else 0.0)
    model = Model(grid, materials=(mat,), gravity=(0.0,) * dim, walls=None, colliders=(col,))
    return model, Particles.create(x, 1000.0, vol0=h ** dim), bottom, top


def test_the_flat_middle_of_a_thin_plate_is_inside_it():
    """φ through a 3-cell plate: the multilinear interpolation of its samples (0, −1, −1, 0 cells: flat
    at −1 cell through the middle cell), never +inf; the gradient there is 0 (no direction), ±1 along
    z near the faces."""
    model, p, bottom, top = plate_scene(150.0)
    c = model.colliders[0]
    xc = (model.grid.shape[0] - 1) * DX / 2
    zs = np.linspace(bottom, top, 13)
    pts = np.stack([np.full_like(zs, xc), np.full_like(zs, xc), zs], 1)
    phi, g = _sdf_sample(c, pts, 0.0)
    assert np.isfinite(phi).all() and (phi <= 1e-15).all()
    np.testing.assert_allclose(phi, np.maximum(np.maximum(zs - top, bottom - zs), -DX), rtol=0, atol=1e-15)
    mid = np.abs(zs - (bottom + top) / 2) < 0.45 * DX
    assert (g[mid] == 0.0).all()
    assert np.abs(np.abs(g[~mid & (np.abs(zs - top) < 0.9 * DX), 2]) - 1.0).max() < 1e-12
    # outside the collider's grid: +inf, as before
    assert _sdf_sample(c, np.array([[xc, xc, 1.0]]), 0.0)[0][0] == np.inf


@pytest.mark.parametrize("dim,thick", [(3, 3), (3, 2), (2, 3)])
def test_a_drop_on_a_thin_plate_wets_only_its_top(dim, thick):
    """A cap on a thin 150° plate: every wetted facet lies on the plate's top face (within 1e-3 dx)
    with the normal along z, the same facets as on a plate 8 cells thick; before the fix the facets
    around the plate's "air" middle lay up to 2.5 cells below the top."""
    model, p, bottom, top = plate_scene(150.0, dim, thick)
    free, wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())
    assert wet.n_surface > 0
    assert np.abs(wet.s[:, -1] - top).max() < 1e-3 * DX
    assert np.abs(np.abs(wet.n[:, -1]) - 1.0).max() < 1e-9
    # the same wetted interface as on a thick plate (its SDF the same within a cell of the top)
    thick_model, q, _, top8 = plate_scene(150.0, dim, 8)
    _, ref = make_surfaces(thick_model, q, K, 0.0, SurfaceOptions())
    assert wet.n_surface == ref.n_surface
    up = np.eye(dim)[-1]
    np.testing.assert_allclose(wet.s - top * up, ref.s - top8 * up, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wet.dA, ref.dA, rtol=1e-9)
    # the free surface keeps above the plate's middle: nothing of it inside the plate but the contact band
    assert free.s[:, -1].min() > top - 1.01 * DX / 2


def test_wetted_marks_the_liquid_touching_a_support_and_never_a_solid():
    """``wetted``: 1 exactly on the particles within 0.6 dx of the plate's top (the lowest layer, ¼ dx
    above it), 0 elsewhere; the same block as a solid: all 0; on a box floor: the lowest layer."""
    model, p, bottom, top = plate_scene(90.0)
    w = contact_state.wetted(model, p, 0.0)
    assert w.dtype == np.int32 and w.sum() > 0
    np.testing.assert_array_equal(w, (p.x[:, 2] - top < 0.6 * DX).astype(np.int32))
    solid, q, _, _ = plate_scene(90.0, kind="solid")
    assert contact_state.wetted(solid, q, 0.0).sum() == 0
    melting = p.copy()
    melting.set_field("phase", (p.x[:, 2] - top < 0.3 * DX).astype(np.int32))   # the lowest layer solid
    assert contact_state.wetted(model, melting, 0.0).sum() == 0
    g = model.grid
    floor = g.walls_bounds()[0][2]
    onwall = Model(g, materials=model.materials, gravity=model.gravity, walls="slip")
    q = p.copy()
    q.x[:, 2] += floor - top
    np.testing.assert_array_equal(contact_state.wetted(onwall, q, 0.0), (q.x[:, 2] - floor < 0.6 * DX).astype(np.int32))


SCENE = """
[scene]
name = "bead"
frames = "1001-1003"
integrator = "implicit"

[domain]
lo = [-0.004, -0.004, 0.0]
hi = [0.004, 0.004, 0.0065]
dx = 0.0005
walls = "slip"

[solver]
newton_tol = 0.01
newton_rtol = 0.1

[[material]]
name = "water"
density = 1000.0
bulk = 2.0e4
viscosity = 0.01
surface_tension = 0.072

[[emitter]]
name = "drop"
box = [-0.0015, -0.0015, 0.0015, 0.0015, 0.0015, 0.0045]

[[collider]]
name = "plate"
box = [-0.004, -0.004, 0.0, 0.004, 0.004, 0.0015]
boundary = "slip"
contact_angle = 150

[surface]
enabled = false
"""


def test_a_bake_on_a_thin_plate_exports_the_wetted_primvar(tmp_path):
    """A 3 mm water cube (σ = 0.072 N/m) on a 1.5 mm (3-cell) plate at 150°, through the pipeline:
    it bakes (it failed its first step before the fix), and the USD points of every frame carry the
    int primvar ``wetted``, equal to the checkpoint's field (sorted by id) and 1 only on the layer
    within 0.6 dx of the plate's top; the emitted frame already has it."""
    from pxr import Usd, UsdGeom

    from pipeline.stages import BakeOptions, bake
    from pipeline.scene import load_scene
    from pipeline import usd_export
    from test_pipeline_surface_tension import final_state

    path = tmp_path / "bead.toml"
    path.write_text(SCENE)
    cache = str(tmp_path / "cache")
    bake(load_scene(str(path)), BakeOptions(cache=cache, threads=1))
    export = os.path.join(cache, "export")
    (sub,) = os.listdir(export)
    for f in (1001, 1003):
        p = final_state(cache, f)
        stage = Usd.Stage.Open(os.path.join(export, sub, f"points.{f}.usdc"))
        api = UsdGeom.PrimvarsAPI(UsdGeom.Points(stage.GetPrimAtPath(usd_export.POINTS)))
        pv = api.GetPrimvar("wetted")
        got = np.asarray(pv.Get(f))
        assert pv.GetTypeName() == "int[]"
        order = np.argsort(p.ids, kind="stable")
        np.testing.assert_array_equal(got, p.fields["wetted"][order])
        near = (p.x[:, 2] - 0.0015 < 0.6 * 0.0005).astype(np.int32)
        np.testing.assert_array_equal(p.fields["wetted"], near)
        assert 0 < got.sum() < got.size


def test_the_implicit_step_bound_keeps_a_free_fall_within_the_cfl_reach():
    """stable_dt: the largest dt with (max|v| + |g| dt) dt = cfl dx (dt_max above it; cfl dx / max|v|
    without gravity), so that no particle moves more than cfl dx in a step that starts at rest."""
    from solver.integrators.implicit import stable_dt
    grid = GridSpec((0.0, 0.0), 3e-4, (20, 20))
    for v in (0.0, 0.05, 0.5):
        m = Model(grid, materials=(Material(),), gravity=(0.0, -9.81), dt_max=1e-2)
        dt = stable_dt(m, v)
        assert (v + 9.81 * dt) * dt == pytest.approx(0.5 * 3e-4, rel=1e-12)
    assert stable_dt(Model(grid, materials=(Material(),), gravity=(0.0, 0.0), dt_max=1e-2), 0.05) == pytest.approx(
        0.5 * 3e-4 / 0.05, rel=1e-12)
    assert stable_dt(Model(grid, materials=(Material(),), gravity=(0.0, -9.81), dt_max=1e-4), 0.0) == 1e-4


def test_a_drop_falling_on_a_thin_plate_stays_out_of_it():
    """3D, physical water (σ = 0.072 N/m), dx = 0.3 mm, gravity, dt_max = 10 ms: a drop of radius 5
    cells released at rest 0.1 mm above a 5-cell plate (its SDF flat through the middle cell) lands on
    it within a frame; no particle ends inside the plate. With the speed at the step's start as the
    only bound, the first step was dt_max, 0.96 mm of free fall, and particles tunnelled into the flat
    middle, where they stayed (the settle scene's 90° control: 15 particles 0.7–0.84 mm deep)."""
    from solver.integrators import driver
    from solver.surface.surface_step import SurfaceStage
    dx = 3e-4
    n, R = 24, 5
    grid = GridSpec((0.0,) * 3, dx, (n, n, 24))
    z = np.stack(np.meshgrid(*[np.arange(s) * dx for s in grid.shape], indexing="ij"), -1)[..., -1]
    bottom, top = 3 * dx, 8 * dx
    col = Collider(np.maximum(z - top, bottom - z), (0.0,) * 3, dx, boundary="slip", name="plate")
    h = dx / 2
    c = np.array([n * dx / 2, n * dx / 2, top + 1e-4 + R * dx])
    x = lattice(c - R * dx, c + R * dx, h)
    x = x[np.linalg.norm(x - c, axis=1) < R * dx]
    p = Particles.create(x, 1000.0, vol0=h ** 3)
    model = Model(grid, materials=(Material(bulk=2e4, viscosity=1e-3, surface_tension=0.072),),
                  gravity=(0.0, 0.0, -9.81), walls="slip", colliders=(col,), dt_max=0.01,
                  newton_tol=0.01, newton_rtol=0.01)
    driver.advance(model, p, 0.0, 1 / 24, integrator="implicit", stages=[SurfaceStage(0.072)])
    assert p.x[:, 2].min() > top - 1e-9


def _water_drop_over_plate(gap_cells, theta=60.0):
    """A 1.4 mm water drop (σ = 0.072 N/m, gravity) on the particle lattice, its lowest layer
    ``gap_cells`` above a flat slip collider at contact angle θ [deg] (dx = 0.35 mm, the ramps scene's)."""
    from conftest import flat_collider
    dx, R = 0.35e-3, 1.4e-3
    grid = GridSpec.box((0.0, 0.0, 0.0), (6e-3, 6e-3, 6e-3), dx)
    c = np.array([3e-3, 3e-3, 3e-3])
    h = dx / 2
    x = lattice(c - R, c + R, h)
    x = x[np.linalg.norm(x - c, axis=1) < R]
    floor = x[:, 2].min() - gap_cells * dx
    plate = flat_collider(grid, floor, h, name="plate", contact_angle=theta)
    model = Model(grid, materials=(Material(bulk=2e4, viscosity=1e-3, surface_tension=0.072),), walls="slip",
                  colliders=(plate,), gravity=(0.0, 0.0, -9.81), newton_tol=0.01, newton_rtol=0.01)
    return model, Particles.create(x, 1000.0, vol0=h ** 3)


def test_a_drop_that_does_not_touch_a_collider_gets_no_ghosts_and_no_wetted_interface():
    """The ghosts' touch rule at colliders: a drop whose lowest layer is 0.86 cells above a 60° plate
    (within the ghosts' 2-cell reach, beyond TOUCH) is mirrored nowhere and wets nothing; resting on it
    (¼ cell above) it is mirrored and wets it. Its first implicit step (dt = 4.2 ms, 13 × the capillary
    limit) converges in 2 Newton iterations: with the wetted interface the ghosted level set bridged
    under it, Newton crawled 16 iterations into the slow-convergence guard."""
    from solver.integrators import driver
    from solver.integrators.implicit import ImplicitWorkspace
    from solver.surface.surface_step import SurfaceStage, contact_ghosts, ghost_reach
    for gap, touching in ((0.86, False), (0.25, True)):
        model, p = _water_drop_over_plate(gap)
        reach = ghost_reach(SurfaceOptions(), model.grid.dx)
        surf, wet = make_surfaces(model, p, 0.072, 0.0, SurfaceOptions())
        assert (contact_ghosts(model, p.x, reach, 0.0).shape[0] > 0) == touching
        assert (wet.n_surface > 0) == touching
    model, p = _water_drop_over_plate(0.86)
    st = SurfaceStage(0.072)
    st.begin(model, p, 0.0, 4.17e-3)
    rep = {}
    driver.step(model, p, 4.17e-3, 0.0, ImplicitWorkspace(model, p.n), "implicit", [st], rep)
    assert rep["newton"] <= 3
