"""Shape of a drop on a support from its particles: the measures of the wetting scenes
(``assets/scenes/settle.toml``, ``rebound.toml``, ``ramps.toml``), shared by their slow tests
(``tests/test_wetting_scenes.py``) and ``tools/wetting_report.py``.

The support is the plane through ``point`` with unit normal ``up`` (out of the support, into the
liquid). Lengths in metres; the particles' lattice spacing ``sp`` pads the extents by half a spacing
(a particle stands for the cube of liquid around it).
"""
from __future__ import annotations

import math
import os

import numpy as np


def fringe(x: np.ndarray, sp: float) -> np.ndarray:
    """(N,) bool: the particles at x (N, d) [m] with fewer than three others within 2 sp (sp the
    particle spacing [m]): lone particles and the pairs and triples that ride off a drop's surface."""
    from scipy.spatial import cKDTree

    return cKDTree(x).query(x, k=4, distance_upper_bound=2.0 * sp)[0][:, -1] > 2.0 * sp


def drop_shape(x: np.ndarray, vol: np.ndarray, point, up, sp: float, slope=None) -> dict:
    """Measures of the liquid at x (N, 3) [m] of volumes vol (N,) [m³] on the plane (point, up),
    leaving out the lone particles (no other within 2 sp; counted in ``stray``):

    ``volume`` Σ vol [m³]; ``centroid`` (3,) [m]; ``height`` h: the highest particle above the plane
    with at least three others within 2 sp, + sp/2 (a pair riding above the surface, as the 3D fringe
    particles do, does not set the apex: one pair 0.2 mm above the settle scene's 90° control read
    1.862 mm for its 1.808); ``base`` a: the 95th percentile of the distances, in the plane, from the
    centroid's foot to the particles of the lowest layer (within 1.01 sp of the plane's lowest
    particle) + sp/2 (the few particles that creep ahead of the contact line, a foot, do not set it);
    ``angle`` 2 atan(h/a) [deg] (a spherical cap's contact angle); ``lift`` the lowest particle's height
    above the plane (> 0: the drop has left the support); and, given the unit vector ``slope`` in the
    plane (down a ramp), ``length`` and ``width``: the extent along it and across it of the lowest
    layer's particles with at least three others within 2 sp, + sp (the 60° drop of ``ramps.toml`` read
    6.05 mm long with all of them, 3.6 mm without three fringe particles 2 mm ahead of and behind its
    contact line)."""
    from scipy.spatial import cKDTree

    up = np.asarray(up, float) / np.linalg.norm(up)
    # lone particles (none of the others within 2 sp) have left the drop: not part of its shape
    lone = cKDTree(x).query(x, k=2)[0][:, 1] > 2.0 * sp if len(x) > 1 else np.zeros(len(x), bool)
    few = fringe(x, sp) if len(x) > 3 else lone
    few = few[~lone]
    stray = int(lone.sum())
    x, vol = x[~lone], vol[~lone]
    z = (x - np.asarray(point, float)) @ up
    w = vol / vol.sum()
    c = w @ x
    low = z < z.min() + 1.01 * sp
    rel = x[low] - c
    rel -= np.outer(rel @ up, up)
    a = float(np.percentile(np.linalg.norm(rel, axis=1), 95)) + sp / 2
    h = float(z[~few].max() if (~few).any() else z.max()) + sp / 2
    out = {"volume": float(vol.sum()), "centroid": c, "height": h, "base": a,
           "angle": 2 * math.degrees(math.atan2(h, a)), "lift": float(z.min()), "n_low": int(low.sum()), "stray": stray}
    if slope is not None:
        s = np.asarray(slope, float)
        s = s - (s @ up) * up
        s /= np.linalg.norm(s)
        across = np.cross(up, s)
        foot = x[low & ~few] if (low & ~few).any() else x[low]
        out["length"] = float(np.ptp(foot @ s)) + sp
        out["width"] = float(np.ptp(foot @ across)) + sp
    return out


def ramp_planes(stage_path: str) -> dict:
    """prim name -> (point (3,) [m], up (3,), slope (3,), θ [deg], mid (3,) [m]) of each collider mesh
    of the USD stage (``assets/usd/ramps.usda``): the plane of its top face, local z = 0 under its world
    transform (stage units scaled to metres; the stage is Z-up), its normal, the unit vector down it
    (the steepest descent in the plane), its ``marangoni:contactAngle`` and its bounds' midpoint."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(stage_path)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or not prim.HasAPI("PhysicsCollisionAPI"):
            continue
        m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        point = m[3, :3] * mpu
        up = m[2, :3] / np.linalg.norm(m[2, :3])
        g = np.array([0.0, 0.0, -1.0])
        slope = g - (g @ up) * up
        slope /= np.linalg.norm(slope)
        mid = np.array(UsdGeom.Imageable(prim).ComputeWorldBound(Usd.TimeCode.Default(), "default")
                       .ComputeAlignedRange().GetMidpoint()) * mpu
        out[prim.GetName()] = (point, up, slope, float(prim.GetAttribute("marangoni:contactAngle").Get() or 90.0),
                               mid)
    return out


def scene_supports(scene_path: str) -> list:
    """[(label, point (3,) [m], up (3,), slope (3,) or None, midpoint (3,) [m] or None)] of the supports
    of a wetting scene: the ramps of its USD shot (:func:`ramp_planes`), else the top face of its
    first collider, a ``box``, else the box floor (the −z wall plane)."""
    from pipeline.scene import load_scene

    sc = load_scene(scene_path)
    if sc.usd:
        planes = ramp_planes(os.path.join(os.path.dirname(os.path.abspath(scene_path)), sc.usd[0].path))
        out = []
        for name, (pt, up, slope, th, mid) in sorted(planes.items()):
            out.append((f"{name} ({th:g} deg)", pt, up, slope, mid))
        return out
    if not sc.collider:
        # the box floor: its wall plane, wall_cells inside the domain's node box (pipeline.simulate.grid_spec)
        from solver.state import GridSpec

        d = sc.domain
        floor = float(GridSpec.box(d.lo, d.hi, d.dx).walls_bounds()[0][2])
        th = 90.0 if d.contact_angle is None else float(d.contact_angle[4])
        return [(f"floor ({th:g} deg)", np.array([0.0, 0.0, floor]), np.array([0.0, 0.0, 1.0]), None, None)]
    col = sc.collider[0]
    top = float(col.box[5])
    return [(f"{col.name} ({col.contact_angle:g} deg)", np.array([0.0, 0.0, top]), np.array([0.0, 0.0, 1.0]), None,
             None)]


def split_by_support(x: np.ndarray, supports: list) -> list:
    """(N,) bool masks, one per support of :func:`scene_supports`: the particles nearest (across, in
    the horizontal plane) to each support's midpoint (one support: all of them)."""
    if len(supports) == 1:
        return [np.ones(len(x), bool)]
    mids = np.array([s[4][:2] for s in supports])
    near = np.argmin(((x[:, None, :2] - mids[None]) ** 2).sum(-1), axis=1)
    return [near == i for i in range(len(supports))]


def control_scene(scene_path: str, outdir: str) -> str:
    """Write OUTDIR/<name>_90.toml, the scene at ``scene_path`` with every contact angle 90° (its
    ``contact_angle`` keys and their advancing / receding limits; for a USD shot, a copy of the stage
    with ``marangoni:contactAngle`` and its limits at 90),
    its relative paths made absolute and its name suffixed ``_90``; returns its path."""
    import re
    import shutil

    from pipeline.scene import load_scene

    os.makedirs(outdir, exist_ok=True)
    src = os.path.dirname(os.path.abspath(scene_path))
    text = open(scene_path).read()
    text = re.sub(r"(?m)^(\s*contact_angle(?:_advancing|_receding)?\s*=\s*).*$", r"\g<1>90", text)
    sc = load_scene(scene_path)
    # relative paths of the scene (obj, usd) resolved from its own folder
    text = re.sub(r'(?m)^(\s*(?:obj|path)\s*=\s*")([^"]+)(")',
                  lambda mm: mm.group(1) + os.path.normpath(os.path.join(src, mm.group(2))) + mm.group(3), text)
    if sc.usd:
        from pxr import Usd
        stage_src = os.path.normpath(os.path.join(src, sc.usd[0].path))
        copy = os.path.join(outdir, os.path.basename(stage_src).replace(".usda", "_90.usda"))
        shutil.copyfile(stage_src, copy)
        stage = Usd.Stage.Open(copy)
        for prim in stage.Traverse():
            for name in ("contactAngle", "contactAngleAdvancing", "contactAngleReceding"):
                a = prim.GetAttribute(f"marangoni:{name}")
                if a and a.IsAuthored():
                    a.Set(90.0)
        stage.GetRootLayer().Save()
        text = text.replace(stage_src, copy)
    name = os.path.splitext(os.path.basename(scene_path))[0]
    text = re.sub(r'(?m)^(name\s*=\s*")([^"]+)(")', lambda mm: mm.group(1) + mm.group(2) + "_90" + mm.group(3), text, count=1)
    out = os.path.join(outdir, f"{name}_90.toml")
    with open(out, "w") as fh:
        fh.write(text)
    return out
