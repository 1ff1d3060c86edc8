"""Part labels carried between meshes: per-face labels onto another triangulation, and onto contacts.

Owns: the nearest-face rule. A face of mesh B takes the label of the face of mesh A nearest to
its centroid; a point (a grasp contact) takes the label of the face nearest to it. Both
meshes must be in the same frame (map first with `geometry.mesh.source_to_object`).
Does not own: where labels come from (sources/parametric.py sidecars) or tables.
"""
from __future__ import annotations

import numpy as np


def nearest_faces(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index and distance of the face nearest each point.

    vertices : (V, 3) float, faces : (F, 3) int, points : (n, 3) float, same frame.
    Returns face index (n,) int64 and distance (n,) float64 (units of the inputs).
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    _, dist, tri = trimesh.proximity.closest_point(mesh, points)
    return np.asarray(tri, np.int64), np.asarray(dist, np.float64)


def transfer_face_labels(src_vertices: np.ndarray, src_faces: np.ndarray, src_labels: np.ndarray,
                         dst_vertices: np.ndarray, dst_faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Labels (F_dst,) of dst faces from the nearest src face to each dst face centroid, and that distance (F_dst,)."""
    centroids = np.asarray(dst_vertices, np.float64)[np.asarray(dst_faces)].mean(axis=1)
    tri, dist = nearest_faces(src_vertices, src_faces, centroids)
    return np.asarray(src_labels)[tri], dist
