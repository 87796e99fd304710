"""USD stage -> neutral :class:`pipeline.geometry.MeshDesc` list (colliders and emitters).

Conventions (issue 5, ecosystem-notes 2.1/2.2):

* a **collider** is a ``UsdGeom.Mesh`` with ``UsdPhysics.CollisionAPI`` applied (and
  ``physics:collisionEnabled`` not false); optional ``marangoni:boundary`` (token slip/sticky/separate),
  ``marangoni:friction`` (float), ``marangoni:contactAngle`` (float, degrees) and, for an angle that
  varies over the mesh, the primvar ``primvars:marangoni:contactAngle`` (float degrees, uniform /
  vertex / faceVarying; it replaces the attribute);
* an **emitter** is a ``UsdGeom.Mesh`` with bool ``marangoni:emitter = true``; optional
  ``marangoni:material`` (token), ``marangoni:velocity`` (float3, stage units per second, world axes),
  ``marangoni:mode`` (token fill/inflow), ``marangoni:startFrame``, ``marangoni:endFrame``, and the
  particle fields ``marangoni:temperature`` (float, K), ``marangoni:concentration`` (float, 1) and
  ``marangoni:surfaceTension`` (float, N/m: this emitter's coefficient, replacing its material's);
  a field that is not authored is not set (``attrs[key] = None``, see :mod:`pipeline.emit`);
* heat tags (:func:`heat_prims`, read when the scene loads by :mod:`pipeline.scene_heat`): a prim with
  ``bool marangoni:heatSource = true`` is a heat source (``marangoni:power`` [W] or
  ``marangoni:temperature`` [K]); a collider's ``marangoni:temperature`` [K] and
  ``marangoni:heatTransfer`` [W/(m² K)] are its heat exchange;
* ``metersPerUnit`` (fallback 0.01) and ``upAxis`` (fallback Y) are honoured: everything comes out in
  metres, Z up; world transforms come from ``UsdGeom.XformCache``; instance proxies are traversed;
  n-gons are fan-triangulated, ``holeIndices`` skipped, ``orientation = leftHanded`` flips the winding;
* scene frame ``f`` is USD time code ``first + (f - first) * timeCodesPerSecond / fps`` (= ``f`` when
  the stage and the scene share a rate, the usual case). A mesh whose world transform changes over the
  scene's frames gets one pose per frame (an animated collider).
"""
from __future__ import annotations

import atexit
import logging
import os
import re

import numpy as np

from .errors import AssetError, a_role
from .geometry import MeshDesc, conversion_matrix, convert_vector, face_of_slot, fan_corners, fan_triangulate

ATTR_PREFIX = "marangoni:"
log = logging.getLogger(__name__)
diag_log = logging.getLogger("marangoni.usd")

# ------------------------------------------------------------------------------- USD's own diagnostics

_DELEGATE = None
_SEEN: set = set()
_UNRELATED = re.compile(r"@[^@]*\.(mtlx|mdl|osl|oso|glslfx|png|jpe?g|exr|tx|tiff?|hdr|tga|bmp|ptex)@"
                        r"|@[^@]*#+[^@]*@", re.I)  # material/texture assets; value-clip templates (points.####)


def collect_usd_diagnostics() -> None:
    """From now on, collect usd-core's warnings and status messages (a
    ``UsdUtils.CoalescingDiagnosticDelegate``) instead of letting them print; :func:`flush_usd_diagnostics`
    logs them. Installed by :func:`pipeline.scene.load_scene` for scenes with USD assets."""
    global _DELEGATE
    if _DELEGATE is None:
        from pxr import UsdUtils

        _DELEGATE = UsdUtils.CoalescingDiagnosticDelegate()
        atexit.register(_flush_at_exit)


def _flush_at_exit() -> None:
    raise_before = logging.raiseExceptions
    logging.raiseExceptions = False  # handlers may hold streams closed by now (test captures)
    try:
        flush_usd_diagnostics()
    finally:
        logging.raiseExceptions = raise_before


def flush_usd_diagnostics() -> int:
    """Log what :func:`collect_usd_diagnostics` collected, each message once per process: diagnostics
    about material and texture assets (MaterialX, MDL, OSL, images: they do not concern the simulation)
    as one summary line (INFO), each of them at DEBUG (``-v``); anything else as a WARNING of its own.
    Returns the number of new messages."""
    if _DELEGATE is None:
        return 0
    new = []
    for d in _DELEGATE.TakeUncoalescedDiagnostics():
        text = re.sub(r"\s*<0x[0-9a-fA-F]+>", "", str(d.commentary)).strip()
        if text not in _SEEN:
            _SEEN.add(text)
            new.append(text)
    unrelated = [t for t in new if _UNRELATED.search(t)]
    for t in new:
        if t in unrelated:
            diag_log.debug("USD: %s", t)
        else:
            diag_log.warning("USD: %s", t)
    if unrelated:
        names = sorted({os.path.basename(m.group(0).strip("@")) for t in unrelated for m in _UNRELATED.finditer(t)})
        diag_log.info("USD: %d diagnostic(s) about material/texture assets that do not concern the simulation "
                      "(%s%s); -v shows them", len(unrelated), ", ".join(names[:5]),
                      f", ... {len(names) - 5} more" if len(names) > 5 else "")
    return len(new)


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
    collect_usd_diagnostics()
    try:
        return _import_usd(path, frames, roots, role, overrides, fps)
    finally:
        flush_usd_diagnostics()


def _import_usd(path, frames, roots, role, overrides, fps) -> list:
    from pxr import Usd, UsdGeom, UsdPhysics

    stage = open_stage(path)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not stage.HasAuthoredMetadata(UsdGeom.Tokens.metersPerUnit):
        log.warning("%s: metersPerUnit is not authored, so USD's fallback %g (centimetres) is used: a 20-unit box "
                    "is %g m; if the stage is in metres, author metersPerUnit = 1 in its layer metadata "
                    "(UsdGeom.SetStageMetersPerUnit)", path, mpu, 20 * mpu)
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
        it = iter(Usd.PrimRange(prim, Usd.TraverseInstanceProxies()))
        for p in it:
            if p.IsA(UsdGeom.PointInstancer):
                it.PruneChildren()  # its prototypes exist only through its instances
                meshes += _instancer(p, path, role, frames, codes, conv, up, mpu, overrides or {})
                continue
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


def _tagged_role(p):
    from pxr import UsdPhysics

    is_col = p.HasAPI(UsdPhysics.CollisionAPI)
    if is_col:
        en = UsdPhysics.CollisionAPI(p).GetCollisionEnabledAttr().Get()
        is_col = en is None or bool(en)
    return "emitter" if bool(_get(p, "emitter", False)) else "collider" if is_col else None


def _instancer(prim, path, role, frames, codes, conv, up, mpu, overrides) -> list:
    """Meshes of a ``UsdGeom.PointInstancer``: one :class:`MeshDesc` per prototype mesh holding every
    visible instance of it (``attrs["instances"]``: per-instance row-vector prototype-to-world
    matrices at the first frame; ``points`` are the prototype's, ``matrices`` the first instance's),
    so that the voxelize stage builds one level set per prototype and places it per instance. An
    instancer whose transforms vary over the frames gives one animated mesh per instance instead.

    The role comes from the instancer's own tags, else from each prototype mesh's; attributes
    (``marangoni:*``) likewise, the instancer's winning."""
    from pxr import Usd, UsdGeom

    name = prim.GetPath().pathString
    where = f"{path}: PointInstancer '{name}'"
    pi = UsdGeom.PointInstancer(prim)
    protos = list(pi.GetPrototypesRel().GetForwardedTargets())
    stage = prim.GetStage()
    t0 = Usd.TimeCode(codes[0]) if codes else Usd.TimeCode.Default()
    idx = pi.GetProtoIndicesAttr().Get(t0)
    idx = np.asarray(idx if idx is not None else [], np.int64)
    n = len(idx)
    for attr, label in ((pi.GetPositionsAttr(), "positions"), (pi.GetOrientationsAttr(), "orientations"),
                        (pi.GetScalesAttr(), "scales")):
        v = attr.Get(t0)
        if label == "orientations" and (v is None or len(v) == 0):
            v = pi.GetOrientationsfAttr().Get(t0)
        if label == "positions" and (v is None or len(v) != n):
            raise AssetError(f"{where}: positions has {0 if v is None else len(v)} entries but protoIndices has "
                             f"{n}; author one position per instance (same length arrays)")
        if v is not None and len(v) not in (0, n):
            raise AssetError(f"{where}: {label} has {len(v)} entries but protoIndices has {n}; author one per "
                             f"instance or none (fix or delete {label})")
    if n and (idx.min() < 0 or idx.max() >= len(protos)):
        raise AssetError(f"{where}: protoIndices reference prototype {int(idx.max())} but the prototypes "
                         f"relationship has {len(protos)} target(s); fix protoIndices or add the prototype")
    if n == 0:
        log.warning("%s: no instances (protoIndices is empty); skipped", where)
        return []
    inst_role = role or _tagged_role(prim)

    def transforms(code):
        tc = Usd.TimeCode(code)
        m = pi.ComputeInstanceTransformsAtTime(tc, tc, UsdGeom.PointInstancer.IncludeProtoXform,
                                               UsdGeom.PointInstancer.IgnoreMask)
        if len(m) != n:
            raise AssetError(f"{where}: cannot compute the instance transforms at time {code} (array lengths "
                             "differ over time); author positions/orientations/scales/protoIndices with one "
                             "entry per instance at every time sample")
        w = np.array(pi.ComputeLocalToWorldTransform(tc), dtype=np.float64).reshape(4, 4)
        return np.stack([np.array(x, dtype=np.float64).reshape(4, 4) for x in m]) @ w @ conv

    cs = codes or [Usd.TimeCode.Default().GetValue()]
    per_frame = np.stack([transforms(c) for c in cs])  # (T, n, 4, 4)
    mask = pi.ComputeMaskAtTime(t0)
    visible = np.ones(n, bool) if mask is None or len(mask) == 0 else np.asarray(list(mask), bool)
    animated = len(per_frame) > 1 and not np.allclose(per_frame, per_frame[:1], rtol=0, atol=1e-12)
    fr = np.asarray(frames if frames else [0], np.int64)
    out = []
    for k, proto in enumerate(protos):
        root = stage.GetPrimAtPath(proto)
        if not root:
            raise AssetError(f"{where}: prototype '{proto}' does not exist on the stage; fix the prototypes "
                             "relationship")
        sel = np.flatnonzero((idx == k) & visible)
        if not len(sel):
            continue
        root_w = np.array(UsdGeom.XformCache(t0).GetLocalToWorldTransform(root), dtype=np.float64).reshape(4, 4)
        for p in Usd.PrimRange(root, Usd.TraverseInstanceProxies()):
            if not p.IsA(UsdGeom.Mesh):
                continue
            r = inst_role or _tagged_role(p)
            if r is None:
                continue
            md = _mesh(p, path, r, [], [], [], np.eye(4), up, mpu, overrides)
            for key, val in _attrs(prim, r, where, up, mpu).items():
                if prim.HasAttribute(ATTR_PREFIX + _USD_NAMES.get(key, key)):
                    md.attrs[key] = val
            _apply_overrides(md.attrs, overrides)
            mesh_w = np.array(UsdGeom.XformCache(t0).GetLocalToWorldTransform(p), dtype=np.float64).reshape(4, 4)
            rel = mesh_w @ np.linalg.inv(root_w)  # mesh -> prototype root (its own xform is in the instances')
            label = f"{name}/{p.GetPath().pathString[len(root.GetPath().pathString):].strip('/') or root.GetName()}"
            if animated:
                for i in sel:
                    out.append(MeshDesc(name=f"{label}[{int(i)}]", source=path, role=r, points=md.points,
                                        triangles=md.triangles, frames=fr, matrices=rel @ per_frame[:, i],
                                        attrs=dict(md.attrs), angles=md.angles))
            else:
                mats = rel @ per_frame[0, sel]
                attrs = dict(md.attrs, instances=mats.tolist(), instance_ids=[int(i) for i in sel])
                out.append(MeshDesc(name=label, source=path, role=r, points=md.points, triangles=md.triangles,
                                    frames=fr[:1], matrices=mats[:1], attrs=attrs, angles=md.angles))
            log.info("%s: prototype '%s': %d instance(s)%s", where, p.GetPath(), len(sel),
                     ", animated" if animated else "")
    return out


_USD_NAMES = {"contact_angle": "contactAngle", "contact_angle_advancing": "contactAngleAdvancing",
              "contact_angle_receding": "contactAngleReceding", "start_frame": "startFrame", "end_frame": "endFrame",
              "surface_tension": "surfaceTension"}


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
    attrs = _attrs(prim, role, where, up, mpu)
    _apply_overrides(attrs, overrides)
    angles = _angle_primvar(prim, role, where, t0, points, counts, indices, holes, left, attrs)
    return MeshDesc(name=name, source=path, role=role, points=points, triangles=tris, frames=fr,
                    matrices=mats, attrs=attrs, angles=angles)


ANGLE_PRIMVAR = "marangoni:contactAngle"
"""The collider primvar of a contact angle that varies over the mesh (``primvars:marangoni:contactAngle``,
float degrees, interpolation uniform (one per face), vertex or faceVarying; constant = the attribute)."""


def _angle_primvar(prim, role, where, t0, points, counts, indices, holes, left, attrs):
    """The collider's ``primvars:marangoni:contactAngle`` as :attr:`MeshDesc.angles` (corners (F, 3, 3)
    local [m], θ (F, 3) [degrees] per fan-triangle corner), or None when the prim has none (or a constant
    one, which sets ``attrs["contact_angle"]``). Bad values or lengths raise :class:`AssetError` naming
    the prim, the primvar and the fix."""
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(ANGLE_PRIMVAR)
    if not pv or not pv.HasValue():
        return None
    name = f"primvars:{ANGLE_PRIMVAR}"
    if role != "collider":
        log.warning("%s: %s is read on colliders only; ignored on this %s", where, name, role)
        return None
    vals = pv.ComputeFlattened(t0)
    vals = np.asarray(vals if vals is not None else [], np.float64).reshape(-1)
    interp = pv.GetInterpolation()
    n_need = {"constant": 1, "uniform": counts.size, "vertex": points.shape[0], "varying": points.shape[0],
              "faceVarying": indices.size}.get(interp)
    if n_need is None:
        raise AssetError(f"{where}: {name} has interpolation {interp!r}; use uniform (one value per face), "
                         "vertex or faceVarying")
    if vals.size != n_need:
        raise AssetError(f"{where}: {name} ({interp}) has {vals.size} value(s) but the mesh needs {n_need}; "
                         "write one angle [degrees] per " + {"constant": "prim", "uniform": "face",
                                                             "faceVarying": "face-vertex"}.get(interp, "point"))
    bad = ~(np.isfinite(vals) & (vals > 0.0) & (vals < 180.0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AssetError(f"{where}: {name}[{i}] = {vals[i]:g}; contact angles must lie strictly between 0 and "
                         "180 degrees (90 = neutral); fix the primvar")
    if (vals != 90.0).any() and attrs["boundary"] == "sticky":
        from solver.state import STICKY_WHY
        raise AssetError(f"{where}: {name} holds angles other than 90° on a sticky collider: {STICKY_WHY}")
    if interp == "constant":
        attrs["contact_angle"] = float(vals[0])
        return None
    if attrs.get("contact_angle_advancing", 0.0) != attrs.get("contact_angle_receding", 0.0):
        raise AssetError(f"{where}: {name} (an angle pattern) with contact angle hysteresis "
                         "(marangoni:contactAngleAdvancing / Receding) is not supported; remove the pattern or the "
                         "advancing and receding angles")
    slots = fan_corners(counts, indices.size, holes, left, where)
    if interp == "uniform":
        corner_vals = vals[face_of_slot(counts)[slots]]
    elif interp == "faceVarying":
        corner_vals = vals[slots]
    else:
        corner_vals = vals[indices[slots]]
    corners = points[indices[slots]]
    return np.ascontiguousarray(corners), np.ascontiguousarray(corner_vals)


def _attrs(prim, role, where, up, mpu) -> dict:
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
        th = attrs["contact_angle"]
        if not (np.isfinite(th) and 0.0 < th < 180.0):
            raise AssetError(f"{where}: marangoni:contactAngle must lie strictly between 0 and 180 degrees, got "
                             f"{th:g}; fix the attribute (90 = neutral)")
        if th != 90.0 and attrs["boundary"] == "sticky":
            from solver.state import STICKY_WHY
            raise AssetError(f"{where}: marangoni:contactAngle = {th:g} on a sticky collider: {STICKY_WHY}")
        _hysteresis_attrs(prim, where, attrs)
    else:
        vel = _get(prim, "velocity", None)
        attrs = {"material": str(_get(prim, "material", "") or ""),
                 "velocity": [0.0, 0.0, 0.0] if vel is None else convert_vector(list(vel), up, mpu).tolist(),
                 "mode": str(_get(prim, "mode", "fill")),
                 "start_frame": int(_get(prim, "startFrame", 0) or 0),
                 "end_frame": int(_get(prim, "endFrame", 0) or 0)}
        if attrs["mode"] not in ("fill", "inflow"):
            raise AssetError(f"{where}: marangoni:mode must be fill or inflow, got {attrs['mode']!r}")
        for key, rule, ok in EMITTER_FIELD_ATTRS:
            attrs[key] = _float_attr(prim, _USD_NAMES.get(key, key), where, rule, ok)
    return attrs


def _hysteresis_attrs(prim, where: str, attrs: dict) -> None:
    """``marangoni:contactAngleAdvancing`` / ``marangoni:contactAngleReceding`` [degrees] of a collider
    prim into ``attrs`` (only those authored; unset = ``marangoni:contactAngle``): each in (0, 180),
    receding <= contactAngle <= advancing, on a slip collider; else an :class:`AssetError` naming the
    prim, the attribute and the fix."""
    th = attrs["contact_angle"]
    vals = {}
    for key, usd in (("contact_angle_advancing", "contactAngleAdvancing"),
                     ("contact_angle_receding", "contactAngleReceding")):
        v = _get(prim, usd, None)
        if v is None:
            continue
        v = float(v)
        if not (np.isfinite(v) and 0.0 < v < 180.0):
            raise AssetError(f"{where}: marangoni:{usd} must lie strictly between 0 and 180 degrees, got {v:g}; "
                             "fix the attribute")
        vals[key] = v
    if not vals:
        return
    a = vals.get("contact_angle_advancing", th)
    r = vals.get("contact_angle_receding", th)
    if r > a:
        raise AssetError(f"{where}: marangoni:contactAngleReceding = {r:g} exceeds marangoni:contactAngleAdvancing "
                         f"= {a:g}: the receding angle is the smallest a contact line holds before it recedes, "
                         "the advancing angle the largest before it advances; swap the two attributes")
    if not r <= th <= a:
        raise AssetError(f"{where}: marangoni:contactAngle = {th:g} lies outside [receding, advancing] = "
                         f"[{r:g}, {a:g}]; set marangoni:contactAngle to a value between them")
    if a != r and attrs["boundary"] == "sticky":
        from solver.state import STICKY_WHY
        raise AssetError(f"{where}: marangoni:contactAngleAdvancing / Receding on a sticky collider: {STICKY_WHY}")
    attrs["contact_angle_advancing"] = a
    attrs["contact_angle_receding"] = r


EMITTER_FIELD_ATTRS = (("temperature", "> 0 K", lambda v: v > 0), ("concentration", ">= 0", lambda v: v >= 0),
                       ("surface_tension", ">= 0 N/m", lambda v: v >= 0))
"""Emitter attributes that become particle fields: (attrs key, rule for messages, check)."""


def _apply_overrides(attrs: dict, overrides: dict) -> None:
    """Scene-file entry values replace the prim's, except those the entry leaves unset (None)."""
    attrs.update({k: v for k, v in overrides.items() if v is not None})


def domain_prims(path: str) -> list:
    """Paths of the prims tagged ``bool marangoni:domain = true`` on the stage at ``path``."""
    from pxr import Usd

    stage = open_stage(path)
    return [p.GetPath().pathString for p in stage.Traverse(Usd.TraverseInstanceProxies())
            if bool(_get(p, "domain", False))]


def domain_bounds(path: str, prim_path: str, frame=None, key: str = "marangoni:domain") -> tuple:
    """World bounds ((3,), (3,)) [m, Z up] of the box (``UsdGeom.Cube``) or mesh at ``prim_path``:
    the simulation domain a shot asks for (``key`` names where it was asked, for messages)."""
    from pxr import Usd, UsdGeom

    stage = open_stage(path)
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsValid():
        raise AssetError(f"{path}: {key}: prim '{prim_path}' not found on the stage; give the path of a box "
                         "(UsdGeom.Cube) or mesh whose bounds are the simulation domain")
    if not (prim.IsA(UsdGeom.Cube) or prim.IsA(UsdGeom.Mesh)):
        raise AssetError(f"{path}: {key}: prim '{prim_path}' is a {prim.GetTypeName() or 'typeless prim'}, not a "
                         "box (UsdGeom.Cube) or mesh; point it at a Cube or Mesh whose bounds are the domain")
    t = Usd.TimeCode(frame) if frame is not None else Usd.TimeCode.Default()
    # every purpose: a domain box is often a guide, so that it does not render (it read as empty)
    box = UsdGeom.BBoxCache(t, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render, UsdGeom.Tokens.proxy,
                                UsdGeom.Tokens.guide],
                            useExtentsHint=False).ComputeWorldBound(prim).ComputeAlignedRange()
    if box.IsEmpty():
        raise AssetError(f"{path}: {key}: prim '{prim_path}' has empty bounds (no points or size 0); give it a "
                         "size or points")
    lo, hi = np.array(box.GetMin(), float), np.array(box.GetMax(), float)
    conv = conversion_matrix(str(UsdGeom.GetStageUpAxis(stage)), float(UsdGeom.GetStageMetersPerUnit(stage)))
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) @ conv[:3, :3]
    return c.min(axis=0), c.max(axis=0)


def _float_attr(prim, name, where, rule, ok):
    """The float ``marangoni:<name>`` of ``prim`` (None when not authored); :class:`AssetError` naming
    ``where`` when it is not a finite float with ``ok(v)`` (``rule`` says which, for the message)."""
    v = _get(prim, name, None)
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise AssetError(f"{where}: marangoni:{name} must be a float, got {v!r}; author it as 'float' or "
                         "'double'") from None
    if not (np.isfinite(v) and ok(v)):
        raise AssetError(f"{where}: marangoni:{name} must be a finite number {rule}, got {v}; fix the attribute")
    return v


def heat_prims(path: str, roots=(), colliders_below: bool = False) -> tuple:
    """Heat tags on the stage at ``path`` below ``roots`` (the whole stage when empty), read by
    :func:`pipeline.scene_heat.stage_heat`:

    * heat sources: [(prim path, {"power": W} or {"temperature": K}, + "transfer": W/(m³ K))] for every
      prim with ``bool marangoni:heatSource = true`` (its region: the meshes below it), attributes
      ``marangoni:power``, ``marangoni:temperature`` (exactly one), ``marangoni:heatTransfer``;
    * colliders: [(mesh prim path, T [K], h [W/(m² K)] or None)] for every collider mesh
      (``UsdPhysics.CollisionAPI``, or every mesh when ``colliders_below``) with ``float
      marangoni:temperature``, optional ``marangoni:heatTransfer``.

    Bad values raise :class:`AssetError` naming the stage, the prim, the attribute and the fix."""
    from pxr import Usd, UsdGeom

    stage = open_stage(path)
    if not roots:
        roots = [p.GetPath().pathString for p in stage.GetPseudoRoot().GetChildren()]
    sources, cols = [], []
    for root in roots:
        top = stage.GetPrimAtPath(root)
        if not top or not top.IsValid():
            continue    # the import stage names a missing root
        for p in Usd.PrimRange(top, Usd.TraverseInstanceProxies()):
            where = f"{path}: prim '{p.GetPath()}'"
            if bool(_get(p, "heatSource", False)):
                power = _float_attr(p, "power", where, "[W]", lambda v: True)
                temp = _float_attr(p, "temperature", where, "> 0 K", lambda v: v > 0)
                if (power is None) == (temp is None):
                    raise AssetError(f"{where}: a heat source (marangoni:heatSource = true) needs exactly one of "
                                     "'float marangoni:power' [W] and 'float marangoni:temperature' [K]; author one")
                kw = {"power": power} if power is not None else {"temperature": temp}
                h = _float_attr(p, "heatTransfer", where, "> 0 W/(m³ K)", lambda v: v > 0)
                if h is not None:
                    kw["transfer"] = h
                sources.append((p.GetPath().pathString, kw))
                continue
            if not p.IsA(UsdGeom.Mesh) or not (colliders_below or _tagged_role(p) == "collider"):
                continue
            temp = _float_attr(p, "temperature", where, "> 0 K", lambda v: v > 0)
            h = _float_attr(p, "heatTransfer", where, ">= 0 W/(m² K)", lambda v: v >= 0)
            if temp is None and h is not None:
                raise AssetError(f"{where}: marangoni:heatTransfer on a collider needs 'float marangoni:temperature' "
                                 "[K], the collider's temperature; author it")
            if temp is not None:
                cols.append((p.GetPath().pathString, temp, h))
    return sources, cols
