"""USD stage -> neutral :class:`pipeline.geometry.MeshDesc` list (colliders and emitters).

Conventions (issue 5, ecosystem-notes 2.1/2.2):

* a **collider** is a ``UsdGeom.Mesh`` with ``UsdPhysics.CollisionAPI`` applied (and
  ``physics:collisionEnabled`` not false); optional ``marangoni:boundary`` (token slip/sticky/separate),
  ``marangoni:friction`` (float), ``marangoni:contactAngle`` (float, degrees);
* an **emitter** is a ``UsdGeom.Mesh`` with bool ``marangoni:emitter = true``; optional
  ``marangoni:material`` (token), ``marangoni:velocity`` (float3, stage units per second, world axes),
  ``marangoni:temperature`` (float, K), ``marangoni:mode`` (token fill/inflow),
  ``marangoni:startFrame``, ``marangoni:endFrame``;
* ``metersPerUnit`` (fallback 0.01) and ``upAxis`` (fallback Y) are honoured: everything comes out in
  metres, Z up; world transforms come from ``UsdGeom.XformCache``; instance proxies are traversed;
  n-gons are fan-triangulated, ``holeIndices`` skipped, ``orientation = leftHanded`` flips the winding;
* scene frame ``f`` is USD time code ``first + (f - first) * timeCodesPerSecond / fps`` (= ``f`` when
  the stage and the scene share a rate, the usual case). A mesh whose world transform changes over the
  scene's frames gets one pose per frame (an animated collider).
"""
from __future__ import annotations

import logging

import numpy as np

from .errors import AssetError, a_role
from .geometry import MeshDesc, conversion_matrix, convert_vector, fan_triangulate

ATTR_PREFIX = "marangoni:"
log = logging.getLogger(__name__)


def open_stage(path: str):
    """``Usd.Stage`` for ``path`` or :class:`AssetError` naming the file."""
    from pxr import Tf, Usd

    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as exc:
        raise AssetError(f"{path}: cannot open USD stage: {str(exc).strip().splitlines()[-1]}") from None
    if stage is None:
        raise AssetError(f"{path}: cannot open USD stage")
    return stage


def _get(prim, name, default=None):
    a = prim.GetAttribute(ATTR_PREFIX + name)
    if not a or not a.HasAuthoredValue():
        return default
    return a.Get()


def _matrix(cache, prim) -> np.ndarray:
    return np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)


def import_usd(path: str, frames, roots=(), role: str | None = None, overrides: dict | None = None,
               fps: float | None = None) -> list:
    """Colliders and emitters of the stage at ``path``.

    Parameters
    ----------
    frames : iterable of int, the scene's frames (poses of animated transforms are sampled at these)
    roots : prim paths to search below (whole stage when empty); a missing one is an error
    role : force every mesh found to "collider" or "emitter" (scene-file entries pointing at a prim);
        then meshes need no tags
    overrides : attribute values that replace what the prims author (scene-file entries)
    fps : the scene's frame rate; None = time code equals frame number
    """
    from pxr import Usd, UsdGeom, UsdPhysics

    stage = open_stage(path)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    up = str(UsdGeom.GetStageUpAxis(stage)).upper()
    conv = conversion_matrix(up, mpu)
    frames = [int(f) for f in frames]
    rate = 1.0 if fps is None else float(stage.GetTimeCodesPerSecond()) / float(fps)
    codes = [frames[0] + (f - frames[0]) * rate for f in frames] if frames else []
    caches = [UsdGeom.XformCache(Usd.TimeCode(c)) for c in codes]
    if not roots:
        roots = [p.GetPath().pathString for p in stage.GetPseudoRoot().GetChildren()]
    meshes = []
    for root in roots:
        prim = stage.GetPrimAtPath(root)
        if not prim or not prim.IsValid():
            top = ", ".join(p.GetPath().pathString for p in stage.GetPseudoRoot().GetChildren()) or "none"
            raise AssetError(f"{path}: prim '{root}' not found on the stage (top-level prims: {top}); check "
                             "the prim path in the scene file")
        for p in Usd.PrimRange(prim, Usd.TraverseInstanceProxies()):
            if not p.IsA(UsdGeom.Mesh):
                continue
            is_col = p.HasAPI(UsdPhysics.CollisionAPI)
            if is_col:
                en = UsdPhysics.CollisionAPI(p).GetCollisionEnabledAttr().Get()
                is_col = en is None or bool(en)
            is_emit = bool(_get(p, "emitter", False))
            r = role or ("emitter" if is_emit else "collider" if is_col else None)
            if r is None:
                continue
            meshes.append(_mesh(p, path, r, frames, codes, caches, conv, up, mpu, overrides or {}))
    return meshes


def _mesh(prim, path, role, frames, codes, caches, conv, up, mpu, overrides) -> MeshDesc:
    from pxr import Usd, UsdGeom

    name = prim.GetPath().pathString
    where = f"{path}: prim '{name}'"
    mesh = UsdGeom.Mesh(prim)
    t0 = Usd.TimeCode(codes[0]) if codes else Usd.TimeCode.Default()
    pts = mesh.GetPointsAttr().Get(t0)
    if pts is None or len(pts) == 0:
        raise AssetError(f"{where}: mesh has no points; {a_role(role)} must be a closed mesh")
    points = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if mesh.GetPointsAttr().ValueMightBeTimeVarying():
        log.warning("%s: points are animated (a deforming mesh); the %s uses its shape at frame %s and "
                    "follows only its transform", where, role, frames[0] if frames else "default")
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t0) or [], np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t0) or [], np.int64)
    holes = np.asarray(mesh.GetHoleIndicesAttr().Get(t0) or [], np.int64)
    left = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
    tris = fan_triangulate(counts, indices, holes, left, where)
    mats = np.stack([_matrix(c, prim) @ conv for c in caches]) if caches else _matrix(
        UsdGeom.XformCache(), prim)[None] @ conv
    fr = np.asarray(frames if frames else [0], np.int64)
    if len(mats) > 1 and np.allclose(mats, mats[0], rtol=0, atol=1e-12):
        mats, fr = mats[:1], fr[:1]
    if role == "collider":
        attrs = {"boundary": str(_get(prim, "boundary", "separate")),
                 "friction": float(_get(prim, "friction", 0.0)),
                 "contact_angle": float(_get(prim, "contactAngle", 90.0))}
        th = _get(prim, "thickness", None)
        if th is not None:
            attrs["thickness"] = float(th) * mpu
            if not np.isfinite(attrs["thickness"]) or attrs["thickness"] < 0:
                raise AssetError(f"{where}: marangoni:thickness must be >= 0 (stage units; 0 = 2 grid cells), "
                                 f"got {th}; fix the attribute")
        if attrs["boundary"] not in ("slip", "sticky", "separate"):
            raise AssetError(f"{where}: marangoni:boundary must be slip, sticky or separate, got "
                             f"{attrs['boundary']!r}")
    else:
        vel = _get(prim, "velocity", None)
        attrs = {"material": str(_get(prim, "material", "") or ""),
                 "velocity": [0.0, 0.0, 0.0] if vel is None else convert_vector(list(vel), up, mpu).tolist(),
                 "temperature": float(_get(prim, "temperature", 293.15)),
                 "mode": str(_get(prim, "mode", "fill")),
                 "start_frame": int(_get(prim, "startFrame", 0) or 0),
                 "end_frame": int(_get(prim, "endFrame", 0) or 0)}
        if attrs["mode"] not in ("fill", "inflow"):
            raise AssetError(f"{where}: marangoni:mode must be fill or inflow, got {attrs['mode']!r}")
    attrs.update(overrides)
    return MeshDesc(name=name, source=path, role=role, points=points, triangles=tris, frames=fr,
                    matrices=mats, attrs=attrs)
