"""`VisualPart`: one renderable shape of an object's visual (geometry, normals, UVs, one texture or colour).

Owns: the part record every visual loader returns, the renderer's per-shape size limits and
the split that keeps parts under them, and the untextured part made from plain arrays (the
watertight mesh, when a source visual cannot be used). Knows nothing of files or renderers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# pybullet's per-shape caps on Linux (B3_MAX_NUM_VERTICES / B3_MAX_NUM_INDICES): over them
# createVisualShape fails, so parts are split below them.
MAX_SHAPE_VERTICES = 131072
MAX_SHAPE_INDICES = 524288
DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)


@dataclass
class VisualPart:
    """One renderable shape.

    vertices : (n, 3) float64, object frame, metres
    faces    : (m, 3) int32 into vertices
    normals  : (n, 3) float64 unit vertex normals
    uvs      : (n, 2) float64 texture coordinates, or None
    texture  : PIL RGB image or None (None: plain `rgba`)
    rgba     : (4,) float colour in [0, 1]; white for textured parts (the texture is the colour)
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None
    texture: object | None
    rgba: tuple[float, float, float, float]


def split_part(part: VisualPart, max_vertices: int, max_indices: int) -> list[VisualPart]:
    """Cut a part into face blocks whose vertex and index counts fit one renderer shape."""
    if len(part.vertices) <= max_vertices and 3 * len(part.faces) <= max_indices:
        return [part]
    out = []
    step = max(1, min(max_indices // 3, len(part.faces)))
    start = 0
    while start < len(part.faces):
        block = part.faces[start:start + step]
        used, inv = np.unique(block.reshape(-1), return_inverse=True)
        if len(used) > max_vertices and step > 1:
            step //= 2  # a block with many unshared vertices: retry smaller
            continue
        out.append(VisualPart(part.vertices[used], inv.reshape(-1, 3).astype(np.int32), part.normals[used],
                              None if part.uvs is None else part.uvs[used], part.texture, part.rgba))
        start += step
    return out


def parts_from_arrays(vertices: np.ndarray, faces: np.ndarray, rgba=DEFAULT_RGBA) -> list[VisualPart]:
    """One untextured part from object-frame arrays (the watertight mesh fallback)."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    return [VisualPart(m.vertices.copy(), m.faces.astype(np.int32), np.asarray(m.vertex_normals), None, None,
                       tuple(rgba))]
