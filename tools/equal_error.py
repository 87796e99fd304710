"""Where implicit would overtake explicit at equal error on the 3D l = 2 drop: an estimate from the report.

Reads the "Where implicit overtakes explicit" table of ``docs/validation/surface_tension_big.md``
(written by ``tools/report_surface_tension.py --big``: per resolution R [cells] the explicit run at its
largest stable step and the implicit run at ω₀dt = 0.125, errors against the continuum ω₀ and CPU
seconds), fits power laws to the measured runs and prints, for a range of target errors ε, the
explicit cost against the *best case* of backward Euler:

* explicit: |error| = e₈ (R/8)^b (b < 0) and CPU = c₈ (R/8)^a, both fitted to the explicit rows (its error is
  the spatial one: the explicit step's time error is below 0.01 % here);
* implicit, best case: the same spatial error as explicit at its R (no convex-surrogate floor: the
  exact surface forms at every step size), plus backward Euler's frequency lag
  1 − atan(ω₀dt)/(ω₀dt) ≈ (ω₀dt)²/3, at CPU = c′₈ (R/8)^a′ (0.125/ω₀dt) fitted to the implicit rows
  (the Newton count per step held at the measured one); for each ε the ω₀dt that minimises the cost.

The best case is optimistic for backward Euler (the measured implicit errors include the surrogate's
floor, −1.0 % at R = 12 and 16), so where it does not overtake, backward Euler does not either.

Where the table has the implicit midpoint rule's columns (``integrator="midpoint"``, session 13), the
measured midpoint runs are priced too: per run, the explicit CPU at the same |error| from the explicit
fits, over the run's CPU; the last line is the best of these ratios,
``midpoint_vs_explicit_at_equal_error: X``.

    .venv/bin/python tools/equal_error.py [--report docs/validation/surface_tension_big.md]
"""
from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

ROW = re.compile(r"^\|\s*(\d+)\s*\|\s*([-+0-9.]+)%,\s*([0-9.]+),\s*([0-9.]+)\s*\|\s*([-+0-9.]+)%,\s*([0-9.]+),"
                 r"\s*([0-9.]+)\s*\|")


def read_rows(path: Path) -> list:
    """[(R, explicit |err| [%], explicit CPU [s], implicit |err| [%], implicit CPU [s])] from the report."""
    rows, on = [], False
    for line in path.read_text().splitlines():
        if line.startswith("**Where implicit overtakes explicit.**"):
            on = True
        elif on:
            m = ROW.match(line)
            if m:
                R, ee, _, ec, ie, _, ic = m.groups()
                rows.append((int(R), abs(float(ee)), float(ec), abs(float(ie)), float(ic)))
            elif rows and not line.startswith("|"):
                break
    if len(rows) < 2:
        raise SystemExit(f"{path}: no 'Where implicit overtakes explicit' table with two or more resolutions; "
                         "run tools/report_surface_tension.py --big first")
    return rows


def fit(xs, ys) -> tuple:
    """Least-squares (exponent, prefactor at x = 8) of y = c (x/8)^a on log scales."""
    lx = [math.log(x / 8.0) for x in xs]
    ly = [math.log(y) for y in ys]
    n = len(lx)
    mx, my = sum(lx) / n, sum(ly) / n
    a = sum((u - mx) * (w - my) for u, w in zip(lx, ly)) / sum((u - mx) ** 2 for u in lx)
    return a, math.exp(my - a * mx)


def lag(x: float) -> float:
    """Backward Euler's relative frequency lag [%] at ω₀dt = x (its reference atan(x)/dt against ω₀)."""
    return 100.0 * (1.0 - math.atan(x) / x)


def fits(rows) -> dict:
    """The power laws of the rows (:func:`read_rows`): explicit |error| = e8 (R/8)^b [%], explicit CPU =
    c8 (R/8)^a [s], implicit CPU at ω₀dt = 0.125 ci8 (R/8)^ai [s]."""
    Rs = [r[0] for r in rows]
    b, e8 = fit(Rs, [r[1] for r in rows])
    a, c8 = fit(Rs, [r[2] for r in rows])
    ai, ci8 = fit(Rs, [r[4] for r in rows])
    return {"b": b, "e8": e8, "a": a, "c8": c8, "ai": ai, "ci8": ci8}


def explicit_cost(eps: float, f: dict) -> tuple:
    """(R [cells], CPU [s]) of the explicit run whose |error| is eps [%]."""
    R = 8.0 * (eps / f["e8"]) ** (1.0 / f["b"])
    return R, f["c8"] * (R / 8.0) ** f["a"]


def implicit_best_case(eps: float, f: dict, step: float = 1e-3) -> tuple:
    """(ω₀dt, R [cells], CPU [s]) of the cheapest implicit run whose spatial error (the explicit one at
    its R) plus backward Euler's lag is eps [%], over ω₀dt on a grid of ``step``."""
    if lag(step) >= eps:
        raise SystemExit(f"a target error of {eps} % is below backward Euler's lag at ω₀dt = {step}; "
                         "give a smaller step")
    best = None
    x = step
    while lag(x) < eps:
        R = 8.0 * ((eps - lag(x)) / f["e8"]) ** (1.0 / f["b"])
        cost = f["ci8"] * (R / 8.0) ** f["ai"] * (0.125 / x)
        if best is None or cost < best[2]:
            best = (x, R, cost)
        x += step
    return best


TARGETS = (2.0, 1.5, 1.0, 0.7, 0.5, 0.3, 0.2, 0.1)

CELL = re.compile(r"\s*([-+0-9.]+)%,\s*([0-9.]+),\s*([0-9.]+)\s*")


def read_midpoint(path: Path) -> list:
    """[(R, ω₀dt, midpoint |err| [%], midpoint CPU [s])] from the table's "midpoint ω₀dt = X" columns
    (written since the implicit midpoint rule, session 13), [] when the report has none."""
    cols, out, on = None, [], False
    for line in path.read_text().splitlines():
        if line.startswith("**Where implicit overtakes explicit.**"):
            on = True
        elif on and line.startswith("| R [cells]"):
            heads = [h.strip() for h in line.strip().strip("|").split("|")]
            cols = [(i, float(re.search(r"ω₀dt = ([0-9.]+)", h).group(1))) for i, h in enumerate(heads)
                    if h.startswith("midpoint ω₀dt")]
        elif on and cols is not None and ROW.match(line):
            cells = [c for c in line.strip().strip("|").split("|")]
            for i, m in cols:
                c = CELL.fullmatch(cells[i]) if i < len(cells) else None
                if c:
                    out.append((int(cells[0]), m, abs(float(c.group(1))), float(c.group(3))))
        elif on and out and not line.startswith("|"):
            break
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", default="docs/validation/surface_tension_big.md")
    args = ap.parse_args()
    rows = read_rows(Path(args.report))
    f = fits(rows)
    print(f"fits over R = {[r[0] for r in rows]}: explicit |error| = {f['e8']:.2f} % (R/8)^{f['b']:.2f}, "
          f"CPU = {f['c8']:.1f} s (R/8)^{f['a']:.2f}; implicit (ω₀dt = 0.125) CPU = {f['ci8']:.1f} s (R/8)^{f['ai']:.2f}")
    print(f"measured implicit |error| against ω₀: {', '.join(f'R {r[0]}: {r[3]:.2f} %' for r in rows)}")
    print("| target |error| [%] | explicit R, CPU [s] | implicit best case ω₀dt, R, CPU [s] | explicit / implicit CPU |")
    print("|---|---|---|---|")
    for eps in TARGETS:
        Re, ce = explicit_cost(eps, f)
        x, Ri, ci = implicit_best_case(eps, f)
        print(f"| {eps:.1f} | {Re:.1f}, {ce:.0f} | {x:.3f}, {Ri:.1f}, {ci:.0f} | {ce / ci:.2f} |")
    mid = read_midpoint(Path(args.report))
    if mid:
        print()
        print("measured, the implicit midpoint rule (explicit at the same |error| from the fits):")
        print("| R [cells] | ω₀dt | midpoint |error| [%], CPU [s] | explicit R, CPU [s] at that error | explicit / midpoint CPU |")
        print("|---|---|---|---|---|")
        best = 0.0
        for R, m, err, cpu in mid:
            Re, ce = explicit_cost(err, f)
            best = max(best, ce / cpu)
            print(f"| {R} | {m:g} | {err:.2f}, {cpu:.1f} | {Re:.1f}, {ce:.0f} | {ce / cpu:.2f} |")
        print(f"midpoint_vs_explicit_at_equal_error: {best:.2f}")


if __name__ == "__main__":
    main()
