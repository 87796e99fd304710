"""The implicit midpoint rule (``integrator="midpoint"``, :func:`solver.integrators.implicit.core`): the
backward-Euler solve of the half step, x and F moved over the whole step with its velocity v̂ = v_{n+½},
the particles' velocity from v_{n+1} = 2 v̂ − v_n (the wall's on constrained components).

Second order and without numerical damping: exact in free fall (backward Euler is off by ½ g T dt), a
capillary oscillation keeps its amplitude (backward Euler decays it at ln(1 + (ω₀dt)²)/(2dt)) and its
frequency lags by (ω₀dt)²/12 instead of (ω₀dt)²/3; the solve, and so the momentum balance, is backward
Euler's own.
"""
import math

import numpy as np
import pytest

from conftest import lattice
from solver import GridSpec, Material, Model, Particles
from solver.integrators import driver, implicit_surface
from validation import oscillation_2d as osc
from validation.drop import OMEGA0, drop3d, fit_frequency

pytestmark = pytest.mark.usefixtures("one_thread")


def _falling_block(integrator, T=0.1):
    """A 2D water block (λ = 1e4 Pa) thrown sideways at 0.3 m/s in gravity, no walls: (centroid error
    against x0 + v0 T + ½ g T² [m] (2,), mean velocity error against v0 + g T [m/s] (2,), steps)."""
    dx = 0.01
    grid = GridSpec((0.0, 0.0), dx, (24, 40))
    p = Particles.create(lattice(np.array([0.08, 0.25]), np.array([0.16, 0.33]), dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    p.v[:, 0] = 0.3
    x0 = p.x.mean(0).copy()
    g = np.array([0.0, -9.81])
    model = Model(grid, materials=(Material(bulk=1e4),), gravity=tuple(g), walls=None, dt_max=0.01)
    st = driver.advance(model, p, 0.0, T, integrator=integrator)
    v0 = np.array([0.3, 0.0])
    return p.x.mean(0) - (x0 + v0 * T + 0.5 * g * T * T), p.v.mean(0) - (v0 + g * T), st.steps


def test_free_fall_is_exact_with_the_midpoint_rule():
    """Uniform motion under gravity: the midpoint rule lands on the parabola to round-off; backward
    Euler (x ← x + dt v_{n+1}) falls ½ g T dt too far (measured 3.65 mm after 0.1 s), the check that
    this test tells the two apart."""
    dx_mid, dv_mid, n = _falling_block("midpoint")
    dx_be, dv_be, _ = _falling_block("implicit")
    assert n >= 5
    assert np.abs(dx_mid).max() < 1e-12 and np.abs(dv_mid).max() < 1e-12
    assert np.abs(dv_be).max() < 1e-12          # the velocities agree: only the positions lag
    assert -dx_be[1] > 1e-3


def _oscillation_2d(integrator, dt, T_end=10.5):
    """The 2D n = 2 capillary oscillation of :mod:`validation.oscillation_2d` at k = 1 N/m: (ω fitted, γ
    fitted [1/s], ω₀ [rad/s] from the particles' area, max |momentum| / (M A R))."""
    model, p = osc.disc()
    om0 = math.sqrt(6.0 / (1000.0 * (p.vol0.sum() / math.pi) ** 1.5))
    ts, ds, mom = [0.0], [0.0], 0.0
    t = 0.0
    for _ in range(int(round(T_end / dt))):
        p, _info = implicit_surface.step(model, p, dt, t, 1.0, integrator=integrator)
        t += dt
        ts.append(t)
        ds.append(osc.moment(p))
        mom = max(mom, float(np.abs((p.mass[:, None] * p.v).sum(0)).max()))
    om, gamma, _ = fit_frequency(np.array(ts), np.array(ds), om0)
    return om, gamma, om0, mom / (p.mass.sum() * osc.A * osc.R)


def test_a_2d_capillary_oscillation_keeps_its_amplitude_with_the_midpoint_rule():
    """At ω₀dt = 0.25 (dt = 0.2 s): backward Euler decays the mode at 0.150 /s (its own rate
    ln(1 + (ω₀dt)²)/(2dt) = 0.152) and lags ω₀ by 2.96 %; the midpoint rule measured 0.0013 /s and
    −1.87 % (−1.37 % against its own 2 atan(ω₀dt/2)/dt: the spatial error, −1.33 % for backward Euler at
    ω₀dt = 0.0625). Momentum stays zero to round-off with both."""
    om_m, g_m, om0, mom_m = _oscillation_2d("midpoint", 0.2)
    om_b, g_b, _, mom_b = _oscillation_2d("implicit", 0.2)
    x = om0 * 0.2
    assert g_b > 0.5 * math.log(1 + x * x) / (2 * 0.2)
    assert abs(g_m) < 0.05 * g_b
    own = 2 * math.atan(x / 2) / 0.2
    assert abs(om_m / own - 1) < 0.02
    assert abs(om_m / om0 - 1) < abs(om_b / om0 - 1) - 0.005
    assert mom_m < 1e-12 and mom_b < 1e-12


def test_the_3d_l2_drop_with_the_midpoint_rule():
    """The 3D l = 2 drop of ``validation.drop`` (R = 8 cells, 17k particles, inviscid, the solver's own
    surface forms: exact at the half step's 2.5 × the capillary limit) at ω₀dt = 0.25: frequency within
    2.5 % of the midpoint's own 2 atan(ω₀dt/2)/dt (measured −2.10 %; the explicit step at R = 8 reads
    −1.90 % against ω₀, the spatial error), and no numerical decay (measured 0.0023 /s; backward Euler's
    own rate at this step is 0.35 /s)."""
    r = drop3d(8, "midpoint", 0.25 / OMEGA0, surface_fix="auto")
    assert abs(r["err"]) < 0.025
    x = r["omega0"] * r["dt"]
    assert abs(r["gamma"]) < 0.05 * math.log(1 + x * x) / (2 * r["dt"])
