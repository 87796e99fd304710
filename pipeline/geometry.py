"""Neutral scene description filled by the importers (USD, OBJ, box primitives) and read by the stages.

All geometry is in the solver's convention: metres, right-handed, Z up (gravity along -z). A mesh is
stored in its own local space (``points``) plus one row-vector world matrix per pose, so that an
animated collider is a list of poses: world point = ``[p, 1] @ matrices[k]``.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import AssetError, a_role

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Row-vector rotation taking Y-up coordinates (x, y, z) to Z-up (x, -z, y) (+90 deg about x)."""


def conversion_matrix(up_axis: str, meters_per_unit: float) -> np.ndarray:
    """(4, 4) row-vector matrix from a source's units/up axis to metres Z-up."""
    m = np.eye(4)
    r = Y_UP_TO_Z_UP if up_axis.upper() == "Y" else np.eye(3)
    m[:3, :3] = r * float(meters_per_unit)
    return m


def convert_vector(v, up_axis: str, meters_per_unit: float) -> np.ndarray:
    """A direction-with-length (e.g. a velocity in units/s) in source axes -> metres Z-up."""
    return np.asarray(v, float) @ conversion_matrix(up_axis, meters_per_unit)[:3, :3]


@dataclass
class MeshDesc:
    """One collider or emitter mesh.

    Attributes
    ----------
    name : unique label (prim path, or ``file.obj``, or the scene entry's name) used in messages
    source : the file it came from
    role : "collider" or "emitter"
    points : (V, 3) float64 local-space points (already in metres, Z-up conversion is in ``matrices``)
    triangles : (F, 3) int64 vertex indices, counter-clockwise seen from outside
    frames : (T,) int frames of the poses; T == 1 for a static mesh
    matrices : (T, 4, 4) float64 row-vector local-to-world matrices (metres, Z up)
    attrs : collider keys boundary/friction/contact_angle; emitter keys material/velocity [m/s, Z up]/
        temperature [K]/mode/start_frame/end_frame
    """

    name: str
    source: str
    role: str
    points: np.ndarray
    triangles: np.ndarray
    frames: np.ndarray
    matrices: np.ndarray
    attrs: dict = field(default_factory=dict)

    @property
    def animated(self) -> bool:
        return len(self.frames) > 1

    def pose_index(self, frame: int) -> int:
        """Index of the pose used at ``frame`` (clamped to the sampled range)."""
        k = int(np.searchsorted(self.frames, frame, side="right")) - 1
        return min(max(k, 0), len(self.frames) - 1)

    def world_points(self, frame: int | None = None) -> np.ndarray:
        """(V, 3) world-space points [m] at ``frame`` (first pose when None)."""
        m = self.matrices[0 if frame is None else self.pose_index(frame)]
        return self.points @ m[:3, :3] + m[3, :3]

    def rigid_motion_is_translation(self) -> bool:
        """True when every pose has the same linear part (the mesh only translates)."""
        return bool(np.allclose(self.matrices[:, :3, :3], self.matrices[0, :3, :3], rtol=0, atol=1e-12))


@dataclass
class SceneDesc:
    """Everything the import stage produces: meshes plus the resolved simulation box.

    ``lo``/``hi`` [m] node box, ``dx`` [m] grid spacing (see ``solver.state.GridSpec.box``).
    """

    meshes: list
    lo: tuple
    hi: tuple
    dx: float

    @property
    def colliders(self):
        return [m for m in self.meshes if m.role == "collider"]

    @property
    def emitters(self):
        return [m for m in self.meshes if m.role == "emitter"]

    def save(self, folder: str) -> list:
        """Write ``scene_desc.json`` + ``meshes.npz`` into ``folder``; returns the file names."""
        from .cache import atomic_write_bytes, npz_bytes

        arrays = {}
        meta = []
        for i, m in enumerate(self.meshes):
            for k in ("points", "triangles", "frames", "matrices"):
                arrays[f"m{i}_{k}"] = getattr(m, k)
            meta.append({"name": m.name, "source": m.source, "role": m.role, "attrs": m.attrs})
        atomic_write_bytes(os.path.join(folder, "meshes.npz"), npz_bytes(arrays))
        doc = {"lo": list(self.lo), "hi": list(self.hi), "dx": self.dx, "meshes": meta}
        atomic_write_bytes(os.path.join(folder, "scene_desc.json"),
                           (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
        return ["meshes.npz", "scene_desc.json"]

    @classmethod
    def load(cls, folder: str) -> "SceneDesc":
        with open(os.path.join(folder, "scene_desc.json")) as f:
            doc = json.load(f)
        with np.load(os.path.join(folder, "meshes.npz")) as z:
            meshes = [MeshDesc(name=m["name"], source=m["source"], role=m["role"], attrs=m["attrs"],
                               **{k: z[f"m{i}_{k}"] for k in ("points", "triangles", "frames", "matrices")})
                      for i, m in enumerate(doc["meshes"])]
        return cls(meshes=meshes, lo=tuple(doc["lo"]), hi=tuple(doc["hi"]), dx=float(doc["dx"]))


def fan_triangulate(counts: np.ndarray, indices: np.ndarray, holes=(), left_handed: bool = False,
                    where: str = "mesh") -> np.ndarray:
    """Triangles (F, 3) from polygon faces (``faceVertexCounts``, ``faceVertexIndices``) by fans
    (v0, vi, vi+1). Faces in ``holes`` are skipped; ``left_handed`` flips the winding. Faces with fewer
    than 3 vertices raise :class:`AssetError`."""
    counts = np.asarray(counts, np.int64)
    indices = np.asarray(indices, np.int64)
    if counts.size and counts.min() < 3:
        f = int(np.flatnonzero(counts < 3)[0])
        raise AssetError(f"{where}: face {f} has {int(counts[f])} vertices; every face needs at least 3")
    if counts.sum() != indices.size:
        raise AssetError(f"{where}: faceVertexCounts sum to {int(counts.sum())} but there are "
                         f"{indices.size} faceVertexIndices")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    keep = np.ones(counts.size, bool)
    if len(holes):
        keep[np.asarray(holes, np.int64)] = False
    ntri = counts - 2
    face_of_tri = np.repeat(np.arange(counts.size), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # fan index within its face
    s = starts[face_of_tri]
    tris = np.stack([indices[s], indices[s + k + 1], indices[s + k + 2]], axis=1)
    tris = tris[keep[face_of_tri]]
    if left_handed:
        tris = tris[:, ::-1]
    return np.ascontiguousarray(tris)


def check_mesh(mesh: MeshDesc) -> None:
    """Validate with trimesh: closed (watertight), non-degenerate (non-zero volume and area).

    Raises :class:`AssetError` naming the file and prim and what to do.
    """
    import trimesh

    where = f"{mesh.source}: {mesh.role} '{mesh.name}'"
    if mesh.triangles.size == 0 or mesh.points.shape[0] < 4:
        raise AssetError(f"{where}: the mesh is empty or has fewer than 4 points; {a_role(mesh.role)} must be a "
                         "closed volume")
    if mesh.triangles.min() < 0 or mesh.triangles.max() >= mesh.points.shape[0]:
        raise AssetError(f"{where}: face vertex indices reference points that do not exist")
    tm = trimesh.Trimesh(mesh.world_points(), mesh.triangles, process=True)
    if not tm.is_watertight:
        raise AssetError(f"{where}: mesh is not watertight (it has open edges or holes); {a_role(mesh.role)} must "
                         "be a closed surface: close the holes or give thin geometry a thickness")
    vol = abs(float(tm.volume))
    ext = float(np.max(tm.extents)) if len(tm.vertices) else 0.0
    if not np.isfinite(vol) or ext == 0 or vol < 1e-9 * ext ** 3 or float(tm.area) <= 0:
        raise AssetError(f"{where}: mesh is degenerate (volume {vol:.3g} m^3): it encloses no volume; "
                         "check for flat or collapsed geometry")
