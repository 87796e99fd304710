"""3D oscillating drop, mode l = 2 (slow tier): the frequency of the implicit (backward-Euler) surface
tension step against the backward-Euler-corrected analytic value atan(ω₀ dt)/dt,
ω₀² = l(l−1)(l+2) k/(ρR³).

Scene and measurement are those of ``tools/report_surface_tension.py`` (imported from there so the test
and docs/validation/surface_tension.md cannot drift apart): ball R = 0.1 m, k = 1 N/m, ρ = 1000 kg/m³,
inviscid, λ = 2000 Pa (ω₀R/c = 0.2), started with the l = 2 potential flow; Q(t) = Σ m (2z² − x² − y²)/Σ m
fitted by a damped sinusoid over 1.5 periods.

HONEST STATUS (measured 13 Dec 2026, see the report): the issue asks for 2 %; this does NOT reach it.
Measured −3.07 % at R = 10 cells, ω₀dt = 0.125 (dt = 3.5 × the capillary limit; 76 steps, 5.0 Newton
iterations per step, 109 s as a pytest run, 137 s with another job on the shared 2-core machine,
one Numba thread). The error is a
spatial-resolution error, not a time-step one: at ω₀dt = 0.125 it falls as R = 6, 8, 10 cells:
−4.13 %, −3.52 %, −3.07 % (slightly slower than 1/R; 2 % would need R ≈ 16 cells, ~8× the particles,
not affordable here), and the explicit step at its stable step shows the same size of error (−3.3 % at
R = 6). Larger steps at R ≥ 8 cells do not run: at R = 8, ω₀dt = 0.5 and at R = 10, ω₀dt = 0.25 the
Newton solve (clamped 3D surface Hessian) stalls above its tolerance (residual ~1e-4 m/s) and hits the
100-iteration cap. So this test asserts what is reached, |error| < 3.5 % with the sign (low), to catch
regressions; the 2 % target of issue 4 stays open for 3D.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

NC = 10           # drop radius in cells (the finest resolution whose Newton solves converge)
OMEGA_DT = 0.125   # ω₀ dt
BOUND = 0.035     # |relative error| bound asserted (measured −3.07 %)


@pytest.mark.slow
def test_oscillating_drop_3d_l2_frequency():
    import numba

    import report_surface_tension as rst

    numba.set_num_threads(1)
    r = rst.drop3d(NC, "implicit", OMEGA_DT / rst.OMEGA0)
    print(f"3D l=2 drop R = {NC} dx, omega0 dt = {OMEGA_DT}: omega {r['omega']:.4f} vs atan-corrected "
          f"{r['omega_ref']:.4f} ({r['err']:+.2%}), vs omega0 {r['omega0']:.4f} ({r['err_vs_omega0']:+.2%}), "
          f"Newton {r['newton_mean']:.1f}/step, fit residual {r['fit_res']:.1e}, wall {r['wall']:.0f} s")
    assert np.isfinite(r["omega"]) and r["fit_res"] < 0.05
    # the measured frequency is low (under-resolved surface at R = NC cells), never high
    assert -BOUND < r["err"] < 0.0
