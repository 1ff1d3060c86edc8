"""Which points of a surface can be seen from outside it: the part of a source mesh a camera or a finger meets.

Owns `visible_from_outside`: a point is visible when at least one ray from it, among a fixed
set of directions spread over the sphere, leaves the mesh's bounding box without hitting the
mesh (Embree, through `RayCaster.any_hit`). Real ShapeNet models are soups of loose, open,
inconsistently wound pieces, so "outside" cannot come from normals or winding: it is what an
unobstructed line of sight reaches. Surface sealed inside (a bench's hidden frame, parts inside
parts, both sides of an internal face) sees no way out in any direction and counts as hidden.
A point at the bottom of a deep, narrow cavity (a bottle's inside seen through its neck) may
find no way out among the fixed directions and count as hidden too: the test errs towards
hidden only where the opening's solid angle is under about 4 pi / `directions`.

Cost: at most `directions` rays per point, one Embree call per direction for the points still
hidden; most points see out along one of the first few directions, so 20,000 points on a
65,000-face soup take ~0.1-0.3 s on one core.
"""
from __future__ import annotations

import numpy as np

from .raycast import RayCaster


def sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice; deterministic)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def visible_from_outside(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, directions: int = 96,
                         start: float = 1e-5, caster: RayCaster | None = None) -> np.ndarray:
    """(n,) bool: whether each point (on the surface (vertices, faces)) sees out of it along some direction.

    vertices, faces : the mesh, any units, open or closed; points : (n, 3) on or near it.
    directions : rays tried per point (a Fibonacci sphere; the order interleaves hemispheres).
    start : each ray starts this fraction of the bbox diagonal off its point, so the face the
        point lies on does not count as a hit.
    """
    v = np.asarray(vertices, np.float64)
    p = np.asarray(points, np.float64)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    caster = caster or RayCaster(v, np.asarray(faces, np.int64))
    dirs = sphere_directions(directions)
    # interleave: direction k then its antipode, so both sides of a sheet are tried first
    order = np.stack([np.arange(directions // 2), directions - 1 - np.arange(directions // 2)], 1).ravel()
    dirs = dirs[order] if directions % 2 == 0 else dirs
    seen = np.zeros(len(p), bool)
    reach = 2.0 * diag
    for d in dirs:
        todo = np.flatnonzero(~seen)
        if not len(todo):
            break
        o = p[todo] + start * diag * d
        hit = caster.any_hit(o, np.broadcast_to(d, o.shape).copy(), reach)
        seen[todo[~hit]] = True
    return seen
