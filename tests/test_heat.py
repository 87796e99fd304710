"""Heat and concentration diffusion (solver/heat/): invariants and analytic solutions.

Method and the measured numbers: docs/validation/heat.md.
"""
import math

import numba
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import erfc

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.heat.heat_stage import HeatStage
from solver.heat.settings import HeatSettings
from solver.integrators import driver
from solver.state import StepStats

pytestmark = pytest.mark.usefixtures("one_thread")


def _disc(n=40, dx=1.0 / 64, R_cells=10, rho=1000.0):
    c = np.full(2, n * dx / 2)
    R = R_cells * dx
    x = lattice(c - R, c + R, dx / 2)
    x = x[np.linalg.norm(x - c, axis=1) < R]
    return GridSpec((0.0, 0.0), dx, (n, n)), Particles.create(x, rho, vol0=(dx / 2) ** 2), c, R


def _energy(model, p):
    cp = np.array([m.heat_capacity for m in model.materials])[p.material]
    return float((cp * p.mass * p.field("temperature")).sum())


def test_insulated_drop_conserves_heat_to_round_off_with_motion_and_resampling():
    """A square drop of two liquids (different c_p and κ) rounding up under surface tension (motion,
    surface split/merge every step), random T, insulated: Σ c_p m T is conserved to round-off while
    the temperature spread falls."""
    dx = 1.0 / 64
    n = 36
    grid = GridSpec((0.0, 0.0), dx, (n, n))
    c = np.full(2, n * dx / 2)
    x = lattice(c - 8 * dx, c + 8 * dx, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 2)
    p.material[x[:, 0] > c[0]] = 1
    rng = np.random.default_rng(1)
    p.set_field("temperature", 300.0 + 40.0 * rng.random(p.n))
    mats = (Material(bulk=1e3, viscosity=2.0, surface_tension=1.0, heat_capacity=4000.0, conductivity=5000.0),
            Material(bulk=1e3, viscosity=2.0, surface_tension=1.0, heat_capacity=1500.0, conductivity=2000.0))
    model = Model(grid, materials=mats, gravity=(0.0, 0.0), walls=None)
    stages = driver.scene_stages(model, p)
    assert [s.name for s in stages] == ["heat", "surface"]
    E0 = _energy(model, p)
    spread0 = np.ptp(p.field("temperature"))
    stats = StepStats()
    driver.advance(model, p, 0.0, 0.15, stats=stats, integrator="explicit")
    E1 = _energy(model, p)
    print(f"{stats.steps} steps, max speed {stats.max_speed:.3g} m/s, energy drift {(E1 - E0) / E0:.2e}, "
          f"spread {spread0:.3g} -> {np.ptp(p.field('temperature')):.3g} K")
    assert stats.steps >= 20 and stats.max_speed > 1e-3
    assert abs(E1 - E0) < 1e-13 * E0
    assert np.ptp(p.field("temperature")) < 0.5 * spread0
    assert all("heat_cg" in e for e in stats.events if e.get("event") == "surface_step")


def test_lumped_robin_cooling_of_a_still_disc():
    """Biot = h R / κ = 0.004: the mean temperature follows T∞ + (T₀ − T∞) exp(−h A t / (ρ c_p V)) within
    1 % of the drop at t = τ (A = 2π √(V/π), V the particles' volume)."""
    grid, p, c, R = _disc()
    rho, cp, kap, h = 1000.0, 4000.0, 2000.0, 50.0
    T0, Tinf = 350.0, 300.0
    st = HeatSettings(ambient_temperature=Tinf, surface_transfer=h)
    V = float(p.vol0.sum())
    tau = rho * cp * V / (h * 2.0 * math.pi * math.sqrt(V / math.pi))
    model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=cp, conductivity=kap),), gravity=(0.0, 0.0),
                  walls=None, heat=st, dt_max=tau / 100, dt_min=1e-6)
    p.set_field("temperature", T0)
    driver.advance(model, p, 0.0, tau, integrator="implicit")
    Tm = float((p.mass * p.field("temperature")).sum() / p.mass.sum())
    exact = Tinf + (T0 - Tinf) * math.exp(-1.0)
    err = (Tm - exact) / (T0 - exact)
    print(f"T(τ) = {Tm:.4f} K, lumped {exact:.4f} K, error {100 * err:.2f} % of the drop")
    assert abs(err) < 0.01


def test_heat_uses_the_surface_stage_s_surface_particles():
    """With surface tension the heat stage takes the surface stage's surface particles of the step
    (the driver hands them over): a still, round drop cools as it does without surface tension
    (the heat stage's own surface particles), to 1e-3 of the drop."""
    out = []
    for k in (0.0, 0.05):
        grid, p, c, R = _disc()
        p.set_field("temperature", 350.0)
        model = Model(grid, materials=(Material(bulk=1e3, viscosity=1.0, surface_tension=k, heat_capacity=4000.0,
                                                conductivity=2000.0),),
                      gravity=(0.0, 0.0), walls=None, heat=HeatSettings(ambient_temperature=300.0,
                                                                         surface_transfer=1e5))
        stages = driver.scene_stages(model, p)
        assert [s.name for s in stages] == (["heat", "surface"] if k else ["heat"])
        assert stages[0].own_surface == (k == 0.0)
        driver.advance(model, p, 0.0, 0.2, integrator="implicit")
        out.append(float((p.mass * p.field("temperature")).sum() / p.mass.sum()))
    print(f"mean T after 0.2 s: {out[0]:.5f} K (own surface), {out[1]:.5f} K (the surface stage's)")
    assert 350.0 - out[0] > 2.0
    assert abs(out[1] - out[0]) < 1e-3 * (350.0 - out[0])


def _slab_theta(Fo, Bi, xi=0.0, terms=30):
    """Analytic slab |x| ≤ L with Robin faces: θ/θ₀ = Σ C_n exp(−λ_n² Fo) cos(λ_n x/L), λ tan λ = Bi."""
    out = 0.0
    for k in range(terms):
        lam = brentq(lambda v: v * math.tan(v) - Bi, k * math.pi + 1e-12, k * math.pi + math.pi / 2 - 1e-12)
        out += 4 * math.sin(lam) / (2 * lam + math.sin(2 * lam)) * math.exp(-lam * lam * Fo) * math.cos(lam * xi)
    return out


def test_slab_with_robin_faces_at_biot_one():
    """A liquid slab of half-thickness L = 10 dx between slip side walls (insulated), free top and
    bottom faces with h = κ / L (Bi = 1), no gravity: centre temperature against the series solution
    within 2 % at Fo = 0.2, 0.5, 1."""
    dx = 1.0 / 64
    Lc = 10
    grid = GridSpec((0.0, 0.0), dx, (16, 2 * Lc + 12))
    lo, hi = grid.walls_bounds()
    L, y0 = Lc * dx, 6 * dx
    p = Particles.create(lattice((lo[0], y0), (hi[0], y0 + 2 * L), dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    rho, cp, kap = 1000.0, 1000.0, 1.0
    tL = L * L * rho * cp / kap
    st = HeatSettings(ambient_temperature=300.0, surface_transfer=kap / L)
    model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=cp, conductivity=kap),), gravity=(0.0, 0.0),
                  walls="slip", heat=st, dt_max=tL / 100, dt_min=1e-6)
    p.set_field("temperature", 350.0)
    t = 0.0
    for Fo in (0.2, 0.5, 1.0):
        driver.advance(model, p, t, Fo * tL, integrator="implicit")
        t = Fo * tL
        centre = np.abs(p.x[:, 1] - (y0 + L)) < 0.5 * dx
        th = (p.field("temperature")[centre].mean() - 300.0) / 50.0
        ex = _slab_theta(Fo, 1.0)
        print(f"Fo = {Fo}: centre θ = {th:.4f}, series {ex:.4f}, {100 * (th - ex) / ex:+.2f} %")
        assert abs(th - ex) < 0.02 * ex
    assert np.abs(p.v).max() == 0.0


def test_concentration_step_diffuses_like_erf():
    """c = 1 left of x_m, 0 right of it, in a still liquid filling a closed box: after diffusing over
    √(4 D t) = 8 dx every particle's c is within 2 % of ½ erfc((x − x_m)/√(4 D t)), and Σ m c is
    conserved to round-off."""
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (64, 12))
    lo, hi = grid.walls_bounds()
    x = lattice(lo, hi, dx / 2)
    D = 1e-6
    xm = 0.5 * (lo[0] + hi[0])
    model = Model(grid, materials=(Material(bulk=1e3, diffusivity=D),), gravity=(0.0, 0.0), walls="slip",
                  dt_max=dx * dx / D / 20, dt_min=1e-6)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 2)
    p.set_field("concentration", np.where(x[:, 0] < xm, 1.0, 0.0))
    total0 = float((p.mass * p.field("concentration")).sum())
    t1 = (8 * dx) ** 2 / (4 * D)
    driver.advance(model, p, 0.0, t1, integrator="implicit")
    c = p.field("concentration")
    err = np.abs(c - 0.5 * erfc((p.x[:, 0] - xm) / math.sqrt(4 * D * t1)))
    total = float((p.mass * c).sum())
    print(f"max |c − erf| = {err.max():.4f}, rms {math.sqrt((err ** 2).mean()):.4f}; Σ m c drift "
          f"{(total - total0) / total0:.1e}")
    assert err.max() < 0.02
    assert abs(total - total0) < 1e-13 * total0


def test_walls_at_a_temperature_heat_a_liquid_that_fills_the_box():
    """A liquid filling the box, every wall at T_w with h, κ high (Biot 0.005): lumped heating
    T_w + (T₀ − T_w) exp(−h P t/(ρ c_p V)), P the box perimeter, within 2 % of the rise at t = τ."""
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (24, 24))
    lo, hi = grid.walls_bounds()
    p = Particles.create(lattice(lo, hi, dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    rho, cp, kap, h, Tw = 1000.0, 4000.0, 1000.0, 20.0, 360.0
    V = float(p.vol0.sum())
    P = 2.0 * float((hi - lo).sum())
    tau = rho * cp * V / (h * P)
    st = HeatSettings(wall_temperature=Tw, wall_transfer=h)
    model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=cp, conductivity=kap),), gravity=(0.0, 0.0),
                  walls="slip", heat=st, dt_max=tau / 100, dt_min=1e-6)
    p.set_field("temperature", 300.0)
    driver.advance(model, p, 0.0, tau, integrator="implicit")
    Tm = float((p.mass * p.field("temperature")).sum() / p.mass.sum())
    exact = Tw + (300.0 - Tw) * math.exp(-1.0)
    print(f"T(τ) = {Tm:.4f} K, lumped {exact:.4f} K, error {100 * (Tm - exact) / (exact - 300.0):.2f} % of the rise")
    assert abs(Tm - exact) < 0.02 * (exact - 300.0)


def _heated_water(grid, p, heat, T0=300.0, t1=5.0):
    """Water-like liquid (c_p 4000, κ 0.6) at rest at T0 in zero gravity with ``heat`` settings, advanced
    to t1 [s] implicitly with dt ≤ 0.5 s; returns (model, energy gain Σ c_p m ΔT [J], E0 [J])."""
    model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=4000.0, conductivity=0.6),),
                  gravity=(0.0, 0.0), walls=None, heat=heat, dt_max=0.5, dt_min=1e-6)
    p.set_field("temperature", T0)
    E0 = _energy(model, p)
    driver.advance(model, p, 0.0, t1, integrator="implicit")
    return model, _energy(model, p) - E0, E0


def test_volumetric_source_adds_exactly_its_power():
    """Insulated disc with a source s [W/m³]: Σ c_p m T grows by s V t to round-off."""
    grid, p, c, R = _disc(n=32, R_cells=6)
    s = 2.0e5
    model, gain, E0 = _heated_water(grid, p, HeatSettings(source=(s,)))
    expect = s * float((p.J * p.vol0).sum()) * 5.0
    print(f"energy gain {gain:.6e} J, s V t = {expect:.6e} J")
    assert abs(gain - expect) < 1e-10 * E0


def test_heat_stage_is_added_only_for_the_fields_it_diffuses():
    """No temperature field, or a field that no material diffuses: no heat stage (no work); a field
    and a heat capacity: the heat stage runs first."""
    grid, p, c, R = _disc(n=32, R_cells=6)
    plain = Model(grid, materials=(Material(bulk=1e3),), gravity=(0.0, 0.0), walls=None)
    hot = Model(grid, materials=(Material(bulk=1e3, heat_capacity=4000.0, conductivity=0.6),), gravity=(0.0, 0.0),
                walls=None)
    assert driver.scene_stages(hot, p) == []
    p.set_field("temperature", 300.0)
    assert driver.scene_stages(plain, p) == []
    st = driver.scene_stages(hot, p)
    assert len(st) == 1 and isinstance(st[0], HeatStage)
    p.set_field("concentration", 0.0)
    assert driver.scene_stages(plain, p) == []


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")
def test_heat_is_the_same_bits_on_one_and_two_threads():
    """Diffusion with a Robin surface and a source: identical temperatures on 1 and 2 threads."""
    out = []
    for nt in (1, 2):
        grid, p, c, R = _disc(n=32, R_cells=6)
        rng = np.random.default_rng(3)
        p.set_field("temperature", 300.0 + 10 * rng.random(p.n))
        model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=4000.0, conductivity=0.6),),
                      gravity=(0.0, 0.0), walls=None, dt_max=0.5, dt_min=1e-6,
                      heat=HeatSettings(surface_transfer=10.0, source=(1e4,)))
        numba.set_num_threads(nt)
        driver.advance(model, p, 0.0, 2.0, integrator="implicit")
        out.append(p.field("temperature")[np.argsort(p.ids)].copy())
    numba.set_num_threads(1)
    assert np.array_equal(out[0], out[1])


@pytest.mark.parametrize("kw, key", [({"heat_capacity": -1.0}, "heat_capacity"),
                                     ({"conductivity": 0.6}, "heat_capacity"),
                                     ({"diffusivity": float("nan")}, "diffusivity")])
def test_bad_heat_material_keys_are_refused(kw, key):
    with pytest.raises(InputError, match=key):
        Material(**kw)


def test_bad_heat_settings_are_refused():
    with pytest.raises(InputError, match="ambient_temperature"):
        HeatSettings(ambient_temperature=-5.0)
    with pytest.raises(InputError, match="surface_transfer"):
        HeatSettings(surface_transfer=-1.0)
    grid, p, c, R = _disc(n=32, R_cells=6)
    with pytest.raises(InputError, match="collider"):
        Model(grid, heat=HeatSettings(collider_temperature=(300.0,), collider_transfer=(5.0,)))


def test_a_drop_in_a_frozen_temperature_gradient_keeps_its_centroid_and_flows_toward_higher_k():
    """Zero gravity, k = k₀ − β (T − T₀) with T linear in x (the material has no heat capacity: T is
    carried, frozen): k = k₀ (1 + 0.5 (x − c_x)/R) on the drop as in
    tests/test_surface_step.py, now from each surface particle's parent temperature. The net force
    is zero, so the centre of mass stays put and the momentum stays zero (round-off), while the caps
    flow toward +x (higher k, colder) and the middle returns toward −x."""
    from solver.surface.surface_law import FieldDependence
    from solver.surface.surface_step import capillary_dt

    grid, p, c, R = _disc()
    dx = grid.dx
    k0, beta, T0 = 1.0, 2.0e-3, 300.0
    p.set_field("temperature", T0 - 0.5 * k0 / beta * (p.x[:, 0] - c[0]) / R)
    eta = 2.0
    mat = Material(bulk=1e3, viscosity=eta, surface_tension=k0,
                   surface_tension_law=FieldDependence(temperature_coefficient=beta, reference_temperature=T0))
    model = Model(grid, materials=(mat,), gravity=(0.0, 0.0), walls=None)
    stages = driver.scene_stages(model, p)
    assert [s.name for s in stages] == ["heat", "surface"] and stages[0].fields == ()
    dt = min(0.5 * capillary_dt(1000.0, dx, 1.5), 0.8 * 1000 * dx * dx / (8 * eta))
    m = p.mass.sum()
    com0 = (p.mass[:, None] * p.x).sum(0) / m
    stats = StepStats()
    driver.advance(model, p, 0.0, 40 * dt, stats=stats, integrator="explicit")
    assert "surface_tension" not in p.fields         # the stage's per-step coefficient is not kept
    com = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    rel = p.x - com
    caps = np.abs(rel[:, 1]) > 0.6 * R
    mid = np.abs(rel[:, 1]) < 0.3 * R
    vcap, vmid = p.v[caps, 0].mean(), p.v[mid, 0].mean()
    mom = np.abs((p.mass[:, None] * p.v).sum(0)).max()
    print(f"{stats.steps} steps; centroid shift {np.abs(com - com0).max() / dx:.1e} dx; surface v_x {vcap:.3e}, "
          f"middle {vmid:.3e} m/s; |momentum| {mom:.1e} kg m/s")
    assert stats.steps >= 30
    assert np.abs(com - com0).max() < 1e-10 * dx
    assert vcap > 0.05 * stats.max_speed and vmid < -0.05 * stats.max_speed
    assert mom < 1e-12 * m * stats.max_speed


def test_surface_tension_laws_over_temperature_and_concentration():
    """The law's values: linear in T, linear in c and Szyszkowski, per material, from the parents'
    fields (__call__) and per particle (field_coefficient, with a per-particle k₀ override); k < 0 is
    refused."""
    from solver.surface.surface_law import FieldDependence, SurfaceTensionLaw, from_materials

    mats = (Material(surface_tension=0.072, surface_tension_law=FieldDependence(
                temperature_coefficient=1.5e-4, reference_temperature=293.15)),
            Material(surface_tension=0.072, surface_tension_law=FieldDependence(szyszkowski_b=0.2, szyszkowski_a=1e-3)),
            Material(surface_tension=0.05, surface_tension_law=FieldDependence(concentration_coefficient=0.02)))
    law = from_materials(mats)
    assert isinstance(law, SurfaceTensionLaw) and law.field_dependent
    T = np.array([313.15, 300.0, 300.0])
    c = np.array([0.5, 4e-3, 0.5])
    mat = np.array([0, 1, 2])
    k = law(np.zeros((3, 2)), 0.0, mat, {"temperature": T, "concentration": c})
    expect = [0.072 - 1.5e-4 * 20.0, 0.072 * (1 - 0.2 * math.log(5.0)), 0.05 - 0.02 * 0.5]
    np.testing.assert_allclose(k, expect, rtol=1e-14)
    np.testing.assert_array_equal(law(np.zeros((3, 2)), 0.0, mat), [0.072, 0.072, 0.05])   # no fields: k₀
    kb = law.field_coefficient(mat, {"temperature": T, "concentration": c}, base=np.array([0.06, 0.06, 0.06]))
    np.testing.assert_allclose(kb, [0.06 - 3e-3, 0.06 * (1 - 0.2 * math.log(5.0)), 0.06 - 0.01], rtol=1e-14)
    assert law.k_max(np.zeros(2), np.ones(2), 0.0, 1.0) == pytest.approx(0.072 + 1.5e-4 * 293.15)
    with pytest.raises(InputError, match="k = .* < 0"):
        law(np.zeros((1, 2)), 0.0, np.array([0]), {"temperature": np.array([900.0])})
    with pytest.raises(InputError, match="szyszkowski_a"):
        FieldDependence(szyszkowski_a=0.0)
    with pytest.raises(InputError, match="surface_tension_law"):
        Material(surface_tension_law={"beta": 1e-4})


def test_evaporation_sink_and_its_latent_heat():
    """A still disc, c₀ = 0.2 well mixed (D high), evaporating into c∞ = 0 with k_m [kg/(m² s)]:
    the mean c follows c₀ exp(−k_m A t/(ρ V)) within 1 % of the drop, and with a latent heat L the
    liquid loses exactly L Σ m Δc of heat (round-off)."""
    grid, p, c, R = _disc()
    km, L, cp = 0.02, 2.0e5, 4000.0
    V = float(p.vol0.sum())
    tau = 1000.0 * V / (km * 2.0 * math.pi * math.sqrt(V / math.pi))
    st = HeatSettings(concentration_transfer=km, ambient_concentration=0.0, latent_heat=L)
    model = Model(grid, materials=(Material(bulk=1e3, diffusivity=1e-3, heat_capacity=cp, conductivity=1e3),),
                  gravity=(0.0, 0.0), walls=None, heat=st, dt_max=tau / 100, dt_min=1e-6)
    p.set_field("concentration", 0.2)
    p.set_field("temperature", 300.0)
    E0, S0 = _energy(model, p), float((p.mass * p.field("concentration")).sum())
    driver.advance(model, p, 0.0, tau, integrator="implicit")
    cm = float((p.mass * p.field("concentration")).sum() / p.mass.sum())
    exact = 0.2 * math.exp(-1.0)
    dE, dS = _energy(model, p) - E0, float((p.mass * p.field("concentration")).sum()) - S0
    print(f"c(τ) = {cm:.5f}, lumped {exact:.5f} ({100 * (cm - exact) / (0.2 - exact):.2f} % of the drop); "
          f"heat {dE:.6e} J, L Σ m Δc = {L * dS:.6e} J")
    assert abs(cm - exact) < 0.01 * (0.2 - exact)
    assert abs(dE - L * dS) < 1e-10 * abs(E0)


def test_evaporation_only_near_the_contact_line():
    """evaporation_band: a layer between slip side walls loses c only within the band of the walls."""
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (40, 20))
    lo, hi = grid.walls_bounds()
    p = Particles.create(lattice((lo[0], lo[1]), (hi[0], lo[1] + 6 * dx), dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    p.set_field("concentration", 0.2)
    st = HeatSettings(concentration_transfer=0.5, evaporation_band=3 * dx)
    model = Model(grid, materials=(Material(bulk=1e3, diffusivity=1e-7),), gravity=(0.0, 0.0), walls="slip",
                  heat=st, dt_max=0.5, dt_min=1e-6)
    driver.advance(model, p, 0.0, 5.0, integrator="implicit")
    cc = p.field("concentration")
    top = p.x[:, 1] > lo[1] + 5.5 * dx
    edge = top & (np.minimum(p.x[:, 0] - lo[0], hi[0] - p.x[:, 0]) < 2 * dx)
    mid = top & (np.abs(p.x[:, 0] - 0.5 * (lo[0] + hi[0])) < 4 * dx)
    print(f"top layer c: near the walls {cc[edge].mean():.5f}, middle {cc[mid].mean():.5f}")
    assert cc[edge].mean() < 0.19 and abs(cc[mid].mean() - 0.2) < 1e-4


def test_thermocapillary_flow_in_a_shallow_closed_layer():
    """k = k₀ − β (T − T₀), T linear along a 2D layer h = 8 dx (L/h = 6.4) on a sticky floor between
    sticky end walls, free flat top (k₀ = 50 N/m holds it flat), gravity off: after 4 viscous times
    the top particle layer at mid-length moves from hot to cold at the lubrication value
    u(ζ) = τh/(4μ) (3ζ² − 2ζ) within 5 %, over a return flow below (validation/thermocapillary_layer.py)."""
    from validation.thermocapillary_layer import run

    u, u_th, u_low, U = run(cells=8, mu=10.0, k0=50.0, periods=8, verbose=False)
    print(f"top layer {u:.4e} m/s, lubrication {u_th:.4e} m/s ({100 * (u - u_th) / u_th:+.1f} %); bottom half "
          f"{u_low:.3e} m/s; U = {U:.4e} m/s")
    assert abs(u - u_th) < 0.05 * u_th and u > 0.0      # toward +x: T falls, k rises
    assert u_low < -0.1 * U


def test_placed_heat_sources_by_power_and_by_temperature():
    """A box source of power P inside an insulated still disc adds exactly P t; a box held at T_s
    heats the disc towards T_s (bounded by it) and the disc's mean rises."""
    from solver.heat.settings import HeatSource

    grid, p, c, R = _disc(n=32, R_cells=6)
    P = 50.0
    box = HeatSource(lo=tuple(c - 2 * grid.dx), hi=tuple(c + 2 * grid.dx), power=P, name="heater")
    model, gain, E0 = _heated_water(grid, p, HeatSettings(regions=(box,)))
    T = p.field("temperature")
    inside = box.inside(p.x)
    print(f"power source: gain {gain:.6e} J, P t = {P * 5.0:.6e} J; inside {T[inside].mean():.3f} K, outside "
          f"{T[~inside].mean():.3f} K")
    assert abs(gain - P * 5.0) < 1e-10 * E0
    assert T[inside].mean() > T[~inside].mean()
    hot = HeatSource(lo=tuple(c - 2 * grid.dx), hi=tuple(c + 2 * grid.dx), temperature=400.0, name="plate")
    _heated_water(grid, p, HeatSettings(regions=(hot,)))
    T = p.field("temperature")
    print(f"temperature source: inside {T[inside].mean():.3f} K, max {T.max():.3f} K, mean {T.mean():.3f} K")
    assert T[inside].mean() > 390.0 and T.max() < 400.1 and T.mean() > 300.5   # measured max 400.02 K
    with pytest.raises(InputError, match="exactly one of power"):
        HeatSource(lo=(0.0, 0.0), hi=(1.0, 1.0))


def _evaporating_drop(km, t1=0.3):
    """A 2D square drop of two halves (c 0.05 / 0.15, D = 1e-6) rounding up under k(c) surface tension
    (motion, surface split/merge every step), evaporating from its whole surface with k_m [kg/(m² s)]
    into c∞ = 0 (km = 0: closed). Returns (c⁰, particles after t1, the step events)."""
    from solver.surface.surface_law import FieldDependence

    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (36, 36))
    c = np.full(2, 18 * dx)
    x = lattice(c - 8 * dx, c + 8 * dx, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 2)
    p.set_field("concentration", np.where(x[:, 0] > c[0], 0.15, 0.05))
    mat = Material(bulk=1e3, viscosity=2.0, surface_tension=1.0, diffusivity=1e-6,
                   surface_tension_law=FieldDependence(concentration_coefficient=2.0))
    model = Model(grid, materials=(mat,), gravity=(0.0, 0.0), walls=None,
                  heat=HeatSettings(concentration_transfer=km, ambient_concentration=0.0))
    c0 = p.field("concentration").copy()
    stats = StepStats()
    driver.advance(model, p, 0.0, t1, stats=stats, integrator="explicit")
    return c0, p, [e for e in stats.events if "heat_exchange" in e]


@pytest.mark.parametrize("km", [0.0, 50.0], ids=["closed", "evaporating"])
def test_concentration_keeps_its_bounds_and_its_exact_bookkeeping_with_motion(km):
    """The drop of :func:`_evaporating_drop` over 46 steps: every particle's c stays within
    [min c⁰, max c⁰] when closed and within [0, max c⁰] while evaporating (plain FLIP: 0.0494–0.1506
    closed, down to −0.019 at k_m = 50 over 60 steps), and Σ m c changes by exactly the exchange the
    step events report (the limited G2P's excess is balanced, not lost)."""
    c0, p, events = _evaporating_drop(km)
    c = p.field("concentration")
    S0 = float((p.mass * c0).sum())
    dS = float((p.mass * c).sum()) - S0
    out = sum(e["heat_exchange"]["concentration"] for e in events)
    limited = sum(e["heat_limited"]["concentration"] for e in events)
    print(f"k_m = {km}: {len(events)} steps, c in [{c.min():.6f}, {c.max():.6f}], Σ m c {dS:+.6e} kg, "
          f"exchange {out:+.6e} kg (difference {(dS - out) / S0:.1e} of Σ m c⁰), {limited} particle-steps limited")
    assert len(events) >= 40
    lo = 0.0 if km else c0.min()
    assert c.min() >= lo - 1e-14 and c.max() <= c0.max() + 1e-14
    assert abs(dS - out) < 1e-13 * S0
    if km:
        assert out < -0.1 * S0          # a strong sink: a tenth of the solute gone
    else:
        assert out == 0.0


def _soap_layer(newton_tol, newton_rtol, t1=0.125, c_patch=1.0, c_rest=0.0):
    """A 2D water layer (dx = 2.5 mm, 5 cells deep, μ = 3 mPa s, gravity, slip walls) with a 4-cell
    patch of surfactant (c = 1, Szyszkowski k: 0.0063 against 0.072 N/m) in its top particle layer;
    implicit, dt = 1/240 s (c_patch, c_rest: the patch's and the rest's c). Returns (the top layer's
    mean outward displacement beyond the patch [m], the step events)."""
    from solver.surface.surface_law import FieldDependence

    dx = 0.0025
    grid = GridSpec((0.0, 0.0), dx, (24, 12))
    lo, hi = grid.walls_bounds()
    H = 5 * dx
    x = lattice((lo[0], lo[1]), (hi[0], lo[1] + H), dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 2)
    xc = 0.5 * (lo[0] + hi[0])
    top = x[:, 1] > lo[1] + H - dx / 2
    p.set_field("concentration", np.where(top & (np.abs(x[:, 0] - xc) < 2 * dx), c_patch, c_rest))
    mat = Material(bulk=2e4, viscosity=0.003, surface_tension=0.072, diffusivity=1e-5,
                   surface_tension_law=FieldDependence(szyszkowski_b=0.3, szyszkowski_a=0.05))
    model = Model(grid, materials=(mat,), gravity=(0.0, -9.81), walls="slip", dt_max=1 / 240,
                  newton_tol=newton_tol, newton_rtol=newton_rtol)
    ids, x0 = p.ids.copy(), p.x.copy()
    stats = StepStats()
    driver.advance(model, p, 0.0, t1, stats=stats, integrator="implicit")
    o, o0 = np.argsort(p.ids), np.argsort(ids)
    side = np.sign(x0[o0, 0] - xc)
    outer = top[o0] & (np.abs(x0[o0, 0] - xc) > 2 * dx)
    return float(((p.x[o, 0] - x0[o0, 0]) * side)[outer].mean()), [e for e in stats.events if "newton" in e]


def test_marangoni_flow_is_kept_at_a_loose_newton_tolerance():
    """The drop scene's loose newton_tol = 1e-2 (newton_rtol = 0.1) on the surfactant layer of
    :func:`_soap_layer`: with the heat stage's cap ε U_M on the Newton tolerance (U_M = |∇k| dt/(ρ dx))
    the top layer moves outward as far as with the tight 1e-5 within 5 % (without the cap: 52 %)."""
    from solver.heat.heat_stage import MARANGONI_TOL

    tight, ev_t = _soap_layer(1e-5, 1e-3)
    loose, ev_l = _soap_layer(1e-2, 0.1)
    atol = 1e-2 * 0.0025 * 240
    print(f"outward displacement: tight {tight * 1e3:.4f} mm, loose {loose * 1e3:.4f} mm ({100 * loose / tight:.1f} %); "
          f"loose tolerance {ev_l[0]['tol']:.2g} m/s (newton_tol dx/dt = {atol:.2g})")
    assert len(ev_l) >= 25 and tight > 1e-3             # the patch drives the layer outward by > 1 mm
    assert abs(loose - tight) < 0.05 * tight
    assert all(e["tol"] < 0.01 * atol for e in ev_l)   # the cap, not newton_tol, set the loose tolerance
    assert MARANGONI_TOL < 0.01


def test_a_uniform_concentration_does_not_tighten_the_newton_tolerance_below_its_floor():
    """c = 0.11 everywhere (k uniform up to the round-off the diffusion leaves): the Marangoni cap stays
    at its floor 1e-3 newton_tol dx/dt or off, and the run completes (with the cap at ε U_M alone,
    a U_M of round-off size asked Newton for a tolerance it cannot reach: the wine scene's control
    bake without evaporation stopped)."""
    from solver.heat.heat_stage import MARANGONI_FLOOR

    disp, ev = _soap_layer(1e-2, 0.1, t1=0.05, c_patch=0.11, c_rest=0.11)
    atol = 1e-2 * 0.0025 * 240
    tols = [e["tol"] for e in ev]
    print(f"uniform c: {len(ev)} steps, tolerances {min(tols):.3g}..{max(tols):.3g} m/s, Newton "
          f"{[e['newton'] for e in ev]}, displacement {disp * 1e3:.2e} mm")
    assert len(ev) >= 12
    assert min(tols) >= 0.99 * MARANGONI_FLOOR * 0.1 * atol     # rtol 0.1 may go below the floor, not far


def test_marangoni_velocity_bounds_a_linear_tension_gradient():
    """k = k₀ + G x on a particle lattice (2 per cell per axis): the estimate |∇k| of
    :func:`marangoni_velocity` (the range of k over 3 cells, over 2 dx) lies within [G, 1.5 G]
    (2.5 dx of lattice span over 2 dx: 1.25 G), U_M = |∇k| dt / (ρ dx), and a uniform k gives 0."""
    from solver.heat.heat_stage import marangoni_velocity

    grid, p, c, R = _disc()
    model = Model(grid, materials=(Material(bulk=1e3),), gravity=(0.0, 0.0), walls=None)
    G, dt = 3.0, 1e-3
    vol = p.vol0.copy()
    um = marangoni_velocity(model, p.x, 0.07 + G * p.x[:, 0], p.mass, vol, dt)
    grad = um * 1000.0 * grid.dx / dt
    print(f"|∇k| estimate {grad:.4f} N/m² for G = {G}")
    assert G <= grad <= 1.5 * G and grad == pytest.approx(1.25 * G, rel=1e-9)
    assert marangoni_velocity(model, p.x, np.full(p.n, 0.07), p.mass, vol, dt) == 0.0
