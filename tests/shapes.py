"""Meshes made in code for tests and benchmarks: shapes with the defects real datasets have."""
from __future__ import annotations

import numpy as np


def open_cup(segments=64, rings=24, around=12, along=24, radius=0.04, height=0.09, tube=0.006):
    """An open, thin-walled cup with a handle, as ShapeNet mugs are: the wall and bottom are single
    sheets (no thickness, open at the top) and the handle a bent tube (`around` x `along` segments);
    (vertices, faces), metres."""
    th = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(th), radius * np.sin(th)], 1)
    z = np.linspace(0, height, rings + 1)
    wall = np.concatenate([np.c_[ring, np.full(segments, h)] for h in z] + [[[0.0, 0.0, 0.0]]])
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = (i * segments + j).ravel(), (i * segments + (j + 1) % segments).ravel()
    faces = [np.c_[a, b, b + segments], np.c_[a, b + segments, a + segments],
             np.c_[np.full(segments, len(wall) - 1), (np.arange(segments) + 1) % segments, np.arange(segments)]]
    u = np.linspace(-np.pi / 2, np.pi / 2, along)
    path = np.c_[radius + 0.022 * np.cos(u), np.zeros_like(u), height / 2 + 0.027 * np.sin(u)]
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 1.0, 0.0])
    binormal = np.cross(tangent, normal)
    ph = np.linspace(0, 2 * np.pi, around, endpoint=False)
    tube_v = (path[:, None] + tube * (np.cos(ph)[None, :, None] * normal[:, None]
                                      + np.sin(ph)[None, :, None] * binormal[:, None])).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(along - 1), np.arange(around), indexing="ij")
    a, b = (i * around + j).ravel(), (i * around + (j + 1) % around).ravel()
    faces += [len(wall) + np.c_[a, b, b + around], len(wall) + np.c_[a, b + around, a + around]]
    return np.concatenate([wall, tube_v]), np.concatenate(faces)


def open_cup_of_faces(faces: int, **kw):
    """open_cup with about `faces` triangles: 90% in the wall, 10% in the handle."""
    wall_faces = 0.9 * faces
    height, radius = kw.get("height", 0.09), kw.get("radius", 0.04)
    rings = max(2, int(round(np.sqrt(wall_faces / (2 * 2 * np.pi * radius / height)))))
    segments = max(8, int(round(wall_faces / (2 * rings + 1))))
    around = max(6, int(round(np.sqrt(0.1 * faces / 8))))
    along = max(4, int(round(0.1 * faces / (2 * around))))
    return open_cup(segments, rings, around, along, **kw)
