"""3D oscillating drop, mode l = 2 (slow tier): the frequency of the implicit (backward-Euler) surface
tension step against the backward-Euler-corrected analytic value atan(ω₀ dt)/dt,
ω₀² = l(l−1)(l+2) k/(ρR³), within the 2 % of issue 4.

Scene and measurement are those of ``tools/report_surface_tension.py`` (both import them from
``validation/drop.py``, so the test and docs/validation/surface_tension.md cannot drift apart): ball R = 0.1 m, k = 1 N/m, ρ = 1000 kg/m³,
inviscid, λ = 2000 Pa (ω₀R/c = 0.2), started with the l = 2 potential flow; Q(t) = Σ m (2z² − x² − y²)/Σ m
fitted by a damped sinusoid over 1.5 periods; Newton stopped at 2e-4 × the initial velocity amplitude.

Measured 13 Dec 2026 at R = 10 cells, ω₀dt = 0.125 (dt = 3.5 × the capillary limit, 33.5k particles):
−1.55 % against atan(ω₀dt)/dt (−2.05 % against ω₀), decay rate +0.190 /s (backward Euler 0.175),
10.7 Newton iterations per step, 308 s as a pytest run on the 2-core machine (one Numba thread), with
the marching-cubes isosurface (−1.57 %, decay 0.183 /s with marching tetrahedra). The same run measured −3.07 % before two fixes:

* the step's incremental potential lacked the liquid pressure's second-order volume term (the
  integrator linearises Ĵ = J (1 + dt tr ∇v̂)); it cancels the surface energy's own second-order area
  loss under the linear map I + dt ∇v̂, so without it the implicit part of the capillary force had the
  wrong sign: the oscillation grew (fitted decay rate −0.039 /s at R = 6 cells instead of backward
  Euler's +0.17 /s) and ran 0.6–1.1 % slow (solver.integrators.implicit_surface, module docstring);
* the Newton rule (2e-3 × the velocity amplitude) stopped early: its error estimate divides by the
  block diagonal, which holds the pressure stiffness (c dt/dx)² m, so for the divergence-free mode it
  reads ~25–40 × low (R = 8 cells: −3.52 % at 2e-3, −3.03 % at 2e-4, −3.02 % at 2e-5).

At R = 8 cells the implicit run now gives −2.18 % (the explicit step −1.90 % against ω₀): what is left is
the spatial error of the MPM drop, which both integrators share and which falls with resolution — mostly
APIC's affine inertia (the quadratic B-spline grid mass adds D = dx²/4 per axis to each particle's second
moment: the mode's inertia rises by 1.25 (dx/R)², 1.9 % at R = 8 cells, ω lower by half that) and the
contour sitting ~0.05 dx inside the particle volume (ω ∝ R_contour).
"""
import numpy as np
import pytest

NC = 10            # drop radius in cells
OMEGA_DT = 0.125   # ω₀ dt
BOUND = 0.02       # the issue's 2 % (measured −1.55 %)


@pytest.mark.slow
def test_oscillating_drop_3d_l2_frequency():
    import numba

    from validation import drop as rst

    numba.set_num_threads(1)
    r = rst.drop3d(NC, "implicit", OMEGA_DT / rst.OMEGA0)
    be_decay = np.log1p((r["omega0"] * r["dt"]) ** 2) / (2 * r["dt"])
    print(f"3D l=2 drop R = {NC} dx, omega0 dt = {OMEGA_DT}: omega {r['omega']:.4f} vs atan-corrected "
          f"{r['omega_ref']:.4f} ({r['err']:+.2%}), vs omega0 {r['omega0']:.4f} ({r['err_vs_omega0']:+.2%}), "
          f"decay rate {r['gamma']:+.3f} /s (backward Euler {be_decay:.3f}), Newton {r['newton_mean']:.1f}/step, "
          f"fit residual {r['fit_res']:.1e}, wall {r['wall']:.0f} s")
    assert np.isfinite(r["omega"]) and r["fit_res"] < 0.05
    assert abs(r["err"]) < BOUND
    # backward Euler damps the oscillation (it grew while the step's capillary stiffness had the wrong sign)
    assert 0.5 * be_decay < r["gamma"] < 2.0 * be_decay
