"""Inside/outside of a closed mesh by ray parity, with Embree doing every ray cast.

A point is inside a closed (watertight) mesh when a line through it crosses the surface
an odd number of times on one side of it. We cast each line from *outside* the mesh's
bounding box, so the whole line's crossings are known: a closed surface is crossed an
even number of times in total, and a line with an odd total (it grazed an edge or a
vertex and Embree's float32 test gained or lost a hit) is detected and recast along the
next fixed direction. Directions are fixed constants, so results are deterministic
(trimesh's own `contains` retries along an unseeded random direction).

Every cast goes through trimesh's Embree intersector (`ray_pyembree`): one Embree call
per hit depth for all rays at once. Points on the surface itself are undefined here;
callers that need a sound answer near the surface (the voxelizer) add surface tests.
"""
from __future__ import annotations

import numpy as np

from .embree_threads import follow_thread_budget

# Oblique unit directions, none along an axis or a diagonal, so rays rarely run along
# the edges of axis-aligned or grid-built meshes. Tried in order for rays that fail.
DIRECTIONS = np.array([[0.4395064455, 0.617598629942, 0.652231566745],
                       [-0.5773502692, 0.7071067812, -0.4082482905],
                       [0.2672612419, -0.5345224838, 0.8017837257],
                       [-0.8164965809, -0.4082482905, 0.4082482905]])
DIRECTIONS = DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)


def intersector(mesh):
    """The Embree ray intersector of `mesh` (trimesh.ray.ray_pyembree), never the slow Python one.

    trimesh silently falls back to its pure-Python triangle engine (about 10^4 times slower)
    when embreex is missing; we refuse instead, since the tables would take days.
    """
    from trimesh.ray import ray_pyembree  # ImportError here means embreex is not installed

    follow_thread_budget()
    r = mesh.ray if isinstance(getattr(mesh, "ray", None), ray_pyembree.RayMeshIntersector) else None
    return r if r is not None else ray_pyembree.RayMeshIntersector(mesh)


def line_hits(mesh, origins: np.ndarray, directions: np.ndarray):
    """All crossings of rays with the surface.

    origins, directions : (n, 3) float64 (directions unit length)
    Returns ray index (m,) int64 and distance t (m,) float64 along the ray, unsorted.
    """
    ray = intersector(mesh)
    _tri, idx, loc = ray.intersects_id(origins, directions, multiple_hits=True, return_locations=True)
    t = np.einsum("ij,ij->i", loc - origins[idx], directions[idx])
    return idx.astype(np.int64), t


def contains(mesh, points: np.ndarray) -> np.ndarray:
    """Which points are inside a closed mesh.

    mesh   : trimesh.Trimesh, watertight, any winding
    points : (n, 3) float
    Returns (n,) bool. Points outside the mesh's bounding box are outside without a ray.
    """
    return contains_checked(mesh, points)[0]


def contains_checked(mesh, points: np.ndarray) -> tuple[np.ndarray, int]:
    """`contains`, plus the number of points whose lines crossed the surface an odd number
    of times along every direction: their label is a guess. Non-zero means the mesh is
    not a clean closed surface (open, or shells touching: a ray through a shared face
    is counted once, not twice)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(points), dtype=bool)
    lo, hi = mesh.bounds
    todo = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    # Start each line this far behind its point: beyond the box whatever the direction.
    back = float(np.linalg.norm(hi - lo)) * 1.5 + 1e-9
    for d in DIRECTIONS:
        if len(todo) == 0:
            break
        dirs = np.broadcast_to(d, (len(todo), 3)).copy()
        origins = points[todo] - back * d
        idx, t = line_hits(mesh, origins, dirs)
        total = np.bincount(idx, minlength=len(todo))
        before = np.bincount(idx[t < back], minlength=len(todo))
        out[todo] = (before % 2) == 1
        todo = todo[(total % 2) == 1]  # inconsistent lines: try the next direction
    # Lines still odd after every direction keep the last direction's answer.
    return out, len(todo)
