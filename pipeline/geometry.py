"""Neutral scene description filled by the importers (USD, OBJ, box primitives) and read by the stages.

All geometry is in the solver's convention: metres, right-handed, Z up (gravity along -z). A mesh is
stored in its own local space (``points``) plus one row-vector world matrix per pose, so that an
animated collider is a list of poses: world point = ``[p, 1] @ matrices[k]``.
"""
from __future__ import annotations

import json
import logging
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
    angles : a collider's contact angle over its surface, or None: (corners (F', 3, 3) float64 local-space
        triangle corners [m], values (F', 3) float64 θ at each corner [degrees]) as imported from the
        primvar ``primvars:marangoni:contactAngle``, before any mesh repair (so the repair cannot
        reorder it); the voxelize stage samples it at the collider's grid nodes
    """

    name: str
    source: str
    role: str
    points: np.ndarray
    triangles: np.ndarray
    frames: np.ndarray
    matrices: np.ndarray
    attrs: dict = field(default_factory=dict)
    angles: tuple | None = None

    @property
    def animated(self) -> bool:
        return len(self.frames) > 1

    def pose_index(self, frame: int) -> int:
        """Index of the pose used at ``frame`` (clamped to the sampled range)."""
        k = int(np.searchsorted(self.frames, frame, side="right")) - 1
        return min(max(k, 0), len(self.frames) - 1)

    def world_points(self, frame: int | None = None) -> np.ndarray:
        """(V, 3) world-space points [m] at ``frame`` (first pose when None). A PointInstancer prototype
        (``attrs["instances"]``, static) gives every instance's points, instance after instance."""
        if self.attrs.get("instances"):
            return np.concatenate([self.points @ m[:3, :3] + m[3, :3] for m in self.instance_matrices()])
        m = self.matrices[0 if frame is None else self.pose_index(frame)]
        return self.points @ m[:3, :3] + m[3, :3]

    def instance_matrices(self) -> np.ndarray:
        """(K, 4, 4) row-vector local-to-world matrices of the instances (one: ``matrices[0]``)."""
        inst = self.attrs.get("instances")
        return np.asarray(inst, np.float64).reshape(-1, 4, 4) if inst else self.matrices[:1]

    def world_mesh(self, frame: int | None = None) -> tuple:
        """(points, triangles) in world space at ``frame``, all instances concatenated."""
        pts = self.world_points(frame)
        k = len(pts) // max(len(self.points), 1)
        tris = np.concatenate([self.triangles + i * len(self.points) for i in range(k)]) if k > 1 else self.triangles
        return pts, tris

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
            if m.angles is not None:
                arrays[f"m{i}_angle_corners"], arrays[f"m{i}_angle_values"] = m.angles
            meta.append({"name": m.name, "source": m.source, "role": m.role, "attrs": m.attrs})
        atomic_write_bytes(os.path.join(folder, "meshes.npz"), npz_bytes(arrays))
        doc = {"lo": list(self.lo), "hi": list(self.hi), "dx": self.dx, "meshes": meta}
        atomic_write_bytes(os.path.join(folder, "scene_desc.json"),
                           (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
        return ["meshes.npz", "scene_desc.json"]

    @classmethod
    def load(cls, folder: str) -> "SceneDesc":
        from .usd_import import flush_usd_diagnostics

        flush_usd_diagnostics()  # what opening the scene's stages said, once the import stage has run
        with open(os.path.join(folder, "scene_desc.json")) as f:
            doc = json.load(f)
        with np.load(os.path.join(folder, "meshes.npz")) as z:
            meshes = [MeshDesc(name=m["name"], source=m["source"], role=m["role"], attrs=m["attrs"],
                               angles=((z[f"m{i}_angle_corners"], z[f"m{i}_angle_values"])
                                       if f"m{i}_angle_corners" in z.files else None),
                               **{k: z[f"m{i}_{k}"] for k in ("points", "triangles", "frames", "matrices")})
                      for i, m in enumerate(doc["meshes"])]
        return cls(meshes=meshes, lo=tuple(doc["lo"]), hi=tuple(doc["hi"]), dx=float(doc["dx"]))


def fan_triangulate(counts: np.ndarray, indices: np.ndarray, holes=(), left_handed: bool = False,
                    where: str = "mesh") -> np.ndarray:
    """Triangles (F, 3) from polygon faces (``faceVertexCounts``, ``faceVertexIndices``) by fans
    (v0, vi, vi+1). Faces in ``holes`` are skipped; ``left_handed`` flips the winding. Faces with fewer
    than 3 vertices raise :class:`AssetError`."""
    indices = np.asarray(indices, np.int64)
    return np.ascontiguousarray(indices[fan_corners(counts, indices.size, holes, left_handed, where)])


def fan_corners(counts: np.ndarray, n_indices: int, holes=(), left_handed: bool = False,
                where: str = "mesh") -> np.ndarray:
    """The face-vertex slots (F, 3) int64 of :func:`fan_triangulate`'s triangles: positions in
    ``faceVertexIndices`` (so a faceVarying primvar is ``values[slots]``, a vertex primvar
    ``values[indices[slots]]``); the face of each triangle is ``face_of_slot(counts)[slots[:, 0]]``."""
    counts = np.asarray(counts, np.int64)
    if counts.size and counts.min() < 3:
        f = int(np.flatnonzero(counts < 3)[0])
        raise AssetError(f"{where}: face {f} has {int(counts[f])} vertices; every face needs at least 3")
    if counts.sum() != n_indices:
        raise AssetError(f"{where}: faceVertexCounts sum to {int(counts.sum())} but there are "
                         f"{n_indices} faceVertexIndices")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    keep = np.ones(counts.size, bool)
    if len(holes):
        keep[np.asarray(holes, np.int64)] = False
    ntri = counts - 2
    face_of_tri = np.repeat(np.arange(counts.size), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # fan index within its face
    s = starts[face_of_tri]
    slots = np.stack([s, s + k + 1, s + k + 2], axis=1)
    slots = slots[keep[face_of_tri]]
    if left_handed:
        slots = slots[:, ::-1]
    return np.ascontiguousarray(slots)


def face_of_slot(counts: np.ndarray) -> np.ndarray:
    """(Σ counts,) int64: the face index of every face-vertex slot."""
    counts = np.asarray(counts, np.int64)
    return np.repeat(np.arange(counts.size), counts)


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
    tm = trimesh.Trimesh(*mesh.world_mesh(), process=True)
    if not tm.is_watertight:
        raise AssetError(f"{where}: mesh is not watertight (it has open edges or holes); {a_role(mesh.role)} must "
                         "be a closed surface: close the holes or give thin geometry a thickness")
    vol = abs(float(tm.volume))
    ext = float(np.max(tm.extents)) if len(tm.vertices) else 0.0
    if not np.isfinite(vol) or ext == 0 or vol < 1e-9 * ext ** 3 or float(tm.area) <= 0:
        raise AssetError(f"{where}: mesh is degenerate (volume {vol:.3g} m^3): it encloses no volume; "
                         "check for flat or collapsed geometry")


# ------------------------------------------------------------------------------------------------
# generalized winding number (Jacobson et al. 2013) with a two-level far-field approximation
# (Barill et al. 2018, first order): robust inside/outside for open, cracked, duplicated meshes

from numba import njit, prange  # noqa: E402

GWN_BETA = 2.0
"""A triangle cluster farther than ``GWN_BETA`` times its radius is summed as one dipole."""


@njit(cache=True, inline="always")
def _tri_solid_angle(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Signed solid angle of triangle (a, b, c) (positions relative to the query point), Van
    Oosterom & Strackee; positive seen from behind a counter-clockwise triangle."""
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    div = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la \
        + (cx * ax + cy * ay + cz * az) * lb
    return 2.0 * np.arctan2(det, div)


@njit(cache=True, parallel=True)
def _gwn_exact(V, F, P, out):
    for q in prange(P.shape[0]):
        px, py, pz = P[q, 0], P[q, 1], P[q, 2]
        s = 0.0
        for t in range(F.shape[0]):
            a, b, c = F[t, 0], F[t, 1], F[t, 2]
            s += _tri_solid_angle(V[a, 0] - px, V[a, 1] - py, V[a, 2] - pz, V[b, 0] - px, V[b, 1] - py,
                                  V[b, 2] - pz, V[c, 0] - px, V[c, 1] - py, V[c, 2] - pz)
        out[q] = s / (4.0 * np.pi)


@njit(cache=True, parallel=True)
def _gwn_tree(V, F, order, leaf, offs, counts, npos, nnrm, nrad2, P, out):
    """Winding numbers at P by a descent of the implicit tree (module helper :func:`winding_number`)."""
    nlev = offs.shape[0]
    top = nlev - 1
    for q in prange(P.shape[0]):
        px, py, pz = P[q, 0], P[q, 1], P[q, 2]
        s = 0.0
        stack_l = np.empty(2 * nlev + 2, np.int64)
        stack_i = np.empty(2 * nlev + 2, np.int64)
        sp = 0
        for i in range(counts[top]):
            stack_l[sp] = top
            stack_i[sp] = i
            sp += 1
        while sp > 0:
            sp -= 1
            lv = stack_l[sp]
            i = stack_i[sp]
            g = offs[lv] + i
            dx = npos[g, 0] - px
            dy = npos[g, 1] - py
            dz = npos[g, 2] - pz
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > nrad2[g]:
                s += (nnrm[g, 0] * dx + nnrm[g, 1] * dy + nnrm[g, 2] * dz) / (d2 * np.sqrt(d2))
            elif lv == 0:
                for k in range(i * leaf, min((i + 1) * leaf, F.shape[0])):
                    t = order[k]
                    a, b, c = F[t, 0], F[t, 1], F[t, 2]
                    s += _tri_solid_angle(V[a, 0] - px, V[a, 1] - py, V[a, 2] - pz, V[b, 0] - px,
                                          V[b, 1] - py, V[b, 2] - pz, V[c, 0] - px, V[c, 1] - py,
                                          V[c, 2] - pz)
            else:
                for ch in (2 * i, 2 * i + 1):
                    if ch < counts[lv - 1]:
                        stack_l[sp] = lv - 1
                        stack_i[sp] = ch
                        sp += 1
        out[q] = s / (4.0 * np.pi)


def _morton(ijk: np.ndarray) -> np.ndarray:
    code = np.zeros(len(ijk), np.int64)
    for bit in range(10):
        for a in range(3):
            code |= ((ijk[:, a] >> bit) & 1) << (3 * bit + a)
    return code


def winding_number(vertices, triangles, points, exact: bool = False, leaf: int = 2) -> np.ndarray:
    """Generalized winding number (N,) of ``triangles`` (F, 3) over ``vertices`` (V, 3) at ``points``
    (N, 3), float64: 1 inside a closed counter-clockwise mesh, 0 outside, about 0.5 across a hole,
    2 inside a doubled surface.

    Fast evaluation (Barill et al. 2018, first order): triangles sorted along a Morton curve form an
    implicit binary tree (``leaf`` triangles per leaf); a node farther than :data:`GWN_BETA` times its
    radius contributes as one dipole (its summed vector area at its area-weighted centroid), nearer
    ones are opened, leaves are summed exactly (``exact=True``: every triangle exactly, O(N F)).
    """
    V = np.ascontiguousarray(vertices, np.float64)
    F = np.ascontiguousarray(triangles, np.int64)
    P = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    out = np.zeros(len(P))
    if len(F) == 0 or len(P) == 0:
        return out
    if exact or len(F) <= 4 * leaf:
        _gwn_exact(V, F, P, out)
        return out
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cen = (a + b + c) / 3.0
    lo, hi = cen.min(axis=0), cen.max(axis=0)
    q = np.clip(((cen - lo) / np.maximum(hi - lo, 1e-300) * 1023).astype(np.int64), 0, 1023)
    order = np.argsort(_morton(q), kind="stable")
    a, b, c, cen = a[order], b[order], c[order], cen[order]
    nrm = 0.5 * np.cross(b - a, c - a)
    area = np.linalg.norm(nrm, axis=1) + 1e-300
    tmin = np.minimum(np.minimum(a, b), c)
    tmax = np.maximum(np.maximum(a, b), c)
    offs, counts, pos, nn, rad2 = [], [], [], [], []
    size, total = leaf, 0
    while True:
        starts = np.arange(0, len(F), size)
        A = np.add.reduceat(area, starts)
        C = np.add.reduceat(cen * area[:, None], starts, axis=0) / A[:, None]
        lo_b = np.minimum.reduceat(tmin, starts, axis=0)
        hi_b = np.maximum.reduceat(tmax, starts, axis=0)
        r = np.linalg.norm(np.maximum(np.abs(hi_b - C), np.abs(lo_b - C)), axis=1)
        offs.append(total)
        counts.append(len(starts))
        pos.append(C)
        nn.append(np.add.reduceat(nrm, starts, axis=0))
        rad2.append((GWN_BETA * r) ** 2)
        total += len(starts)
        if len(starts) == 1:
            break
        size *= 2
    _gwn_tree(V, F, order.astype(np.int64), int(leaf), np.asarray(offs, np.int64), np.asarray(counts, np.int64),
              np.concatenate(pos), np.concatenate(nn), np.concatenate(rad2), P, out)
    return out


# ------------------------------------------------------------------------------------------------
# open / non-manifold meshes: repair, report, classify

HOLE_FRACTION = 0.05
"""An open collider is a single-sided shell of a ``thickness`` when its holes (the areas their boundary
loops span) are at least this fraction of its surface (a ground plane: 1, an open-top box: 0.2, a
bowl: 0.5) ...; otherwise a solid with its holes bridged by the winding number."""

AMBIGUOUS_FRACTION = 0.10
"""... and where the winding number is ambiguous (between 1/4 and 3/4) in at least this fraction of what
it encloses (w > 1/4) on a 28^3 lattice over its bounds (a plane: 99%, a bowl: 65%, an open-top box:
23%, an open tube ten radii long: 13%; the Stanford bunny 0.8%, the Utah teapot 0.4%)."""

SHELL_CELLS = 2.0
"""Default ``thickness`` of a single-sided collider, in grid cells (behind its faces)."""

SAFE_CELLS = 2.0
"""A collider thinner than this many grid cells is thickened to it (see :mod:`pipeline.voxelize`)."""


def _fmt_box(lo, hi) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in lo) + "]..[" + ", ".join(f"{v:.3g}" for v in hi) + "] m"


def edge_report(points: np.ndarray, triangles: np.ndarray) -> dict:
    """Topology of a triangle mesh (vertices already merged): ``open`` boundary edges (one face),
    ``nonmanifold`` edges (more than two faces), ``open_lo``/``open_hi`` world bounds of the open
    edges, ``holes`` (number of boundary components), ``hole_area`` (sum over them of the area their
    loop spans, |½ Σ p_u × p_v|), ``area`` (surface area)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tri = np.asarray(triangles, np.int64)
    d = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])  # directed, face winding
    und = np.sort(d, axis=1)
    _, inv, cnt = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    per = cnt[inv]
    bd = d[per == 1]
    p = np.asarray(points, np.float64)
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    area = float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    rep = {"open": int(len(bd)), "nonmanifold": int((cnt > 2).sum()), "holes": 0, "hole_area": 0.0,
           "area": area, "open_lo": None, "open_hi": None}
    if len(bd):
        n = len(p)
        g = coo_matrix((np.ones(len(bd)), (bd[:, 0], bd[:, 1])), shape=(n, n))
        ncomp, lab = connected_components(g, directed=False)
        comp = lab[bd[:, 0]]
        cr = np.cross(p[bd[:, 0]], p[bd[:, 1]]) * 0.5
        va = np.zeros((ncomp, 3))
        np.add.at(va, comp, cr)
        used = np.unique(comp)
        rep["holes"] = int(len(used))
        rep["hole_area"] = float(np.linalg.norm(va[used], axis=1).sum())
        ends = p[bd.reshape(-1)]
        rep["open_lo"], rep["open_hi"] = ends.min(axis=0), ends.max(axis=0)
    return rep


def _signed_volume(points, tri) -> float:
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def ambiguity(points, triangles, n: int = 28) -> float:
    """Fraction of the lattice points (``n``^3 over the bounds) with winding number > 1/4 whose winding
    number is below 3/4: 0 for a closed mesh, near 1 for a sheet."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.02 * (hi - lo)
    ax = [np.linspace(lo[a] - pad[a], hi[a] + pad[a], n) for a in range(3)]
    w = winding_number(points, triangles, np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3))
    sel = w > 0.25
    return float((w[sel] < 0.75).mean()) if sel.any() else 1.0


def _outward(mesh: MeshDesc, world_points) -> None:
    """Turn every face of ``mesh`` when its signed volume (about its centroid, so that small holes
    matter little) is negative: solids wind counter-clockwise seen from outside."""
    if _signed_volume(world_points - world_points.mean(axis=0), mesh.triangles) < 0:
        mesh.triangles = np.ascontiguousarray(mesh.triangles[:, ::-1])


def _issues(rep: dict, mesh: MeshDesc) -> list:
    m = np.asarray(mesh.matrices[0])
    out = []
    if rep["open"]:
        c = np.array([[x, y, z] for x in (rep["open_lo"][0], rep["open_hi"][0]) for y in (rep["open_lo"][1],
                      rep["open_hi"][1]) for z in (rep["open_lo"][2], rep["open_hi"][2])]) @ m[:3, :3] + m[3, :3]
        out.append(f"{rep['open']} open edge(s) in {rep['holes']} boundary loop(s) within "
                   f"{_fmt_box(c.min(axis=0), c.max(axis=0))}")
    if rep["nonmanifold"]:
        out.append(f"{rep['nonmanifold']} non-manifold edge(s) (shared by more than two faces)")
    return out


def prepare_mesh(mesh: MeshDesc, strict: bool = False) -> MeshDesc:
    """Validate, repair and classify ``mesh`` in place (and return it); logs what was found and done.

    Repairs: coincident vertices merged, degenerate and duplicated faces removed, faces whose winding
    disagrees with their neighbours turned (the majority orientation is kept; a closed or bridged mesh
    is turned outward). Then ``mesh.attrs["topology"]`` is

    * ``"closed"``: watertight and manifold, voxelized with OpenVDB as before;
    * ``"bridged"``: open or non-manifold (holes, cracks, doubled surfaces): inside where the
      generalized winding number exceeds 1/2, so holes are bridged (every emitter that is not closed);
    * ``"shell"``: a single-sided collider (holes spanning at least :data:`HOLE_FRACTION` of its area, or
      an explicit ``thickness``): a slab ``attrs["thickness"]`` [m] thick behind its faces (0: resolved
      to :data:`SHELL_CELLS` cells by the import once dx is known).

    ``strict`` refuses anything that is not closed (the behaviour before open meshes were accepted).
    """
    import trimesh

    log = logging.getLogger("marangoni.import")
    where = f"{mesh.source}: {mesh.role} '{mesh.name}'"
    tris = np.asarray(mesh.triangles, np.int64).reshape(-1, 3)
    if tris.size == 0 or mesh.points.shape[0] < 3:
        raise AssetError(f"{where}: the mesh has no faces (or fewer than 3 points); give {a_role(mesh.role)} "
                         "polygons (faceVertexCounts/faceVertexIndices, or 'f' lines in an OBJ)")
    if tris.min() < 0 or tris.max() >= mesh.points.shape[0]:
        raise AssetError(f"{where}: face vertex indices reference points that do not exist; re-export the mesh")
    th = float(mesh.attrs.get("thickness", 0.0) or 0.0)
    if not np.isfinite(th) or th < 0:
        raise AssetError(f"{where}: thickness must be >= 0 m (0 = {SHELL_CELLS:g} grid cells), got {th}; "
                         "fix the 'thickness' key or marangoni:thickness")
    orig = MeshDesc(mesh.name, mesh.source, mesh.role, mesh.points, tris, mesh.frames[:1], mesh.matrices[:1])
    tm = trimesh.Trimesh(mesh.points, tris, process=False)
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    f = np.asarray(tm.faces, np.int64)
    nondeg = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    v = np.asarray(tm.vertices, np.float64)
    ar = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    scale = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    nondeg &= ar > 1e-14 * max(scale, 1e-300) ** 2
    n_degen = int((~nondeg).sum())
    f = f[nondeg]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    n_dup = len(f) - len(first)
    f = f[np.sort(first)]
    if len(f) == 0:
        raise AssetError(f"{where}: mesh is degenerate: every face has zero area, so it encloses no volume; "
                         "check for flat or collapsed geometry")
    tm = trimesh.Trimesh(v, f, process=False)
    before = tm.faces.copy()
    trimesh.repair.fix_winding(tm)
    flipped = (tm.faces != before).any(axis=1)
    if flipped.sum() * 2 > len(flipped):  # keep the author's majority orientation
        tm.invert()
        flipped = ~flipped
    n_flip = int(flipped.sum())
    f = np.asarray(tm.faces, np.int64)
    rep = edge_report(v, f)
    closed = rep["open"] == 0 and rep["nonmanifold"] == 0
    world = MeshDesc(mesh.name, mesh.source, mesh.role, v, f, mesh.frames[:1], mesh.matrices[:1])
    wp = world.world_points()
    mesh.points, mesh.triangles = v, np.ascontiguousarray(f)
    fixes = []
    if n_degen:
        fixes.append(f"{n_degen} degenerate face(s) removed")
    if n_dup:
        fixes.append(f"{n_dup} duplicated face(s) removed")
    if n_flip:
        fixes.append(f"{n_flip} flipped face(s) turned")
    if strict:
        try:
            check_mesh(orig)
        except AssetError as exc:
            rep_txt = "; ".join(_issues(rep, mesh) + fixes) or "duplicated or degenerate faces"
            raise AssetError(f"{exc} [{rep_txt}] (--strict refuses it; without --strict the import repairs or "
                             "bridges it)") from None
    if closed:
        mesh.attrs["topology"] = "closed"
        _outward(mesh, wp)
        check_mesh(mesh)  # degenerate volume etc.
        if fixes:
            log.info("%s: %s; the mesh is closed", where, ", ".join(fixes))
        return mesh
    issues = _issues(rep, mesh)
    frac = rep["hole_area"] / rep["area"] if rep["area"] > 0 else 1.0
    amb = ambiguity(wp, f) if frac >= HOLE_FRACTION else 0.0
    ext = np.ptp(wp, axis=0)
    if mesh.role == "emitter" and (ext.min() <= 1e-9 * ext.max() or amb > 0.5):
        raise AssetError(f"{where}: mesh is degenerate or not watertight ({'; '.join(_issues(rep, mesh) + fixes)}): "
                         f"it encloses no clear volume (winding number ambiguous in {100 * amb:.0f}% of it); an "
                         "emitter must be a closed surface: close its holes")
    why = f"holes span {100 * frac:.1f}% of its area" + (
        f", winding number ambiguous in {100 * amb:.0f}% of its inside" if frac >= HOLE_FRACTION else "")
    shell = mesh.role == "collider" and (th > 0 or (frac >= HOLE_FRACTION and amb >= AMBIGUOUS_FRACTION))
    if shell:
        mesh.attrs["topology"] = "shell"
        mesh.attrs["thickness"] = th
        how = (f"a single-sided shell {th:.3g} m thick" if th > 0 else
               f"a single-sided shell {SHELL_CELLS:g} grid cells thick") + \
            f" behind its faces ({why}; set 'thickness' / marangoni:thickness)"
    else:
        mesh.attrs["topology"] = "bridged"
        _outward(mesh, wp)  # a solid read inside-out would have w = -1 inside
        how = f"a solid: inside where the winding number > 1/2, holes bridged ({why})"
    msg = f"{where}: not watertight: {'; '.join(issues + fixes)}. Treated as {how}"
    log.warning("%s; --strict refuses such meshes", msg)
    if mesh.role == "emitter" and frac >= HOLE_FRACTION:
        log.warning("%s: its holes span %.0f%% of its area: the volume it fills is what the winding number "
                    "bridges; close the mesh if that is not the liquid you expect", where, 100 * frac)
    return mesh
