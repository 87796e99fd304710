"""solver.integrators.driver with the surface stage: frame stepping with surface tension (landing, retries, bad input)."""
import dataclasses

import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, InputError, Material, Model, Particles
from solver.integrators import driver
from solver.surface.surface_step import SurfaceStage, capillary_dt


pytestmark = pytest.mark.usefixtures("one_thread")


def _square(dt_max=0.05):
    dx = 1.0 / 32
    grid = GridSpec((0.0, 0.0), dx, (24, 24))
    c = np.full(2, 12 * dx)
    L = 8 * dx
    p = Particles.create(lattice(c - L / 2, c + L / 2, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=0.5),), gravity=(0.0, 0.0), walls=None,
                  dt_max=dt_max)
    return model, p, dx


@pytest.mark.parametrize("integrator", ["explicit", "implicit", "midpoint"])
def test_advance_lands_on_the_frame_with_equal_steps_and_conserves_momentum(integrator):
    model, p, dx = _square()
    k = 50.0    # capillary limit 9.9 ms at dx = 1/32 m
    st = driver.advance(model, p, 0.0, 1 / 24, integrator=integrator, stages=[SurfaceStage(k)])
    steps = [e for e in st.events if e["event"] == "surface_step"]
    assert len(steps) == st.steps and steps[0]["surface_particles"] > 0
    assert sum(e["dt"] for e in steps) == pytest.approx(1 / 24, rel=1e-12)
    assert max(e["dt"] for e in steps) == pytest.approx(min(e["dt"] for e in steps), rel=1e-12)
    if integrator == "explicit":   # bounded by half the capillary limit
        assert st.dt_max_used <= 0.5 * capillary_dt(1000.0, dx, k) * (1 + 1e-12)
    else:                          # only by the advection CFL and dt_max: far beyond it
        assert st.dt_max_used > 4 * capillary_dt(1000.0, dx, k)
        assert all("newton" in e for e in steps)
    P = (p.mass[:, None] * p.v).sum(0)
    assert np.abs(P).max() < 1e-9 * p.mass.sum() and np.abs(p.v).max() > 1e-4


def test_failed_implicit_solve_is_retried_with_half_the_step_and_logged():
    model, p, dx = _square(dt_max=0.05)
    model = dataclasses.replace(model, newton_max_iter=2, newton_tol=1e-9, newton_rtol=1e-6)
    st = driver.advance(model, p, 0.0, 0.05, integrator="implicit", stages=[SurfaceStage(1.0)])
    retries = [e for e in st.events if e["event"] == "retry"]
    assert st.retries == len(retries) >= 1 and "Newton did not converge" in retries[0]["reason"]
    assert st.dt_max_used <= 0.5 * retries[0]["dt"] * (1 + 1e-12)


def test_bad_input_is_named():
    model, p, _ = _square()
    with pytest.raises(InputError, match=r"surface tension k must be positive and finite \[N/m\], got 0.0"):
        driver.advance(model, p, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(0.0)])
    with pytest.raises(InputError, match=r"integrator must be one of explicit, implicit, midpoint, got 'rk4'"):
        driver.advance(model, p, 0.0, 0.01, integrator="rk4", stages=[SurfaceStage(1.0)])
    with pytest.raises(InputError, match=r"t1 > t0"):
        driver.advance(model, p, 0.01, 0.01, integrator="implicit", stages=[SurfaceStage(1.0)])
    empty = Particles.create(np.zeros((0, 2)), 1000.0, vol0=1e-4)
    with pytest.raises(InputError, match=r"particle set is empty"):
        driver.advance(model, empty, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(1.0)])


def _resting_ball(walls, collider=False):
    """3D ball of R = 5 dx resting on the floor wall (or on a collider plane 4 dx above it), its lowest
    particle layer on the support plane (where the wall / collider projection puts particles)."""
    from solver import Collider
    dx = 1.0 / 32
    grid = GridSpec.box((0.0,) * 3, (0.6, 0.6, 0.6), dx)
    R = 5 * dx
    floor = grid.walls_bounds()[0][2] + (4 * dx if collider else 0.0)
    c = np.array([0.3, 0.3, floor + R])
    x = lattice(c - R, c + R, dx / 2)
    x = x[np.linalg.norm(x - c, axis=1) < R]
    x[:, 2] += floor - x[:, 2].min()
    cols = ()
    if collider:
        h = dx / 2
        ax = np.arange(0.0, 0.6 + h / 2, h)
        X = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1)
        cols = (Collider(X[..., 2] - floor, (0.0,) * 3, h, boundary="separate", name="table"),)
    model = Model(grid, materials=(Material(bulk=1e4),), walls=walls, colliders=cols)
    return model, Particles.create(x, 1000.0, vol0=(dx / 2) ** 3), floor


@pytest.mark.parametrize("walls,collider", [("separate", False), (None, True)])
def test_contact_facets_are_dropped_and_every_split_particle_stays_inside(walls, collider):
    """A ball resting on a separating floor (or collider plane): the ghosted level set runs on through the
    support; the facets beyond it are liquid–solid contact, dropped (neutral 90° contact) but for the
    contact band's first cell (facets along the support, at most CONTACT_BAND level-set cells beyond
    it), and every remaining surface and balance particle lies above the support or in that band and
    inside the wall planes. A separating support gives the slip support's surface (the same bits)."""
    import dataclasses
    from solver.surface.surface_step import CONTACT_BAND, SurfaceOptions, make_surface
    from solver.surface.surface_particles import sample_surface
    model, p, floor = _resting_ball(walls, collider)
    dx = model.grid.dx
    band = CONTACT_BAND * dx / 2 + 1e-12
    raw = sample_surface(p.x, dx, per_cell=True, anchor=np.asarray(model.grid.origin))
    surf = make_surface(model, p, 1.0, 0.0, SurfaceOptions())
    assert (raw.s[:, 2] < floor).sum() > 0 and (surf.s[:, 2] < floor - band).sum() == 0
    below = surf.s[:, 2] < floor          # the band's facets, along the support; no bottom facet is kept
    assert np.abs(surf.n[below, 2]).max(initial=0.0) < 0.5 and (raw.n[raw.s[:, 2] < floor, 2] < -0.5).any()
    b = 2.0 * p.x[surf.parent] - surf.s
    assert b[:, 2].min() >= floor - band
    # only the bottom went: the top half keeps its free surface
    assert surf.s[:, 2].max() == raw.s[:, 2].max() and surf.dA.sum() > 0.7 * raw.dA.sum()
    # the same ball in free space keeps every facet
    free = Model(model.grid, materials=model.materials, walls=None)
    assert make_surface(free, p, 1.0, 0.0, SurfaceOptions()).n_surface == raw.n_surface
    # the slip support's surface
    slip = (dataclasses.replace(model, walls="slip") if not collider else
            dataclasses.replace(model, colliders=(dataclasses.replace(model.colliders[0], boundary="slip"),)))
    ref = make_surface(slip, p, 1.0, 0.0, SurfaceOptions())
    assert np.array_equal(ref.s, surf.s) and np.array_equal(ref.dA, surf.dA)


def test_a_material_with_surface_tension_brings_the_surface_stage_by_itself():
    """Material owns its k: the driver's default stages (solver.integrators.driver.scene_stages) give the same bits
    as the stage passed by hand; a solid with surface tension is refused with the fix."""
    model, p, dx = _square()
    q = p.copy()
    wet = dataclasses.replace(model, materials=(dataclasses.replace(model.materials[0], surface_tension=50.0),))
    st = driver.advance(wet, p, 0.0, 0.02, integrator="explicit")
    ref = driver.advance(model, q, 0.0, 0.02, integrator="explicit", stages=[SurfaceStage(50.0)])
    assert st.steps == ref.steps and [e["event"] for e in st.events] == ["surface_step"] * st.steps
    np.testing.assert_array_equal(p.x, q.x)
    assert driver.scene_stages(model) == []
    with pytest.raises(InputError, match=r"material 'steel': a solid has no surface tension .* make it kind"):
        Material(name="steel", kind="solid", mu=1e6, surface_tension=0.5)
    with pytest.raises(InputError, match=r"surface_tension must be non-negative and finite"):
        Material(surface_tension=-0.1)
