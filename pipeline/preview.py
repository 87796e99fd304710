"""Off-screen previews of a baked cache: one PNG per frame of the ``surface`` level set plus a
contact sheet (pyvista ``Plotter(off_screen=True)``; EGL or OSMesa, no display needed).

``color`` (``marangoni preview --color``) paints the surface by a field of the surface VDB instead of
one blue (:data:`COLOR_FIELDS`): ``temperature`` [K] and ``concentration`` (the FloatGrids of those
names) or ``speed`` [m/s] (the length of ``vel``), sampled at the isosurface's vertices (multilinear
over the narrow band's voxels), one colour range over all rendered frames with a scale bar."""
from __future__ import annotations

import json
import os

import numpy as np

from . import vdb as vdbio
from .cache import atomic_writer
from .errors import CacheError, SceneError


def surface_files(cache_root: str) -> tuple:
    """(frame -> surface .vdb path, domain (lo, hi)) of the latest bake in ``cache_root``."""
    doc = read_bake(cache_root)
    sdir = os.path.join(cache_root, "surface", doc["keys"]["surface"][:12])
    man = os.path.join(sdir, "manifest.json")
    if not os.path.exists(man):
        raise CacheError(f"{cache_root}: the latest bake has no surface stage output ({sdir}); bake with "
                         "[surface] enabled = true first")
    with open(man) as f:
        frames = json.load(f)["frames"]
    files = {int(fr): os.path.join(sdir, next(iter(e["files"]))) for fr, e in frames.items()}
    with open(os.path.join(cache_root, "import", doc["keys"]["import"][:12], "scene_desc.json")) as f:
        d = json.load(f)
    return dict(sorted(files.items())), (d["lo"], d["hi"])


def read_bake(cache_root: str) -> dict:
    p = os.path.join(cache_root, "bake.json")
    if not os.path.exists(p):
        raise SceneError(f"{cache_root}: not a Marangoni cache (no bake.json); run 'marangoni bake' first "
                         "or give the --cache folder it used")
    with open(p) as f:
        return json.load(f)


def collider_meshes(cache_root: str) -> tuple:
    """(voxelize folder, [(PolyData of the first pose, entry)]) of the latest bake's colliders."""
    doc = read_bake(cache_root)
    vdir = os.path.join(cache_root, "voxelize", doc["keys"]["voxelize"][:12])
    path = os.path.join(vdir, "colliders.json")
    if not os.path.exists(path):
        return vdir, []
    with open(path) as f:
        entries = json.load(f)["colliders"]
    out = []
    for e in entries:
        m = surface_mesh(os.path.join(vdir, e["files"][0]))
        if m is not None:
            out.append((m, e))
    return vdir, out


def surface_mesh(path: str):
    """``pyvista.PolyData`` of the zero isosurface of the ``surface`` grid in ``path`` (or None)."""
    import pyvista as pv

    grids, _ = vdbio.read(path)
    g = grids["surface"]
    if g.activeVoxelCount() == 0:
        return None
    pts, tris, quads = g.convertToPolygons(isovalue=0.0)
    faces = []
    if len(tris):
        faces.append(np.hstack([np.full((len(tris), 1), 3), tris]).ravel())
    if len(quads):
        faces.append(np.hstack([np.full((len(quads), 1), 4), quads]).ravel())
    if not faces:
        return None
    return pv.PolyData(np.asarray(pts, np.float64), np.concatenate(faces).astype(np.int64))


COLOR_FIELDS = {"temperature": ("temperature", "temperature [K]", "coolwarm"),
                "concentration": ("concentration", "concentration", "viridis"),
                "speed": ("vel", "speed [m/s]", "plasma"),
                "melt": ("melt", "melt fraction", "cividis")}
"""``--color`` choices: (VDB grid, scale bar title, colour map)."""


def field_at(grids: dict, color: str, pts: np.ndarray, path: str = "surface VDB") -> np.ndarray:
    """(N,) the ``color`` field (:data:`COLOR_FIELDS`) of a surface VDB's ``grids`` at the world
    points ``pts`` (N, 3) [m]: multilinear over the voxels of the level set's narrow band (where the
    field is defined); NaN where no band voxel is near. :class:`CacheError` naming ``path`` when the
    grid is missing."""
    grid, _, _ = COLOR_FIELDS[color]
    if grid not in grids:
        why = {"speed": "the surface stage wrote no velocity ([surface] velocity = true)",
               "melt": "no material of the scene melts (a [[material]] 'melting_point' and 'latent_heat' make one)",
               }.get(color, "the scene has no such particle field (an emitter 'temperature' or 'concentration' "
                            "key makes one)")
        raise CacheError(f"{path}: no '{grid}' grid to colour by {color}: {why}; bake with it, or preview "
                         f"without --color")
    ls, g = grids["surface"], grids[grid]
    box = vdbio.active_bbox(ls)
    out = np.full(len(pts), np.nan)
    if box is None or not len(pts):
        return out
    lo = np.asarray(box[0]) - 1
    shape = np.asarray(box[1]) - lo + 2
    band = np.abs(vdbio.to_dense(ls, lo, shape)) < ls.background * (1 - 1e-6)
    val = vdbio.to_dense(g, lo, shape).astype(np.float64)
    if val.ndim == 4:
        val = np.linalg.norm(val, axis=-1)
    u = (np.asarray(pts, np.float64) - vdbio.transform_origin(ls)) / vdbio.voxel_size(ls) - lo
    i0 = np.clip(np.floor(u).astype(np.int64), 0, shape - 2)
    t = np.clip(u - i0, 0.0, 1.0)
    num, den = np.zeros(len(pts)), np.zeros(len(pts))
    for corner in np.ndindex(2, 2, 2):
        w = np.prod(np.where(np.asarray(corner, bool), t, 1.0 - t), axis=1)
        idx = tuple(i0[:, a] + corner[a] for a in range(3))
        m = w * band[idx]
        num += m * val[idx]
        den += m
    ok = den > 0
    out[ok] = num[ok] / den[ok]
    return out


def render(cache_root: str, out_dir: str, frames=None, size=(640, 480), color: str | None = None) -> list:
    """Render ``surface.<frame>.png`` per frame and ``contact_sheet.png`` into ``out_dir``; returns paths.
    ``color``: a key of :data:`COLOR_FIELDS` to paint the surface by (module docstring), or None."""
    if not os.environ.get("DISPLAY"):  # headless: go straight to EGL instead of failing on X first
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    files, (lo, hi) = surface_files(cache_root)
    if frames is not None:
        files = {f: p for f, p in files.items() if f in frames}
    if not files:
        raise CacheError(f"{cache_root}: no surface frames to preview")
    os.makedirs(out_dir, exist_ok=True)
    lo, hi = np.asarray(lo), np.asarray(hi)
    box = pv.Box(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
    centre, ext = (lo + hi) / 2, float(np.max(hi - lo))
    camera = [tuple(centre + np.array([1.6, -2.2, 1.3]) * ext), tuple(centre), (0, 0, 1)]
    written = []
    vdir, colliders = collider_meshes(cache_root)
    first = min(files)
    if color is not None and color not in COLOR_FIELDS:
        raise SceneError(f"--color: expected one of {', '.join(COLOR_FIELDS)}, got {color!r}")
    meshes = {}
    for f, path in files.items():
        mesh = surface_mesh(path)
        if mesh is not None and color is not None:
            mesh[color] = field_at(vdbio.read(path)[0], color, np.asarray(mesh.points), path)
        meshes[f] = mesh
    clim = None
    if color is not None:
        vals = np.concatenate([np.asarray(m[color]) for m in meshes.values() if m is not None] or [np.zeros(0)])
        vals = vals[np.isfinite(vals)]
        lo_v, hi_v = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
        pad = 1e-6 * max(abs(lo_v), abs(hi_v), 1e-12) if hi_v - lo_v <= 1e-9 * max(abs(hi_v), 1e-12) else 0.0
        clim = (lo_v - pad, hi_v + pad)
    pl = pv.Plotter(off_screen=True, window_size=list(size), lighting="three lights")
    pl.set_background("white")
    for f, path in files.items():
        pl.clear_actors()  # (clear() would also remove the lights)
        for bar in list(pl.scalar_bars.keys()):     # each frame adds its own (same range)
            pl.remove_scalar_bar(bar)
        pl.add_mesh(box, style="wireframe", color="gray")
        for mesh, e in colliders:
            if len(e["files"]) > 1:  # per-pose files: show the pose of this frame
                k = min(max(f - first, 0), len(e["files"]) - 1)
                mesh = surface_mesh(os.path.join(vdir, e["files"][k]))
                if mesh is None:
                    continue
            elif e["offsets"]:
                k = min(max(f - first, 0), len(e["offsets"]) - 1)
                mesh = mesh.translate(e["offsets"][k], inplace=False)
            pl.add_mesh(mesh, color=(0.6, 0.6, 0.6), opacity=0.5)
        mesh = meshes[f]
        if mesh is not None and color is not None:
            _, title, cmap = COLOR_FIELDS[color]
            pl.add_mesh(mesh.compute_normals(split_vertices=False), scalars=color, cmap=cmap, clim=clim,
                        nan_color=(0.6, 0.6, 0.6), smooth_shading=True, specular=0.3, specular_power=30,
                        ambient=0.25, diffuse=0.75,
                        scalar_bar_args={"title": title, "color": "black", "vertical": False,
                                         "position_x": 0.25, "position_y": 0.02, "height": 0.08, "width": 0.5,
                                         "fmt": "%.4g", "n_labels": 3})
        elif mesh is not None:
            pl.add_mesh(mesh.compute_normals(split_vertices=False), color=(0.25, 0.5, 0.9), smooth_shading=True,
                        specular=0.5, specular_power=30, ambient=0.15, diffuse=0.8)
        pl.add_text(f"frame {f}", font_size=10, color="black")
        pl.camera_position = camera
        png = os.path.join(out_dir, f"surface.{f:04d}.png")
        img = pl.screenshot(return_img=True)
        atomic_writer(png, lambda tmp, img=img: _save_png(img, tmp))
        written.append(png)
    pl.close()
    sheet = os.path.join(out_dir, "contact_sheet.png")
    atomic_writer(sheet, lambda tmp: contact_sheet(written, tmp))
    return written + [sheet]


def _save_png(img: np.ndarray, path: str) -> None:
    from PIL import Image

    Image.fromarray(np.asarray(img, np.uint8)).save(path, format="PNG")


def contact_sheet(pngs: list, path: str, columns: int = 5, thumb: int = 256) -> None:
    """Tile ``pngs`` as thumbnails ``thumb`` pixels wide into one PNG at ``path``."""
    from PIL import Image

    ims = [Image.open(p).convert("RGB") for p in pngs]
    w = thumb
    h = int(round(ims[0].height * thumb / ims[0].width))
    cols = min(columns, len(ims))
    rows = (len(ims) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    for i, im in enumerate(ims):
        sheet.paste(im.resize((w, h)), ((i % cols) * w, (i // cols) * h))
    sheet.save(path, format="PNG")
