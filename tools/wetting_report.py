"""Measures of the wetting scenes from a cache, and their 90° controls (``docs/gallery.md``).

    .venv/bin/python tools/wetting_report.py report SCENE CACHE [--every N]
    .venv/bin/python tools/wetting_report.py control SCENE OUTDIR

``report``: for each checkpoint of the bake of SCENE (``assets/scenes/settle.toml``, ``rebound.toml``
or ``ramps.toml``) in CACHE, per drop (on each ramp), :func:`validation.sessile.drop_shape`: height,
base radius and the cap angle 2 atan(h/a), the lowest particle's lift off the support, the centroid's
vertical velocity, the wetted particles (the ``wetted`` field), the lone particles left out
(``stray``) and, on a ramp, how far down it the centroid lies (from the ramp's top edge: the
difference between two frames is the distance moved) and the footprint's length and width.

``control``: writes OUTDIR/<name>_90.toml, the same scene with every contact angle 90° (the TOML's
``contact_angle`` keys and their hysteresis limits; for a USD shot a copy of the stage with ``marangoni:contactAngle = 90``),
for the bake-time and shape comparisons ("what wetting costs").
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from validation.sessile import control_scene, drop_shape, scene_supports, split_by_support  # noqa: E402


def report(scene_path: str, cache: str, every: int) -> None:
    sup = scene_supports(scene_path)
    try:    # the latest bake's checkpoints (a cache may hold older keys' too)
        with open(os.path.join(cache, "bake.json")) as fh:
            key = json.load(fh)["keys"]["simulate"][:12]
    except (OSError, KeyError, ValueError):
        raise SystemExit(f"{cache}: no bake.json with a simulate key (bake the scene first)") from None
    files = sorted(glob.glob(os.path.join(cache, "simulate", key, "state.*.npz")))
    if not files:
        raise SystemExit(f"{cache}: no checkpoints (bake the scene first)")
    for i, f in enumerate(files):
        if i % every and i != len(files) - 1:
            continue
        with np.load(f) as z:
            a = {k: z[k] for k in z.files}
        x, vol, v, m = a["x"], a["vol0"] * a["J"], a["v"], a["mass"]
        sp = float(np.cbrt(a["vol0"]).mean())
        row = [f"{int(a['frame'])}"]
        for (label, pt, up, slope, _), sel in zip(sup, split_by_support(x, sup)):
            d = drop_shape(x[sel], vol[sel], pt, up, sp, slope)
            vz = float((m[sel, None] * v[sel]).sum(0)[2] / m[sel].sum())
            wet = int(a["wetted"][sel].sum()) if "wetted" in a else -1
            txt = (f"{label}: h {1e3 * d['height']:.2f} a {1e3 * d['base']:.2f} mm, cap angle {d['angle']:.0f}, "
                   f"lift {1e3 * d['lift']:+.3f} mm, vz {vz:+.3f} m/s, wetted {wet}, stray {d['stray']}")
            if slope is not None:
                txt += (f", down {1e3 * (d['centroid'] - pt) @ slope:.2f} mm, footprint {1e3 * d['length']:.2f}"
                        f" x {1e3 * d['width']:.2f} mm")
            row.append(txt)
        print(" | ".join(row))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("report")
    r.add_argument("scene")
    r.add_argument("cache")
    r.add_argument("--every", type=int, default=1)
    c = sub.add_parser("control")
    c.add_argument("scene")
    c.add_argument("outdir")
    a = ap.parse_args()
    if a.cmd == "report":
        report(a.scene, a.cache, a.every)
    else:
        print(control_scene(a.scene, a.outdir))


if __name__ == "__main__":
    main()
