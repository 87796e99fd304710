"""Regenerate the sample USD and OBJ assets in this folder (run: .venv/bin/python assets/make_assets.py).

* ``usd/pour.usda`` — Y-up, centimetre stage (as Houdini/Maya write): a glass tank (five closed slabs,
  instanced from one prototype wall where possible), a paddle that slides through the frames
  (animated collider, time-sampled translate), and a water block emitter (``marangoni:*`` attributes).
  ``marangoni bake assets/usd/pour.usda`` bakes it directly.
* ``obj/rock.obj`` — a closed, slightly irregular octahedron-ish rock (Y-up, metres), used as a
  collider by ``scenes/obj_rock.toml``.
* ``obj/letter_H.obj``, ``letter_O.obj``, ``letter_T.obj`` — block letters (Z-up, metres, 6 mm pixels
  of a 5 × 7 font, 12 mm deep, base at z = 0, centred on x = y = 0), closed and manifold (the boundary
  faces of a voxel union), the emitters of ``scenes/candle_letters.toml``.
* ``obj/wine_glass.obj`` — the bowl of a wine glass (Z-up, metres, base at z = 0, axis x = y = 0): a
  flat floor and a slightly flared wall, revolved from a closed (r, z) profile; closed and consistently
  wound (outward normals). ``obj/wine_glass_fill.obj`` — the liquid it holds up to the fill line (the
  bowl's inside below it, the same revolution), the emitter. Both for ``scenes/wine_glass.toml``.
* ``usd/ramps.usda`` — Z-up, millimetre stage (``metersPerUnit = 0.001``), the shot of
  ``scenes/ramps.toml``: two ramps tilted 20° (closed 1 mm slabs under a ``rotateY`` op, ``UsdPhysics``
  colliders, ``marangoni:boundary = "slip"``, ``marangoni:friction`` 0.25) with different Young angles (``marangoni:contactAngle``
  60° on ``/World/ramp_wet``, 120° on ``/World/ramp_dry``), a water drop above each (icosphere
  emitters, ``marangoni:emitter``), a ``water`` material prim (SI ``marangoni:*`` keys) and a domain
  cube (``marangoni:domain``).
* ``usd/ramps_pinned.usda`` — the same shot without friction and with contact angle hysteresis
  (advancing / receding 75° / 45° on the 60° ramp, 130° / 100° on the 120° one), the shot of
  ``scenes/ramps_pinned.toml``.
* ``obj/drop.obj`` — a unit-radius icosphere (Z-up; 642 vertices, closed), the drop of
  ``scenes/settle.toml`` and ``scenes/rebound.toml`` (scaled there by ``meters_per_unit``).
"""
from __future__ import annotations

import os

import numpy as np
import trimesh
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

HERE = os.path.dirname(os.path.abspath(__file__))
QUADS = [0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5]


def box(stage, path, lo, hi):
    m = UsdGeom.Mesh.Define(stage, path)
    pts = [(x, y, z) for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])]
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr(QUADS)
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return m


def pour():
    path = os.path.join(HERE, "usd", "pour.usda")
    if os.path.exists(path):
        os.unlink(path)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.centimeters)
    stage.SetStartTimeCode(1001)
    stage.SetEndTimeCode(1024)
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    # prototype wall (not rendered on its own: under an abstract class prim)
    proto = stage.CreateClassPrim("/_proto_wall")
    wall = box(stage, "/_proto_wall/slab", (-5, 0, -45), (0, 50, 45))
    UsdPhysics.CollisionAPI.Apply(wall.GetPrim())
    wall.GetPrim().CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set("slip")
    tank = UsdGeom.Xform.Define(stage, "/World/tank")
    for i, x in enumerate((-40.0, 45.0)):  # two instanced side walls (x = -45..-40 and 40..45)
        w = UsdGeom.Xform.Define(stage, f"/World/tank/side{i}")
        w.AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
        w.GetPrim().GetInherits().AddInherit("/_proto_wall")
        w.GetPrim().SetInstanceable(True)
    floor = box(stage, "/World/tank/floor", (-45, -5, -45), (45, 0, 45))
    UsdPhysics.CollisionAPI.Apply(floor.GetPrim())
    for name, z in (("front", -45.0), ("back", 40.0)):  # walls are 5 cm thick: > 1 grid cell
        b = box(stage, f"/World/tank/{name}", (-40, 0, z), (40, 50, z + 5))
        UsdPhysics.CollisionAPI.Apply(b.GetPrim())
    paddle = box(stage, "/World/paddle", (-3, 2, -30), (3, 30, 30))
    UsdPhysics.CollisionAPI.Apply(paddle.GetPrim())
    paddle.GetPrim().CreateAttribute("marangoni:friction", Sdf.ValueTypeNames.Float).Set(0.2)
    op = paddle.AddTranslateOp()
    op.Set(Gf.Vec3d(25, 0, 0), 1001)
    op.Set(Gf.Vec3d(5, 0, 0), 1024)
    water = box(stage, "/World/water", (-36, 2, -36), (-12, 30, 36))
    p = water.GetPrim()
    p.CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    p.CreateAttribute("marangoni:material", Sdf.ValueTypeNames.Token).Set("water")
    p.CreateAttribute("marangoni:velocity", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(50, 0, 0))  # cm/s
    stage.GetRootLayer().Save()


def rock():
    rng = np.random.default_rng(7)
    v = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], float)
    v *= 0.12 * (1 + 0.15 * rng.random((6, 1)))
    f = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    with open(os.path.join(HERE, "obj", "rock.obj"), "w") as fh:
        fh.write("# Marangoni sample collider: closed rock, Y-up, metres\n")
        for p in v:
            fh.write("v %.6f %.6f %.6f\n" % tuple(p))
        for t in f:
            fh.write("f %d %d %d\n" % tuple(i + 1 for i in t))


LETTERS = {  # 5 × 7 pixels, top row first; strokes meet edge to edge (no diagonal-only contacts)
    "H": ["X...X", "X...X", "X...X", "XXXXX", "X...X", "X...X", "X...X"],
    "O": ["XXXXX", "X...X", "X...X", "X...X", "X...X", "X...X", "XXXXX"],
    "T": ["XXXXX", "..X..", "..X..", "..X..", "..X..", "..X..", "..X.."],
}


def voxel_mesh(filled: np.ndarray, spacing) -> tuple:
    """Closed triangle mesh of the union of the voxels ``filled`` (nx, ny, nz) bool with sizes
    ``spacing`` (3,) [m]: every voxel face whose neighbour is empty, two outward triangles each, on
    shared integer-lattice vertices. Returns (vertices (V, 3) [m], faces (F, 3) int)."""
    verts: dict = {}
    faces = []
    pad = np.pad(filled, 1)
    corners = {  # axis, side -> the face's 4 corner offsets, counter-clockwise seen from outside
        (0, 1): [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)], (0, 0): [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
        (1, 1): [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)], (1, 0): [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
        (2, 1): [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], (2, 0): [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
    }

    def vid(key):
        if key not in verts:
            verts[key] = len(verts)
        return verts[key]

    for i, j, k in zip(*np.nonzero(filled)):
        for (axis, side), quad in corners.items():
            nb = [i + 1, j + 1, k + 1]
            nb[axis] += 1 if side else -1
            if pad[tuple(nb)]:
                continue
            q = [vid((i + a, j + b, k + c)) for a, b, c in quad]
            faces += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
    v = np.array(sorted(verts, key=verts.get), dtype=np.float64) * np.asarray(spacing, np.float64)
    return v, np.array(faces, dtype=np.int64)


def letters(pixel=0.006, depth=0.012):
    for ch, rows in LETTERS.items():
        img = np.array([[c == "X" for c in row] for row in rows])       # (7 rows, 5 cols), top first
        filled = np.zeros((5, 1, 7), bool)                              # x = column, z = row from the base
        filled[:, 0, :] = img[::-1].T
        v, f = voxel_mesh(filled, (pixel, depth, pixel))
        v -= [2.5 * pixel, 0.5 * depth, 0.0]
        path = os.path.join(HERE, "obj", f"letter_{ch}.obj")
        with open(path + ".tmp", "w") as out:
            out.write(f"# block letter {ch}: Z-up, metres (assets/make_assets.py)\n")
            out.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v)
            out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
        os.replace(path + ".tmp", path)


def revolve(profile, sections: int) -> tuple:
    """Closed triangle mesh of the (r, z) polygon ``profile`` (P, 2) [m] revolved about the z axis in
    ``sections`` steps. The polygon runs counter-clockwise in the (r, z) half plane (outward normals
    after the revolution); its vertices with r = 0 lie on the axis and become one vertex each (the
    poles), and both ends of the profile must be such poles (the solid meets the axis there). Returns
    (vertices (V, 3) [m], faces (F, 3) int)."""
    prof = np.asarray(profile, np.float64)
    ang = 2.0 * np.pi * np.arange(sections) / sections
    verts, ring = [], []
    for r, z in prof:
        if r == 0.0:
            ring.append(len(verts))
            verts.append((0.0, 0.0, z))
        else:
            ring.append(np.arange(len(verts), len(verts) + sections))
            verts.extend((r * np.cos(a), r * np.sin(a), z) for a in ang)
    faces = []
    for i in range(len(prof) - 1):
        a, b = ring[i], ring[i + 1]
        for k in range(sections):
            k1 = (k + 1) % sections
            if np.isscalar(a) and np.isscalar(b):
                raise ValueError("two consecutive profile vertices on the axis")
            if np.isscalar(a):                  # pole -> ring
                faces.append((a, b[k1], b[k]))
            elif np.isscalar(b):                # ring -> pole
                faces.append((a[k], a[k1], b))
            else:
                faces += [(a[k], a[k1], b[k1]), (a[k], b[k1], b[k])]
    return np.array(verts, np.float64), np.array(faces, np.int64)


def _write_obj(path, header, v, f):
    with open(path + ".tmp", "w") as out:
        out.write(f"# {header}\n")
        out.writelines(f"v {x:.7f} {y:.7f} {z:.7f}\n" for x, y, z in v)
        out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    os.replace(path + ".tmp", path)


GLASS = dict(r_floor=0.0100, r_rim=0.0120, floor=0.005, height=0.030, wall=0.005, fill=0.008, sections=96)
"""The wine glass bowl [m]: inner radius 10 mm at the floor flaring to 12 mm at the rim, a 5 mm
floor and wall (horizontally; the collider's SDF needs a few voxels across it, where a real
glass is about 1 mm), 30 mm tall, filled 8 mm deep."""


def glass_inner_radius(z, g=GLASS):
    """Inner radius [m] of the bowl at height z [m] (linear flare from the floor to the rim)."""
    return g["r_floor"] + (g["r_rim"] - g["r_floor"]) * (np.asarray(z) - g["floor"]) / (g["height"] - g["floor"])


def wine_glass(g=GLASS):
    zf, zt, w = g["floor"], g["height"], g["wall"]
    r_out0, r_out1 = g["r_floor"] + w, g["r_rim"] + w
    profile = [(0.0, 0.0), (r_out0, 0.0), (r_out1, zt), (g["r_rim"], zt), (g["r_floor"], zf), (0.0, zf)]
    # counter-clockwise in (r, z), r to the right and z up: out along the base, up the outside, in
    # across the rim, down the inside to the floor and in to the axis
    v, f = revolve(profile, g["sections"])
    _write_obj(os.path.join(HERE, "obj", "wine_glass.obj"),
               "wine glass bowl: Z-up, metres, base at z = 0 (assets/make_assets.py wine_glass)", v, f)
    zl = zf + g["fill"]
    fill = [(0.0, zf), (g["r_floor"], zf), (float(glass_inner_radius(zl, g)), zl), (0.0, zl)]
    v, f = revolve(fill, g["sections"])
    _write_obj(os.path.join(HERE, "obj", "wine_glass_fill.obj"),
               "the liquid of wine_glass.obj up to its fill line: Z-up, metres (assets/make_assets.py)", v, f)


# ------------------------------------------------------------------ the wetting scenes (issue 11)
RAMP_TILT = 20.0          # degrees below horizontal, descending along +x
RAMP_LENGTH = 12.0        # mm
RAMP_TOP = (1.0, 6.5)     # (x, z) [mm] of each ramp's upper edge on its top face
RAMP_FRICTION = 0.25      # Coulomb coefficient (below tan 20° = 0.36: the drops slide, slowed)
DROP_RADIUS = 1.4         # mm
RAMPS = (("ramp_wet", 60.0, (0.5, 5.5)), ("ramp_dry", 120.0, (6.5, 11.5)))   # name, θ [deg], y range [mm]


def icosphere(radius: float = 1.0) -> trimesh.Trimesh:
    """A closed, consistently wound icosphere of ``radius`` (3 subdivisions: 642 vertices, 1280 faces)."""
    return trimesh.creation.icosphere(subdivisions=3, radius=radius)


def _mesh(stage, path, vertices, faces):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, v)) for v in vertices])
    m.CreateFaceVertexCountsAttr([3] * len(faces))
    m.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(faces).ravel()])
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return m


def ramp_top_z(x: float) -> float:
    """Height [mm] of a ramp's top face at x [mm] (along its descent)."""
    return RAMP_TOP[1] - (x - RAMP_TOP[0]) * np.tan(np.radians(RAMP_TILT))


RAMP_HYSTERESIS = {"ramp_wet": (75.0, 45.0), "ramp_dry": (130.0, 100.0)}   # (advancing, receding) [deg]


def _water_stage(path, centre, size):
    """A new USD stage at ``path`` (replacing the file; millimetres, Z up, default prim /World) with a
    guide-purpose domain box of ``centre`` and ``size`` [mm] and the material ``water`` (ρ = 1000 kg/m³,
    λ = 2e4 Pa, μ = 1 mPa s, σ = 0.072 N/m)."""
    if os.path.exists(path):
        os.unlink(path)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    dom = UsdGeom.Cube.Define(stage, "/World/sim_box")
    dom.CreateSizeAttr(1.0)
    xf = UsdGeom.XformCommonAPI(dom)
    xf.SetTranslate(Gf.Vec3d(*centre))
    xf.SetScale(Gf.Vec3f(*size))
    dom.GetPrim().CreateAttribute("marangoni:domain", Sdf.ValueTypeNames.Bool).Set(True)
    dom.CreatePurposeAttr(UsdGeom.Tokens.guide)
    mat = UsdGeom.Scope.Define(stage, "/World/materials/water").GetPrim()
    for key, val in (("density", 1000.0), ("bulk", 2.0e4), ("viscosity", 1.0e-3), ("surfaceTension", 0.072)):
        mat.CreateAttribute(f"marangoni:{key}", Sdf.ValueTypeNames.Float).Set(val)
    return stage


def ramps(pinned: bool = False):
    """``usd/ramps.usda``; ``pinned``: ``usd/ramps_pinned.usda``, the same ramps without friction and
    with contact angle hysteresis (:data:`RAMP_HYSTERESIS` around each ramp's angle)."""
    path = os.path.join(HERE, "usd", "ramps_pinned.usda" if pinned else "ramps.usda")
    stage = _water_stage(path, (8.0, 6.0, 5.0), (16.0, 12.0, 10.0))
    tilt = np.radians(RAMP_TILT)
    for name, theta, (y0, y1) in RAMPS:
        slab = trimesh.creation.box(extents=(RAMP_LENGTH, y1 - y0, 1.0))
        v = slab.vertices + (RAMP_LENGTH / 2, (y0 + y1) / 2, -0.5)     # top face z = 0, upper edge at x = 0
        m = _mesh(stage, f"/World/{name}", v, slab.faces)
        op = m.AddTranslateOp()
        op.Set(Gf.Vec3d(RAMP_TOP[0], 0.0, RAMP_TOP[1]))
        m.AddRotateYOp().Set(float(RAMP_TILT))            # +x descends (right-handed about +y)
        p = m.GetPrim()
        UsdPhysics.CollisionAPI.Apply(p)
        p.CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token).Set("slip")
        p.CreateAttribute("marangoni:contactAngle", Sdf.ValueTypeNames.Float).Set(float(theta))
        if pinned:
            adv, rec = RAMP_HYSTERESIS[name]
            p.CreateAttribute("marangoni:contactAngleAdvancing", Sdf.ValueTypeNames.Float).Set(adv)
            p.CreateAttribute("marangoni:contactAngleReceding", Sdf.ValueTypeNames.Float).Set(rec)
        else:
            p.CreateAttribute("marangoni:friction", Sdf.ValueTypeNames.Float).Set(RAMP_FRICTION)
        # a drop above the ramp, 2.5 mm down it, 0.3 mm clear of the top face
        xd = RAMP_TOP[0] + 2.5 * np.cos(tilt)
        zd = ramp_top_z(xd) + (DROP_RADIUS + 0.3) / np.cos(tilt)
        s = icosphere(DROP_RADIUS)
        d = _mesh(stage, f"/World/drop_{name.split('_')[1]}", s.vertices + (xd, (y0 + y1) / 2, zd), s.faces)
        q = d.GetPrim()
        q.CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
        q.CreateAttribute("marangoni:material", Sdf.ValueTypeNames.Token).Set("water")
    stage.GetRootLayer().Save()


PATCHES = (60.0, 120.0)     # the plate's contact angle [deg] for x < 0 and for x > 0


def patch(angles=PATCHES, path=None):
    """``usd/patch.usda`` (or ``path``; millimetres, Z up): a 12 × 8 × 1.5 mm plate mesh whose top carries
    a wetting and a non-wetting patch (the per-face primvar ``primvars:marangoni:contactAngle``,
    ``angles`` [deg] for x < 0 and x > 0), left at the default separating boundary, and a water drop of
    radius :data:`DROP_RADIUS` centred over the border, 0.1 mm above it, in a 12 × 8 × 6 mm domain."""
    path = path or os.path.join(HERE, "usd", "patch.usda")
    stage = _water_stage(path, (0.0, 0.0, 3.0), (12.0, 8.0, 6.0))
    plate = trimesh.creation.box(extents=(12.0, 8.0, 1.5)).subdivide().subdivide()
    v = plate.vertices + (0.0, 0.0, 0.75)             # top face z = 1.5 mm
    m = _mesh(stage, "/World/plate", v, plate.faces)
    p = m.GetPrim()
    UsdPhysics.CollisionAPI.Apply(p)
    cen = v[plate.faces].mean(axis=1)
    assert (np.sign(v[plate.faces][..., 0].min(axis=1)) * np.sign(v[plate.faces][..., 0].max(axis=1)) >= 0).all()
    pv = UsdGeom.PrimvarsAPI(p).CreatePrimvar("marangoni:contactAngle", Sdf.ValueTypeNames.FloatArray,
                                              UsdGeom.Tokens.uniform)
    pv.Set([float(angles[0] if c < 0.0 else angles[1]) for c in cen[:, 0]])
    s = icosphere(DROP_RADIUS)
    d = _mesh(stage, "/World/drop", s.vertices + (0.0, 0.0, 1.5 + DROP_RADIUS + 0.1), s.faces)
    q = d.GetPrim()
    q.CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    q.CreateAttribute("marangoni:material", Sdf.ValueTypeNames.Token).Set("water")
    stage.GetRootLayer().Save()


def drop():
    icosphere(1.0).export(os.path.join(HERE, "obj", "drop.obj"))


if __name__ == "__main__":
    pour()
    rock()
    letters()
    wine_glass()
    ramps()
    ramps(pinned=True)
    patch()
    drop()
