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


DB = 0.001     # the bowl's grid: 1 mm cells, a 2 cm glass


def _bowl_pool(band: float):
    """A 2D pool at rest in the lower half of a round bowl (inner radius 10.3 cells, off the node
    lattice, 5-cell wall), 0.25 s explicit: (particles on the bowl at the start, at the end; the change
    of the pool's 98th height percentile [m])."""
    from conftest import lattice
    from solver import Material, Particles
    from solver.integrators import driver

    n, h = 40, DB / 4
    c0 = np.array([20.0, 21.0]) * DB
    r_in, r_out = 10.3 * DB, 15.3 * DB
    ax = np.arange(0.0, (n - 1) * DB + h / 2, h)
    r = np.linalg.norm(np.stack(np.meshgrid(ax, ax, indexing="ij"), -1) - c0, axis=-1)
    bowl = Collider(np.maximum(r_in - r, r - r_out), (0.0, 0.0), h, boundary="slip", name="bowl",
                    node_band=band * DB)
    x = lattice((0.0, 0.0), ((n - 1) * DB,) * 2, DB / 2)
    x = x[(np.linalg.norm(x - c0, axis=1) < r_in) & (x[:, 1] < c0[1] - 2 * DB)]
    p = Particles.create(x, 1000.0, vol0=(DB / 2) ** 2)
    model = Model(GridSpec((0.0, 0.0), DB, (n, n)), materials=(Material(bulk=2e4, viscosity=0.003),),
                  colliders=(bowl,), walls="slip")

    def on(q):
        return int((np.linalg.norm(q.x - c0, axis=1) > r_in - 0.05 * DB).sum())

    on0, top0 = on(p), np.percentile(p.x[:, 1], 98)
    driver.advance(model, p, 0.0, 0.25, integrator="explicit")
    return on0, on(p), float(np.percentile(p.x[:, 1], 98) - top0)


def test_node_band_holds_a_pool_in_a_round_bowl(one_thread):
    # without the band the nodes just outside the curved wall are free: the pool leaks into the wall,
    # the particles projected back pile up on it (their volume lost) and the level sinks
    on0, on1, dz = _bowl_pool(0.0)
    assert on1 > on0 + 15 and dz < -0.2 * DB
    on0, on1, dz = _bowl_pool(1.0)
    assert on1 <= on0 + 2 and abs(dz) < 0.1 * DB
