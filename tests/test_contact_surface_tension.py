"""Surface tension where the liquid meets the world: a millimetre water drop (σ = 0.072 N/m) landing on
mesh colliders (an icosphere, a flat slab, a tilted plate: closed OBJ meshes written here) and on the
box floor, with each boundary kind under both integrators, through the real pipeline (OBJ import,
voxelized collider level set, emit, simulate).

What must hold: the bake finishes (before: the implicit path stopped at first contact with a
ZeroDivisionError in the block-Jacobi preconditioner — a node of ~1e-22 kg at a tilted collider, see
``solver.integrators.implicit_constraints.block_jacobi_inverse``); no particle ends deeper than a cell inside the
mesh; the drop comes to rest on a flat support; on a flat slip support the tangential momentum is kept.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import trimesh

from pipeline.scene import load_scene
from pipeline.simulate import checkpoint_name, particles_from
from pipeline.stages import BakeOptions, bake

DX = 0.0015
SCENE = """
[scene]
name = "contact"
frames = "1001-{last}"
fps = 100.0
integrator = "{integrator}"

[domain]
lo = [-0.018, -0.018, 0.0]
hi = [0.018, 0.018, 0.024]
dx = {dx}
walls = "{walls}"

[[material]]
name = "water"
density = 1000.0
bulk = 2000.0
viscosity = 0.01
surface_tension = 0.072

{collider}

[[emitter]]
name = "drop"
box = [{x0}, -0.00375, {z0}, {x1}, 0.00375, {z1}]
velocity = [{vx}, 0.0, -0.2]

[emit]
particles_per_cell = 8
jitter = 0.0

[surface]
enabled = false
"""

# support name -> (mesh builder or None for the box floor, drop bottom z [m], signed distance to the
# support's solid, (N, 3) -> (N,) [m], negative inside)
BALL_C, BALL_R = np.array([0.0, 0.0, 0.006]), 0.006
SLAB_TOP = 0.006
TILT = 0.25          # rad about x


def _ball():
    m = trimesh.creation.icosphere(subdivisions=3, radius=BALL_R)
    m.apply_translation(BALL_C)
    return m


def _slab():
    m = trimesh.creation.box(extents=[0.03, 0.03, 0.003])
    m.apply_translation([0.0, 0.0, SLAB_TOP - 0.0015])
    return m


def _tilt():
    m = trimesh.creation.box(extents=[0.03, 0.03, 0.004])
    m.apply_transform(trimesh.transformations.rotation_matrix(TILT, [1, 0, 0]))
    m.apply_translation([0.0, 0.0, 0.005])
    return m


def _plane_depth(x, n, c, half):
    """Depth inside a slab of half-thickness ``half`` around the plane through c with normal n [m]."""
    return half - np.abs((x - c) @ n)


SUPPORTS = {
    "ball": (_ball, 0.0125, lambda x: BALL_R - np.linalg.norm(x - BALL_C, axis=1)),
    "slab": (_slab, 0.0075, lambda x: _plane_depth(x, np.array([0, 0, 1.0]), np.array([0, 0, SLAB_TOP - 0.0015]), 0.0015)),
    "tilt": (_tilt, 0.0105, lambda x: _plane_depth(
        x, np.array([0.0, -np.sin(TILT), np.cos(TILT)]), np.array([0, 0, 0.005]), 0.002)),
    "floor": (None, 0.0045, lambda x: 2 * DX - x[:, 2]),   # box floor plane at wall_cells = 2
}


def bake_drop(folder, integrator, boundary, support, last=1005, vx=0.0):
    """Bake the drop onto ``support``; returns the Particles of every frame."""
    os.makedirs(folder, exist_ok=True)
    make, z0, _ = SUPPORTS[support]
    collider = ""
    walls = boundary
    if make is not None:
        make().export(os.path.join(folder, "support.obj"))
        collider = (f'[[collider]]\nname = "{support}"\nobj = "support.obj"\nup_axis = "Z"\n'
                    f'boundary = "{boundary}"\n')
        walls = "separate"
    x0 = -0.00375 - 0.0025 if vx else -0.00375
    text = SCENE.format(last=last, integrator=integrator, dx=DX, walls=walls, collider=collider, x0=x0,
                        x1=x0 + 0.0075, z0=z0, z1=z0 + 0.0075, vx=vx)
    path = os.path.join(folder, "drop.toml")
    with open(path, "w") as f:
        f.write(text)
    cache = os.path.join(folder, "cache")
    bake(load_scene(path), BakeOptions(cache=cache, threads=1))
    doc = json.load(open(os.path.join(cache, "bake.json")))
    sim = os.path.join(cache, "simulate", doc["keys"]["simulate"][:12])
    out = []
    for f in range(1001, last + 1):
        with np.load(os.path.join(sim, checkpoint_name(f))) as a:
            out.append(particles_from(dict(a))[0])
    return out


def centroid(p):
    return (p.mass[:, None] * p.x).sum(0) / p.mass.sum()


def mean_velocity(p):
    return (p.mass[:, None] * p.v).sum(0) / p.mass.sum()


# the default tier covers every support, boundary kind and integrator at least once (the implicit
# drop on the mesh ball with slip / separate is the case that crashed); the full matrix is slow
FAST = {("ball", "slip", "implicit"), ("ball", "separate", "implicit"), ("ball", "sticky", "explicit"),
        ("slab", "sticky", "implicit"), ("slab", "separate", "explicit"), ("floor", "separate", "implicit"),
        ("floor", "slip", "explicit"), ("tilt", "slip", "implicit")}
MATRIX = [pytest.param(s, b, i, marks=() if (s, b, i) in FAST else pytest.mark.slow, id=f"{s}-{b}-{i}")
          for s in SUPPORTS for b in ("slip", "separate", "sticky") for i in ("implicit", "explicit")]


@pytest.mark.parametrize("support,boundary,integrator", MATRIX)
def test_drop_lands_on_the_support_and_stays_outside_it(tmp_path, integrator, boundary, support):
    frames = bake_drop(str(tmp_path), integrator, boundary, support)
    depth = SUPPORTS[support][2]
    first, last = frames[0], frames[-1]
    assert last.n == first.n and np.isfinite(last.x).all() and np.isfinite(last.v).all()
    for p in frames:
        assert depth(p.x).max() < DX, (support, boundary, depth(p.x).max() / DX)
    # it reached the support: some particle within a cell of its surface
    assert depth(last.x).max() > -DX
    if support in ("slab", "floor"):
        # on a flat support it stays on top: the centroid is above the support, and it has stopped falling
        assert centroid(last)[2] > (SLAB_TOP if support == "slab" else 2 * DX)
        assert abs(mean_velocity(last)[2]) < 0.25 * 0.2


@pytest.mark.parametrize("integrator", ["implicit", "explicit"])
@pytest.mark.parametrize("support", ["slab", "floor"])
def test_tangential_momentum_is_kept_on_a_flat_slip_support(tmp_path, integrator, support):
    frames = bake_drop(str(tmp_path), integrator, "slip", support, vx=0.05)
    vx = [mean_velocity(p)[0] for p in frames]
    assert all(abs(v / 0.05 - 1.0) < 0.05 for v in vx), vx
