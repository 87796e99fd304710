"""``tools/equal_error.py``: the equal-error estimate from the big surface-tension report's table."""
import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ee():
    spec = importlib.util.spec_from_file_location("equal_error", ROOT / "tools" / "equal_error.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _report(tmp_path, rows):
    """A report with the table of ``tools/report_surface_tension.py --big`` (its header and row layout)."""
    lines = ["# Surface tension", "", "**Where implicit overtakes explicit.** Per resolution, ...", "",
             "| R [cells] | explicit: error vs ω₀, wall [s], CPU [s] | implicit ω₀dt = 0.125: error vs ω₀, wall [s], "
             "CPU [s] | explicit wall / implicit wall | explicit CPU / implicit CPU |", "|---|---|---|---|---|"]
    for R, ee_, ec, ie, ic in rows:
        lines.append(f"| {R} | -{ee_:.6f}%, 1.0, {ec:.6f} | -{ie:.6f}%, 1.0, {ic:.6f} | 1.00 | 1.00 |")
    lines += ["", "![plot](x.png)"]
    path = tmp_path / "big.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_fits_recover_power_laws_and_the_best_case_is_the_minimum(ee, tmp_path):
    """Rows made from exact power laws (explicit error 2 % (8/R)^1.5, CPU 50 s (R/8)^4, implicit CPU 30 s
    (R/8)^3) are read back and fitted to their exponents; the best implicit case meets the target error
    and no ω₀dt on a finer scan is cheaper by more than the scan's step."""
    rows = [(R, 2.0 * (8 / R) ** 1.5, 50.0 * (R / 8) ** 4, 3.0, 30.0 * (R / 8) ** 3) for R in (8, 12, 16)]
    got = ee.read_rows(_report(tmp_path, rows))
    assert [r[0] for r in got] == [8, 12, 16]
    f = ee.fits(got)
    assert f["b"] == pytest.approx(-1.5, abs=1e-5) and f["a"] == pytest.approx(4.0, abs=1e-5)
    assert f["ai"] == pytest.approx(3.0, abs=1e-5) and f["ci8"] == pytest.approx(30.0, rel=1e-5)
    R, cost = ee.explicit_cost(0.5, f)
    assert 2.0 * (8 / R) ** 1.5 == pytest.approx(0.5, rel=1e-6) and cost == pytest.approx(50.0 * (R / 8) ** 4, rel=1e-6)
    x, Ri, ci = ee.implicit_best_case(0.5, f)
    assert 2.0 * (8 / Ri) ** 1.5 + ee.lag(x) == pytest.approx(0.5, rel=1e-6)
    scan = []
    for k in range(1, 20000):
        y = k * 1e-5
        if ee.lag(y) >= 0.5:
            break
        Ry = 8.0 * ((0.5 - ee.lag(y)) / 2.0) ** (-1 / 1.5)
        scan.append(30.0 * (Ry / 8) ** 3 * 0.125 / y)
    assert ci <= min(scan) * 1.001
    assert ee.lag(0.125) == pytest.approx(100 * (1 - math.atan(0.125) / 0.125))


def test_the_committed_report_has_the_table(ee):
    """The shipped big report holds the table for R = 8, 12, 16 that the estimate reads."""
    rows = ee.read_rows(ROOT / "docs" / "validation" / "surface_tension_big.md")
    assert [r[0] for r in rows] == [8, 12, 16]
    assert all(r[2] > 0 and r[4] > 0 for r in rows)


def test_a_report_without_the_table_is_refused_with_the_fix(ee, tmp_path):
    path = tmp_path / "empty.md"
    path.write_text("# nothing here\n")
    with pytest.raises(SystemExit, match="report_surface_tension.py --big"):
        ee.read_rows(path)


def test_the_midpoint_columns_are_read_and_priced_at_equal_error(ee, tmp_path):
    """The table's midpoint columns (``tools/report_surface_tension.py``, session 13) come back per
    resolution and ω₀dt, and a midpoint run at the explicit fit's own error and CPU prices at 1.0."""
    head = ("| R [cells] | explicit: error vs ω₀, wall [s], CPU [s] | implicit ω₀dt = 0.125: error vs ω₀, wall [s], "
            "CPU [s] | explicit wall / implicit wall | explicit CPU / implicit CPU | midpoint ω₀dt = 0.125: error vs ω₀, "
            "wall [s], CPU [s] | explicit CPU at equal error / midpoint CPU | midpoint ω₀dt = 0.25: error vs ω₀, "
            "wall [s], CPU [s] | explicit CPU at equal error / midpoint CPU |")
    lines = ["**Where implicit overtakes explicit.** ...", "", head, "|---|---|---|---|---|---|---|---|---|"]
    for R in (8, 12, 16):
        e, c = 2.0 * (8 / R) ** 1.5, 50.0 * (R / 8) ** 4
        lines.append(f"| {R} | -{e:.6f}%, 1.0, {c:.6f} | -3.0%, 1.0, {0.5 * c:.6f} | 1.00 | 2.00 | -{e:.6f}%, 2.0, "
                     f"{c:.6f} | 1.00 | -{2 * e:.6f}%, 1.0, {0.1 * c:.6f} | 9.9 |")
    lines += ["", "text"]
    path = tmp_path / "big.md"
    path.write_text("\n".join(lines) + "\n")
    mid = ee.read_midpoint(path)
    assert [(R, m) for R, m, _, _ in mid] == [(8, 0.125), (8, 0.25), (12, 0.125), (12, 0.25), (16, 0.125), (16, 0.25)]
    f = ee.fits(ee.read_rows(path))
    for R, m, err, cpu in mid:
        if m == 0.125:
            Re, ce = ee.explicit_cost(err, f)
            assert Re == pytest.approx(R, rel=1e-5) and ce / cpu == pytest.approx(1.0, rel=1e-5)
    assert ee.read_midpoint(_report(tmp_path, [(8, 2.0, 50.0, 3.0, 30.0), (12, 1.0, 200.0, 2.0, 90.0)])) == []


def test_the_reports_equal_error_law_reads_the_explicit_runs(tmp_path):
    """``tools/report_surface_tension.py``'s equal-error column: explicit runs made from exact power laws
    (|error| 2 % (8/R)^1.5, CPU 50 s (R/8)^4, one per resolution; a smaller-step run at R = 8 ignored)
    give back the explicit CPU at any |error| on that law; one resolution is not enough (None)."""
    spec = importlib.util.spec_from_file_location("report_surface_tension", ROOT / "tools" / "report_surface_tension.py")
    rst = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rst)
    runs = [{"integrator": "explicit", "nc": R, "dt": 1.0 / R, "cpu": 50.0 * (R / 8) ** 4,
             "err_vs_omega0": -0.02 * (8 / R) ** 1.5} for R in (8, 12, 16)]
    runs.append({"integrator": "explicit", "nc": 8, "dt": 0.05, "cpu": 999.0, "err_vs_omega0": -0.001})
    runs.append({"integrator": "midpoint", "nc": 12, "dt": 0.1, "cpu": 1.0, "err_vs_omega0": -0.5})
    law = rst.explicit_law(runs)
    for R in (9.0, 14.0, 20.0):
        assert law(0.02 * (8 / R) ** 1.5) == pytest.approx(50.0 * (R / 8) ** 4, rel=1e-9)
    assert rst.explicit_law(runs[:1]) is None
