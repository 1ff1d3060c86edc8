"""Surface samples with normals, and Occupancy-Networks-style query points.

Surface: area-weighted triangle choice, then a uniform point in the triangle by the
square-root barycentric map (Osada et al. 2002); the normal is the face's unit normal,
outward for a consistently wound closed mesh with positive volume. Every random number
comes from the Generator passed in, so a seed gives the same samples everywhere.

Query points follow Occupancy Networks (`sample_mesh.py`), whose meshes are scaled so
the longest bbox side is 1: `uniform` points in the cube of side (1 + padding) x longest
side centred at the bbox centre (padding 0.1), and `near` points = surface samples +
N(0, sigma^2 I) with sigma = 0.01 x longest side (ON's 0.01 in unit-box units).
"""
from __future__ import annotations

import numpy as np


def face_normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (F, 3) and areas (F,) of triangles (F, 3, 3); zero-area faces get a zero normal."""
    cr = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cr, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(norm[:, None] > 0, cr / norm[:, None], 0.0)
    return n, norm / 2.0


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator):
    """Uniform (area-weighted) points on a triangle mesh with their face normals.

    vertices : (V, 3) float
    faces    : (F, 3) int
    Returns points (count, 3) float64, normals (count, 3) float64 unit, face index (count,) int64.
    """
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    normals, area = face_normals(tri)
    total = area.sum()
    if not total > 0:
        raise ValueError("mesh has zero surface area")
    # inverse-CDF face choice: one uniform number per sample, exact area weighting
    cdf = np.cumsum(area) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(tri) - 1)
    face = _skip_zero_area(face, area)
    u = rng.random((count, 2))
    su = np.sqrt(u[:, 0])
    w0, w1, w2 = 1.0 - su, su * (1.0 - u[:, 1]), su * u[:, 1]
    t = tri[face]
    pts = w0[:, None] * t[:, 0] + w1[:, None] * t[:, 1] + w2[:, None] * t[:, 2]
    return pts, normals[face], face


def _skip_zero_area(face: np.ndarray, area: np.ndarray) -> np.ndarray:
    # searchsorted can only land on a zero-area face when a uniform number equals a cdf
    # step exactly; move such samples to the next face with area (there is always one
    # at or after it, since the cdf ends at 1 on a face with area).
    bad = area[face] <= 0
    if bad.any():
        nxt = np.flatnonzero(area > 0)
        face = face.copy()
        face[bad] = nxt[np.minimum(np.searchsorted(nxt, face[bad]), len(nxt) - 1)]
    return face


def query_box(vertices: np.ndarray, padding: float) -> tuple[np.ndarray, float]:
    """The uniform-sample cube: min corner (3,) float64 and side = longest bbox side x (1 + padding)."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    side = float((hi - lo).max()) * (1.0 + padding)
    return (lo + hi) / 2.0 - side / 2.0, side


def uniform_in_cube(count: int, corner: np.ndarray, side: float, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) float64 points uniform in [corner, corner + side]^3."""
    return corner + side * rng.random((count, 3))


def near_surface(surface_points: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Surface points (m, 3) jittered by isotropic gaussian noise of std `sigma` per axis."""
    return surface_points + sigma * rng.standard_normal(surface_points.shape)


def farthest_point_order(points: np.ndarray, k: int, first: int | None = None) -> np.ndarray:
    """Indices of k rows of `points` (n, d) far apart, by farthest-point sampling from row `first`
    (default: the row farthest from the centroid, so the choice depends on the points alone).
    Returns (min(k, n),) int; all rows, in order, when n <= k; none when k <= 0."""
    pts = np.asarray(points, np.float64)
    n = len(pts)
    if k <= 0:
        return np.zeros(0, int)
    if n <= k:
        return np.arange(n)
    if first is None:
        first = int(np.argmax(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
    chosen = [first]
    d = np.linalg.norm(pts - pts[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(pts - pts[i], axis=1))
    return np.array(chosen)
