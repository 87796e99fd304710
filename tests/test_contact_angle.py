"""Contact angles (issue 11): the wetted liquid–solid interface carries k_w = −k cos θ (Young).

``solver.surface.surface_step.wetting_facets`` (facets on the support where the ghosted level set is
inside the liquid, ``solver.surface.wetting``) and the linear wetting term ``solver.terms.Wetting``
(``solver.terms.energy_contact``); ``docs/validation/contact.md`` has the measurements.
"""
import dataclasses
import math
import types

import numpy as np
import pytest

from conftest import lattice
from solver import Collider, GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.integrators import driver
from solver.integrators.implicit import ImplicitWorkspace, Problem, solve
from solver import terms as T
from solver.surface.surface_step import (SurfaceOptions, SurfaceStage, _surface_with_ghosts, capillary_dt,
                                         contact_ghosts, make_surface, make_surfaces)
from validation.caps import DX, K, SESSILE_R, cap_angle, cap_scene, contact_angle_from_contact_line, flat_collider

pytestmark = pytest.mark.usefixtures("one_thread")

# ------------------------------------------------------------------------------------------------
# the wetted interface


@pytest.mark.parametrize("dim,collider", [(2, False), (2, True), (3, False)])
def test_the_wetted_interface_is_the_footprint_not_the_mirrored_cap(dim, collider):
    """A 90° cap (half-disc R = 10 cells, hemisphere R = 6) on a support of θ = 60°: the wetted facets'
    area is the footprint 2R / πR² (within 4 %), on the support, with the support's normal and
    k_w = −k cos θ; their balance particles lie on the liquid's side. The free surface's facets
    beyond the support (dropped, but for the band) are not the wetted interface: the ghosts are only
    the particles within the kernel reach of the support, so they are the contour of a mirrored strip,
    footprint plus the strip's ends, whose area grows with the reach (measured 2D: 21.9 / 23.9 mm at a
    reach of 2 / 3 dx for a 20 mm footprint)."""
    R = 10 if dim == 2 else 6
    model, p, floor = cap_scene(60.0, 90.0, R=R, dim=dim, collider=collider)
    free, wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())
    Rr = R * DX
    foot = 2 * Rr if dim == 2 else math.pi * Rr * Rr
    # (4 %: the box wall's sheared ghosts continue the support's 60°, not this 90° cap, so the wetted
    # region reaches a little beyond the footprint: measured +3.3 % in 3D)
    assert wet.dA.sum() == pytest.approx(foot, rel=0.04)
    assert np.abs(wet.s[:, -1] - floor).max() < (1e-12 if not collider else 0.01 * DX)
    assert np.abs(np.abs(wet.n[:, -1]) - 1).max() < 1e-9
    np.testing.assert_allclose(wet.k, -K * math.cos(math.radians(60.0)), rtol=1e-12)
    b = 2 * p.x[wet.parent] - wet.s
    assert b[:, -1].min() > floor
    # the mirrored side of the ghosted level set, for two ghost reaches
    g = model.grid
    area = []
    for reach in (2 * DX, 3 * DX):
        ghosts = contact_ghosts(model, p.x, reach, 0.0)
        raw, _, _ = _surface_with_ghosts(p.x, ghosts, DX, K, 0.0, DX / 2, DX / 2, "smooth", 2 * DX,
                                         np.asarray(g.origin), dim == 3)
        area.append(raw.dA[raw.s[:, -1] < floor - DX / 2].sum())
    print(f"footprint {foot:.4g}, wetted {wet.dA.sum():.4g}, mirrored side at reach 2 / 3 dx: {area[0]:.4g} / {area[1]:.4g}")
    perim = 2.0 if dim == 2 else 2 * math.pi * Rr
    assert area[0] > foot and area[1] - area[0] > 0.5 * perim * DX
    # at 90° (the default) no wetted facet: the neutral wall's surface, bit for bit
    neutral, wet90 = make_surfaces(Model(g, materials=model.materials, gravity=model.gravity, walls=model.walls,
                                         colliders=tuple(c.__class__(c.sdf, c.origin, c.spacing, boundary=c.boundary)
                                                         for c in model.colliders)),
                                   p, K, 0.0, SurfaceOptions())
    assert wet90.n_surface == 0
    # the ghosts are sheared by depth · cot θ (surface_step._shear_ghosts, _shear_collider_ghosts): the
    # contour changes only within the ghosts' reach of the support (elsewhere by < 1e-5 dx: 1e-17 m in 2D,
    # 1e-9 m in 3D, where the smoothed level set carries a little of it further)
    assert neutral.n_surface != free.n_surface or np.abs(neutral.s - free.s).max() > 1e-6 * DX
    far = 5 * DX     # the ghosts' reach (2 dx) + the kernel's support (2 dx) + a cell
    np.testing.assert_allclose(neutral.s[neutral.s[:, -1] > floor + far], free.s[free.s[:, -1] > floor + far],
                               rtol=0, atol=1e-5 * DX)


def test_the_wet_part_of_a_triangle_is_exact_for_the_linear_interpolant():
    """solver.surface.wetting.wet_part_of_triangles against a fine quadrature of the triangle (barycentric
    points of a 400-division lattice): the fraction and the centroid of where the linear interpolant of
    the corner values is negative, with none, one, two and three corners negative."""
    from solver.surface.wetting import wet_part_of_triangles

    tri = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]]] * 5)
    f = np.array([[1.0, 2.0, 0.5], [-0.5, 0.5, 1.0], [-1.0, 0.4, -0.3], [-1.0, -2.0, -0.1], [0.0, -1.0, 1.0]])
    frac, cen = wet_part_of_triangles(tri, f)
    m = 400
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    ok = i + j < m
    u, v = (i[ok] + 1 / 3) / m, (j[ok] + 1 / 3) / m      # the centroids of the lattice's upward triangles
    bary = np.stack([1 - u - v, u, v], axis=1)
    for r in range(len(f)):
        wet = bary @ f[r] < 0.0
        pts = bary @ tri[r]
        assert frac[r] == pytest.approx(wet.mean(), abs=3e-3)
        if wet.any():
            np.testing.assert_allclose(cen[r], pts[wet].mean(axis=0), atol=3e-3)
    assert frac[0] == 0.0 and frac[3] == 1.0


@pytest.mark.parametrize("theta,theta0", [(60.0, 75.0), (120.0, 105.0), (30.0, 45.0)])
def test_a_flat_collider_wets_as_the_box_floor(theta, theta0):
    """The wetted facets of a 3D lattice cap on a flat collider (its SDF's zero contour clipped by the
    level set, solver.surface.wetting.collider_facets) and on the box floor (the floor's node plane,
    wall_facets) are the same interface: the same count, area and mean and mean-square distance from the
    axis, to 1e-6 (measured 1e-8). Until session 21 the collider's 3D facets took a linear estimate of
    their wetted fraction: 792 facets against 812 and the area 1.2e-3 short at 60°, and the 3D 60° drop
    on the collider threw particles where the floor's did not (docs/validation/contact.md)."""
    out = []
    for collider in (False, True):
        model, p, floor = cap_scene(theta, theta0, dim=3, Rfinal=10.0, collider=collider)
        wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())[1]
        r = np.linalg.norm(wet.s[:, :2] - p.x[:, :2].mean(axis=0), axis=1)
        out.append((wet.n_surface, wet.dA.sum(), (wet.dA * r).sum() / wet.dA.sum(), (wet.dA * r * r).sum() / wet.dA.sum()))
    assert out[0][0] == out[1][0] > 100
    np.testing.assert_allclose(out[1][1:], out[0][1:], rtol=1e-6)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_drop_on_a_collider_against_a_box_wall_wets_only_inside_the_box(dim):
    """A liquid block on a flat 60° collider, touching the box's slip −x wall: the collider's wetted facets
    lie inside the walls (beyond a wall the level set is the ghosts' mirror image), and the implicit
    surface-tension step runs. Until session 21 the collider kept wetted facets up to 0.8 dx beyond the
    wall's plane, past the grid's interior, and the first step failed ("left the simulation domain"),
    2D and 3D; the settle scene failed so when a stray particle reached a side wall."""
    grid = GridSpec((0.0,) * dim, DX, (24,) * dim)
    lo, hi = grid.walls_bounds()
    floor = lo[-1] + 3 * DX
    x = lattice(np.r_[lo[0], [6 * DX] * (dim - 2), floor], np.r_[lo[0] + 5 * DX, [12 * DX] * (dim - 2), floor + 4 * DX],
                DX / 2)
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=1.0),), gravity=(0.0,) * dim, walls="slip",
                  colliders=(flat_collider(grid, floor, DX / 2, name="table", contact_angle=60.0),))
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** dim)
    wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())[1]
    assert wet.n_surface > 5 and wet.s[:, 0].min() > lo[0] and (wet.s[:, 0] < lo[0] + DX).any()
    driver.advance(model, p, 0.0, 2e-3, integrator="implicit", stages=[SurfaceStage(K)])
    assert np.isfinite(p.x).all() and p.x[:, 0].min() >= lo[0]


@pytest.mark.parametrize("dim,theta", [(2, 60.0), (3, 60.0), (2, 120.0)])
def test_a_lone_particle_on_a_wetting_support_does_not_wet_it(dim, theta, monkeypatch):
    """A particle alone on the floor 4 cells beyond the footprint of a cap of θ on a support of θ
    (2D radius 10 cells, 3D 6; the thin 30° caps lose their tips' facets too): on a
    wetting support (θ < 90°) no wetted facet lies under it (``surface_step.WET_FILL``: the liquid
    around its parent fills 1/36 (2D) or 1/216 (3D) of the 3^d cells, against 0.10 where the wetting
    starts) while the cap's own footprint keeps its facets at full wetting; without the rule the lone
    particle's ghosted blob wets the floor under it. On a non-wetting support (120°) its facets stay."""
    import solver.surface.surface_step as ss

    R = 10 if dim == 2 else 6
    model, p, floor = cap_scene(theta, theta, dim=dim, Rfinal=R)
    cen = p.x.mean(axis=0)
    edge = p.x[p.x[:, -1] < floor + DX / 2, 0].max()
    lone = cen.copy()
    lone[0], lone[-1] = edge + 4 * DX, floor + DX / 4
    q = Particles.create(np.vstack([p.x, lone]), 1000.0, vol0=p.vol0[0])

    def under_lone(fill):
        monkeypatch.setattr(ss, "WET_FILL", fill)
        _, wet = make_surfaces(model, q, K, 0.0, SurfaceOptions())
        near = np.linalg.norm(wet.s[:, :-1] - lone[:-1], axis=1) < 1.5 * DX
        return int(near.sum()), float(wet.dA[~near].sum()), float((wet.k * wet.dA)[~near].sum())

    n_rule, foot_rule, e_rule = under_lone(ss.WET_FILL)
    n_none, foot_none, e_none = under_lone((0.0, 0.0))
    assert n_none > 0                                   # the lone particle's blob wets the floor
    assert foot_rule == pytest.approx(foot_none, rel=1e-12)   # the cap's footprint is untouched
    assert e_rule == pytest.approx(e_none, rel=1e-12)         # and wets in full
    assert n_rule == (n_none if theta > 90 else 0)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_liquid_fill_is_continuous_and_reads_one_in_the_bulk(dim):
    """``surface_step._liquid_fill`` (the wetting's share of a facet, ``surface_step.WET_FILL``): a
    uniform lattice block (2 particles per cell and axis, J = 1) reads 1 at its interior particles; a
    lone particle reads 1/3^d of its own cell's fill (1/36 in 2D, 1/216 in 3D) wherever it sits; and a
    particle of the block's edge moved across a cell face by ±1e-7 cells changes every fill by less than
    1e-5 (continuous in the positions; the fill binned by the particle's cell, the rule until session
    16, jumped there by 1/6 in 2D and 1/12 in 3D)."""
    import solver.surface.surface_step as ss

    g = GridSpec((0.0,) * dim, DX, (16,) * dim)
    h = DX / 2
    x = lattice(np.full(dim, 4 * DX + h / 2), np.full(dim, 10 * DX), h)
    p = Particles.create(x, 1000.0, vol0=h ** dim)
    interior = np.flatnonzero((np.abs(x - 7 * DX) < 0.6 * DX).all(axis=1))   # 2.5 cells inside
    assert interior.size > 0
    np.testing.assert_allclose(ss._liquid_fill(g, p, interior), 1.0, rtol=1e-12)
    for at in (0.5, 0.27, 0.93):
        one = Particles.create(np.full((1, dim), (3 + at) * DX), 1000.0, vol0=h ** dim)
        assert ss._liquid_fill(g, one, np.array([0]))[0] == pytest.approx(0.5 ** dim / 3 ** dim, rel=1e-12)
    edge = int(np.argmax(x[:, 0]))           # a particle of the block's last column, on x = 10 dx
    rows = np.arange(p.n)

    def fills(shift):
        q = p.copy()
        q.x[edge, 0] = 10 * DX + shift * DX     # across the cell face x = 10 dx
        return ss._liquid_fill(g, q, rows)

    assert np.abs(fills(1e-7) - fills(-1e-7)).max() < 1e-5


@pytest.mark.parametrize("dim", [2, 3])
def test_the_wetting_share_does_not_jump_where_a_facet_changes_parent(dim):
    """``surface_step.wetting_share`` (``WET_SHARE_REACH``): a facet on the floor between the edge of a
    lattice block (shares 1) and a particle 1.5 cells beyond it (its fill 0.07 in 2D, 0.03 in 3D: share
    0) whose nearest
    particle switches from the edge particle to the outlier as the outlier moves 1e-7 cells: the share
    changes by less than 1e-5. The nearest particle's share (the rule until session 23) jumps there by
    1. Far inside the block the share is 1, and a facet under a lone particle 6 cells from
    the block takes its share, 0."""
    import solver.surface.surface_step as ss

    g = GridSpec((0.0,) * dim, DX, (20,) * dim)
    h = DX / 2
    lo = np.full(dim, 4 * DX + h / 2)
    lo[-1] = 3 * DX + h / 2                                  # the floor at z = 3 dx, the lowest layer ¼ dx up
    hi = np.full(dim, 10 * DX)
    hi[-1] = 5 * DX
    x = lattice(lo, hi, h)
    edge = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()) & np.isclose(x[:, -1], x[:, -1].min()))[0]
    out = x[edge].copy()
    out[0] += 1.5 * DX                                      # beyond the block's edge, on the lowest layer
    lone = x[edge].copy()
    lone[0] += 6 * DX
    xs = np.vstack([x, out, lone])
    p = Particles.create(xs, 1000.0, vol0=h ** dim)
    i_out, i_lone = p.n - 2, p.n - 1
    facet = x[edge].copy()
    facet[-1] = 3 * DX
    facet[0] += 0.75 * DX                                    # on the floor, halfway between edge and outlier
    share_edge = ss.fill_scale(ss._liquid_fill(g, p, np.array([edge])))[0]
    share_out = ss.fill_scale(ss._liquid_fill(g, p, np.array([i_out])))[0]
    assert share_edge == 1.0 and share_out == 0.0            # the two candidates' shares differ by 1

    def shares(shift):
        q = p.copy()
        q.x[i_out, 0] = out[0] + shift * DX                  # the outlier nearer (−) or farther (+) than the edge
        near = int(np.argmin(np.linalg.norm(q.x - facet, axis=1)))
        return ss.wetting_share(g, q, facet[None], np.array([near]))[0], near

    (a, na), (b, nb) = shares(-1e-7), shares(1e-7)
    assert {na, nb} == {edge, i_out}                         # the nearest particle switches
    assert abs(a - b) < 1e-5
    inner = x[np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1))].copy()
    inner[-1] = 3 * DX
    under = lone.copy()
    under[-1] = 3 * DX
    got = ss.wetting_share(g, p, np.vstack([inner, under]), np.array([0, i_lone]))
    assert got[0] == pytest.approx(1.0, abs=1e-12) and got[1] == 0.0


def test_a_thin_30_degree_drop_holds_together():
    """The 2D drop whose 30° cap has radius 30 cells (4 cells thick; :data:`SESSILE_R`) relaxing from
    45° on a slip floor, 0.6 s in 0.1 s segments: at every segment's end no particle moves faster than
    0.1 m/s and no particle of the bottom row lies more than 1.5 cells beyond the contact line (no
    foot). Without ``surface_step.WET_FILL`` (lone particles wetting the floor) a particle 2 cells
    ahead of the bottom row ran out at 0.6 m/s by 0.2 s and the drop broke up. With the continuous rule
    (session 16) the segment ends read 1.2–7.1 mm/s and the bottom row lies 0.2–0.35 cells inside the
    contact line (13.49 against 13.80 cells at 0.6 s); with the threshold on the binned fill before it,
    0.028 m/s at 0.1 s and at most 0.006 m/s after."""
    model, p, floor = cap_scene(30.0, 45.0, eta=1.0, Rfinal=SESSILE_R[30.0])
    t = 0.0
    for _ in range(6):
        driver.advance(model, p, t, t + 0.1, integrator="implicit", stages=[SurfaceStage(K)])
        t += 0.1
        vmax = float(np.linalg.norm(p.v, axis=1).max())
        cen = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
        a_cl = math.tan(math.radians(contact_angle_from_contact_line(model, p, floor)) / 2)
        a_cl = (p.x[:, -1].max() - floor + DX / 4) / a_cl      # the contact line's half-width
        bottom = np.abs(p.x[p.x[:, -1] < floor + 0.3 * DX, 0] - cen[0]).max()
        print(f"t {t:.1f} s: max speed {vmax:.4f} m/s, bottom row to {bottom / DX:.2f} cells, "
              f"contact line at {a_cl / DX:.2f}")
        assert vmax < 0.1
        assert bottom < a_cl + 1.5 * DX


@pytest.mark.parametrize("theta", [30.0, 60.0, 120.0, 150.0])
def test_the_contact_band_continues_the_free_surface_at_every_angle(theta, monkeypatch):
    """The lattice cap of θ on a slip wall of θ (radius 10 cells; 30°: 30 cells): the free surface goes
    on beyond the wall at both ends of the footprint as the contact band
    (:func:`solver.surface.surface_step.drop_contact`): on a non-wetting wall (θ > 90°, the ghosts
    continue the contour straight) each end's band is about h / sin θ long, the straight continuation
    across one level-set cell h = dx/2 (measured 0.60 / 0.82 dx against 0.58 / 1.0 dx at 120° / 150°),
    and the strip it is projected to (:data:`~solver.surface.surface_step.BAND_AREA`) is the cell's
    depth h (measured 1.000 h at both); on a wetting wall (once-sheared ghosts, the continuation bent
    towards the mirror image, the neutral limit on the band's normals) between 0.9 h and h / sin θ
    (1.00 / 1.03 h at 30° / 60°), and it is left as it is. With the neutral limit
    (:data:`~solver.surface.surface_step.BAND_NORMAL_NEUTRAL`) the band of 120° and 150° was empty."""
    from solver.surface import surface_step as ss
    model, p, floor = cap_scene(theta, theta, Rfinal=SESSILE_R.get(theta, 10.0))
    centre = float(p.x[:, 0].mean())

    def band_lengths():
        surf = make_surface(model, p, K, 0.0, SurfaceOptions())
        below = surf.s[:, -1] < floor
        left = below & (surf.s[:, 0] < centre)
        return float(surf.dA[left].sum()), float(surf.dA[below & ~left].sum())

    h = 0.5 * DX
    straight = h / math.sin(math.radians(theta))
    strip = band_lengths()
    monkeypatch.setattr(ss, "BAND_AREA", False)
    lo, hi = (0.75 * straight, 1.25 * straight) if theta > 90.0 else (0.9 * h, straight)
    for length, projected in zip(band_lengths(), strip):
        print(f"theta {theta}: band {length / h:.3f} h (straight {straight / h:.3f} h), projected {projected / h:.3f} h")
        assert lo < length < hi
        if theta > 90.0:
            assert abs(projected - h) < 0.02 * h
        else:
            assert projected == length
    monkeypatch.setattr(ss, "BAND_NORMAL", ss.BAND_NORMAL_NEUTRAL)
    if theta > 90.0:
        assert band_lengths() == (0.0, 0.0)


def test_a_face_that_the_liquid_does_not_touch_changes_nothing():
    """Per-face angles: 30° on the ceiling and the side walls, 90° on the floor; the drop touches only
    the floor, so the step is the neutral one, bit for bit."""
    model, p, floor = cap_scene(90.0, 90.0, R=6)
    faces = Model(model.grid, materials=model.materials, gravity=model.gravity, walls="slip", dt_max=2e-3,
                  contact_angle=(30.0, 30.0, 90.0, 30.0))
    assert faces.contact_angle == (30.0, 30.0, 90.0, 30.0)
    q = p.copy()
    driver.advance(model, p, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(K)])
    driver.advance(faces, q, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(K)])
    np.testing.assert_array_equal(p.x, q.x)
    np.testing.assert_array_equal(p.v, q.v)


# ------------------------------------------------------------------------------------------------
# the energy term


def _wetting_problem(theta, dim, seed=0):
    R = 8 if dim == 2 else 4
    model, p, floor = cap_scene(theta, 90.0, R=R, dim=dim)
    stage = SurfaceStage(K)
    stage.begin(model, p, 0.0, 1.0)
    dt = 2e-3
    ws = ImplicitWorkspace(model, p.n)
    q, terms, ctx = stage.before(model, p, dt, 0.0, ws, "implicit")
    wet = [t for t in terms if t.name == "wetting"]
    assert len(wet) == 1 and ctx[2].n_surface > 0
    prob = Problem(model, q, dt, 0.0, ws, T.material_terms(model) + terms)
    rng = np.random.default_rng(seed)
    v = prob.vstar + 0.05 * rng.normal(size=prob.vstar.shape)
    return prob, v, rng, wet[0], ctx[2]


@pytest.mark.parametrize("theta", [30.0, 150.0])
def test_wetting_gradient_and_hessian_product_match_finite_differences(dim, theta):
    """Ψ_w = Σ k_w dA [1 + dt tr((I − n nᵀ) ∇v̂)]: its gradient against central differences of the
    incremental potential; it is linear, so its Hessian product is zero and the gradient's central
    difference along any direction vanishes; at v̂ = 0 its value is k_w times the wetted area."""
    prob, v, rng, term, wet = _wetting_problem(theta, dim)
    g = np.zeros_like(v)
    term.add_gradient(prob, v, g)
    assert np.abs(g).max() > 0
    for _ in range(3):
        dv = rng.normal(size=v.shape)
        h = 1e-4
        fd = (term.value(prob, v + h * dv) - term.value(prob, v - h * dv)) / (2 * h)
        an = float((g * dv).sum())
        assert abs(fd - an) <= 1e-8 * np.abs(g).sum() * np.abs(dv).max(), (fd, an)
        g1, g2 = np.zeros_like(v), np.zeros_like(v)
        term.add_gradient(prob, v + h * dv, g1)
        term.add_gradient(prob, v - h * dv, g2)
        np.testing.assert_allclose(g1, g2, rtol=0, atol=1e-12 * np.abs(g).max())
        hv = np.zeros_like(v)
        term.add_hessp(prob, dv, hv)
        assert not hv.any()
    assert term.value(prob, np.zeros_like(v)) == pytest.approx(float((wet.k * wet.dA).sum()), rel=1e-12)
    # the whole problem with the term: gradient against central differences of E
    gt = prob.gradient(v)
    dv = rng.normal(size=v.shape)
    h = 1e-6
    fd = (prob.energy(v + h * dv) - prob.energy(v - h * dv)) / (2 * h)
    assert abs(fd - float((gt * dv).sum())) <= 1e-7 * np.abs(gt).sum() * np.abs(dv).max()


@pytest.mark.parametrize("theta", [30.0, 150.0])
def test_the_implicit_step_energy_never_rises_at_100x_the_capillary_limit(theta):
    """One implicit step at 100 × the capillary limit sqrt(ρ dx³/(2π k)) with the wetting term: E at
    every accepted Newton iterate never rises."""
    dt = 100 * capillary_dt(1000.0, DX, K)
    model, p, floor = cap_scene(theta, 90.0, R=8, dt_max=dt)
    stage = SurfaceStage(K)
    stage.begin(model, p, 0.0, 1.0)
    ws = ImplicitWorkspace(model, p.n)
    q, terms, ctx = stage.before(model, p, dt, 0.0, ws, "implicit")
    prob = Problem(model, q, dt, 0.0, ws, T.material_terms(model) + terms)
    trace = []
    solve(prob, trace)
    assert len(trace) >= 2
    assert np.all(np.diff(trace) <= 1e-12 * abs(trace[0]))


@pytest.mark.parametrize("theta", [30.0, 150.0])
def test_momentum_along_the_wall(theta):
    """Translation invariance: the wetting force (like Ψ_σ's) sums to zero over the nodes, so the
    wall-parallel momentum Σ m v_x of a drop on a slip floor is conserved to round-off per explicit
    step, and to the Newton tolerance per implicit step (newton_tol = 1e-8 cells: measured 5e-7 of
    Σ m |v_x|; the implicit solve's exact translation is applied only without walls)."""
    model, p, floor = cap_scene(theta, 90.0, R=6, newton_tol=1e-8)
    P0 = float(p.mass @ p.v[:, 0])
    q = p.copy()
    dtc = 0.5 * capillary_dt(1000.0, DX, K)
    for i in range(10):
        before = float(p.mass @ p.v[:, 0])
        driver.advance(model, p, i * dtc, (i + 1) * dtc, integrator="explicit", stages=[SurfaceStage(K)])
        after = float(p.mass @ p.v[:, 0])
        assert abs(after - before) <= 1e-12 * float(p.mass @ np.abs(p.v).sum(1))
    assert np.abs(p.v).max() > 1e-5       # the wetting force moves the liquid
    driver.advance(model, q, 0.0, 0.02, integrator="implicit", stages=[SurfaceStage(K)])
    assert abs(float(q.mass @ q.v[:, 0]) - P0) <= 1e-5 * float(q.mass @ np.abs(q.v[:, 0]))


@pytest.mark.parametrize("integrator", ["implicit", "midpoint"])
@pytest.mark.parametrize("theta,lo,hi,collider", [(60.0, 57.0, 63.0, False), (120.0, 116.0, 124.0, False),
                                                   (60.0, 57.0, 63.0, True)])
def test_a_small_drop_moves_towards_its_contact_angle(theta, lo, hi, collider, integrator):
    """Quick version of the sessile drop (2D, R = 6 cells, 0.4 s from a 90° cap): a wetting wall
    spreads it, a non-wetting one beads it, to within 3–4° of θ by the contact line's h/a
    (:func:`contact_angle_from_contact_line`) and the circle fit; the area within 1 %; the lowest layer
    stays on the floor. Measured with the wall's traction (session 14), contact line / fit: box wall
    60.4° / 60.8° at 60°, 119.7° / 119.8° at 120° (the bottom row's h/a 59.7° and 116.7°, low for
    θ > 90° where the row ¼ dx above the wall is wider than the footprint); a flat slip collider (walls
    off) 61.9° / 61.8° at 60°; the implicit midpoint rule (``integrator="midpoint"``) 59.9° / 60.4°,
    119.9° / 120.0°, on the collider 60.6° / 61.0° (its undamped modes leave particles at up to
    0.1–0.3 m/s: nothing damps them but the viscosity). Before the traction (the contact line's h from
    the particles' top then): 60.3° / 59.2°, 119.2° / 117.7°, collider 62.2° / 60.6°; with straight
    ghosts (before surface_step._shear_ghosts) the bottom row / fit read 66.2° / 64.2° and 119.4° /
    112.3° (collider: 66.3° / 64.3°)."""
    model, p, floor = cap_scene(theta, 90.0, R=6, collider=collider)
    A0 = float((p.vol0 * p.J).sum())
    driver.advance(model, p, 0.0, 0.4, integrator=integrator, stages=[SurfaceStage(K)])
    th_ha, th_fit = cap_angle(model, p, floor)
    th_cl = contact_angle_from_contact_line(model, p, floor)
    print(f"theta {theta}: h/a (bottom row) {th_ha:.1f}, contact line {th_cl:.1f}, fit {th_fit:.1f}")
    assert lo < th_cl < hi and lo < th_fit < hi
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01
    assert p.x[:, -1].min() < floor + DX / 2


# ------------------------------------------------------------------------------------------------
# the static balance (validation.contact_mode)

@pytest.mark.parametrize("theta,dim,collider", [
    pytest.param(th, d, c, id=f"{th:g}-{d}d-{'collider' if c else 'wall'}")
    for th in (60.0, 90.0, 120.0, 150.0) for d in (2, 3) for c in (False, True)])
def test_lattice_caps_balance_within_2_degrees_of_young(theta, dim, collider):
    """The generalized force of the volume-preserving affine mode (:mod:`validation.contact_mode`) on
    lattice caps of θ − 6° … θ + 6° (radius 10 cells, a slip floor of θ, the Laplace pressure) falls
    through zero within 2° of Young's θ, where the sessile drops settle (it predicted the 1.2 s runs
    within about 1°). Measured zeros, 2D / 3D: 60° 59.0 / 58.8, 90° 90.2 / 90.1, 120° 120.0 / 120.2,
    150° 148.8 / 149.1; without the band's projected area (:data:`~solver.surface.surface_step.BAND_AREA`,
    session 18) 150° read 147.9° / 147.7°, as the 3D drop settled (147.8° by its contact line). On a
    flat collider 3 cells above the floor the same figures (to 0.1°), since session 18's twice-sheared
    ghosts and band line on non-wetting colliders (before: 2D 119.5° and 147.6°, 3D 122.4° and 148.6°)
    and session 19's band line on every held collider (before: 3D 63.2° at 60° and 92.9° at 90°). At
    90° the total itself is zero to 0.005 k dx per unit of line at the 90° cap."""
    from validation.contact_mode import mode_power, zero_crossing
    angles = np.arange(theta - 6.0, theta + 6.5, 2.0)
    totals = []
    for th in angles:
        model, p, floor = cap_scene(theta, th, dim=dim, Rfinal=10.0, collider=collider)
        totals.append(mode_power(model, p, floor, K, (dim - 1) * K / (10.0 * DX))["total"])
    zero = zero_crossing(angles, totals)
    print(f"{dim}D {'collider' if collider else 'wall'} {theta}: zero at {zero:.2f} deg; totals {np.round(totals, 3).tolist()}")
    assert totals[0] > 0 > totals[-1]
    assert abs(zero - theta) < 2.0
    if theta == 90.0:
        assert abs(totals[3]) < 0.005


# ------------------------------------------------------------------------------------------------
# the sessile drop (slow tier)

SESSILE = {}
def _sessile(theta, dim=2):
    """The drop whose settled cap (θ) has radius 10 cells (:data:`SESSILE_R`), η = 1 Pa s, from the
    cap of θ ∓ 15° (the side of 90°; 105° for 90°), 1.2 s, 2D or 3D: (θ_ha, θ_fit, θ_cl [deg], relative
    area / volume change, max particle speed [m/s]), computed once per (θ, dim) (θ_cl:
    :func:`contact_angle_from_contact_line`)."""
    if (theta, dim) not in SESSILE:
        th0 = theta + 15.0 if theta <= 90 else theta - 15.0
        model, p, floor = cap_scene(theta, th0, eta=1.0, dim=dim, Rfinal=SESSILE_R.get(theta, 10.0))
        A0 = float((p.vol0 * p.J).sum())
        driver.advance(model, p, 0.0, 1.2, integrator="implicit", stages=[SurfaceStage(K)])
        assert np.isfinite(p.x).all()
        SESSILE[theta, dim] = cap_angle(model, p, floor) + (contact_angle_from_contact_line(model, p, floor),
                                                            float((p.vol0 * p.J).sum()) / A0 - 1,
                                                            float(np.linalg.norm(p.v, axis=1).max()))
    return SESSILE[theta, dim]


@pytest.mark.slow
@pytest.mark.parametrize("theta,lo,hi", [
    (30.0, 25.0, 36.0), (60.0, 57.0, 63.0), (90.0, 88.0, 92.0), (120.0, 118.0, 122.0), (150.0, 147.0, 151.0)])
def test_sessile_drop_2d_settles_in_the_measured_band(theta, lo, hi):
    """Zero gravity, slip floor, the drop of radius 10 cells relaxes from θ ∓ 15° to the measured band
    around θ by the contact line's h/a and by the circle fit, it has settled (every particle below
    2 cm/s) and the area is kept within 1 % (the Laplace compression k/(Rλ) only). Measured, θ_cl /
    θ_fit (the bottom row's h/a), with the wall's traction (``solver.terms.WallTraction``) and the band's
    k sin θ on non-wetting walls (``surface_step.BAND_SIN``, session 14): 60° → 59.5° / 59.7° (58.7°),
    90° → 90.2° / 90.3° (89.9°), 120° → 119.9° / 119.9° (118.8°), 150° → 148.7° / 149.1° (146.4°)
    with the band's projected area (``surface_step.BAND_AREA``, session 18; 119.8° / 119.9° and 149.0° /
    149.0° before it), max speed 0.8–4.1 mm/s, area −0.1 %; 30° (radius 30 cells) 32.4° / 33.1°, 9.8 mm/s with the
    continuous fill rule (``surface_step.WET_FILL``, session 16; 40.6° / 39.9° and 29 mm/s with the
    threshold on the binned fill before it, its tip cycling on and off, a strict xfail). Before them
    (the pressure strut along the floor, docs/validation/contact.md; θ_cl from the particles' top
    then): 60° → 60.8° / 59.1°, 90° → 88.7° /
    88.4°, 120° → 119.5° / 118.7°, 150° → 146.5° / 146.3°, 30° 37.1° / 35.3° (it broke up, 0.44 m/s,
    before ``surface_step.WET_FILL``). Before the contact band of non-wetting
    walls (``surface_step.BAND_NORMAL``, session 10): 120° → 121.9° / 121.2°, 150° → 144.5° / 145.1°;
    before the twice-sheared ghosts (``surface_step._shear_depths``): 120° → 118.5° / 117.8°, 150° →
    137.2° / 137.8° (1.6 s); with the drops of the 90° cap's area (radius 7.2 cells at 150°) 121.7° /
    117.7° and 132.1° / 135.6° by the bottom row / fit (docs/validation/contact.md, sessions 9 and 10)."""
    th_ha, th_fit, th_cl, dA, vmax = _sessile(theta)
    print(f"theta {theta}: h/a (bottom row) {th_ha:.2f}, contact line {th_cl:.2f}, fit {th_fit:.2f}, "
          f"area {dA:+.4f}, max speed {vmax * 1e3:.1f} mm/s")
    assert lo < th_cl < hi and lo < th_fit < hi
    assert vmax < 0.02
    assert abs(dA) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("theta", [
    pytest.param(30.0, marks=pytest.mark.xfail(strict=True, reason=(
        "34.6° / 34.2° (contact line / fit) after 1.2 s (32.4° / 33.1° with the nearest particle's wetting "
        "share, before session 23), and it does not settle: over 6 s from 45° it wanders "
        "between 31.9° and 35.8° (33.4° on average; the measure reads 30.6° on the exact cap), and from 20° it "
        "recedes into 31.5-33.0°, then grows a foot; "
        "loose tip particles swinging at up to 0.45 m/s, the floor's node rows out of balance by 0.02 k "
        "(static at 60°-150°); radius 45 and 60 cells no better; docs/validation/contact.md, session 17; "
        "session 22: the wetting ramp holds its tip at first, then its outermost particles leave the level set "
        "and roll; lower ramps throw particle pairs, a wider kernel breaks 150°; session 23: the resampled energy "
        "rises at its tip 30-50 times more than at 60-150° (a lens of level set around the outermost particle "
        "flickers; tools/resample_energy.py); session 24: its own pressure field holds it up, the bottom row "
        "frozen at -9 to -13 times its Laplace pressure (validation.contact_mode.running_balance); relaxing J "
        "(Model.j_relax = 1) holds its fit within 0.6 deg for 6 s but lets loose particles run at up to 0.35 m/s; "
        "session 25: the support rows' J relaxed by moving least squares (j_relax = 1, off by default) holds it "
        "within 2 deg for 6 s, but 3D contact lines lose particles and a hysteresis-pinned line does not hold"))),
    60.0, 90.0, 120.0, 150.0])
def test_sessile_drop_2d_within_2_degrees(theta):
    """Issue 11's criterion: the settled cap's angle from tan(θ/2) = h/a within 2° of θ at R ≥ 10 cells
    (the cap's own radius of curvature), a the contact line's half-width
    (:func:`contact_angle_from_contact_line`), and the circle fit likewise. Met at 60° (59.5° / 59.7°),
    90° (90.2° / 90.3°), 120° (119.9° / 119.9°) and 150° (148.7° / 149.1°, from 165° 150.2° / 150.5°,
    with the band's projected area of session 18; 149.0° / 149.0° and from 165° 149.1° / 149.3° before
    it; 146.5° / 146.3° before the wall's traction and the band's k sin θ of session 14); 30° reads 4.6° / 4.2° high after 1.2 s (34.6° / 34.2°; 32.4° / 33.1° before session 23's averaged
    wetting share, ``surface_step.wetting_share``) and does not settle (strict xfail). The bottom row's h/a is no
    criterion here: on a lattice cap of
    exactly 150° it reads 144.1°."""
    th_ha, th_fit, th_cl, dA, vmax = _sessile(theta)
    assert abs(th_cl - theta) < 2 and abs(th_fit - theta) < 2
    assert abs(dA) < 0.01


@pytest.mark.parametrize("theta,dim", [(120.0, 2), (150.0, 2)] + [
    pytest.param(60.0, 3, marks=pytest.mark.slow),
    pytest.param(90.0, 3, marks=pytest.mark.slow), pytest.param(150.0, 3, marks=pytest.mark.slow)])
def test_sessile_drop_on_a_flat_collider_within_2_degrees(theta, dim):
    """A collider holds the wall's angle: 2D, a flat slip collider 3 cells above the box
    floor (walls off), zero gravity, η = 1 Pa s, the drop whose settled cap has radius 10 cells from
    θ ∓ 15° (the side of 90°), one 1.2 s advance: the contact line's h/a and the circle fit within 2° of θ, settled (every
    particle below 2 cm/s), the area within 1 %. Measured (session 18: the collider's ghosts sheared
    twice and its band's normal limit as a box wall's, :func:`solver.surface.surface_step._shear_depths`,
    ``_collider_band_normal``): 120° → 119.92° / 119.94°, 0.8 mm/s; 150° → 149.06° / 149.42°, 1.8 mm/s,
    the box wall's figures. With the ghosts sheared once, as before, 117.25° / 117.52° at 29 mm/s and
    157.95° / 141.68° at 74 mm/s. 3D 150° (slow tier, ~18 min; the band line on the collider too):
    150.46° / 150.93° by the contact line / sphere fit, 4.8 mm/s, volume −0.2 %. 3D 90° (slow, from 105°,
    the band line on every held collider since session 19): 90.90° / 90.77°, 9.0 mm/s, the box wall's
    figures; 3D 60° (from 75°): 59.43° / 59.42°, 16.4 mm/s (3.5 min) with the averaged wetting share
    (``surface_step.wetting_share``, session 23), 59.50° / 59.63°, 7.9 mm/s before it, since the collider's 3D wetted facets
    are clipped exactly (session 21, ``solver.surface.wetting.wet_part_of_triangles``); before, with a
    linear estimate of their wetted fraction, particles ran out along the collider and left the grid at
    0.24 s (an xfail; 62.78° / 63.08° at 82.9 mm/s without the band line). The wetting and neutral cases
    start from the side of 90°, as :func:`_sessile`."""
    th0 = theta + 15.0 if theta <= 90 else theta - 15.0           # from the side of 90°, as :func:`_sessile`
    model, p, floor = cap_scene(theta, th0, eta=1.0, dim=dim, Rfinal=10.0, collider=True)
    A0 = float((p.vol0 * p.J).sum())
    driver.advance(model, p, 0.0, 1.2, integrator="implicit", stages=[SurfaceStage(K)])
    th_fit = cap_angle(model, p, floor)[1]
    th_cl = contact_angle_from_contact_line(model, p, floor)
    vmax = float(np.linalg.norm(p.v, axis=1).max())
    print(f"{dim}D collider {theta}: contact line {th_cl:.2f}, fit {th_fit:.2f}, max speed {vmax * 1e3:.1f} mm/s")
    assert abs(th_cl - theta) < 2 and abs(th_fit - theta) < 2
    assert vmax < 0.02
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("theta", [
    pytest.param(30.0, marks=pytest.mark.xfail(reason=(
        "the 3D drop whose settled cap has radius 30 cells (4 cells thick) throws particles: after the one "
        "1.2 s advance one moves at 302 mm/s and the surface's top and the fit read 85.9° / 152.5° (session "
        "17; 83.4° / 151.7° and 210 mm/s with session 23's averaged wetting share); in 0.6 s segments 34.7° / "
        "33.8° with a foot (the bottom row at 20.9°) and 265 mm/s (session 16); docs/validation/contact.md"))),
    60.0, 90.0, 120.0, 150.0,
])
def test_sessile_drop_3d_within_2_degrees(theta):
    """Issue 11's criterion in 3D: the drop whose settled cap has radius 10 cells on a slip floor, zero
    gravity, η = 1 Pa s, from θ ∓ 15°, 1.2 s: the angle from tan(θ/2) = h/a with a the footprint's
    radius and h the surface's height (:func:`contact_angle_from_contact_line`) and the sphere fit within
    2° of θ, the drop settled (every particle below 2 cm/s) and the volume kept within 1 %. Measured
    with the wall's traction, the band's k sin θ and the band line (session 14; contact line / fit,
    bottom row's h/a, max speed, volume −0.2 %, one 1.2 s advance): 90° → 90.90° / 90.77° (89.46°),
    8.7 mm/s; 120° → 120.02° / 120.07° (118.30°), 7.1 mm/s and 150° → 150.04° / 150.38° (144.21°),
    5.2 mm/s with the band's projected area (``surface_step.BAND_AREA``, session 18; 119.97° / 119.98°
    and 147.76° / 148.06°, an xfail, before it); 60° → 59.60° / 59.73° (55.08°), 12.5 mm/s with the wetting share averaged
    around each facet (``surface_step.wetting_share``, session 23; 59.64° / 59.76° (56.26°), 14.1 mm/s with
    the nearest particle's share), 59.59° / 59.19° and 74.5 mm/s before the continuous fill rule
    (``surface_step.WET_FILL``, session 16; an xfail), though lone
    particles by the contact line still reach 139 mm/s during the run. Lattice caps of exactly θ read 60.85° /
    59.72°, 90.00° / 90.11°, 120.30° / 120.09°, 148.84° / 150.35°. Before (docs/validation/contact.md;
    h from the particles' top): 90° 91.6° / 90.4°, 120° 123.2° / 122.5° (the band's line tension),
    60° 62.2° / 60.0° with a foot (31.0°), 150° 148.9° / 147.2° at 66 mm/s. 30° runs the drop whose
    settled cap has radius 30 cells (:data:`SESSILE_R`; at radius 10 cells the 3D wedge is under 3 cells
    thick), an xfail: after the one 1.2 s advance a particle moves at 302 mm/s and the surface's top and
    the fit read 85.9° / 152.5° (the bottom row 61.4°, session 17); in 0.6 s segments it held together
    at 34.7° / 33.8° with a foot and 265 mm/s (session 16). ~5–15 min per angle, ~16 min at 30°."""
    th_ha, th_fit, th_cl, dV, vmax = _sessile(theta, dim=3)
    print(f"3D theta {theta}: h/a (bottom row) {th_ha:.2f}, contact line {th_cl:.2f}, fit {th_fit:.2f}, "
          f"volume {dV:+.4f}, max speed {vmax * 1e3:.1f} mm/s")
    assert abs(th_cl - theta) < 2 and abs(th_fit - theta) < 2
    assert vmax < 0.02
    assert abs(dV) < 0.01


# ------------------------------------------------------------------------------------------------
# bad input


def test_bad_contact_angles_are_refused_with_the_reason():
    g = GridSpec((0.0, 0.0), DX, (20, 20))
    for bad in (0.0, 180.0, -5.0, 200.0, float("nan")):
        with pytest.raises(InputError, match="strictly between 0 and 180"):
            Model(g, walls="slip", contact_angle=bad)
    with pytest.raises(InputError, match="one number or 4"):
        Model(g, walls="slip", contact_angle=(60.0, 60.0))
    with pytest.raises(InputError, match="sticky support holds the liquid"):
        Model(g, walls="sticky", contact_angle=60.0)
    with pytest.raises(InputError, match="no liquid material"):
        Model(g, walls="slip", materials=(Material(kind="solid", mu=1e4),), contact_angle=60.0)
    sdf = np.ones((4, 4))
    with pytest.raises(InputError, match="collider 'c'.*sticky"):
        Collider(sdf, (0.0, 0.0), DX, boundary="sticky", name="c", contact_angle=45.0)
    with pytest.raises(InputError, match="collider 'c': contact_angle"):
        Collider(sdf, (0.0, 0.0), DX, boundary="slip", name="c", contact_angle=180.0)
    assert Model(g, walls="sticky", contact_angle=90.0).contact_angle == (90.0,) * 4


@pytest.mark.slow
@pytest.mark.parametrize("theta", [10.0, 170.0])
def test_stability_at_100x_the_capillary_limit(theta):
    """θ = 10° spreading and 170° beading at dt = 100 × the capillary limit (k = 1 N/m, dx = 1 mm,
    2D R = 8 cells, 30 steps): finite, the area within 1 %, the drop moving the right way."""
    dt = 100 * capillary_dt(1000.0, DX, K)
    model, p, floor = cap_scene(theta, 90.0, R=8, dt_max=dt)
    A0 = float((p.vol0 * p.J).sum())
    a0 = np.ptp(p.x[p.x[:, -1] < floor + DX / 2, 0])
    driver.advance(model, p, 0.0, 30 * dt, integrator="implicit", stages=[SurfaceStage(K)])
    assert np.isfinite(p.x).all() and np.isfinite(p.v).all()
    assert abs(float((p.vol0 * p.J).sum()) / A0 - 1) < 0.01
    bot = p.x[:, -1] < floor + DX / 2
    a1 = np.ptp(p.x[bot, 0]) if bot.any() else 0.0
    assert (a1 > a0) if theta < 90 else (a1 < a0)


def _toml(tmp_path, domain="", collider="", material='surface_tension = 0.07'):
    text = f"""
[domain]
lo = [0, 0, 0]
hi = [0.02, 0.02, 0.02]
dx = 0.001
{domain}

[[material]]
name = "water"
{material}

[[emitter]]
box = [0.005, 0.005, 0.0, 0.015, 0.015, 0.01]
{collider}
"""
    path = tmp_path / "drop.toml"
    path.write_text(text)
    return str(path)


def test_scene_contact_angles_parse_and_reach_the_model(tmp_path):
    """[domain] contact_angle: one number, 6 numbers or a table of faces; into the solver's Model."""
    from pipeline.scene import load_scene
    from pipeline import simulate

    sc = load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = 60'))
    assert sc.domain.contact_angle == (60.0,) * 6
    sc = load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = [90, 90, 90, 90, 30, 120]'))
    assert sc.domain.contact_angle == (90.0,) * 4 + (30.0, 120.0)
    sc = load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = { "-z" = 45, default = 100 }'))
    assert sc.domain.contact_angle == (100.0,) * 4 + (45.0, 100.0)
    assert load_scene(_toml(tmp_path)).domain.contact_angle is None

    desc = types.SimpleNamespace(lo=np.zeros(3), hi=np.full(3, 0.02), dx=0.001)   # what build_model reads
    sc = dataclasses.replace(sc, domain=dataclasses.replace(sc.domain, walls="slip"))
    assert simulate.build_model(sc, desc, ()).contact_angle == (100.0,) * 4 + (45.0, 100.0)
    # separating walls (the default) take contact angles too: their wetted contact holds (ContactHold)
    sc = load_scene(_toml(tmp_path, 'walls = "separate"\ncontact_angle = 60'))
    m = simulate.build_model(sc, desc, ())
    assert m.walls == "separate" and m.contact_angle == (60.0,) * 6


def test_a_support_wetting_below_50_degrees_is_named_in_the_bake_warning():
    """pipeline.simulate.thin_wedge_warning: a box wall face or a collider (its angle, or the least of its
    per-face pattern) below 50° is named with its angle; none at 50° or above, nor for a receding angle
    below 50° alone."""
    from pipeline.simulate import thin_wedge_warning

    g = GridSpec((0.0, 0.0), DX, (20, 20))
    assert thin_wedge_warning(Model(g, walls="slip", contact_angle=(90.0, 90.0, 50.0, 120.0))) is None
    msg = thin_wedge_warning(Model(g, walls="slip", contact_angle=(90.0, 90.0, 30.0, 60.0)))
    assert "30 degrees of domain.contact_angle on the -y wall is below 50" in msg and "docs/validation/contact.md" in msg
    assert thin_wedge_warning(Model(g, walls="slip", contact_angle=60.0, contact_angle_advancing=70.0,
                                    contact_angle_receding=40.0)) is None
    msg = thin_wedge_warning(Model(g, walls="slip", contact_angle=40.0))
    assert "40 degrees of domain.contact_angle on the -x wall" in msg       # the first face of the lowest
    sdf = np.ones((4, 4))
    assert thin_wedge_warning(Model(g, walls=None, colliders=(Collider(sdf, (0.0, 0.0), DX, name="c"),))) is None
    grid = np.full((4, 4), 120.0)
    grid[1, 2] = 25.0
    c = Collider(sdf, (0.0, 0.0), DX, name="c", contact_angle=100.0, contact_angle_grid=grid)
    assert "25 degrees of collider 'c'" in thin_wedge_warning(Model(g, walls="slip", colliders=(c,)))
    c = Collider(sdf, (0.0, 0.0), DX, name="plate", contact_angle=35.0)
    assert "35 degrees of collider 'plate'" in thin_wedge_warning(Model(g, walls=None, colliders=(c,)))
    # the lowest support is the one named
    msg = thin_wedge_warning(Model(g, walls="slip", contact_angle=30.0, colliders=(c,)))
    assert "30 degrees of domain.contact_angle" in msg and "plate" not in msg


def test_a_bake_on_a_30_degree_plate_warns_once(tmp_path, capsys):
    """The cube drop of tests/test_pipeline_surface_tension.py on a slip table collider of 30° (2
    frames): the bake succeeds and logs the thin-wedge warning once, naming the collider; at 60° none."""
    from pipeline import cli
    from test_contact_hysteresis import TABLE
    from test_pipeline_surface_tension import DROP

    drop = DROP.format(k=5.0, integrator="implicit").replace('frames = "1001-1003"', 'frames = "1001-1002"')
    table = TABLE.replace("contact_angle_advancing = {adv}\ncontact_angle_receding = {rec}\n", "")
    assert "advancing" not in table
    for theta, warned in ((30, True), (60, False)):
        path = tmp_path / f"plate{theta}.toml"
        path.write_text(drop + table.replace("contact_angle = 90", f"contact_angle = {theta}"))
        capsys.readouterr()
        assert cli.main(["bake", str(path), "--cache", str(tmp_path / f"c{theta}"), "-q", "--threads", "1"]) == 0
        err = capsys.readouterr().err
        assert err.count("thinner than the grid resolves") == (1 if warned else 0)
        if warned:
            assert "contact angle 30 degrees of collider 'table' is below 50" in err


@pytest.mark.parametrize("domain,collider,material,match", [
    ('walls = "slip"\ncontact_angle = 0', "", "surface_tension = 0.07", r"domain.contact_angle \(-x\) must lie strictly between 0 and 180"),
    ('walls = "slip"\ncontact_angle = [60, 60]', "", "surface_tension = 0.07", r"domain.contact_angle: expected one number or 6"),
    ('walls = "slip"\ncontact_angle = { "bottom" = 60 }', "", "surface_tension = 0.07", r"unknown key 'domain.contact_angle.bottom'"),
    ('walls = "sticky"\ncontact_angle = 60', "", "surface_tension = 0.07", "sticky support holds the liquid"),
    ('walls = "none"\ncontact_angle = 60', "", "surface_tension = 0.07", "no wall to wet"),
    ('walls = "slip"\ncontact_angle = 60', "", 'kind = "solid"\nmu = 1e4', "the scene has no liquid"),
    ('walls = "slip"\ncontact_angle = 60', "", "", "no liquid has surface tension"),
    ("", '[[collider]]\nbox = [0, 0, 0, 0.02, 0.02, 0.002]\nboundary = "sticky"\ncontact_angle = 30',
     "surface_tension = 0.07", r"collider\[0\].contact_angle = 30 on a sticky collider"),
    ("", '[[collider]]\nbox = [0, 0, 0, 0.02, 0.02, 0.002]\nboundary = "slip"\ncontact_angle = 180',
     "surface_tension = 0.07", r"collider\[0\].contact_angle must lie strictly between"),
])
def test_bad_scene_contact_angles_name_the_file_key_and_fix(tmp_path, domain, collider, material, match):
    from pipeline.errors import SceneError
    from pipeline.scene import load_scene

    path = _toml(tmp_path, domain, collider, material)
    with pytest.raises(SceneError, match=match) as e:
        load_scene(path)
    assert str(e.value).startswith(path)


def test_usd_contact_angle_is_checked_and_imported(tmp_path):
    """marangoni:contactAngle on a collider prim: out of (0, 180) or on a sticky collider, an error
    naming the stage, the prim and the attribute; on a slip or separating collider, imported."""
    from pxr import Sdf, UsdGeom, UsdPhysics
    from pipeline.assets import import_scene
    from pipeline.errors import AssetError
    from test_pipeline_import import _scene_with, cube, emitter, make_stage

    path = tmp_path / "wet.usda"
    stage = make_stage(path)
    UsdGeom.Xform.Define(stage, "/World")
    c = cube(stage, "/World/table")
    UsdPhysics.CollisionAPI.Apply(c.GetPrim())
    angle = c.GetPrim().CreateAttribute("marangoni:contactAngle", Sdf.ValueTypeNames.Float)
    e = cube(stage, "/World/drop", size=0.2)
    emitter(e.GetPrim())
    for value, boundary, match in ((200.0, "slip", "marangoni:contactAngle must lie strictly between 0 and 180"),
                                   (60.0, "sticky", "sticky support holds the liquid")):
        angle.Set(value)
        c.GetPrim().CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set(boundary)
        stage.GetRootLayer().Save()
        with pytest.raises(AssetError, match=match) as err:
            import_scene(_scene_with(tmp_path, path))
        assert "wet.usda: prim '/World/table'" in str(err.value)
    angle.Set(60.0)
    for boundary in ("slip", "separate"):
        c.GetPrim().CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set(boundary)
        stage.GetRootLayer().Save()
        (col,) = import_scene(_scene_with(tmp_path, path)).colliders
        assert col.attrs["contact_angle"] == 60.0 and col.attrs["boundary"] == boundary
