"""The wine glass of ``assets/scenes/wine_glass.toml`` (``assets/make_assets.py`` ``wine_glass``): closed,
consistently wound, outward, the volume of its revolution; the files in ``assets/obj`` are what the
function writes."""
import importlib.util
import os

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets")


def _make_assets():
    spec = importlib.util.spec_from_file_location("make_assets", os.path.join(ASSETS, "make_assets.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frustum(r0, r1, h):
    return np.pi * h * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0


@pytest.mark.parametrize("name", ["wine_glass", "wine_glass_fill"])
def test_wine_glass_meshes_are_closed_and_outward(name):
    g = _make_assets().GLASS
    m = trimesh.load(os.path.join(ASSETS, "obj", f"{name}.obj"), process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    n, w, zf, zt = g["sections"], g["wall"], g["floor"], g["height"]
    poly = 0.5 * n * np.sin(2 * np.pi / n)      # area of the inscribed n-gon / r²
    if name == "wine_glass":
        exact = _frustum(g["r_floor"] + w, g["r_rim"] + w, zt) - _frustum(g["r_floor"], g["r_rim"], zt - zf)
    else:
        r1 = g["r_floor"] + (g["r_rim"] - g["r_floor"]) * g["fill"] / (zt - zf)
        exact = _frustum(g["r_floor"], r1, g["fill"])
    assert abs(m.volume - exact * poly / np.pi) < 1e-4 * exact          # the OBJ keeps 0.1 µm


def test_wine_glass_files_are_the_generators(tmp_path, monkeypatch):
    mod = _make_assets()
    (tmp_path / "obj").mkdir()
    monkeypatch.setattr(mod, "HERE", str(tmp_path))
    mod.wine_glass()
    for name in ("wine_glass.obj", "wine_glass_fill.obj"):
        with open(tmp_path / "obj" / name) as a, open(os.path.join(ASSETS, "obj", name)) as b:
            assert a.read() == b.read()
