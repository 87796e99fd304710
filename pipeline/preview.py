"""Off-screen previews of a baked cache: one PNG per frame of the ``surface`` level set plus a
contact sheet (pyvista ``Plotter(off_screen=True)``; EGL or OSMesa, no display needed)."""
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


def render(cache_root: str, out_dir: str, frames=None, size=(640, 480)) -> list:
    """Render ``surface.<frame>.png`` per frame and ``contact_sheet.png`` into ``out_dir``; returns paths."""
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
    pl = pv.Plotter(off_screen=True, window_size=list(size), lighting="three lights")
    pl.set_background("white")
    for f, path in files.items():
        pl.clear_actors()  # (clear() would also remove the lights)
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
        mesh = surface_mesh(path)
        if mesh is not None:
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
