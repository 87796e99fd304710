"""Thin colliders (issue 15): a floor half a cell thick stops a block dropped on it at 3 m/s; the
warning names the collider at risk and its thickness in cells, and not a thick one half outside."""
from __future__ import annotations

import logging
import os
import re

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from pipeline.scene import load_scene
from pipeline.stages import BakeOptions, bake

pytestmark = pytest.mark.usefixtures("one_thread")

DX = 0.04
BOT = 0.125  # between grid nodes (0.12, 0.16): no node lies inside the unthickened floor
SCENE = """
[scene]
name = "thin"
frames = "1001-1008"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.48]
dx = {dx}

[[collider]]
name = "floor"
box = [-0.1, -0.1, {bot}, 0.5, 0.5, {top}]

[[collider]]
name = "wall"
box = [0.3, -0.5, 0.1, 0.9, 0.5, 0.3]

[[emitter]]
name = "block"
box = [0.08, 0.08, 0.2, 0.24, 0.24, 0.32]
velocity = [0, 0, -3]
"""


def test_block_dropped_at_3_m_per_s_never_passes_a_half_cell_floor(tmp_path, caplog):
    p = tmp_path / "thin.toml"
    p.write_text(SCENE.format(dx=DX, bot=BOT, top=BOT + 0.5 * DX))
    cache = str(tmp_path / "cache")
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        bake(load_scene(str(p)), BakeOptions(cache=cache))
    warn = [r.getMessage() for r in caplog.records if "thickened" in r.getMessage()]
    assert len(warn) == 1 and "collider 'floor'" in warn[0]
    assert re.search(r"is 0\.(4[5-9]|5) grid cells thick", warn[0])  # 2 V / A of a 0.5-cell slab with its rim
    assert "'wall'" not in caplog.text  # 5 cells thick, half outside the domain: not at risk
    stage = Usd.Stage.Open(os.path.join(cache, "thin.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr()
    zmin = []
    for f in range(1001, 1009):
        x = np.asarray(pts.Get(f), float)
        assert len(x) > 300
        zmin.append(x[:, 2].min())
    assert min(zmin) > BOT + 0.5 * DX  # never below the floor's top, let alone through it
    assert zmin[-1] < BOT + 2.5 * DX  # it did land on the floor
