"""Melting and solidification (solver/phase/): the latent-buffer update, the phase switch, and the
validations of issue 13 against energy balances and the Neumann solution.

Method and the measured numbers: docs/validation/melting.md.
"""
import math

import numba
import numpy as np
import pytest
from scipy.optimize import brentq

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.heat.settings import HeatSettings, HeatSource
from solver.integrators import driver
from solver.phase import melting
from solver.phase.phase_stage import PhaseStage, enthalpy, phase_tables
from solver.phase.settings import PhaseChange, PhaseSettings
from solver.state import Collider, StepStats

pytestmark = pytest.mark.usefixtures("one_thread")

DX = 1.0 / 64


def _wax(rho=1000.0, cp=1000.0, kappa=1.0, mu=1.0e4, bulk=1.0e4, viscosity=0.0, k=0.0, kappa_liquid=None):
    """(solid row, liquid row) of one melting material: same density and c_p."""
    s = Material(name="wax-solid", density=rho, bulk=bulk, kind="solid", mu=mu, heat_capacity=cp,
                 conductivity=kappa)
    l = Material(name="wax-liquid", density=rho, bulk=bulk, viscosity=viscosity, surface_tension=k,
                 heat_capacity=cp, conductivity=kappa if kappa_liquid is None else kappa_liquid)
    return s, l


def _phase(Tm, L, **kw):
    return PhaseSettings((PhaseChange(0, 1, Tm, L, "wax"),), **kw)


def test_latent_update_keeps_each_particle_s_enthalpy_and_holds_T_at_the_melting_point():
    """Random (T, f) around T_m, melting and freezing: c_p T + L f of every particle is unchanged to
    round-off, f ∈ [0, 1], mushy particles (0 < f < 1) sit exactly at T_m, and rows without a phase
    change are left alone."""
    rng = np.random.default_rng(5)
    n = 4000
    Tm, L, cp = 330.0, 2.0e5, 2000.0
    T = Tm + rng.uniform(-150.0, 150.0, n)
    f = rng.uniform(0.0, 1.0, n)
    mat = rng.integers(0, 3, n).astype(np.int32)
    tm = np.array([Tm, Tm, 0.0])
    lat = np.array([L, L, 0.0])
    cps = np.array([cp, cp, 4000.0])
    e0 = cp * T + L * f
    T1, f1 = T.copy(), f.copy()
    melting.latent_update(T1, f1, mat, tm, lat, cps)
    on = mat < 2
    e1 = cp * T1 + L * f1
    rel = np.abs(e1 - e0)[on].max() / np.abs(e0[on]).max()
    print(f"max |Δ(c_p T + L f)| / max(c_p T + L f) = {rel:.1e}")
    assert rel < 4e-16
    assert np.array_equal(T1[~on], T[~on]) and np.array_equal(f1[~on], f[~on])
    assert (f1 >= 0.0).all() and (f1 <= 1.0).all()
    mushy = on & (f1 > 0.0) & (f1 < 1.0)
    assert mushy.sum() > 0.2 * n and (T1[mushy] == Tm).all()
    assert (T1[on & (f1 == 0.0)] <= Tm).all() and (T1[on & (f1 == 1.0)] >= Tm).all()
    # the form: T > T_m, f < 1 gives Δf = min(1 − f, c_p (T − T_m)/L)
    hot = on & (T > Tm)
    np.testing.assert_allclose((f1 - f)[hot], np.minimum(1.0 - f, cp * (T - Tm) / L)[hot], rtol=0, atol=1e-15)


def test_phase_switch_drops_the_elastic_memory_and_keeps_the_volume():
    """A sheared, stretched solid particle with f = 1 becomes liquid with J = det F and F = J^(1/d) I;
    a liquid particle with f = 0 becomes solid with F = J^(1/d) I; mushy ones keep their row."""
    for d in (2, 3):
        n = 3
        F = np.zeros((n, d, d))
        A = np.eye(d)
        A[0, 1] = 0.3
        A[0, 0] = 1.1
        F[:] = A
        J = np.array([1.0, 0.97, 1.0])
        mat = np.array([0, 1, 0], np.int32)
        f = np.array([1.0, 0.0, 0.5])
        flag = np.zeros(n, np.int32)
        melting.switch_phase(f, mat, J, F, np.array([1, 0], np.int32), np.array([1, 0], np.int32), 1.0, 0.0, flag)
        assert mat.tolist() == [1, 0, 0] and flag.tolist() == [1, -1, 0]
        assert J[0] == pytest.approx(1.1, rel=1e-14)
        np.testing.assert_allclose(F[0], 1.1 ** (1.0 / d) * np.eye(d), rtol=1e-14)
        np.testing.assert_allclose(F[1], 0.97 ** (1.0 / d) * np.eye(d), rtol=1e-14)
        np.testing.assert_array_equal(F[2], A)


@pytest.mark.parametrize("integrator, k", [("implicit", 0.0), ("explicit", 0.0), ("implicit", 0.05)])
def test_insulated_block_melting_under_a_source_conserves_enthalpy(integrator, k):
    """A solid block on a floor under gravity (insulated walls), a placed source of power P inside:
    the interior melts (some particles switch to the liquid row and flow) and
    Σ m (c_p T + L f) − P t is conserved to round-off, with either integrator, and with surface tension
    k on the liquid row (the surface stage's split and merge of T and f every step)."""
    grid = GridSpec((0.0, 0.0), DX, (28, 24))
    lo, hi = grid.walls_bounds()
    c = 0.5 * (lo + hi)
    x = lattice((c[0] - 6 * DX, lo[1]), (c[0] + 6 * DX, lo[1] + 12 * DX), DX / 2)
    Tm, L, P, t1 = 330.0, 2.0e4, 1.0e6, 0.5
    src = HeatSource(lo=(c[0] - 3 * DX, lo[1] + 6 * DX), hi=(c[0] + 3 * DX, lo[1] + 12 * DX), power=P, name="heater")
    model = Model(grid, materials=_wax(cp=2000.0, kappa=50.0, viscosity=1.0, k=k), walls="slip",
                  heat=HeatSettings(regions=(src,)), phase=_phase(Tm, L), dt_max=0.01)
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** 2, with_F=True)
    p.set_field("temperature", 325.0)
    p.set_field("phase", 1)
    assert [s.name for s in driver.scene_stages(model, p)] == ["phase", "heat"] + (["surface"] if k else [])
    E0 = enthalpy(model, p)
    stats = StepStats()
    driver.advance(model, p, 0.0, t1, stats=stats, integrator=integrator)
    E1 = enthalpy(model, p)
    melted = float((p.mass * p.field("melt")).sum() / p.mass.sum())
    liquid = int((p.material == 1).sum())
    print(f"{integrator}, k = {k}: {stats.steps} steps; melted mass fraction {melted:.4f}, {liquid} liquid particles; "
          f"(E1 − E0 − P t)/E0 = {(E1 - E0 - P * t1) / E0:.1e}")
    assert liquid > 50 and 0.1 < melted < 0.9
    assert abs(E1 - E0 - P * t1) < 1e-13 * E0
    assert np.array_equal(p.field("phase"), np.where(p.material == 0, 1, 0).astype(np.int32))
    assert any("phase" in e for e in stats.events)


def _plate(grid, y):
    """A slip collider filling y < ``y`` [m] (signed distance on the grid's nodes)."""
    xs = np.arange(grid.shape[0] + 1) * grid.dx
    ys = np.arange(grid.shape[1] + 1) * grid.dx
    sdf = np.broadcast_to(ys[None, :] - y, (xs.size, ys.size)).copy()
    return Collider(sdf=sdf, origin=(0.0, 0.0), spacing=grid.dx, boundary="slip", name="plate")


def stefan_lambda(St):
    """λ of the Neumann solution: λ exp(λ²) erf λ = St / √π."""
    return brentq(lambda v: v * math.exp(v * v) * math.erf(v) - St / math.sqrt(math.pi), 1e-9, 3.0)


def stefan_run(cells=40, steps=400, St=0.1, verbose=True, **switch):
    """One-phase Stefan problem: a still column of solid at T_m between slip side walls (insulated),
    its bottom face on a plate (collider) held at T_m + ΔT (h = 1e5 W/(m² K) ≫ κ/dx), no gravity;
    returns [(t/t_end, s [m], 2 λ √(α t) [m], e [m])] at t/t_end = 0.1, 0.25, 0.5, 1 with s = Σ m f / (ρ W)
    the melted thickness and e the liquid rows' edge (the highest liquid-row particle + dx/4) (t_end: the
    front at 0.6 of the column). ``steps``: equal steps to t_end; ``switch``: melt_at, freeze_at."""
    lam = stefan_lambda(St)
    layer = 2
    grid = GridSpec((0.0, 0.0), DX, (10, cells + 8 + layer))
    lo, hi = grid.walls_bounds()
    yb = lo[1] + layer * DX
    x = lattice((lo[0], yb), (hi[0], yb + cells * DX), DX / 2)
    rho, cp, kap, Tm, dT = 1000.0, 1000.0, 1.0, 300.0, 10.0
    L = cp * dT / St
    alpha = kap / (rho * cp)
    t_end = (0.6 * cells * DX / (2 * lam)) ** 2 / alpha
    model = Model(grid, materials=_wax(rho, cp, kap), gravity=(0.0, 0.0), walls="slip", colliders=(_plate(grid, yb),),
                  heat=HeatSettings(collider_temperature=(Tm + dT,), collider_transfer=(1.0e5,)),
                  phase=_phase(Tm, L, **switch), dt_max=t_end / steps, dt_min=1e-9)
    p = Particles.create(x, rho, vol0=(DX / 2) ** 2, with_F=True)
    p.set_field("temperature", Tm)
    W = hi[0] - lo[0]
    out, t = [], 0.0
    for frac in (0.1, 0.25, 0.5, 1.0):
        driver.advance(model, p, t, frac * t_end, integrator="implicit")
        t = frac * t_end
        s = float((p.mass * p.field("melt")).sum() / (rho * W))
        ex = 2 * lam * math.sqrt(alpha * t)
        liq = p.material == 1
        e = float(p.x[liq, 1].max() + DX / 4 - yb) if liq.any() else 0.0
        out.append((frac, s, ex, e))
        if verbose:
            print(f"t/t_end = {frac}: s = {s / DX:.3f} dx, Neumann {ex / DX:.3f} dx, {100 * (s - ex) / ex:+.2f} %; "
                  f"liquid rows to {e / DX:.2f} dx")
    assert np.abs(p.v).max() == 0.0
    return out


def test_one_phase_stefan_front_follows_the_neumann_solution():
    """St = 0.1: the melted thickness s(t) against 2 λ √(α t) within 3 % once the front is 10 dx in
    (t ≥ t_end/4; at t_end/10, s ≈ 7 dx, the splitting lag of one step is −6 %)."""
    out = stefan_run()
    for frac, s, ex, e in out[1:]:
        assert abs(s - ex) < 0.03 * ex
        assert abs(e - s) < 1.5 * DX          # the rows switch at f = ½: the liquid's edge at the front
    assert out[-1][1] > out[-2][1] > out[-3][1]


def test_melted_mass_under_a_known_heat_flux():
    """A block of mass M at T_m − ΔT, κ high (lumped), a heater layer at its bottom face putting in
    q A: between warm-up and melt-through the melted mass is (q A t − M c_p ΔT)/L within 0.5 % of M
    (the rows switch when f passes ½), and the melt is complete (f = 1) within 2 % of
    t* = M (L + c_p ΔT)/(q A), i.e. the melted mass is q A t/(L + c_p ΔT) there."""
    H = 16
    grid = GridSpec((0.0, 0.0), DX, (12, H + 8))
    lo, hi = grid.walls_bounds()
    p = Particles.create(lattice(lo, (hi[0], lo[1] + H * DX), DX / 2), 1000.0, vol0=(DX / 2) ** 2, with_F=True)
    rho, cp, Tm, dT, L = 1000.0, 1000.0, 300.0, 10.0, 1.0e4
    M = float(p.mass.sum())
    W = hi[0] - lo[0]
    t_melt = 100.0
    q = M * (L + cp * dT) / (W * t_melt)
    src = HeatSource(lo=(lo[0] - DX, lo[1] - DX), hi=(hi[0] + DX, lo[1] + DX), power=q * W, name="heater")
    model = Model(grid, materials=_wax(rho, cp, kappa=1.0e5), gravity=(0.0, 0.0), walls="slip",
                  heat=HeatSettings(regions=(src,)), phase=_phase(Tm, L), dt_max=t_melt / 100, dt_min=1e-9)
    p.set_field("temperature", Tm - dT)
    tw = M * cp * dT / (q * W)
    t = 0.0
    for frac, row in ((0.45, 0), (0.75, 1)):
        t1 = tw + frac * (t_melt - tw)
        driver.advance(model, p, t, t1, integrator="implicit")
        t = t1
        Mm = float((p.mass * p.field("melt")).sum())
        ex = (q * W * t - M * cp * dT) / L
        print(f"t = {t:.2f} s: melted {Mm:.5f} kg/m, (q A t − M c_p ΔT)/L = {ex:.5f} ({100 * (Mm - ex) / M:+.3f} % "
              f"of M); liquid rows {(p.material == 1).mean():.3f}")
        assert abs(Mm - ex) < 0.005 * M
        assert (p.material == row).any() and (row == 0 or (p.material == 1).all())
    driver.advance(model, p, t, 0.98 * t_melt, integrator="implicit")
    f98 = float((p.mass * p.field("melt")).sum()) / M
    driver.advance(model, p, 0.98 * t_melt, 1.02 * t_melt, integrator="implicit")
    print(f"melted fraction at 0.98 t*: {f98:.4f}; at 1.02 t*: min f = {p.field('melt').min()}")
    assert 0.95 < f98 < 1.0 and (p.field("melt") == 1.0).all()


def _floor_block(T, Tm=330.0, L=2.0e4, mu=1.0e6, cells=8):
    """A square block (``cells`` dx) on a slip floor under gravity at temperature T, wax with a
    stiff solid row (μ = λ = 1e6 Pa: sag ρ g H / E ~ 1e-3) and a viscous liquid row."""
    grid = GridSpec((0.0, 0.0), DX, (36, 20))
    lo, hi = grid.walls_bounds()
    c = 0.5 * (lo[0] + hi[0])
    x = lattice((c - cells / 2 * DX, lo[1]), (c + cells / 2 * DX, lo[1] + cells * DX), DX / 2)
    model = Model(grid, materials=_wax(cp=2000.0, kappa=0.2, mu=mu, bulk=mu, viscosity=0.5), walls="slip",
                  phase=_phase(Tm, L), dt_max=0.01)
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** 2, with_F=True)
    p.set_field("temperature", T)
    return model, p


def _extent(p):
    return np.ptp(p.x[:, 0]), np.ptp(p.x[:, 1])


def test_a_solid_block_keeps_its_shape_and_the_same_block_above_the_melting_point_spreads():
    """Below T_m (nothing melts): after 1 s on the floor every particle is within 1 % of the block's
    size of where it started (rigid shift removed). Above T_m by more than L/c_p it melts in its first
    step and spreads as a liquid (width > 1.5×, height < 0.6× after 1 s)."""
    model, p = _floor_block(300.0)
    x0 = p.x[np.argsort(p.ids)].copy()
    w0, h0 = _extent(p)
    driver.advance(model, p, 0.0, 1.0, integrator="implicit")
    x1 = p.x[np.argsort(p.ids)]
    dev = np.abs((x1 - x1.mean(0)) - (x0 - x0.mean(0))).max() / h0
    print(f"solid: max shape change {100 * dev:.3f} % of the size; melted {p.field('melt').max()}")
    assert dev < 0.01 and (p.material == 0).all() and p.field("melt").max() == 0.0
    model, p = _floor_block(330.0 + 2.0e4 / 2000.0 + 5.0)
    driver.advance(model, p, 0.0, 1.0, integrator="implicit")
    w1, h1 = _extent(p)
    print(f"above T_m: width {w0 / DX:.2f} -> {w1 / DX:.2f} dx, height {h0 / DX:.2f} -> {h1 / DX:.2f} dx")
    assert (p.material == 1).all()
    assert w1 > 1.5 * w0 and h1 < 0.6 * h0


@pytest.mark.slow
def test_refreeze_of_a_drop_landing_on_a_cold_collider_keeps_the_shape():
    """A liquid block just above T_m falls 3 dx onto a plate (a slip collider) held at T_m − 30 K, spreads
    while it freezes from the plate up; once every particle is solid its shape holds: 0.5 s later
    every particle is within 1 % of the block's size of where it was."""
    Tm, L = 330.0, 2.0e3
    grid = GridSpec((0.0, 0.0), DX, (36, 24))
    lo, hi = grid.walls_bounds()
    c = 0.5 * (lo[0] + hi[0])
    yp = lo[1] + 2 * DX
    x = lattice((c - 4 * DX, yp + 3 * DX), (c + 4 * DX, yp + 11 * DX), DX / 2)
    model = Model(grid, materials=_wax(cp=2000.0, kappa=1000.0, mu=1.0e6, bulk=1.0e6, viscosity=50.0), walls="slip",
                  colliders=(_plate(grid, yp),),
                  heat=HeatSettings(collider_temperature=(Tm - 30.0,), collider_transfer=(1.0e5,)),
                  phase=_phase(Tm, L), dt_max=0.01)
    p = Particles.create(x, 1000.0, vol0=(DX / 2) ** 2, with_F=True)
    p.material[:] = 1
    p.set_field("temperature", Tm + 1.0)
    w0, h0 = _extent(p)
    t = 0.0
    while (p.material == 1).any():
        assert t < 5.0, f"{int((p.material == 1).sum())} particles still liquid at t = {t} s"
        driver.advance(model, p, t, t + 0.25, integrator="implicit")
        t += 0.25
    w1, h1 = _extent(p)
    x0 = p.x[np.argsort(p.ids)].copy()
    driver.advance(model, p, t, t + 0.5, integrator="implicit")
    x1 = p.x[np.argsort(p.ids)]
    dev = np.abs((x1 - x1.mean(0)) - (x0 - x0.mean(0))).max() / h1
    print(f"frozen at t = {t} s: width {w0 / DX:.2f} -> {w1 / DX:.2f} dx, height {h0 / DX:.2f} -> {h1 / DX:.2f} dx, "
          f"lowest particle {(p.x[:, 1].min() - yp) / DX:.2f} dx above the plate; then max shape change "
          f"{100 * dev:.3f} % in 0.5 s")
    assert w1 > 1.05 * w0          # it flowed before it froze
    assert 0.0 < p.x[:, 1].min() - yp < 0.5 * DX    # it landed on the plate
    assert dev < 0.01 and (p.material == 0).all()


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")
def test_phase_is_the_same_bits_on_one_and_two_threads():
    """The block with the source: identical T, f and material rows on 1 and 2 threads."""
    out = []
    for nt in (1, 2):
        grid = GridSpec((0.0, 0.0), DX, (20, 20))
        lo, hi = grid.walls_bounds()
        x = lattice(lo, (hi[0], lo[1] + 6 * DX), DX / 2)
        src = HeatSource(lo=(lo[0], lo[1]), hi=(lo[0] + 4 * DX, lo[1] + 6 * DX), power=1.0e6)
        model = Model(grid, materials=_wax(cp=2000.0, kappa=5.0), gravity=(0.0, 0.0), walls="slip",
                      heat=HeatSettings(regions=(src,)), phase=_phase(330.0, 2.0e4), dt_max=0.02)
        p = Particles.create(x, 1000.0, vol0=(DX / 2) ** 2, with_F=True)
        p.set_field("temperature", 320.0)
        numba.set_num_threads(nt)
        driver.advance(model, p, 0.0, 0.4, integrator="implicit")
        o = np.argsort(p.ids)
        out.append((p.field("temperature")[o].copy(), p.field("melt")[o].copy(), p.material[o].copy()))
    numba.set_num_threads(1)
    assert (out[0][2] == 1).any()
    for a, b in zip(*out):
        assert np.array_equal(a, b)


def test_bad_phase_settings_are_refused():
    with pytest.raises(InputError, match="latent_heat"):
        PhaseChange(0, 1, 330.0, -1.0)
    with pytest.raises(InputError, match="melting_point"):
        PhaseChange(0, 1, 0.0, 1e5)
    with pytest.raises(InputError, match="rows must differ"):
        PhaseChange(1, 1, 330.0, 1e5)
    with pytest.raises(InputError, match="more than one"):
        PhaseSettings((PhaseChange(0, 1, 330.0, 1e5), PhaseChange(2, 1, 330.0, 1e5)))
    with pytest.raises(InputError, match="freeze_at"):
        PhaseSettings(freeze_at=0.8, melt_at=0.5)
    grid = GridSpec((0.0, 0.0), DX, (16, 16))
    s, l = _wax()
    with pytest.raises(InputError, match="must be a solid"):
        Model(grid, materials=(l, s), phase=_phase(330.0, 1e5))
    with pytest.raises(InputError, match="same positive heat_capacity"):
        Model(grid, materials=(s, Material(name="l", bulk=1e4, heat_capacity=500.0)), phase=_phase(330.0, 1e5))
    with pytest.raises(InputError, match="same density"):
        Model(grid, materials=(s, Material(name="l", density=900.0, bulk=1e4, heat_capacity=1000.0)),
              phase=_phase(330.0, 1e5))
    with pytest.raises(InputError, match="has 2 material"):
        Model(grid, materials=(s, l), phase=PhaseSettings((PhaseChange(0, 2, 330.0, 1e5),)))
    tb = phase_tables(Model(grid, materials=(s, l), phase=_phase(330.0, 1e5)), _phase(330.0, 1e5))
    assert tb["other"].tolist() == [1, 0] and tb["solid"].tolist() == [1, 0]


def test_no_phase_stage_without_a_temperature_field_or_settings():
    grid = GridSpec((0.0, 0.0), DX, (16, 16))
    p = Particles.create(lattice((0.1, 0.1), (0.15, 0.15), DX / 2), 1000.0, vol0=(DX / 2) ** 2, with_F=True)
    model = Model(grid, materials=_wax(), phase=_phase(330.0, 1e5))
    assert driver.scene_stages(model, p) == []
    p.set_field("temperature", 300.0)
    st = driver.scene_stages(model, p)
    assert [s.name for s in st] == ["phase", "heat"] and isinstance(st[0], PhaseStage)
    plain = Model(grid, materials=_wax())
    assert [s.name for s in driver.scene_stages(plain, p)] == ["heat"]
