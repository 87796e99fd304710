"""USD output: per-frame ``UsdGeom.Points`` clips and the top-level stage that sequences them.

* ``points.1001.usdc`` holds ``/fluid/particles`` (``UsdGeom.Points``) with one time sample at its own
  frame: ``points`` [m], ``velocities`` [m/s = units/s], ``widths`` (diameters, vertex), ``ids`` (int64,
  stable), primvars (``J``, ``material``, any scalars). Points are written sorted by id.
* ``<name>.usda`` (the top-level stage): ``/fluid`` (defaultPrim); ``/fluid/particles`` reads the
  clips through value clips (template ``./points.####.usdc`` + a generated manifest when the frames are
  contiguous, explicit clip lists otherwise); ``/fluid/surface`` is a ``UsdVol.Volume`` whose
  ``field:surface`` (and ``field:vel``) point at ``UsdVol.OpenVDBAsset`` prims with a time-sampled
  ``filePath`` per frame. Stage metadata ``metersPerUnit`` = 1, ``upAxis`` = Z, ``timeCodesPerSecond``
  = ``framesPerSecond`` = fps, start/end time codes and ``defaultPrim`` are always authored.

Files are written through an anonymous layer exported to a temporary name and moved into place.
"""
from __future__ import annotations

import os

import numpy as np

from .cache import atomic_writer, write_if_changed

ROOT = "/fluid"
POINTS = "/fluid/particles"


def _stage_metadata(stage, fps: float, start: int, end: int, up_axis: str = "Z", mpu: float = 1.0) -> None:
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)


def write_points(path: str, frame: int, fps: float, x, v, widths, ids, primvars: dict) -> None:
    """Write one frame's particles to ``path`` (``.usdc``) atomically.

    x, v : (N, 3) [m], [m/s]; widths : (N,) diameters [m]; ids : (N,) int64;
    primvars : name -> (N,) float or int array (vertex interpolation).
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    order = np.argsort(ids, kind="stable")
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    stage = Usd.Stage.Open(layer)
    _stage_metadata(stage, fps, frame, frame)
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    pts = UsdGeom.Points.Define(stage, POINTS)
    pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(x[order], np.float32)), frame)
    pts.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v[order], np.float32)), frame)
    pts.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(widths[order], np.float32)), frame)
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pts.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(np.ascontiguousarray(ids[order], np.int64)), frame)
    if len(x):
        lo, hi = x.min(axis=0) - widths.max(), x.max(axis=0) + widths.max()
        pts.GetExtentAttr().Set(Vt.Vec3fArray([tuple(lo.tolist()), tuple(hi.tolist())]), frame)
    api = UsdGeom.PrimvarsAPI(pts)
    for name, a in sorted(primvars.items()):
        a = np.asarray(a)[order]
        if np.issubdtype(a.dtype, np.integer):
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
            pv.Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(a, np.int32)), frame)
        else:
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
            pv.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(a, np.float32)), frame)
    atomic_writer(path, layer.Export)


def write_top_level(path: str, name: str, fps: float, frames: list, points_dir: str | None,
                    vdb_files: dict | None, grids: tuple = ("surface", "vel"), up_axis: str = "Z",
                    meters_per_unit: float = 1.0) -> tuple:
    """Author the top-level stage; returns ``(bytes, manifest_written)``: the caller writes the bytes
    only when they changed; the clip manifest next to the clips is written only when it changed.

    points_dir : folder of ``points.####.usdc`` relative to ``path``'s folder (None: no particles)
    vdb_files : frame -> ``.vdb`` path relative to ``path``'s folder (None: no volume)
    grids : grid names present in the VDB files (``vel`` is bound only when listed)
    up_axis, meters_per_unit : the stage's convention; ``/fluid`` gets ``rotateX = -90`` (Z-up data to
        Y up) and ``scale = 1 / meters_per_unit`` as needed, so the clips and VDBs stay Z-up metres
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdVol

    frames = sorted(frames)
    start, end = (frames[0], frames[-1]) if frames else (0, 0)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    _stage_metadata(stage, fps, start, end, up_axis, meters_per_unit)
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    if up_axis == "Y":
        root.AddRotateXOp().Set(-90.0)
    if meters_per_unit != 1.0:
        s = 1.0 / meters_per_unit
        root.AddScaleOp().Set(Gf.Vec3f(s, s, s))
    layer.documentation = f"Marangoni fluid cache '{name}': frames {start}-{end} at {fps:g} fps, metres, Z up"
    folder = os.path.dirname(os.path.abspath(path))
    manifest_written = False
    if points_dir is not None and frames:
        prim = UsdGeom.Points.Define(stage, POINTS).GetPrim()
        clips = Usd.ClipsAPI(prim)
        rel = points_dir.rstrip("/") + "/" if points_dir not in ("", ".") else "./"
        clips.SetClipPrimPath(POINTS)
        if frames == list(range(start, end + 1)):
            clips.SetClipTemplateAssetPath(rel + "points.####.usdc")
            clips.SetClipTemplateStartTime(start)
            clips.SetClipTemplateEndTime(end)
            clips.SetClipTemplateStride(1)
        else:
            clips.SetClipAssetPaths([Sdf.AssetPath(f"{rel}points.{f:04d}.usdc") for f in frames])
            clips.SetClipActive([(f, i) for i, f in enumerate(frames)])
            clips.SetClipTimes([(f, f) for f in frames])
        manifest_rel = rel + "points.manifest.usda"
        clip_layers = [Sdf.Layer.FindOrOpen(os.path.join(folder, rel, f"points.{f:04d}.usdc")) for f in frames]
        manifest = Usd.ClipsAPI.GenerateClipManifestFromLayers([lyr for lyr in clip_layers if lyr], POINTS)
        _layer_metadata(manifest)  # a valid layer on its own (UsdValidation): defaultPrim, metersPerUnit, upAxis
        _declare_clip_attributes(prim, manifest.GetPrimAtPath(POINTS))
        manifest_written = write_if_changed(os.path.join(folder, rel, "points.manifest.usda"),
                                            manifest.ExportToString().encode())
        clips.SetClipManifestAssetPath(manifest_rel)
    if vdb_files:
        vol = UsdVol.Volume.Define(stage, ROOT + "/surface")
        for g in grids:
            asset = UsdVol.OpenVDBAsset.Define(stage, f"{ROOT}/surface/{g}")
            attr = asset.CreateFilePathAttr()
            for f in frames:
                if f in vdb_files:
                    attr.Set(Sdf.AssetPath(vdb_files[f]), f)
            asset.CreateFieldNameAttr(g)
            if g == "surface":
                asset.CreateFieldDataTypeAttr("float")
                asset.CreateFieldClassAttr(UsdVol.Tokens.levelSet)
            elif g == "vel":
                asset.CreateFieldDataTypeAttr("float3")
                asset.CreateVectorDataRoleHintAttr("Vector")
            else:
                asset.CreateFieldDataTypeAttr("float")
            vol.CreateFieldRelationship(g, asset.GetPath())
    from .usd_import import flush_usd_diagnostics

    flush_usd_diagnostics()
    return layer.ExportToString().encode(), manifest_written


def _layer_metadata(layer) -> None:
    """Author ``defaultPrim`` (``fluid``), ``metersPerUnit`` (1) and ``upAxis`` (Z) on a data layer."""
    from pxr import UsdGeom

    if layer.GetPrimAtPath(ROOT):
        layer.defaultPrim = ROOT.strip("/")
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.z)


def _declare_clip_attributes(prim, spec) -> None:
    """Declare on the top-level prim the clip attributes its schema does not define (primvars), so
    that they compose; values still come from the clips."""
    from pxr import UsdGeom

    if spec is None:
        return
    for a in spec.attributes:
        if prim.HasAttribute(a.name) and prim.GetAttribute(a.name).IsDefined():
            continue
        attr = prim.CreateAttribute(a.name, a.typeName, custom=False)
        if a.name.startswith("primvars:"):
            UsdGeom.Primvar(attr).SetInterpolation(UsdGeom.Tokens.vertex)


def root_layer_text(name: str, fps: float, start: int, end: int, sublayer: str, up_axis: str = "Z",
                    meters_per_unit: float = 1.0) -> bytes:
    """Tiny stable entry-point layer (``CACHE/<name>.usda``) sublayering the current export.

    Stage metadata is not composed from sublayers, so it is authored here too.
    """
    from pxr import Sdf, UsdGeom

    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(meters_per_unit))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    layer.timeCodesPerSecond = fps
    layer.framesPerSecond = fps
    layer.startTimeCode = start
    layer.endTimeCode = end
    layer.defaultPrim = ROOT.strip("/")
    layer.subLayerPaths.append(sublayer)
    layer.documentation = f"Marangoni cache entry point for '{name}' (latest bake)"
    return layer.ExportToString().encode()
