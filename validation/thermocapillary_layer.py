"""Thermocapillary flow in a shallow closed 2D layer (issue 12; docs/validation/heat.md).

A layer of height h = ``cells`` dx fills the box between sticky end walls on a sticky floor, free top,
gravity off; k = k₀ − β (T − T₀) with T linear in x and carried by the particles (no heat capacity),
so τ = dk/dx = β |dT/dx|. Lubrication (closed layer, zero net flux):
u(ζ) = τ h/(4 μ) (3 ζ² − 2 ζ), ζ = z/h, surface velocity U = τ h/(4 μ), flow from hot to cold.
Prints, every half viscous time ρ h²/μ, the top particle layer's mean v_x at mid-length against
u(ζ) at its height. The lubrication result needs a flat surface: the return flow's pressure gradient
3τ/(2h) must come from the surface's curvature, so k₀ must be large against τ L²/h (k₀ = 50 N/m:
within 3 % after 2 viscous times; k₀ = 0.05: 3.5 × too fast, the surface still tilting, and
k₀ = 5: 1.06 after 15 viscous times, still relaxing).

    .venv/bin/python -m validation.thermocapillary_layer [cells=8] [mu=10] [integrator=implicit] [k0=50]

(``--law position`` uses the material's position gradient k = k₀ + τ (x − x_c) instead of k(T).)
"""
from __future__ import annotations

import sys
import time

import numpy as np

from solver import GridSpec, Material, Model, Particles
from solver.integrators import driver
from solver.state import StepStats
from solver.surface.surface_law import FieldDependence
from validation.drop import lattice


def run(cells=8, mu=10.0, integrator="implicit", k0=50.0, law="temperature", periods=8, verbose=True):
    """Run the layer for ``periods`` half viscous times; returns (top layer v_x [m/s], lubrication
    u(ζ) there [m/s], mean v_x of the bottom half at mid-length [m/s], U = τh/(4μ) [m/s])."""
    dx = 1.0 / 64
    grid = GridSpec((0.0, 0.0), dx, (6 * cells + 8, cells + 12))
    lo, hi = grid.walls_bounds()
    h = cells * dx
    p = Particles.create(lattice((lo[0], lo[1]), (hi[0], lo[1] + h), dx / 2), 1000.0, vol0=(dx / 2) ** 2)
    xc = 0.5 * (lo[0] + hi[0])
    tau, beta, T0 = 0.1, 1e-3, 300.0
    if law == "temperature":
        p.set_field("temperature", T0 - tau / beta * (p.x[:, 0] - xc))
        mat = Material(bulk=1e4, viscosity=mu, surface_tension=k0,
                       surface_tension_law=FieldDependence(temperature_coefficient=beta, reference_temperature=T0))
    else:
        mat = Material(bulk=1e4, viscosity=mu, surface_tension=k0 - tau * xc, surface_tension_gradient=(tau, 0.0))
    model = Model(grid, materials=(mat,), gravity=(0.0, 0.0), walls="sticky", dt_max=0.05, dt_min=1e-7)
    U = tau * h / (4 * mu)
    tv = 1000 * h * h / mu
    if verbose:
        print(f"U = {U:.4e} m/s, viscous time {tv:.3g} s, Ca = {mu * U / k0:.3g}")
    t, t0 = 0.0, time.time()
    for _ in range(periods):
        st = StepStats()
        driver.advance(model, p, t, t + 0.5 * tv, integrator=integrator, stats=st)
        t += 0.5 * tv
        mid = np.abs(p.x[:, 0] - xc) < 2 * dx
        sel = mid & (p.x[:, 1] > p.x[mid, 1].max() - 0.1 * dx)
        zeta = (p.x[sel, 1] - lo[1]).mean() / h
        u_th = U * (3 * zeta ** 2 - 2 * zeta)
        u = p.v[sel, 0].mean()
        if verbose:
            print(f"t = {t / tv:.1f} viscous times ({st.steps} steps): top layer v_x {u:.4e} m/s, lubrication "
                  f"{u_th:.4e} at zeta = {zeta:.3f}, ratio {u / u_th:.3f} ({time.time() - t0:.0f} s)", flush=True)
    low = mid & (p.x[:, 1] < lo[1] + 0.5 * h)
    return u, u_th, float(p.v[low, 0].mean()), U


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    kinds = [str, float, str, float]
    kw = dict(zip(("cells", "mu", "integrator", "k0"), [int(args[0])] + [k(a) for k, a in zip(kinds[1:], args[1:])]
                  if args else []))
    if "--law" in sys.argv:
        kw["law"] = sys.argv[sys.argv.index("--law") + 1]
    run(**kw)
