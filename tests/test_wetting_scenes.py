"""Slow tier (``pytest -m slow``): the three wetting scenes of issue 11 (paper Fig. 1), baked from
``assets/scenes`` through the CLI in physical units (water: ρ = 1000 kg/m³, σ = 0.072 N/m), with
their physical signatures (``docs/gallery.md``; measures of :mod:`validation.sessile`):

* settle.toml: a 3 mm drop on a 120° plate beads up to the Young–Laplace height of its volume and
  angle, higher than the same drop on a 90° plate (its control), which reaches its own;
* rebound.toml: a 2 mm drop hitting a 170° plate at 0.6 m/s leaves it (its lowest particle above the
  plate, no particle wetted) and goes up; on a 90° plate it stays down;
* ramps.toml (a USD shot): on a 60° ramp the drop spreads, with a larger footprint, a lower cap and
  more wetted particles than the bead on the 120° ramp, which slides further down.

Every scene keeps its liquid out of the colliders and its mass exactly.
"""
from __future__ import annotations

import glob
import os

import numpy as np
import pytest

from pipeline import cli
from validation.sessile import control_scene, drop_shape, scene_supports, split_by_support
from validation.young_laplace import sessile_drop

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = os.path.join(REPO, "assets", "scenes")
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]


def _bake(scene, cache):
    assert cli.main(["bake", scene, "--cache", cache, "--threads", "1", "-q"]) == 0
    out = []
    for f in sorted(glob.glob(f"{cache}/simulate/*/state.*.npz")):
        with np.load(f) as z:
            out.append({k: z[k] for k in z.files})
    return out


def _shapes(scene, states):
    """Per state, per support of ``scene``: (drop_shape, the drop's particles mask, vz [m/s])."""
    sup = scene_supports(scene)
    rows = []
    for a in states:
        x, vol, m = a["x"], a["vol0"] * a["J"], a["mass"]
        sp = float(np.cbrt(a["vol0"]).mean())
        sels = split_by_support(x, sup)
        row = []
        for (label, pt, up, slope, _), sel in zip(sup, sels):
            vz = float((m[sel] * a["v"][sel, 2]).sum() / m[sel].sum())
            row.append((drop_shape(x[sel], vol[sel], pt, up, sp, slope), sel, vz))
        rows.append(row)
    return rows


def _common(states, top=None):
    a, b = states[0], states[-1]
    assert b["mass"].sum() == pytest.approx(a["mass"].sum(), rel=1e-12)
    assert np.isfinite(b["x"]).all()
    if top is not None:
        assert b["x"][:, 2].min() > top - 1e-9          # nothing inside the plate


def _plate_scene_and_control(name, tmp_path):
    """(scene path, states, states of its 90° control) of a plate scene, both checked by :func:`_common`."""
    scene = os.path.join(SCENES, f"{name}.toml")
    top = float(scene_supports(scene)[0][1][2])
    st = _bake(scene, str(tmp_path / name))
    ctl = _bake(control_scene(scene, str(tmp_path)), str(tmp_path / f"{name}_90"))
    _common(st, top)
    _common(ctl, top)
    return scene, st, ctl


def test_a_drop_settles_on_a_hydrophobic_plate_to_its_young_laplace_height(tmp_path):
    scene, st, ctl = _plate_scene_and_control("settle", tmp_path)
    d, d90 = _shapes(scene, st[-1:])[0][0][0], _shapes(scene, ctl[-1:])[0][0][0]
    V = float((st[0]["vol0"] * st[0]["J"]).sum())
    yl, yl90 = sessile_drop(V, 120.0, 1000.0, 9.81, 0.072, 3), sessile_drop(V, 90.0, 1000.0, 9.81, 0.072, 3)
    print(f"settle, 0.5 s: h {d['height'] * 1e3:.3f} mm (Young-Laplace at 120 deg {yl['h'] * 1e3:.3f}), base "
          f"{d['base'] * 1e3:.3f} mm ({yl['a'] * 1e3:.3f}); 90 deg control h {d90['height'] * 1e3:.3f} mm "
          f"({yl90['h'] * 1e3:.3f}), base {d90['base'] * 1e3:.3f} ({yl90['a'] * 1e3:.3f}); wetted "
          f"{int(st[-1]['wetted'].sum())} / {int(ctl[-1]['wetted'].sum())}")
    assert d["height"] == pytest.approx(yl["h"], rel=0.05)
    assert d90["height"] == pytest.approx(yl90["h"], rel=0.05)
    assert d["height"] > 1.1 * d90["height"]
    assert 0 < st[-1]["wetted"].sum() < ctl[-1]["wetted"].sum()


def test_a_drop_rebounds_from_a_superhydrophobic_plate_and_not_from_a_neutral_one(tmp_path):
    scene, st, ctl = _plate_scene_and_control("rebound", tmp_path)
    rows, rows90 = _shapes(scene, st), _shapes(scene, ctl)
    dx = 0.00025
    lift = np.array([r[0][0]["lift"] for r in rows])
    vz = np.array([r[0][2] for r in rows])
    wet = np.array([a["wetted"].sum() for a in st])
    lift90 = np.array([r[0][0]["lift"] for r in rows90])
    i = int(np.argmax(lift[1:])) + 1
    print(f"rebound: largest lift {lift[i] * 1e3:.3f} mm at frame {1001 + i} (wetted {wet[i]}), largest upward "
          f"centroid speed {vz.max():+.3f} m/s (impact {vz[0]:+.3f}); 90 deg control: largest lift after "
          f"impact {lift90[2:].max() * 1e3:.3f} mm")
    assert lift[i] > 1.0 * dx and wet[i] == 0             # the drop has left the plate
    assert vz.max() > 0.15 * abs(vz[0])                   # ... going up: restitution > 0.15
    assert lift90[2:].max() < 0.5 * dx                    # the neutral plate keeps it


def test_drops_spread_on_a_wetting_ramp_and_bead_and_slide_on_a_hydrophobic_one(tmp_path):
    """ramps.toml: the 60° drop's footprint (its lowest layer, fringe particles left out) covers more
    than 1.4 times the 120° bead's area, its cap angle 2 atan(h/a) is 20° lower, it wets 1.5 times as
    many particles, and the bead slides further down. Measured (session 19): 3.88 × 3.74 mm against
    2.98 × 2.85 mm (1.71 ×), cap angles 63° and 97°, 1038 and 548 wetted, moved 1.64 and 4.01 mm. Not a
    streak: a drop of one contact angle, without hysteresis, slides as a cap (until session 19 the test
    asked for one, and three fringe particles 2 mm ahead of and behind the 60° drop's contact line
    gave its lowest layer a length of 6.05 mm; without them 3.68 × 3.61 mm then)."""
    scene = os.path.join(SCENES, "ramps.toml")
    st = _bake(scene, str(tmp_path / "ramps"))
    _common(st)
    sup = scene_supports(scene)
    (dry, sel_dry, _), (wet, sel_wet, _) = _shapes(scene, st[-1:])[0]
    assert "120" in sup[0][0] and "60" in sup[1][0]      # ramp_dry, ramp_wet (sorted by name)
    (dry0, _, _), (wet0, _, _) = _shapes(scene, st[:1])[0]
    pt, slope = sup[0][1], sup[0][3]
    down = [float((d["centroid"] - e["centroid"]) @ slope) for d, e in ((dry, dry0), (wet, wet0))]
    w = st[-1]["wetted"]
    print(f"ramps, {len(st) - 1} frames: 60 deg footprint {wet['length'] * 1e3:.2f} x {wet['width'] * 1e3:.2f} mm, "
          f"cap angle {wet['angle']:.1f}, {int(w[sel_wet].sum())} wetted, moved {down[1] * 1e3:.2f} mm down; 120 deg "
          f"{dry['length'] * 1e3:.2f} x {dry['width'] * 1e3:.2f} mm, cap angle {dry['angle']:.1f}, "
          f"{int(w[sel_dry].sum())} wetted, moved {down[0] * 1e3:.2f} mm down")
    assert wet["length"] * wet["width"] > 1.4 * dry["length"] * dry["width"]
    assert wet["angle"] < dry["angle"] - 20.0
    assert w[sel_wet].sum() > 1.5 * w[sel_dry].sum()
    assert down[0] > 1e-3 and down[1] > 5e-4 and down[0] > down[1]
    # out of the ramps: no particle more than a tenth of a cell below a ramp's top plane
    for (label, p0, up, _, _), sel in zip(sup, (sel_dry, sel_wet)):
        assert ((st[-1]["x"][sel] - p0) @ up).min() > -0.1 * 0.00035


def test_hysteresis_holds_the_drops_on_frictionless_ramps(tmp_path):
    """ramps_pinned.toml: the shot of ramps.toml without friction, with advancing / receding angles on
    the ramps (USD ``marangoni:contactAngleAdvancing`` / ``Receding``). A drop sliding freely down a 20°
    ramp would reach g sin 20° t ≈ 0.27 m/s in the 80 ms after landing; held by its contact lines,
    each moves less than 2.5 mm down the ramp and slides at under 3 cm/s at the end (measured:
    1.35 / 1.73 mm, 8.0 and 9.9 mm/s, still the landing's wobble; run on to 0.3 s they creep at
    3–7 mm/s, docs/gallery.md)."""
    scene = os.path.join(SCENES, "ramps_pinned.toml")
    st = _bake(scene, str(tmp_path / "ramps_pinned"))
    _common(st)
    sup = scene_supports(scene)
    first, last = _shapes(scene, st[:1])[0], _shapes(scene, st[-1:])[0]
    b = st[-1]
    for (label, p0, up, slope, _), (d0, _, _), (d1, sel, _) in zip(sup, first, last):
        down = float((d1["centroid"] - d0["centroid"]) @ slope)
        vs = float((b["mass"][sel, None] * b["v"][sel]).sum(0) @ slope / b["mass"][sel].sum())
        print(f"{label}: moved {down * 1e3:.2f} mm down the ramp, {vs * 1e3:.1f} mm/s along it at the end")
        assert down < 2.5e-3 and abs(vs) < 0.03
        assert ((b["x"][sel] - p0) @ up).min() > -0.1 * 0.00035


def _patch_shape(state):
    """drop_shape of the liquid on patch.toml's plate (top at z = 1.5 mm), lone particles left out."""
    sp = float(np.cbrt(state["vol0"]).mean())
    return drop_shape(state["x"], state["vol0"] * state["J"], (0.0, 0.0, 1.5e-3), (0.0, 0.0, 1.0), sp)


def test_a_drop_on_the_border_of_two_patches_runs_onto_the_wetting_one(tmp_path):
    """patch.toml: one plate mesh of a USD shot with a per-face contact-angle primvar, 60° for x < 0 and
    120° for x > 0, at the default separating boundary; a 2.8 mm water drop released on the border
    runs onto the wetting patch, and with the pattern mirrored onto the other side (measured at 0.2 s:
    centroid −0.79 mm, 677 wetted particles on the 60° side against 193; mirrored +0.79 mm)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_assets", os.path.join(REPO, "assets", "make_assets.py"))
    make_assets = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_assets)
    scene = os.path.join(SCENES, "patch.toml")
    mirror_usd = str(tmp_path / "patch_mirror.usda")
    make_assets.patch(angles=make_assets.PATCHES[::-1], path=mirror_usd)
    mirror = tmp_path / "patch_mirror.toml"
    mirror.write_text(open(scene).read().replace('"../usd/patch.usda"', f'"{mirror_usd}"'))
    got = {}
    for name, path, sign in (("patch", scene, -1.0), ("mirror", str(mirror), 1.0)):
        st = _bake(path, str(tmp_path / name))
        _common(st, top=1.5e-3)
        d = _patch_shape(st[-1])
        x, w = st[-1]["x"], st[-1]["wetted"].astype(bool)
        on_wet = int((w & (sign * x[:, 0] > 0)).sum())
        on_dry = int((w & (sign * x[:, 0] < 0)).sum())
        got[name] = (float(d["centroid"][0]), on_wet, on_dry)
        print(f"{name}: centroid x {d['centroid'][0] * 1e3:+.3f} mm, wetted on the 60 deg side {on_wet}, on the "
              f"120 deg side {on_dry}, lone {d['stray']}")
        assert sign * d["centroid"][0] > 0.4e-3
        assert on_wet > 2 * on_dry
    assert got["patch"][0] == pytest.approx(-got["mirror"][0], abs=0.2e-3)
