"""Surface tension on separating supports (issue 11): the wetted contact holds.

A separating wall or collider (``walls = "separate"``, the default of scenes and of ``Model``) lets a
node's normal velocity point away from it. Under surface tension the capillary dipoles at the contact
line pulled the nodes under a drop off the floor, so separating supports kept the former treatment: no
ghosts, the full k on the liquid–solid interface, a drop that beads up as on a θ ≈ 150° wall.
Now the surface stage treats them as it treats slip supports (ghosts, contact band, wetted facets,
contact angles) and holds the normal velocity of the nodes under the liquid touching them
(:func:`solver.surface.contact_state.hold_masks`, :class:`solver.terms.ContactHold`; both integrators).
``docs/validation/contact.md`` has the measurements.
"""
import dataclasses

import numpy as np
import pytest

from conftest import flat_collider
from solver.integrators import driver
from solver.surface.contact_state import hold_masks
from solver.surface.surface_step import SurfaceOptions, SurfaceStage, ghost_reach
from validation.caps import DX, cap_scene

pytestmark = pytest.mark.usefixtures("one_thread")

REACH = ghost_reach(SurfaceOptions(), DX)          # the ghosts' reach of the default options


def test_the_hold_marks_the_nodes_under_the_touching_liquid_only():
    """The floor face marks the 3^d stencils of the particles within the ghosts' reach of the floor near a
    touching one; no other face, no hold for a drop 3 cells up, none on slip walls or for solids."""
    model, p, floor = cap_scene(90.0, 90.0, R=6, walls="separate")
    walls, cols = hold_masks(model, p, 0.0, REACH)
    assert cols is None and walls.shape == (4, int(np.prod(model.grid.shape)))
    assert walls[2].any() and not walls[[0, 1, 3]].any()             # −y is face 2: the floor
    held = np.stack(np.unravel_index(np.flatnonzero(walls[2]), model.grid.shape), axis=1)
    plane = round((floor - model.grid.origin[1]) / DX)
    base = p.x[p.x[:, 1] < floor + 0.6 * DX]
    # every node of the floor row under the bottom layer is held, and nothing above reach + stencil
    row = held[held[:, 1] == plane, 0] * DX + model.grid.origin[0]
    assert row.min() <= base[:, 0].min() and row.max() >= base[:, 0].max()
    assert held[:, 1].max() <= plane + 3
    q = p.copy()
    q.x[:, 1] += 3 * DX
    assert hold_masks(model, q, 0.0, REACH) is None
    assert hold_masks(dataclasses.replace(model, walls="slip"), p, 0.0, REACH) is None


def test_the_hold_marks_a_separating_collider():
    model, p, floor = cap_scene(90.0, 90.0, R=6, collider=True)
    (col,) = model.colliders
    model = dataclasses.replace(model, colliders=(dataclasses.replace(col, boundary="separate"),))
    walls, cols = hold_masks(model, p, 0.0, REACH)
    assert walls is None and cols.sum() > 0


@pytest.mark.parametrize("integrator,T", [("implicit", 0.05), ("explicit", 2e-3)])
@pytest.mark.parametrize("theta", [60.0, 90.0, 150.0])
def test_a_drop_resting_on_a_separating_floor_moves_as_on_a_slip_floor(theta, integrator, T):
    """A drop that wets the floor everywhere under it: every constrained node with mass lies in the
    hold, so the separating floor gives the slip floor's bits (zero gravity, R = 6 cells, from the
    cap of θ ± 15°, k = 1 N/m)."""
    runs = []
    for walls in ("slip", "separate"):
        model, p, floor = cap_scene(theta, theta + (15 if theta < 90 else -15), R=6, walls=walls)
        driver.advance(model, p, 0.0, T, 1, integrator=integrator, stages=[SurfaceStage(1.0)])
        runs.append(p)
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].v, runs[1].v)


def test_without_surface_tension_a_separating_floor_still_lets_the_liquid_go():
    """No surface stage, no hold: a block thrown up leaves the separating floor with its momentum and
    stays on a slip floor's nodes longer (the former behaviour, unchanged)."""
    lifted = {}
    for walls in ("slip", "separate"):
        model, p, floor = cap_scene(90.0, 90.0, R=6, walls=walls)
        p.v[:, 1] = 0.2
        driver.advance(model, p, 0.0, 0.01, 1, integrator="implicit")
        lifted[walls] = float(p.x[:, 1].min() - floor)
    assert lifted["separate"] > 1.5 * DX > lifted["slip"]


def test_a_contact_angle_on_a_separating_floor_moves_the_drop_towards_it():
    """60° and 120° on a separating floor (they were refused): from the 90° cap the drop spreads /
    beads up, as on a slip floor (``test_contact_angle.test_a_small_drop_moves_towards_its_contact_angle``)."""
    from validation.caps import cap_angle
    got = {}
    for theta in (60.0, 120.0):
        model, p, floor = cap_scene(theta, 90.0, R=6, walls="separate")
        driver.advance(model, p, 0.0, 0.2, 1, integrator="implicit", stages=[SurfaceStage(1.0)])
        got[theta] = cap_angle(model, p, floor)[0]
    assert got[60.0] < 80.0 and got[120.0] > 100.0


def test_the_users_water_drop_settles_on_the_default_floor_to_young_laplace(tmp_path):
    """Issue 11's user drop, coarser (``assets/scenes/floor_drop.toml``: 83 mm³ of water, σ = 0.072 N/m,
    η = 0.05 Pa s, released as a cube on the default separating floor, dx = 0.5 mm, 0.5 s), baked
    through the CLI: height and base radius within 5 % of the Young–Laplace drop of its volume at
    90° (measured 2.933 / 3.686 mm against 2.849 / 3.814 for the baked volume with the wall's traction of
    session 14, 2.92 / 3.65 mm before it; when separating walls lacked the contact treatment it beaded
    up to 3.95 / 2.50 mm), the drop on
    the floor, its mass exact."""
    from test_wetting_scenes import SCENES, _bake, _shapes
    from validation.young_laplace import sessile_drop

    scene = f"{SCENES}/floor_drop.toml"
    states = _bake(scene, str(tmp_path / "cache"))
    a, b = states[0], states[-1]
    assert b["mass"].sum() == pytest.approx(a["mass"].sum(), rel=1e-12)
    (shape, sel, vz), = _shapes(scene, [b])[0]
    ref = sessile_drop(float((b["vol0"] * b["J"]).sum()), 90.0, 1000.0, 9.81, 0.072, dim=3)
    h, a = shape["height"], shape["base"]
    print(f"h {h * 1e3:.3f} mm (YL {ref['h'] * 1e3:.3f}), a {a * 1e3:.3f} mm (YL {ref['a'] * 1e3:.3f})")
    assert abs(h / ref["h"] - 1) < 0.05 and abs(a / ref["a"] - 1) < 0.05
    assert shape["lift"] < 0.25e-3 and abs(vz) < 0.01


@pytest.mark.parametrize("integrator,T", [("implicit", 0.05), ("explicit", 2e-3)])
def test_a_drop_resting_on_a_separating_collider_moves_as_on_a_slip_one(integrator, T):
    """The collider branch of the hold (``ContactHold.collider_held`` / ``constrain_grid``): a 60° drop
    resting on a flat separating collider (walls off) gives the slip collider's bits."""
    runs = []
    for boundary in ("slip", "separate"):
        model, p, floor = cap_scene(60.0, 75.0, R=6, collider=True)
        (col,) = model.colliders
        model = dataclasses.replace(model, colliders=(dataclasses.replace(col, boundary=boundary),))
        driver.advance(model, p, 0.0, T, 1, integrator=integrator, stages=[SurfaceStage(1.0)])
        runs.append(p)
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].v, runs[1].v)
