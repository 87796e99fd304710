"""Melt and refreeze figures of a baked melting scene, from its checkpoints (the gallery's candle rows).

    .venv/bin/python tools/melt_report.py CACHE [--every 6] [--below Z] [--box X0 Y0 Z0 X1 Y1 Z1]

Per frame (every ``every``-th and the last) of the fullest simulate folder of CACHE: the liquid share
of the particles (the ``phase`` label: 0 liquid, 1 solid), how many particles that were liquid at an earlier frame are solid
now (refrozen, by particle id), the liquid particles below height ``below`` [m] (puddles on the
table), and the liquid / solid particles inside ``box`` [m] (e.g. the gap between two letters).
"""
from __future__ import annotations

import argparse
import glob
import os

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cache")
    ap.add_argument("--every", type=int, default=6)
    ap.add_argument("--below", type=float, default=None)
    ap.add_argument("--box", type=float, nargs=6, default=None)
    a = ap.parse_args()
    dirs = glob.glob(os.path.join(a.cache, "simulate", "*"))
    if not dirs:
        raise SystemExit(f"{a.cache}: no simulate folder (bake the scene first)")
    d = max(dirs, key=lambda q: len(glob.glob(os.path.join(q, "state.*.npz"))))
    files = sorted(glob.glob(os.path.join(d, "state.*.npz")))
    ever = {}
    for k, f in enumerate(files):
        with np.load(f) as z:
            if "phase" not in z.files:
                raise SystemExit(f"{f}: no 'phase' field (the scene has no melting material)")
            ids, liq, x = z["ids"], z["phase"] == 0, z["x"]
        was = np.array([ever.get(int(i), False) for i in ids])
        for i in ids[liq]:
            ever[int(i)] = True
        if k % a.every and k != len(files) - 1:
            continue
        line = (f"{os.path.basename(f)[6:-4]}: liquid {100 * liq.mean():.1f} % ({int(liq.sum())} of {liq.size}), "
                f"refrozen {int((was & ~liq).sum())}")
        if a.below is not None:
            line += f", liquid below z = {a.below:g} m: {int((liq & (x[:, 2] < a.below)).sum())}"
        if a.box is not None:
            lo, hi = np.asarray(a.box[:3]), np.asarray(a.box[3:])
            inb = ((x >= lo) & (x <= hi)).all(axis=1)
            line += f", in the box: {int((inb & liq).sum())} liquid, {int((inb & ~liq).sum())} solid"
        print(line)


if __name__ == "__main__":
    main()
