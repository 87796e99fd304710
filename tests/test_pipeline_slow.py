"""Slow tier (``pytest -m slow``): the README's default bake, every sample scene, the implicit
integrator through the pipeline with a bit-identical re-simulation."""
from __future__ import annotations

import os

import pytest
from pxr import Usd, UsdGeom

from pipeline import cli

from test_pipeline_bake import contents, tiny_scene

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.slow


def test_default_bake_writes_the_documented_outputs(tmp_path):
    out = str(tmp_path / "out" / "default")
    assert cli.main(["bake", "default", "--cache", out, "-q"]) == 0
    stage = Usd.Stage.Open(os.path.join(out, "dam_break.usda"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1001, 1020)
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    assert len(pts.GetPointsAttr().Get(1020)) > 1000
    surf = [n for d, _, ns in os.walk(os.path.join(out, "surface")) for n in ns if n.endswith(".vdb")]
    assert sorted(surf) == [f"surface.{f}.vdb" for f in range(1001, 1021)]
    assert cli.main(["preview", out, "-q", "--frames", "1010"]) == 0
    assert os.path.getsize(os.path.join(out, "preview", "surface.1010.png")) > 1000


@pytest.mark.parametrize("name", ["scenes/obj_rock.toml", "scenes/inflow.toml", "scenes/pour.toml",
                                  "usd/pour.usda"])
def test_sample_scenes_bake(tmp_path, name):
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", os.path.join(REPO, "assets", name), "--cache", cache, "--frames", "1001-1004",
                     "-q"]) == 0


def test_implicit_integrator_bakes_and_resims_bit_identically(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1005")
    text = open(scene).read().replace('name = "tiny"', 'name = "tiny"\nintegrator = "implicit"')
    open(scene, "w").write(text)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q"]) == 0
    ref = contents(cache)
    assert cli.main(["bake", scene, "--cache", cache, "--frames", "1003-1005", "--resim", "-q"]) == 0
    assert contents(cache) == ref
