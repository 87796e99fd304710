"""Quiet logs and valid outputs (issue 15): usd-core's diagnostics about material assets become one
summary line (each at DEBUG); every layer the export writes passes usd-core's validators."""
from __future__ import annotations

import glob
import logging
import os

import pytest
from pxr import Usd

from pipeline.scene import load_scene
from pipeline.stages import BakeOptions, bake
from pipeline.usd_import import flush_usd_diagnostics

UsdValidation = pytest.importorskip("pxr.UsdValidation")
pytestmark = pytest.mark.usefixtures("one_thread")

SHOT = """#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Z"
    startTimeCode = 1001
    endTimeCode = 1003
    framesPerSecond = 24
    timeCodesPerSecond = 24
    defaultPrim = "World"
)
def Xform "World" {
    def Mesh "water" {
        bool marangoni:emitter = true
        point3f[] points = [(0.1, 0.1, 0.1), (0.2, 0.1, 0.1), (0.2, 0.2, 0.1), (0.1, 0.2, 0.1),
                            (0.1, 0.1, 0.2), (0.2, 0.1, 0.2), (0.2, 0.2, 0.2), (0.1, 0.2, 0.2)]
        int[] faceVertexCounts = [4, 4, 4, 4, 4, 4]
        int[] faceVertexIndices = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]
    }
    def Scope "Looks" {
        def Material "wood" (prepend references = @./materials/wood.mtlx@</MaterialX/Materials/wood>) {}
        def Material "metal" (prepend references = @./materials/metal.mtlx@</MaterialX/Materials/metal>) {}
    }
}
"""


def validation_errors(path):
    reg = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadAllValidators())
    stage = Usd.Stage.Open(path)
    return [(e.GetName(), e.GetMessage()) for e in ctx.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def test_material_noise_is_one_line_and_every_written_layer_validates(tmp_path, caplog, capfd):
    (tmp_path / "shot.usda").write_text(SHOT)
    (tmp_path / "s.toml").write_text('[[usd]]\npath = "shot.usda"\n[domain]\nlo = [0, 0, 0]\nhi = [0.3, 0.3, 0.3]\n'
                                     'dx = 0.03\n[scene]\nname = "shot"\n')
    cache = str(tmp_path / "cache")
    with caplog.at_level(logging.DEBUG, logger="marangoni.usd"):
        bake(load_scene(str(tmp_path / "s.toml")), BakeOptions(cache=cache))
    err = capfd.readouterr().err
    assert not [ln for ln in err.splitlines() if ln.startswith("Warning: in")]  # usd-core printed nothing itself
    summary = [r.getMessage() for r in caplog.records if r.name == "marangoni.usd" and r.levelno == logging.INFO]
    assert len(summary) == 1
    assert "about material/texture assets that do not concern the simulation (metal.mtlx, wood.mtlx); -v shows" \
        in summary[0]
    debug = [r.getMessage() for r in caplog.records if r.name == "marangoni.usd" and r.levelno == logging.DEBUG]
    assert any("Could not open asset" in m and "wood.mtlx" in m for m in debug)
    assert not [r for r in caplog.records if r.name == "marangoni.usd" and r.levelno >= logging.WARNING]
    layers = [os.path.join(cache, "shot.usda")] + sorted(glob.glob(os.path.join(cache, "export", "*", "*.usd*")))
    names = {os.path.basename(p) for p in layers}
    assert {"shot.usda", "points.manifest.usda", "points.1001.usdc", "points.1003.usdc"} <= names
    for p in layers:
        assert validation_errors(p) == [], p
    flush_usd_diagnostics()  # what the validators' own dependency walk said (points.#### templates)
