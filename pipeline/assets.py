"""The import stage: scene entries -> :class:`pipeline.geometry.SceneDesc` (validated meshes + box).

Collects colliders and emitters from ``[[usd]]`` stages, ``[[collider]]``/``[[emitter]]`` entries
(box, OBJ or a USD prim), checks them (watertight, non-degenerate, at least one emitter), and resolves
the simulation box (``domain.lo/hi/dx`` or fitted to the geometry).
"""
from __future__ import annotations

import logging

import numpy as np

from .errors import AssetError
from .geometry import SHELL_CELLS, SceneDesc, prepare_mesh
from .obj_import import box_mesh, import_obj
from .scene import Scene
from .usd_import import domain_bounds, domain_prims, import_usd, open_stage

log = logging.getLogger(__name__)


def _entry_attrs(e, role: str, scene: Scene) -> dict:
    if role == "collider":
        a = {"boundary": e.boundary, "friction": e.friction, "contact_angle": e.contact_angle}
        for k in ("contact_angle_advancing", "contact_angle_receding"):   # hysteresis: only where set
            if getattr(e, k, None) is not None:
                a[k] = getattr(e, k)
        if e.thickness:
            a["thickness"] = e.thickness
        if e.node_band:
            a["node_band"] = e.node_band
        return a
    return {"material": e.material, "velocity": list(e.velocity), "temperature": e.temperature,
            "concentration": e.concentration, "surface_tension": e.surface_tension,
            "mode": e.mode, "start_frame": e.start_frame, "end_frame": e.end_frame}


def import_scene(scene: Scene) -> SceneDesc:
    """All meshes of ``scene`` in metres, Z up, validated; raises :class:`AssetError` on bad input."""
    frames = list(scene.frames)
    meshes, strict, fix = [], {}, {}
    for u in scene.usd:
        found = import_usd(u.path, frames, roots=u.prims, fps=scene.scene.fps)
        strict.update({id(m): u.strict for m in found})
        fix.update({id(m): f"the stage's metersPerUnit ({u.path})" for m in found})
        meshes += found
    for role, entries in (("collider", scene.collider), ("emitter", scene.emitter)):
        for i, e in enumerate(entries):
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
            key = (f"{scene.source}: {role}[{i}].meters_per_unit" if e.obj else f"{scene.source}: {role}[{i}].box"
                   if e.box else f"the stage's metersPerUnit ({e.usd})")
            fix.update({id(m): key for m in found})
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
                                 f"defined; add a [[material]] named so to the scene file, or define it on the "
                                 f"stage (a prim named so with 'float marangoni:density'; have {sorted(mats)})")
    if not any(m.role == "emitter" for m in meshes):
        raise AssetError(f"{sources}: the scene has no emitter, so there is no liquid to simulate. Mark a "
                         "closed mesh with 'bool marangoni:emitter = true' or add an [[emitter]] entry")
    names = [m.name for m in meshes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise AssetError(f"{scene.source}: mesh names must be unique, got duplicates {dup}; give entries a 'name'")
    lo, hi, dx = _domain(scene, meshes)
    _unit_sanity(scene, meshes, dx, fix)
    _overlaps(meshes, dx)
    for m in meshes:
        m.attrs["dx"] = dx
        if m.attrs.get("topology") == "shell" and not m.attrs.get("thickness"):
            m.attrs["thickness"] = SHELL_CELLS * dx
    return SceneDesc(meshes=meshes, lo=lo, hi=hi, dx=dx)


def _usd_paths(scene: Scene) -> list:
    out = [u.path for u in scene.usd] + [e.usd for e in scene.emitter + scene.collider if e.usd]
    return list(dict.fromkeys(out))


def _domain(scene: Scene, meshes) -> tuple:
    """(lo, hi, dx) of the simulation box, logged with where it came from:

    1. ``[domain] lo/hi``;
    2. ``[domain] from = "/prim"`` (a box or mesh on the scene's USD stage), or the one prim tagged
       ``bool marangoni:domain = true``: its world bounds are the node box;
    3. otherwise fitted: the emitters' bounds, extended by how far their liquid can travel over the
       frame range (ballistic: velocity x T + g T^2 / 2 along each axis, clipped to the bounds of all
       the geometry), then sideways (across gravity) by the larger of the emitters' size and that travel
       distance (splashes and spreading pools), clipped again (so never larger than the whole set),
       plus ``margin`` and 3 cells for the walls.
    """
    d = scene.domain
    frames = scene.frames
    if d.lo:
        lo, hi = np.asarray(d.lo), np.asarray(d.hi)
        dx = d.dx or float(np.max(hi - lo)) / d.resolution
        return tuple(lo.tolist()), tuple(hi.tolist()), float(dx)
    usd = _usd_paths(scene)
    src = None
    if d.from_prim:
        if not usd:
            raise AssetError(f"{scene.source}: domain.from = {d.from_prim!r} names a USD prim but the scene has no "
                             "USD asset; add a [[usd]] stage or give domain.lo/hi")
        found = [p for p in usd if _has_prim(p, d.from_prim)]
        if not found:
            raise AssetError(f"{scene.source}: domain.from: prim '{d.from_prim}' is not on the scene's USD stage(s) "
                             f"{usd}; check the prim path")
        src = (found[0], d.from_prim, f"{scene.source}: domain.from")
    else:
        tagged = [(p, q) for p in usd for q in domain_prims(p)]
        if len(tagged) > 1:
            raise AssetError(f"{tagged[0][0]}: more than one prim has marangoni:domain = true "
                             f"({[q for _, q in tagged]}); keep one, or choose with [domain] from = \"/path\"")
        if tagged:
            src = (tagged[0][0], tagged[0][1], "marangoni:domain")
    if src is not None:
        lo, hi = domain_bounds(src[0], src[1], frames.start, src[2])
        dx = d.dx or float(np.max(hi - lo)) / d.resolution
        log.info("import: domain from %s prim '%s' (%s): %s..%s m, dx %.4g m", src[0], src[1], src[2], _v(lo),
                 _v(hi), dx)
        return tuple(lo.tolist()), tuple(hi.tolist()), float(dx)
    allp = np.concatenate([np.concatenate([m.world_points(int(f)) for f in m.frames]) for m in meshes])
    a_lo, a_hi = allp.min(axis=0), allp.max(axis=0)
    em = [m for m in meshes if m.role == "emitter"]
    ep = np.concatenate([m.world_points(int(f)) for m in em for f in m.frames])
    e_lo, e_hi = ep.min(axis=0), ep.max(axis=0)
    T = (len(frames) - 1) / scene.scene.fps
    g = np.asarray(d.gravity, float)
    lo, hi = e_lo.copy(), e_hi.copy()
    for m in em:
        v = np.asarray(m.attrs.get("velocity", (0.0, 0.0, 0.0)), float)
        disp = v * T + 0.5 * g * T * T
        lo, hi = np.minimum(lo, e_lo + np.minimum(disp, 0)), np.maximum(hi, e_hi + np.maximum(disp, 0))
    set_lo, set_hi = np.minimum(a_lo, e_lo), np.maximum(a_hi, e_hi)
    lo, hi = np.maximum(lo, set_lo), np.minimum(hi, set_hi)
    fall = float(max(np.max(e_lo - lo), np.max(hi - e_hi)))  # how far it travels inside the set
    spread = max(float(np.max(e_hi - e_lo)), fall)  # a splash or a spreading pool reaches about that far
    down = np.abs(g) > 0
    side = ~down if down.any() else np.ones(3, bool)
    lo = np.where(side, lo - spread, lo)
    hi = np.where(side, hi + spread, hi)
    lo, hi = np.maximum(lo, set_lo), np.minimum(hi, set_hi)
    lo, hi = lo - d.margin, hi + d.margin
    dx = d.dx or float(np.max(hi - lo)) / d.resolution
    pad = 3.0 * dx  # wall cells (2) plus the stencil margin, so the geometry lies inside the walls
    clipped = bool(np.any(lo > a_lo + 1e-9) or np.any(hi < a_hi - 1e-9))
    log.info("import: domain fitted to the %d emitter(s) and how far their liquid can travel in %.3g s (gravity, "
             "velocity, spreading by %.3g m)%s: %s..%s m + %.3g m walls, dx %.4g m; set [domain] lo/hi, "
             "[domain] from = \"/prim\" or tag a box 'marangoni:domain = true' to choose", len(em), T, spread,
             f", smaller than all the geometry {_v(a_lo)}..{_v(a_hi)} m" if clipped else "", _v(lo), _v(hi), pad, dx)
    return tuple((lo - pad).tolist()), tuple((hi + pad).tolist()), float(dx)


BIG, SMALL, MAX_STEPS = 50.0, 1.0e-3, 1000
"""Unit sanity: an asset over ``BIG`` m or under ``SMALL`` m across, or a grid that needs more than
``MAX_STEPS`` explicit steps a frame (explicit scenes: the acoustic limit), is reported with the key
that fixes it."""


def _unit_sanity(scene: Scene, meshes, dx: float, fix: dict) -> None:
    for m in meshes:
        p = m.world_points()
        size = float(np.ptp(p, axis=0).max())
        if size > BIG or size < SMALL:
            k = fix.get(id(m), "the asset's units")
            guess = ("if it is in centimetres (0.01) or millimetres (0.001), set that factor in" if size > BIG else
                     "if it is meant to be larger (metres read as millimetres?), fix")
            log.warning("import: %s '%s' (%s) is %.4g m across (%s than plausible for a liquid shot): its units "
                        "are probably wrong; %s %s", m.role, m.name, m.source, size,
                        "larger" if size > BIG else "smaller", guess, k)
    if scene.scene.integrator != "explicit":
        return      # the implicit step has no acoustic limit (mm-scale water drops warned for nothing)
    c = max(float(np.sqrt((mt.bulk + 2.0 * mt.mu) / mt.density)) for mt in scene.material)
    dt = min(scene.solver.sound_cfl * dx / (c * np.sqrt(3.0)), scene.solver.dt_max)
    steps = int(np.ceil((1.0 / scene.scene.fps) / dt))
    if steps > MAX_STEPS:
        log.warning("import: dx = %.3g m needs about %d explicit steps a frame (sound speed %.3g m/s; more than %d): "
                    "check the assets' units, or set %s: domain.dx (or domain.resolution) to a coarser grid",
                    dx, steps, c, MAX_STEPS, scene.source)


def _overlaps(meshes, dx: float) -> None:
    """Report the part of each emitter that lies inside a collider (it is not emitted)."""
    from .emit import inside_mesh, sample_mesh
    from .geometry import winding_number

    emitters = [m for m in meshes if m.role == "emitter"]
    colliders = [m for m in meshes if m.role == "collider" and m.attrs.get("topology") != "shell"]
    for e in emitters:
        pts = e.world_points()
        ext = np.ptp(pts, axis=0)
        s = max(dx / 2, float(np.prod(ext)) ** (1 / 3) / 60)  # at most ~60^3 samples
        x = sample_mesh(e, pts.min(axis=0), s, 0.0, [0, 0])
        if not len(x):
            continue
        for c in colliders:
            cp, ct = c.world_mesh()
            lo, hi = cp.min(axis=0), cp.max(axis=0)
            near = ((x >= lo) & (x <= hi)).all(axis=1)
            if not near.any():
                continue
            if c.attrs.get("topology") == "bridged":
                inside = winding_number(cp, ct, x[near]) > 0.5
            else:
                inside = inside_mesh(cp, ct, x[near], lo, s / 2)
            n = int(inside.sum())
            if n:
                log.warning("import: emitter '%s' overlaps collider '%s': %.3g m^3 (%.0f%% of its %.3g m^3) lies "
                            "inside it and is not emitted; move or shrink the emitter if that liquid is meant to "
                            "be there", e.name, c.name, n * s ** 3, 100.0 * n / len(x), len(x) * s ** 3)


def _has_prim(path: str, prim: str) -> bool:
    stage = open_stage(path)  # keep the stage alive while its prim is tested
    return bool(stage.GetPrimAtPath(prim))


def _v(a) -> str:
    return "(" + ", ".join(f"{c:.3g}" for c in a) + ")"
