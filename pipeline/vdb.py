"""OpenVDB access for the pipeline: the one import shim and the grid helpers.

Everything that touches ``pyopenvdb`` goes through this module. OpenVDB 10 (Debian's
``python3-openvdb``) is imported as ``pyopenvdb``; OpenVDB 12 renamed the module ``openvdb`` with the
same method names, so both are accepted.

Conventions (see ``shared/reference/ecosystem-notes.md`` section 1):

* index space: voxel ``(i, j, k)`` is centred at ``origin + (i, j, k) * voxel_size`` (metres), which
  maps 1:1 onto MPM grid nodes at ``origin + i * dx``;
* level sets are negative inside, background ``half_width * voxel_size`` outside the band and
  ``-background`` in the interior after ``signedFloodFill``; grid class ``level set``, name ``surface``;
* velocity is a ``Vec3SGrid`` named ``vel`` in m/s, vector type ``CONTRAVARIANT_RELATIVE``, node
  sampled (grid class stays ``unknown``), sharing the level set's transform;
* units are metres, Z up (the solver's convention); the file's ``creator`` never starts with
  "Houdini", so Blender reads the file as Z-up.
"""
from __future__ import annotations

import numpy as np

try:  # OpenVDB <= 11
    import pyopenvdb as vdb
except ImportError:  # pragma: no cover - OpenVDB >= 12
    import openvdb as vdb

CREATOR = "Marangoni"
LEVEL_SET_HALF_WIDTH = 3.0


def library_version() -> str:
    """``"major.minor.patch"`` of the loaded OpenVDB library (goes into cache keys)."""
    return ".".join(str(v) for v in vdb.LIBRARY_VERSION)


def linear_transform(origin, voxel_size: float):
    """Transform mapping index ``(i, j, k)`` to world ``origin + (i, j, k) * voxel_size`` [m]."""
    o = [float(c) for c in origin]
    h = float(voxel_size)
    return vdb.createLinearTransform(matrix=[[h, 0, 0, 0], [0, h, 0, 0], [0, 0, h, 0], [o[0], o[1], o[2], 1]])


def transform_origin(grid) -> np.ndarray:
    """World position [m] of index (0, 0, 0) of ``grid``."""
    return np.asarray(grid.transform.indexToWorld((0, 0, 0)), float)


def voxel_size(grid) -> float:
    """Uniform voxel edge [m] of ``grid`` (linear transforms only)."""
    return float(grid.transform.voxelSize()[0])


def level_set_from_dense(phi: np.ndarray, origin, voxel: float, ijk=(0, 0, 0),
                         half_width: float = LEVEL_SET_HALF_WIDTH, name: str = "surface"):
    """Narrow-band level set ``FloatGrid`` from a dense signed distance array.

    Parameters
    ----------
    phi : (nx, ny, nz) signed distance [m], negative inside; sample ``[a, b, c]`` is voxel
        ``ijk + (a, b, c)``
    origin : (3,) world position [m] of voxel index (0, 0, 0)
    voxel : voxel edge [m]
    half_width : band half width in voxels; background = ``half_width * voxel``

    Only voxels with ``|phi| < background`` are active; the interior reads ``-background`` after the
    sign flood fill (ecosystem-notes 1.3).
    """
    phi = np.asarray(phi, np.float32)
    bg = float(half_width * voxel)
    g = vdb.FloatGrid(background=bg)
    band = np.abs(phi) < bg
    g.copyFromArray(np.where(band, phi, np.float32(bg)), ijk=tuple(int(c) for c in ijk))
    g.signedFloodFill()
    g.transform = linear_transform(origin, voxel)
    g.gridClass = vdb.GridClass.LEVEL_SET
    g.name = name
    return g


def level_set_from_mesh(vertices: np.ndarray, triangles: np.ndarray, origin, voxel: float,
                        half_width: float = LEVEL_SET_HALF_WIDTH, name: str = "surface"):
    """Narrow-band level set of a closed triangle mesh (``FloatGrid.createLevelSetFromPolygons``).

    vertices : (V, 3) world positions [m]; triangles : (F, 3) vertex indices. The sign does not depend
    on the winding. ``origin``/``voxel`` fix the index space (use the simulation grid's).
    """
    g = vdb.FloatGrid.createLevelSetFromPolygons(
        np.ascontiguousarray(vertices, np.float32), triangles=np.ascontiguousarray(triangles, np.uint32),
        transform=linear_transform(origin, voxel), halfWidth=float(half_width))
    g.gridClass = vdb.GridClass.LEVEL_SET
    g.name = name
    return g


def vector_grid(values: np.ndarray, like, ijk=(0, 0, 0), name: str = "vel", half_float: bool = False):
    """``Vec3SGrid`` from a dense (nx, ny, nz, 3) array [m/s]; zero vectors stay inactive.

    ``like`` supplies the transform (shared with the level set). Vector type is
    ``CONTRAVARIANT_RELATIVE`` (velocity).
    """
    g = vdb.Vec3SGrid()
    g.copyFromArray(np.ascontiguousarray(values, np.float32), ijk=tuple(int(c) for c in ijk),
                    tolerance=(0, 0, 0))
    g.transform = like.transform
    g.vectorType = vdb.VectorType.CONTRAVARIANT_RELATIVE
    g.name = name
    g.saveFloatAsHalf = bool(half_float)
    return g


def scalar_grid(values: np.ndarray, like, ijk=(0, 0, 0), name: str = "temperature", background: float = 0.0):
    """Fog-volume-free scalar ``FloatGrid`` (grid class ``unknown``) sharing ``like``'s transform."""
    g = vdb.FloatGrid(background=float(background))
    g.copyFromArray(np.ascontiguousarray(values, np.float32), ijk=tuple(int(c) for c in ijk), tolerance=0.0)
    g.transform = like.transform
    g.name = name
    return g


def active_bbox(grid):
    """((i0, j0, k0), (i1, j1, k1)) inclusive index box of the active voxels, or None when empty."""
    if grid.activeVoxelCount() == 0:
        return None
    lo, hi = grid.evalActiveVoxelBoundingBox()
    return tuple(int(c) for c in lo), tuple(int(c) for c in hi)


def to_dense(grid, ijk_lo, shape, dtype=np.float32) -> np.ndarray:
    """Dense copy of ``grid`` over ``shape`` voxels starting at index ``ijk_lo`` (inactive voxels read
    the background, signed for flood-filled level sets). Vector grids give (..., 3)."""
    shape = tuple(int(s) for s in shape)
    if isinstance(grid, vdb.Vec3SGrid):
        shape = shape + (3,)
    a = np.zeros(shape, dtype)
    grid.copyToArray(a, ijk=tuple(int(c) for c in ijk_lo))
    return a


def write(path: str, grids, metadata: dict) -> None:
    """Write ``grids`` to ``path`` atomically (temporary name in the same folder, then ``os.replace``).

    ``metadata`` is the file-level metadata (creator, frame, dx, solver_version, cache_key ...);
    values must be str, bool, int, float or 2-/3-tuples. A crash leaves either the old file or none.
    """
    from .cache import atomic_writer

    meta = {"creator": CREATOR}
    meta.update(metadata)

    def write_fn(tmp):
        vdb.write(tmp, grids=list(grids), metadata=meta)
        deterministic_uuid(tmp)

    atomic_writer(path, write_fn)


_UUID_OFFSET = 21  # magic (8) + file version (4) + library major, minor (4 + 4) + has-offsets flag (1)
_UUID_LEN = 36


def deterministic_uuid(path: str) -> None:
    """Replace the random UUID OpenVDB writes into every file header by one derived from the content.

    OpenVDB stamps each file with a fresh ``uuid4`` (``io::Archive::setUniqueTag``), so two writes of
    the same grids differ in 36 header bytes. The cache promises bit-identical outputs for identical
    content (re-simulation, resume), so the tag becomes ``uuid5`` of the file's sha256 with the tag
    blanked: still unique per distinct content, stable across writes. Files with an unexpected header
    are left untouched.
    """
    import hashlib
    import uuid

    with open(path, "r+b") as f:
        data = bytearray(f.read())
        tag = bytes(data[_UUID_OFFSET:_UUID_OFFSET + _UUID_LEN])
        if data[:4] != b" BDV" or len(tag) != _UUID_LEN or tag[8:9] + tag[13:14] + tag[18:19] + tag[23:24] != b"----":
            return
        data[_UUID_OFFSET:_UUID_OFFSET + _UUID_LEN] = b"0" * _UUID_LEN
        u = str(uuid.uuid5(uuid.NAMESPACE_URL, "marangoni:" + hashlib.sha256(data).hexdigest())).encode()
        f.seek(_UUID_OFFSET)
        f.write(u)


def read(path: str):
    """``(grids_by_name, file_metadata)`` of a ``.vdb`` file."""
    grids, meta = vdb.readAll(path)
    return {g.name: g for g in grids}, dict(meta)
