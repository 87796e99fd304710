"""Open and messy meshes (issue 15): holes, single-sided sheets, duplicated and flipped faces,
non-manifold edges. Real OBJ files are written here with trimesh; the checks are physical (filled volume,
no liquid inside a collider) or compare with OpenVDB on a closed mesh."""
from __future__ import annotations

import logging
import os

import numpy as np
import pytest
import trimesh
from pxr import Usd, UsdGeom

from pipeline import emit, voxelize
from pipeline.errors import AssetError, SceneError
from pipeline.geometry import MeshDesc, prepare_mesh, winding_number
from pipeline.scene import load_scene
from pipeline.stages import BakeOptions, bake

pytestmark = pytest.mark.usefixtures("one_thread")


def box(lo, hi, subdiv=0):
    tm = trimesh.creation.box(bounds=np.array([lo, hi], float))
    for _ in range(subdiv):
        tm = tm.subdivide()
    return tm


def holed_box(lo, hi, n_remove=2, subdiv=3):
    """A closed box (faces subdivided) with ``n_remove`` triangles cut out of the centre of its top."""
    tm = box(lo, hi, subdiv)
    c = tm.triangles_center
    top = np.flatnonzero(np.isclose(c[:, 2], hi[2]))
    mid = np.asarray([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2])
    drop = top[np.argsort(np.linalg.norm(c[top, :2] - mid, axis=1))[:n_remove]]
    return trimesh.Trimesh(tm.vertices, np.delete(tm.faces, drop, axis=0), process=False)


def dup_flipped_box(lo, hi):
    """A closed box with one face duplicated and another face's winding flipped."""
    tm = box(lo, hi)
    f = tm.faces.copy()
    f[3] = f[3][::-1]
    return trimesh.Trimesh(tm.vertices, np.concatenate([f, f[:1]]), process=False)


def edge_pair(lo_a, hi_a, lo_b, hi_b):
    """Two closed boxes touching along one edge: after merging, that edge has four faces."""
    a, b = box(lo_a, hi_a), box(lo_b, hi_b)
    return trimesh.Trimesh(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + 8]))


def sheet(z, x0, x1, y0, y1, n=1):
    """A flat single-sided quad grid at height z, normals up (counter-clockwise seen from above)."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    v = np.array([(x, y, z) for y in ys for x in xs])
    f = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            f += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return trimesh.Trimesh(v, np.array(f), process=False)


def write_obj(tm, path):
    """OBJ with exactly these vertices and faces (no merging or reordering by an exporter)."""
    with open(path, "w") as f:
        f.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in tm.vertices)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tm.faces)
    return str(path)


def mesh_desc(tm, role="emitter", name="m"):
    return MeshDesc(name=name, source="test.obj", role=role, points=np.asarray(tm.vertices, float),
                    triangles=np.asarray(tm.faces, np.int64), frames=np.zeros(1, np.int64),
                    matrices=np.eye(4)[None], attrs={})


# ------------------------------------------------------------------------------------- winding number


def test_winding_number_matches_openvdb_on_a_closed_mesh():
    """On a watertight mesh (a torus) the winding number (tree, first order) agrees with OpenVDB's
    level set (the method closed meshes keep) at every lattice point farther than a voxel from the
    surface, and with the exact sum to 0.1 (first-order far field, beta = 2)."""
    tm = trimesh.creation.torus(0.3, 0.1, major_sections=48, minor_sections=24)
    v = 0.01
    rng = np.random.default_rng(1)
    x = rng.uniform(tm.bounds[0] - 0.05, tm.bounds[1] + 0.05, (6000, 3))
    w = winding_number(tm.vertices, tm.faces, x)
    vdb_in = emit.inside_mesh(tm.vertices, tm.faces, x, (0.0, 0.0, 0.0), v)
    dist = np.abs(trimesh.proximity.signed_distance(tm, x))
    far = dist > v
    assert ((w > 0.5) == vdb_in)[far].all()
    w_exact = winding_number(tm.vertices, tm.faces, x[:2000], exact=True)
    assert np.abs(w[:2000] - w_exact).max() < 0.1
    # duplicated faces double it, a reversed mesh negates it
    assert winding_number(tm.vertices, np.concatenate([tm.faces, tm.faces]), [[0.3, 0, 0]], exact=True)[0] == pytest.approx(2, abs=1e-9)
    assert winding_number(tm.vertices, tm.faces[:, ::-1], [[0.3, 0, 0]], exact=True)[0] == pytest.approx(-1, abs=1e-9)


def test_bridged_level_set_matches_openvdb_on_a_closed_mesh():
    """The winding-number level set (used for open meshes) of a closed mesh has the sign of OpenVDB's
    everywhere and its distance within a voxel in the band."""
    tm = trimesh.creation.icosphere(3, radius=0.2)
    m = mesh_desc(tm, "collider")
    m.attrs.update(topology="closed", dx=0.02)
    origin, voxel = (-0.3, -0.3, -0.3), 0.02
    g_vdb = voxelize.mesh_level_set(m, None, origin, voxel, 3.0)
    m.attrs["topology"] = "bridged"
    g_gwn = voxelize.mesh_level_set(m, None, origin, voxel, 3.0)
    a = voxelize.dense_sdf(g_vdb, (31, 31, 31))
    b = voxelize.dense_sdf(g_gwn, (31, 31, 31))
    assert ((a < 0) == (b < 0)).mean() > 0.999
    band = np.abs(a) < 2 * voxel
    assert np.abs(a - b)[band].max() < voxel


# --------------------------------------------------------------------------------- repair and report


def test_report_names_open_edges_and_what_was_done(caplog):
    tm = holed_box((0, 0, 0), (0.2, 0.2, 0.2))
    m = mesh_desc(tm, "collider", "pot")
    with caplog.at_level(logging.WARNING, logger="marangoni"):
        prepare_mesh(m)
    assert m.attrs["topology"] == "bridged"
    msg = caplog.text
    assert "collider 'pot'" in msg and "test.obj" in msg and "6 open edge(s) in 1 boundary loop(s)" in msg
    assert "within [0.075, 0.075, 0.2]..[0.125, 0.125, 0.2] m" in msg and "holes bridged" in msg
    with pytest.raises(AssetError, match=r"test.obj: collider 'pot': mesh is not watertight.*6 open edge.*--strict"):
        prepare_mesh(mesh_desc(tm, "collider", "pot"), strict=True)
    d = mesh_desc(dup_flipped_box((0, 0, 0), (1, 1, 1)), "emitter", "dup")
    with caplog.at_level(logging.INFO, logger="marangoni"):
        prepare_mesh(d)
    assert d.attrs["topology"] == "closed" and len(d.triangles) == 12
    assert "1 duplicated face(s) removed, 1 flipped face(s) turned" in caplog.text
    n = mesh_desc(edge_pair((0, 0, 0), (1, 1, 1), (1, 1, 0), (2, 2, 1)), "collider", "pair")
    prepare_mesh(n)
    assert n.attrs["topology"] == "bridged" and "1 non-manifold edge(s)" in caplog.text
    s = mesh_desc(sheet(0.0, 0, 1, 0, 1), "collider", "floor")
    prepare_mesh(s)
    assert s.attrs["topology"] == "shell"


def test_bad_meshes_and_thickness_are_refused_with_the_fix(tmp_path):
    with pytest.raises(AssetError, match=r"test.obj: collider 'x': the mesh has no faces .* give a collider polygons"):
        prepare_mesh(MeshDesc("x", "test.obj", "collider", np.zeros((4, 3)), np.zeros((0, 3), np.int64),
                              np.zeros(1, np.int64), np.eye(4)[None]))
    m = mesh_desc(sheet(0.0, 0, 1, 0, 1), "collider", "floor")
    m.attrs["thickness"] = -0.01
    with pytest.raises(AssetError, match=r"collider 'floor': thickness must be >= 0 m .* fix the 'thickness' key"):
        prepare_mesh(m)
    obj = write_obj(sheet(0.1, 0, 1, 0, 1), tmp_path / "floor.obj")
    (tmp_path / "s.toml").write_text(f'[[collider]]\nobj = "{obj}"\nthickness = -1\n'
                                     '[[emitter]]\nbox = [0.2, 0.2, 0.2, 0.3, 0.3, 0.3]\n')
    with pytest.raises(SceneError, match=r"s.toml: collider\[0\].thickness must be >= 0 m"):
        load_scene(str(tmp_path / "s.toml"))


# ------------------------------------------------------------------------------------------ emitters


@pytest.mark.parametrize("kind", ["hole", "dup_flipped", "nonmanifold"])
def test_messy_emitter_fills_its_enclosed_volume(kind):
    """An emitter with a small hole / duplicated and flipped faces / a non-manifold edge fills the
    volume it encloses to 2 %."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.2, 0.2, 0.2])
    if kind == "hole":
        tm, vol = holed_box(lo, hi), 0.2 ** 3
    elif kind == "dup_flipped":
        tm, vol = dup_flipped_box(lo, hi), 0.2 ** 3
    else:
        tm, vol = edge_pair(lo, [0.1, 0.1, 0.2], [0.1, 0.1, 0.0], [0.2, 0.2, 0.2]), 2 * 0.1 * 0.1 * 0.2
    m = prepare_mesh(mesh_desc(tm))
    s = 0.2 / 24
    x = emit.sample_mesh(m, (-0.0013, -0.0021, -0.0017), s, 0.5, [0, 0])
    assert len(x) * s ** 3 == pytest.approx(vol, rel=0.02)


# ------------------------------------------------------------------------------------ pouring a bake

DX = 1.0 / 32
SCENE = """
[scene]
name = "messy"
frames = "1001-1010"

[domain]
lo = [0, 0, 0]
hi = [1.0, 0.5, 0.5]
dx = {dx}

[[collider]]
name = "floor"
obj = "{floor}"
up_axis = "Z"

[[collider]]
name = "holed"
obj = "{holed}"
up_axis = "Z"

[[collider]]
name = "dup"
obj = "{dup}"
up_axis = "Z"

[[collider]]
name = "pair"
obj = "{pair}"
up_axis = "Z"

[[emitter]]
name = "water"
obj = "{water}"
up_axis = "Z"
"""


def test_liquid_poured_on_messy_colliders_stays_outside(tmp_path):
    """A sheet of liquid poured over a single-sided floor, a box with a hole in its top, a box with
    duplicated and flipped faces and two boxes sharing an edge: no particle ever gets deeper than a
    cell into any of them (analytic boxes), none passes below the floor."""
    floor = write_obj(sheet(0.1, 0.02, 0.98, 0.02, 0.48, n=4), tmp_path / "floor.obj")
    holed = write_obj(holed_box((0.1, 0.15, 0.1), (0.3, 0.35, 0.25)), tmp_path / "holed.obj")
    dup = write_obj(dup_flipped_box((0.4, 0.15, 0.1), (0.6, 0.35, 0.25)), tmp_path / "dup.obj")
    pair_boxes = [((0.7, 0.15, 0.1), (0.8, 0.25, 0.25)), ((0.8, 0.25, 0.1), (0.9, 0.35, 0.25))]
    pair = write_obj(edge_pair(*pair_boxes[0], *pair_boxes[1]), tmp_path / "pair.obj")
    water = write_obj(holed_box((0.08, 0.12, 0.3), (0.92, 0.38, 0.36), subdiv=2), tmp_path / "water.obj")
    p = tmp_path / "messy.toml"
    p.write_text(SCENE.format(dx=DX, floor=floor, holed=holed, dup=dup, pair=pair, water=water))
    cache = str(tmp_path / "cache")
    bake(load_scene(str(p)), BakeOptions(cache=cache))
    boxes = [((0.1, 0.15, 0.1), (0.3, 0.35, 0.25)), ((0.4, 0.15, 0.1), (0.6, 0.35, 0.25))] + pair_boxes
    stage = Usd.Stage.Open(os.path.join(cache, "messy.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr()
    n0 = None
    for f in range(1001, 1011):
        x = np.asarray(pts.Get(f), float)
        n0 = n0 or len(x)
        assert len(x) == n0 > 1000
        assert x[:, 2].min() > 0.1 - 0.25 * DX, f  # never below the single-sided floor
        for lo, hi in boxes:
            deep = ((x > np.asarray(lo) + DX) & (x < np.asarray(hi) - DX)).all(axis=1)
            assert not deep.any(), (f, lo)
    x = np.asarray(pts.Get(1010), float)
    assert x[:, 2].max() < 0.3  # it has fallen onto them


def test_inside_out_open_solid_is_turned_outward():
    """A box with a hole whose every face is reversed: still a solid (winding number +1 inside)."""
    tm = holed_box((0, 0, 0), (0.2, 0.2, 0.2))
    m = prepare_mesh(mesh_desc(trimesh.Trimesh(tm.vertices, tm.faces[:, ::-1], process=False), "collider"))
    assert m.attrs["topology"] == "bridged"
    assert winding_number(m.points, m.triangles, [[0.1, 0.1, 0.1]])[0] == pytest.approx(1.0, abs=0.05)
