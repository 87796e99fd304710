"""The import stage: scene entries -> :class:`pipeline.geometry.SceneDesc` (validated meshes + box).

Collects colliders and emitters from ``[[usd]]`` stages, ``[[collider]]``/``[[emitter]]`` entries
(box, OBJ or a USD prim), checks them (watertight, non-degenerate, at least one emitter), and resolves
the simulation box (``domain.lo/hi/dx`` or fitted to the geometry).
"""
from __future__ import annotations

import numpy as np

from .errors import AssetError
from .geometry import SHELL_CELLS, SceneDesc, prepare_mesh
from .obj_import import box_mesh, import_obj
from .scene import Scene
from .usd_import import import_usd


def _entry_attrs(e, role: str, scene: Scene) -> dict:
    if role == "collider":
        a = {"boundary": e.boundary, "friction": e.friction, "contact_angle": e.contact_angle}
        if e.thickness:
            a["thickness"] = e.thickness
        return a
    return {"material": e.material, "velocity": list(e.velocity), "temperature": e.temperature,
            "mode": e.mode, "start_frame": e.start_frame, "end_frame": e.end_frame}


def import_scene(scene: Scene) -> SceneDesc:
    """All meshes of ``scene`` in metres, Z up, validated; raises :class:`AssetError` on bad input."""
    frames = list(scene.frames)
    meshes, strict = [], {}
    for u in scene.usd:
        found = import_usd(u.path, frames, roots=u.prims, fps=scene.scene.fps)
        strict.update({id(m): u.strict for m in found})
        meshes += found
    for role, entries in (("collider", scene.collider), ("emitter", scene.emitter)):
        for e in entries:
            attrs = _entry_attrs(e, role, scene)
            if e.box:
                found = [box_mesh(e.name, scene.source, role, e.box, attrs)]
            elif e.obj:
                found = [import_obj(e.obj, e.name, role, attrs, e.up_axis, e.meters_per_unit, e.translate)]
            else:
                found = import_usd(e.usd, frames, roots=(e.prim,), role=role, overrides=attrs, fps=scene.scene.fps)
                if not found:
                    raise AssetError(f"{e.usd}: prim '{e.prim}' has no UsdGeom.Mesh below it to use as {role} "
                                     f"'{e.name}'")
            strict.update({id(m): e.strict for m in found})
            meshes += found
    sources = ", ".join(sorted({u.path for u in scene.usd})) or scene.source
    if not meshes:
        raise AssetError(f"{sources}: the scene is empty: no colliders or emitters found. Tag meshes with "
                         "UsdPhysics.CollisionAPI (colliders) or 'bool marangoni:emitter = true' (emitters), "
                         "or add [[emitter]] / [[collider]] entries to the scene file")
    mats = {m.name for m in scene.material}
    default_mat = scene.material[0].name
    for m in meshes:
        prepare_mesh(m, strict=strict.get(id(m), False))
        if m.role == "emitter":
            m.attrs["material"] = m.attrs.get("material") or default_mat
            if m.attrs["material"] not in mats:
                raise AssetError(f"{m.source}: emitter '{m.name}': material {m.attrs['material']!r} is not "
                                 f"defined; add a [[material]] named so (have {sorted(mats)})")
    if not any(m.role == "emitter" for m in meshes):
        raise AssetError(f"{sources}: the scene has no emitter, so there is no liquid to simulate. Mark a "
                         "closed mesh with 'bool marangoni:emitter = true' or add an [[emitter]] entry")
    names = [m.name for m in meshes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise AssetError(f"{scene.source}: mesh names must be unique, got duplicates {dup}; give entries a 'name'")
    lo, hi, dx = _domain(scene, meshes)
    for m in meshes:
        m.attrs["dx"] = dx
        if m.attrs.get("topology") == "shell" and not m.attrs.get("thickness"):
            m.attrs["thickness"] = SHELL_CELLS * dx
    return SceneDesc(meshes=meshes, lo=lo, hi=hi, dx=dx)


def _domain(scene: Scene, meshes) -> tuple:
    d = scene.domain
    if d.lo:
        lo, hi = np.asarray(d.lo), np.asarray(d.hi)
        dx = d.dx or float(np.max(hi - lo)) / d.resolution
        return tuple(lo.tolist()), tuple(hi.tolist()), float(dx)
    pts = np.concatenate([np.concatenate([m.world_points(int(f)) for f in m.frames]) for m in meshes])
    lo, hi = pts.min(axis=0) - d.margin, pts.max(axis=0) + d.margin
    dx = d.dx or float(np.max(hi - lo)) / d.resolution
    pad = 3.0 * dx  # wall cells (2) plus the stencil margin, so the geometry lies inside the walls
    return tuple((lo - pad).tolist()), tuple((hi + pad).tolist()), float(dx)
