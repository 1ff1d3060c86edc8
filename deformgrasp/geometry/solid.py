"""What a valid solid is, and the cleaning every watertight path starts from.

Owns: `check_volume` (trimesh `is_volume` and manifold3d both accept the mesh), the cheap
manifold3d-only check for big intermediate meshes, and `clean_mesh` (merge equal vertices,
drop zero-area and duplicate faces, refuse what no cleaning can save). Knows nothing of the
flood fill (`watertight`) or of distances (`surface_distance`).
"""
from __future__ import annotations

import manifold3d
import numpy as np


class MeshInputError(ValueError):
    """The input cannot become a volume because of what it is; the message says why."""


# ---------------------------------------------------------------------------- checks

def check_volume(vertices: np.ndarray, faces: np.ndarray) -> list[str]:
    """Problems that keep a mesh from being a valid solid; empty when it is one.

    vertices : (n, 3) float
    faces    : (m, 3) int
    A valid solid is trimesh `is_volume` (watertight, consistently wound, positive volume)
    and accepted by manifold3d (status NoError and not empty).
    """
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(v) == 0 or len(f) == 0:
        return ["empty mesh"]
    if not np.isfinite(v).all():
        return ["non-finite vertex coordinates"]
    out = []
    m = trimesh.Trimesh(v, f, process=False)
    if not m.is_watertight:
        out.append("not watertight (some edge is not shared by exactly two faces)")
    elif not m.is_winding_consistent:
        out.append("inconsistent winding")
    elif not m.volume > 0:
        out.append(f"volume {m.volume:.3g} is not positive (inside out)")
    man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=v.astype(np.float32),
                                              tri_verts=f.astype(np.uint32)))
    if man.status() != manifold3d.Error.NoError:
        out.append(f"manifold3d rejects it: {man.status().name}")
    elif man.is_empty():
        out.append("manifold3d gives an empty manifold")
    return out


def manifold_or_none(v: np.ndarray, f: np.ndarray):
    """The cheap check for big intermediate meshes: manifold3d accepts it; returns it or None."""

    man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(v, np.float32),
                                              tri_verts=np.asarray(f, np.uint32)))
    return man if man.status() == manifold3d.Error.NoError and not man.is_empty() else None


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, max_input_faces: int | None = None, winding: bool = True):
    """Validated, merged copy of a raw mesh.

    vertices : (n, 3) float, faces : (m, 3) int  ->  (n', 3) float64, (m', 3) int64
    Merges equal vertices, drops zero-area and duplicate faces. Raises MeshInputError for
    what no cleaning can save (NaN, bad indices, too many faces, nothing left).
    winding : also make the winding consistent (trimesh's fix_normals; slow on big open
    meshes). Without it the faces are the same up to the orientation of some of them.
    """

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MeshInputError(f"vertices must be a non-empty (n, 3) array, got shape {v.shape}")
    if f.size == 0:
        raise MeshInputError(f"{len(v)} vertices and no faces: a point cloud, not a mesh")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshInputError(f"faces must be (m, 3) triangles, got shape {f.shape}")
    if max_input_faces is not None and len(f) > max_input_faces:
        raise MeshInputError(f"{len(f)} faces, over max_input_faces={max_input_faces}")
    if not np.isfinite(v).all():
        raise MeshInputError(f"{int((~np.isfinite(v).all(axis=1)).sum())} vertices have NaN or infinite coordinates")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshInputError(f"face indices outside 0..{len(v) - 1}")
    # trimesh's merge and degenerate-face tolerances are absolute (1e-8): on a mesh 1e-9 across every
    # vertex merged and "all faces have zero area". Cleaning at about unit size makes them relative;
    # a power of two scales exactly, so the kept vertices come back with their own coordinates.
    size = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    unit = 2.0 ** -min(max(round(np.log2(size)), -1000), 1000) if size > 0 else 1.0
    v, f = _tidy(v * unit, f, winding)
    v = v / unit
    if len(f) == 0:
        raise MeshInputError(f"all {len(faces)} faces have zero area")
    if not np.ptp(v, axis=0).max() > 0:
        raise MeshInputError("all vertices coincide")
    return v, f


def _tidy(v, f, winding: bool = True):
    """Merge coincident vertices, drop degenerate and duplicate faces and unused vertices
    (and, with `winding`, fix the winding: trimesh's validate)."""
    import trimesh

    if winding:
        m = trimesh.Trimesh(v, f, process=True, validate=True)
    else:  # trimesh's process(validate=True) without its fix_normals: same faces, same order
        m = trimesh.Trimesh(v, f, process=False)
        m.update_faces(m.unique_faces() & m.nondegenerate_faces())
        m.remove_infinite_values()
        m.merge_vertices()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
