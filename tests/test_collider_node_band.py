"""``Collider.node_band`` (scene key ``[[collider]] node_band``, in grid cells): the collider's
condition also at the grid nodes up to node_band outside it, for walls that do not lie on a node plane
(the wine glass, ``assets/scenes/wine_glass.toml``; docs/validation/heat.md, "Wine in a glass")."""
import numpy as np
import pytest

from pipeline.scene import SceneError, load_scene
from solver import Collider, GridSpec, InputError, Model
from solver.integrators.explicit import Workspace, sample_colliders

DX = 0.01


def _slab(y0: float, n: int = 12):
    """2D SDF of the half plane y < y0 (the collider below), on 4 samples per node spacing."""
    h = DX / 4
    ys = np.arange(4 * n + 1) * h
    sdf = np.repeat((ys - y0)[None, :], 4 * n + 1, axis=0)
    return sdf, h


@pytest.mark.parametrize("band, rows", [(0.0, [0, 1, 2]), (1.0, [0, 1, 2, 3]), (2.0, [0, 1, 2, 3, 4])])
def test_node_band_reaches_the_nodes_outside_the_collider(band, rows):
    # the collider's surface at y = 2.4 dx, between the node rows 2 and 3: rows 0-2 lie inside it, row 3
    # 0.6 dx outside (free without a band: the liquid's pressure pushes it into the wall)
    sdf, h = _slab(2.4 * DX)
    c = Collider(sdf, (0.0, 0.0), h, boundary="slip", name="slab", node_band=band * DX)
    model = Model(GridSpec((0.0, 0.0), DX, (12, 12)), colliders=(c,), walls=None)
    ws = Workspace(model, 1)
    sample_colliders(model, ws, 0.0)
    held = sorted(set(np.nonzero((ws.node_id >= 0) & (ws.node_phi <= 0.0))[1].tolist()))
    assert held == rows
    # the normals are the SDF's, whatever the band
    assert np.allclose(ws.node_n[:, :6, 1][ws.node_id[:, :6] >= 0], 1.0)


def test_node_band_must_be_non_negative():
    sdf, h = _slab(2.4 * DX)
    with pytest.raises(InputError, match="node_band must be >= 0"):
        Collider(sdf, (0.0, 0.0), h, boundary="slip", name="slab", node_band=-DX)


SCENE = """
[domain]
lo = [0, 0, 0]
hi = [1, 1, 1]
dx = 0.1

[[emitter]]
box = [0.3, 0.3, 0.3, 0.5, 0.5, 0.5]
{emitter}

[[collider]]
box = [0.2, 0.2, 0.0, 0.8, 0.8, 0.2]
boundary = "slip"
{collider}
"""


def test_scene_node_band(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SCENE.format(emitter="", collider="node_band = 1.0"))
    assert load_scene(str(p)).collider[0].node_band == 1.0
    p.write_text(SCENE.format(emitter="", collider="node_band = 5.0"))
    with pytest.raises(SceneError, match=r"collider\[0\].node_band must be between 0 and 4 grid cells"):
        load_scene(str(p))
    p.write_text(SCENE.format(emitter="node_band = 1.0", collider=""))
    with pytest.raises(SceneError, match="node_band is for colliders"):
        load_scene(str(p))
