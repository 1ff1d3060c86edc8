"""Meshes as rows and back, and the one object-frame rule.

Object frame (every geometric table uses it): metres; the source's own axes; origin at
the centre of the axis-aligned bounding box of the watertight mesh. A point maps
between frames as  object = source * scale + offset  (scale: float, offset: (3,)).
"""
from __future__ import annotations

import numpy as np


def mesh_from_row(row: dict):
    """A trimesh.Trimesh from a `meshes` row (vertices (V, 3) float32, faces (F, 3) int32)."""
    import trimesh

    return trimesh.Trimesh(vertices=np.asarray(row["vertices"], dtype=np.float64),
                           faces=np.asarray(row["faces"], dtype=np.int64), process=False)


def source_to_object(points: np.ndarray, scale: float, offset: np.ndarray) -> np.ndarray:
    """points : (n, 3) in source units -> (n, 3) in the object frame (metres)."""
    return np.asarray(points, dtype=np.float64) * float(scale) + np.asarray(offset, dtype=np.float64)
