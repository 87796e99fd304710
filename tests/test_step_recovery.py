"""How the driver gets through hard steps: the retry cap that grows back, Newton's slow-convergence guard,
and the convex fallback of the implicit surface step (solver.integrators.stepping / implicit / driver)."""
import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.integrators import driver, explicit, implicit, stepping
from solver.surface.surface_step import SurfaceStage

pytestmark = pytest.mark.usefixtures("one_thread")


def _block_2d():
    grid = GridSpec.box((0.0, 0.0), (1.0, 1.0), 0.05)
    x = np.stack(np.meshgrid(np.arange(0.3, 0.6, 0.025), np.arange(0.2, 0.5, 0.025)), -1).reshape(-1, 2)
    model = Model(grid, materials=(Material(bulk=1e4),), dt_max=2e-3)
    return model, Particles.create(x, 1000.0, vol0=0.025 ** 2)


def _poison(monkeypatch, when):
    """explicit.core leaves a NaN velocity whenever when(dt) is true (a numerical failure of that step);
    returns the list that receives (dt, failed) of every step tried."""
    real = explicit.core
    tried = []

    def poisoned(m, p, dt, t, ws, terms=()):
        real(m, p, dt, t, ws, terms)
        bad = when(dt)
        if bad:
            p.v[3, 0] = np.nan
        tried.append((dt, bad))

    monkeypatch.setattr(explicit, "core", poisoned)
    return tried


def test_the_halved_step_grows_back_after_a_failure(monkeypatch):
    """One failed step halves the step; after GROW_AFTER good steps the cap doubles back to the bound
    (before, the halved step held for the rest of the advance)."""
    model, p = _block_2d()
    calls = {"n": 0}

    def first(dt):
        calls["n"] += 1
        return calls["n"] == 1

    tried = _poison(monkeypatch, first)
    st = explicit.advance(model, p, 0.0, 0.04)
    assert tried[0][1] and not any(bad for _, bad in tried[1:])
    big = tried[0][0]
    dts = [dt for dt, _ in tried[1:]]
    g = stepping.GROW_AFTER
    assert all(d <= 0.5 * big * (1 + 1e-12) for d in dts[:g])
    assert dts[g] == pytest.approx(big, rel=1e-9) and max(dts) == pytest.approx(big, rel=1e-9)
    assert sum(dts) == pytest.approx(0.04, rel=1e-12) and st.retries == 1
    assert np.isfinite(p.x).all()


def test_repeated_failures_at_the_large_step_back_off(monkeypatch):
    """A step size that always fails is tried again after 4, then 8, then 16 good steps (back-off), so
    the failures stay few and the advance still lands on t1."""
    model, p = _block_2d()
    tried = _poison(monkeypatch, lambda dt: dt > 1.5e-3)
    st = explicit.advance(model, p, 0.0, 0.1)
    retries = [e for e in st.events if e["event"] == "retry"]
    good = [dt for dt, bad in tried if not bad]
    g = stepping.GROW_AFTER
    # steps of 1 ms; the 2 ms step is tried first, then after g, g + 2g, g + 2g + 4g, ... good steps
    expected = 1 + sum(1 for k in range(8) if g * (2 ** (k + 1) - 1) < len(good))
    assert st.retries == len(retries) == sum(bad for _, bad in tried) == expected
    assert all(dt <= 1e-3 * (1 + 1e-12) for dt in good)
    assert sum(good) == pytest.approx(0.1, rel=1e-12)


def test_newton_that_cannot_reach_its_tolerance_in_time_is_called_hopeless():
    tol, cap = 1e-6, 30
    halving_every_5 = [1e-2 * 0.5 ** (i / 5) for i in range(17)]     # needs ~60 more iterations
    assert implicit._hopeless(halving_every_5, tol, cap)
    assert not implicit._hopeless(halving_every_5[:15], tol, cap)     # too early to say: half the cap
    quadratic = [1e-2 * 0.6 ** i for i in range(17)]                 # reaches 1e-6 by iteration 18
    assert not implicit._hopeless(quadratic, tol, cap)
    assert implicit._hopeless([1e-3] * 17, tol, cap)                  # no progress at all
    slow_start = [1e-2 * 0.9 ** i for i in range(9)]                 # damped steps first (cap 100):
    assert not implicit._hopeless(slow_start, tol, 100)              # not judged before iteration 51


def _cube_3d():
    dx = 1.0 / 32
    grid = GridSpec((0.0,) * 3, dx, (14,) * 3)
    c = np.full(3, 7 * dx)
    p = Particles.create(lattice(c - 2 * dx, c + 2 * dx, dx / 2), 1000.0, vol0=(dx / 2) ** 3)
    model = Model(grid, materials=(Material(bulk=1e4),), gravity=(0.0,) * 3, walls=None, dt_max=2e-3)
    return model, p


def test_convex_fallback_switches_only_an_automatic_exact_choice():
    model, p = _cube_3d()
    st = SurfaceStage(1.0)
    st.begin(model, p, 0.0, 1e-2)
    small, big = 1e-4, 1.0           # k dt² below / far above ρ dx³ = 0.0305
    alt = driver.convex_fallback(model, [st], small)
    assert alt is not None and alt[0].surface_fix == "convex" and st.surface_fix == "auto"
    assert alt[0].k_max == st.k_max
    assert driver.convex_fallback(model, [st], big) is None            # auto already chose convex
    fixed = SurfaceStage(1.0, surface_fix="clamp")
    fixed.begin(model, p, 0.0, 1e-2)
    assert driver.convex_fallback(model, [fixed], small) is None        # the user's own choice stays


def test_an_implicit_surface_step_that_fails_with_the_exact_forms_is_redone_convex(monkeypatch):
    """The retry with the convex forms runs at the same dt (no halving) and gives the bits of a run that
    asked for them from the start."""
    real = implicit.solve

    def exact_fails(prob, trace=None):
        surf = [t for t in prob.terms if t.name == "surface"]
        if surf and surf[0].fix != "convex":
            raise implicit.SolveFailure("injected failure of the exact forms")
        return real(prob, trace)

    monkeypatch.setattr(implicit, "solve", exact_fails)
    model, p = _cube_3d()
    q = p.copy()
    st = driver.advance(model, p, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(0.05)])
    steps = [e for e in st.events if e["event"] == "surface_step"]
    # the first step falls back; the rest of the advance starts convex (and says so)
    assert st.retries == 0 and steps and steps[0]["fallback"].startswith("convex: injected")
    assert all(e["fallback"].startswith("convex: the exact forms failed at t = 0 s") for e in steps[1:])
    ref = driver.advance(model, q, 0.0, 0.01, integrator="implicit", stages=[SurfaceStage(0.05, surface_fix="convex")])
    assert ref.steps == st.steps
    np.testing.assert_array_equal(p.x, q.x)
    np.testing.assert_array_equal(p.v, q.v)
