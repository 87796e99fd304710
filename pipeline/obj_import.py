"""OBJ files and box primitives -> neutral :class:`pipeline.geometry.MeshDesc`.

OBJ carries no units or up axis: the scene entry says how to read it (``up_axis`` "Y" by default, as
DCC exporters write; ``meters_per_unit`` 1.0). Loaded with ``trimesh.load_mesh`` (groups and objects
are concatenated, duplicate vertices merged so that watertightness can be checked).
"""
from __future__ import annotations

import numpy as np

from .errors import AssetError, a_role
from .geometry import MeshDesc, conversion_matrix


def _static(name, source, role, points, tris, matrix, attrs) -> MeshDesc:
    return MeshDesc(name=name, source=source, role=role, points=np.asarray(points, np.float64),
                    triangles=np.asarray(tris, np.int64), frames=np.zeros(1, np.int64),
                    matrices=np.asarray(matrix, np.float64)[None], attrs=attrs)


def import_obj(path: str, name: str, role: str, attrs: dict, up_axis: str = "Y",
               meters_per_unit: float = 1.0, translate=(0.0, 0.0, 0.0)) -> MeshDesc:
    """One mesh from an OBJ file; ``translate`` [m] is applied after the unit/axis conversion."""
    import trimesh

    try:
        tm = trimesh.load_mesh(path, file_type="obj", process=True)
    except Exception as exc:  # trimesh raises many types on bad files
        raise AssetError(f"{path}: cannot read OBJ: {exc}") from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise AssetError(f"{path}: OBJ file has no faces; {a_role(role)} must be a closed mesh")
    m = conversion_matrix(up_axis, meters_per_unit)
    m[3, :3] = translate
    return _static(name, path, role, tm.vertices, tm.faces, m, attrs)


def box_mesh(name: str, source: str, role: str, box, attrs: dict) -> MeshDesc:
    """Axis-aligned box ``[x0, y0, z0, x1, y1, z1]`` [m] as a closed 12-triangle mesh."""
    import trimesh

    lo, hi = np.asarray(box[:3], float), np.asarray(box[3:], float)
    tm = trimesh.creation.box(bounds=np.stack([lo, hi]))
    return _static(name, source, role, tm.vertices, tm.faces, np.eye(4), attrs)
