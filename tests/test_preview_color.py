"""``marangoni preview --color FIELD``: the surface painted by a field of the surface VDB. A real
bake (two blocks of water at 300 K and 360 K), its PNGs written and read back."""
import os

import numpy as np
import pytest
from PIL import Image

from pipeline import cli, vdb
from pipeline.errors import CacheError
from pipeline.preview import field_at, surface_files, surface_mesh

pytestmark = pytest.mark.usefixtures("one_thread")

SCENE = """
[scene]
name = "two_blocks"
frames = "1001-1002"
integrator = "explicit"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.4]
dx = 0.04
gravity = [0, 0, 0]

[[emitter]]
name = "cold"
box = [0.06, 0.14, 0.1, 0.16, 0.26, 0.3]
temperature = 300.0

[[emitter]]
name = "hot"
box = [0.24, 0.14, 0.1, 0.34, 0.26, 0.3]
temperature = 360.0
"""


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    d = tmp_path_factory.mktemp("color")
    (d / "two.toml").write_text(SCENE)
    cache = str(d / "cache")
    assert cli.main(["bake", str(d / "two.toml"), "--cache", cache, "--threads", "1", "-q"]) == 0
    return cache


def _png(cache, out, *extra):
    assert cli.main(["preview", cache, "--frames", "1002", "--out", out, "--size", "320x240", "-q", *extra]) == 0
    return np.asarray(Image.open(os.path.join(out, "surface.1002.png")).convert("RGB")).astype(int)


def test_the_surface_field_sampled_at_its_vertices(baked):
    files, _ = surface_files(baked)
    grids, _ = vdb.read(files[1002])
    mesh = surface_mesh(files[1002])
    T = field_at(grids, "temperature", np.asarray(mesh.points))
    x = np.asarray(mesh.points)[:, 0]
    print(f"vertex temperatures: x < 0.2: {np.nanmean(T[x < 0.2]):.2f} K, x > 0.2: {np.nanmean(T[x > 0.2]):.2f} K, "
          f"{np.isnan(T).sum()} of {len(T)} without a band voxel")
    assert np.isfinite(T).all()
    assert abs(np.median(T[x < 0.2]) - 300.0) < 1.0 and abs(np.median(T[x > 0.2]) - 360.0) < 1.0
    speed = field_at(grids, "speed", np.asarray(mesh.points))
    assert np.isfinite(speed).all() and speed.min() >= 0.0
    box = vdb.active_bbox(grids["vel"])     # (zero vectors stay inactive: None when all is still)
    vmax = 0.0 if box is None else float(np.linalg.norm(vdb.to_dense(grids["vel"], box[0], np.subtract(box[1], box[0]) + 1),
                                                        axis=-1).max())
    assert speed.max() <= vmax * (1 + 1e-6)     # a blend of the band's |vel|
    with pytest.raises(CacheError, match=r"no 'concentration' grid to colour by concentration"):
        field_at(grids, "concentration", np.asarray(mesh.points), files[1002])


def test_preview_colours_follow_the_temperature(baked, tmp_path):
    plain = _png(baked, str(tmp_path / "plain"))
    im = _png(baked, str(tmp_path / "temp"), "--color", "temperature")
    assert os.path.isfile(tmp_path / "temp" / "contact_sheet.png")
    # coolwarm: the 300 K block is blue, the 360 K block red; the plain render has no red liquid (the
    # scale bar, bottom 15 % of the picture, is left out)
    im, plain = im[:int(0.85 * im.shape[0])], plain[:int(0.85 * plain.shape[0])]
    red = (im[..., 0] > im[..., 2] + 60) & (im[..., 0] > 120)
    blue = (im[..., 2] > im[..., 0] + 60) & (im[..., 2] > 120)
    plain_red = (plain[..., 0] > plain[..., 2] + 60) & (plain[..., 0] > 120)
    cols = np.arange(im.shape[1])[None, :].repeat(im.shape[0], 0)
    print(f"--color temperature: {red.sum()} red px (mean column {cols[red].mean():.0f}), {blue.sum()} blue px "
          f"(mean column {cols[blue].mean():.0f}); plain render: {plain_red.sum()} red px")
    assert red.sum() > 300 and blue.sum() > 300 and plain_red.sum() < 20
    assert cols[red].mean() > cols[blue].mean()      # the hot block (+x) is on the right from this camera


def test_preview_colour_by_a_missing_field_is_a_clear_error(baked, tmp_path, capsys):
    assert cli.main(["preview", baked, "--out", str(tmp_path / "c"), "--color", "concentration", "-q"]) == 4
    err = capsys.readouterr().err
    assert "no 'concentration' grid to colour by concentration" in err and "Traceback" not in err


@pytest.mark.parametrize("name", ["sheet.png", "existing"])
def test_preview_out_must_be_a_folder(baked, tmp_path, capsys, name):
    """``--out sheet.png`` (a user naming the contact sheet) or an existing file is refused with the
    fix instead of making a folder named like an image; nothing is written."""
    out = tmp_path / name
    if name == "existing":
        out.write_text("not a folder")
    assert cli.main(["preview", baked, "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "a folder is expected" in err and "contact_sheet.png" in err and "Traceback" not in err
    if name == "existing":
        assert out.read_text() == "not a folder"
    else:
        assert not out.exists()
