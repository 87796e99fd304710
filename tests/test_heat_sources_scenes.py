"""Slow tier (``pytest -m slow``): the two scenes of issue 12, baked from ``assets/scenes`` next to a
control run of the same scene without the effect, and their physical signatures (docs/gallery.md):

* soap.toml: the tracers near the surfactant patch move outward, the surfactant spreads, and the
  solute is conserved (a closed surface) — against the same scene with the Szyszkowski B = 0;
* wine_glass.toml: in a wine glass read from OBJ, the ethanol evaporates at the contact line only,
  and the liquid at the glass stands higher above the centre's level than without evaporation (the
  Marangoni film climbs). (wine.toml, the same liquid in the box walls, is no longer baked here: its
  figures in docs/gallery.md are from this test's earlier version.)
"""
from __future__ import annotations

import glob
import os

import numpy as np
import pytest

from pipeline import cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]


def _bake(tmp_path, name, text, frames):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    cache = str(tmp_path / name)
    assert cli.main(["bake", str(path), "--cache", cache, "--threads", "1", "--frames", frames, "-q"]) == 0
    out = []
    for f in sorted(glob.glob(f"{cache}/simulate/*/state.*.npz")):
        with np.load(f) as z:
            out.append({k: z[k] for k in z.files})
    return out


def _scene(name):
    with open(os.path.join(REPO, "assets", "scenes", f"{name}.toml")) as f:
        return f.read()


def soap_signature(states):
    """(outward displacement [m] of the tracers that start within 12 mm of the centre, of the
    surfactant particles, Σ m c at the end / at the start), by particle id, first to last frame."""
    a, b = states[0], states[-1]
    _, i0, i1 = np.intersect1d(a["ids"], b["ids"], return_indices=True)
    c = np.array([0.025, 0.025])
    r0 = np.linalg.norm(a["x"][i0, :2] - c, axis=1)
    r1 = np.linalg.norm(b["x"][i1, :2] - c, axis=1)
    m = a["material"][i0]
    near = (m == 1) & (r0 < 0.012)
    return (float((r1 - r0)[near].mean()), float((r1 - r0)[m == 2].mean()),
            float((b["mass"] * b["concentration"]).sum() / (a["mass"] * a["concentration"]).sum()))


def _glass():
    """assets/make_assets.py, for the wine glass's shape (GLASS, glass_inner_radius)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_assets", os.path.join(REPO, "assets", "make_assets.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def wine_signature(states):
    """(how far the liquid within 2 mm of the glass's inner wall stands above the liquid more than
    6 mm from it, by their 98th height percentiles [m], at the last frame; Σ m c last / first; min c;
    max c; mean c of the upper fifth of the pool within 2 mm of the glass and more than 6 mm from it;
    Σ m last / first) for wine_glass.toml (the distance to the wall: the bowl's inner radius at the
    particle's height less its distance from the axis)."""
    g = _glass()
    b = states[-1]
    x = b["x"]
    d = g.glass_inner_radius(x[:, 2]) - np.hypot(x[:, 0], x[:, 1])
    climb = np.percentile(x[d < 0.002, 2], 98) - np.percentile(x[d > 0.006, 2], 98)
    a = states[0]
    top = x[:, 2] > np.percentile(x[:, 2], 80)      # the upper fifth of the pool
    c = b["concentration"]
    return (float(climb), float((b["mass"] * c).sum() / (a["mass"] * a["concentration"]).sum()),
            float(c.min()), float(c.max()), float(c[top & (d < 0.002)].mean()), float(c[top & (d > 0.006)].mean()),
            float(b["mass"].sum() / a["mass"].sum()))


def test_soap_tracers_move_outward_from_the_surfactant(tmp_path):
    text = _scene("soap")
    assert text.count("szyszkowski_b = 0.3") == 3
    soap = soap_signature(_bake(tmp_path, "soap", text, "1001-1013"))
    ctl = soap_signature(_bake(tmp_path, "control", text.replace("szyszkowski_b = 0.3", "szyszkowski_b = 0.0"),
                               "1001-1013"))
    print(f"soap, 0.5 s: tracers near the patch {soap[0] * 1e3:+.3f} mm, surfactant {soap[1] * 1e3:+.3f} mm, "
          f"solute {soap[2]:.12f}; control (B = 0): tracers {ctl[0] * 1e3:+.3f} mm, surfactant {ctl[1] * 1e3:+.3f} mm")
    assert soap[0] > 1.0e-4 and soap[0] > 5.0 * max(ctl[0], 1.0e-5)
    assert soap[1] > 2.0e-4 and soap[1] > 5.0 * max(ctl[1], 1.0e-5)
    assert abs(soap[2] - 1.0) < 1e-9


def test_wine_climbs_the_glass_where_ethanol_evaporates(tmp_path):
    text = _scene("wine_glass")
    assert "concentration_transfer = 20.0" in text and "node_band = 1.0" in text
    text = text.replace('"../obj/', f'"{REPO}/assets/obj/')
    wine = wine_signature(_bake(tmp_path, "wine", text, "1001-1013"))
    ctl = wine_signature(_bake(tmp_path, "control", text.replace("concentration_transfer = 20.0",
                                                                 "concentration_transfer = 0.0"), "1001-1013"))
    print(f"wine in a glass, 0.5 s: the glass's liquid {wine[0] * 1e3:+.3f} mm above the centre's, solute {wine[1]:.3f}, "
          f"c in [{wine[2]:.4f}, {wine[3]:.4f}], c at the glass {wine[4]:.4f}, in the centre {wine[5]:.4f}; "
          f"without evaporation {ctl[0] * 1e3:+.3f} mm")
    # the ethanol evaporates where the surface meets the glass, and only there; the liquid climbs it
    assert wine[1] < 0.9 and abs(ctl[1] - 1.0) < 1e-9
    assert wine[4] < 0.5 * wine[5]
    assert wine[2] >= -1e-6 and wine[3] <= 0.11 + 1e-6            # c within [0, c0]
    assert abs(wine[6] - 1.0) < 1e-12 and abs(ctl[6] - 1.0) < 1e-12  # mass
    assert wine[0] - ctl[0] > 5.0e-4
