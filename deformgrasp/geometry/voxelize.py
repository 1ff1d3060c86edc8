"""Solid occupancy grids of a closed mesh in a documented cube.

The cube: centred at the centre of the mesh's axis-aligned bounding box (the object
origin, by the object-frame rule), side = longest bbox side x (1 + padding). With
n voxels per side, pitch = side / n and origin = the cube's minimum corner. Voxel
(i, j, k) covers [origin + pitch*(i, j, k), origin + pitch*(i+1, j+1, k+1)], so its
centre is origin + pitch*((i, j, k) + 0.5) -- the binvox convention with
translate = origin and scale = side.

A voxel is occupied when the closed voxel cube meets the closed solid: its centre is
inside the mesh, or the surface passes through it (solid + surface). This is a
conservative voxelization: every point of the solid lies in an occupied voxel, so thin
parts (handles, blades) survive at 32^3, and the result does not depend on how ray
tests treat points lying exactly on the surface: any such voxel is a surface voxel.

Centres are classified by scanline parity: one ray per (i, j) column along +z, all
columns in one Embree call per hit depth. Surface voxels come from an exact
triangle/box separating-axis test on every (triangle, voxel) pair whose boxes overlap.
"""
from __future__ import annotations

import numpy as np

from .inside import contains, line_hits

# Columns are cast this far (in pitches) off the voxel centres in x and y so that they
# do not run exactly along the edges of axis-aligned or grid-built meshes. Any voxel
# whose label could change by the shift has the surface within it, so the result is
# unchanged (see the module docstring).
_COLUMN_JITTER = np.array([1.3e-4, 0.7e-4])
# Voxel boxes are grown by this fraction of a pitch in the surface test, so a triangle
# lying exactly on a voxel face marks both neighbours (conservative, float-safe).
_BOX_GROW = 1e-6
_PAIR_CHUNK = 1 << 19


def cube(vertices: np.ndarray, padding: float) -> tuple[np.ndarray, float]:
    """The voxel cube of a mesh.

    vertices : (V, 3) float
    padding  : fraction of the longest bbox side added to the cube side (0.05 = 2.5% per face)
    Returns origin (3,) float64, the cube's minimum corner, and side (float), in the
    vertices' units.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    side = float((hi - lo).max()) * (1.0 + padding)
    if not side > 0:
        raise ValueError("mesh has zero extent")
    return (lo + hi) / 2.0 - side / 2.0, side


def centres(n: int, origin: np.ndarray, pitch: float) -> np.ndarray:
    """(n,) coordinates of voxel centres along one axis: origin + pitch*(i + 0.5)."""
    return origin + pitch * (np.arange(n) + 0.5)


def solid_voxels(mesh, origin: np.ndarray, pitch: float, n: int) -> np.ndarray:
    """Voxels whose centre is inside a closed mesh, by scanline parity along +z.

    mesh : trimesh.Trimesh, watertight
    Returns (n, n, n) bool indexed [i, j, k] = [x, y, z].
    """
    origin = np.asarray(origin, dtype=np.float64)
    xs = centres(n, origin[0], pitch) + _COLUMN_JITTER[0] * pitch
    ys = centres(n, origin[1], pitch) + _COLUMN_JITTER[1] * pitch
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    z0 = origin[2] - pitch  # start below the cube, outside the mesh
    origins = np.column_stack([gx.ravel(), gy.ravel(), np.full(n * n, z0)])
    dirs = np.tile([0.0, 0.0, 1.0], (n * n, 1))
    idx, t = line_hits(mesh, origins, dirs)
    # Each hit flips the parity of every centre above it: mark the first centre above
    # the hit, then a running sum along z gives the crossing count below each centre.
    first_above = np.clip(np.ceil((z0 + t - origin[2]) / pitch - 0.5), 0, n).astype(np.int64)
    flips = np.zeros((n * n, n + 1), dtype=np.int32)
    np.add.at(flips, (idx, first_above), 1)
    solid = (np.cumsum(flips, axis=1)[:, :n] % 2 == 1)
    # A column crossed an odd number of times grazed an edge: redo its centres with the
    # oblique-ray test, which retries along other directions.
    bad = np.flatnonzero(np.bincount(idx, minlength=n * n) % 2 == 1)
    if len(bad):
        zs = centres(n, origin[2], pitch)
        pts = np.column_stack([np.repeat(gx.ravel()[bad], n), np.repeat(gy.ravel()[bad], n), np.tile(zs, len(bad))])
        solid[bad] = contains(mesh, pts).reshape(len(bad), n)
    return solid.reshape(n, n, n)


def _tri_box_overlap(v0: np.ndarray, v1: np.ndarray, v2: np.ndarray, half: float) -> np.ndarray:
    """Separating-axis test (Akenine-Moller) of triangles against cubes centred at the origin.

    v0, v1, v2 : (P, 3) float64, triangle vertices relative to each cube's centre
    half       : cube half side
    Returns (P,) bool, True where the closed triangle meets the closed cube.
    """
    x = [v0[:, 0], v1[:, 0], v2[:, 0]]
    y = [v0[:, 1], v1[:, 1], v2[:, 1]]
    z = [v0[:, 2], v1[:, 2], v2[:, 2]]

    def apart(p0, p1, p2, r):  # the three projections all beyond +-r
        lo = np.minimum(np.minimum(p0, p1), p2)
        hi = np.maximum(np.maximum(p0, p1), p2)
        return (lo > r) | (hi < -r)

    # 1) the cube's face normals: the triangle's bounding box against the cube
    sep = apart(*x, half) | apart(*y, half) | apart(*z, half)
    # 2) the triangle's plane
    n = np.cross(v1 - v0, v2 - v0)
    sep |= np.abs((n * v0).sum(axis=1)) > half * np.abs(n).sum(axis=1)
    # 3) the nine axes (cube axis) x (triangle edge); for axis x cross e = (0, -ez, ey)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ex, ey, ez = x[b] - x[a], y[b] - y[a], z[b] - z[a]
        aex, aey, aez = np.abs(ex), np.abs(ey), np.abs(ez)
        sep |= apart(*(ey * zz - ez * yy for yy, zz in zip(y, z)), half * (aey + aez))  # x cross e
        sep |= apart(*(ez * xx - ex * zz for xx, zz in zip(x, z)), half * (aex + aez))  # y cross e
        sep |= apart(*(ex * yy - ey * xx for xx, yy in zip(x, y)), half * (aex + aey))  # z cross e
    return ~sep


def surface_voxels(triangles: np.ndarray, origin: np.ndarray, pitch: float, n: int) -> np.ndarray:
    """Voxels the surface passes through (exact triangle/box overlap, float-safe).

    triangles : (F, 3, 3) float64
    Returns (n, n, n) bool indexed [x, y, z].
    """
    tri = np.asarray(triangles, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    out = np.zeros(n * n * n, dtype=bool)
    g = _BOX_GROW
    lo = np.clip(np.floor((tri.min(axis=1) - origin) / pitch - g), 0, n - 1).astype(np.int64)
    hi = np.clip(np.floor((tri.max(axis=1) - origin) / pitch + g), 0, n - 1).astype(np.int64)
    size = hi - lo + 1
    # A triangle whose voxel range is a line of voxels (at most one axis longer than 1)
    # meets every voxel of it: it is connected and spans the range along that axis.
    # Only the others need the separating-axis test (most triangles of dense meshes
    # are in the first group).
    line = (size > 1).sum(axis=1) <= 1
    count = size.prod(axis=1)
    half = pitch * (0.5 + g)
    ends = np.cumsum(count)
    a = 0
    while a < len(tri):  # (triangle, voxel) pairs, chunked by whole triangles for memory
        base = ends[a - 1] if a else 0
        b = max(a + 1, int(np.searchsorted(ends, base + _PAIR_CHUNK, side="right")))
        c = count[a:b]
        ti = np.repeat(np.arange(a, b), c)
        local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        sy, sz = size[ti, 1], size[ti, 2]
        ijk = lo[ti] + np.column_stack([local // (sy * sz), (local // sz) % sy, local % sz])
        test = ~line[ti]
        if test.any():
            t3 = tri[ti[test]]
            centre = origin + pitch * (ijk[test] + 0.5)
            hit = np.ones(len(ti), dtype=bool)
            hit[test] = _tri_box_overlap(t3[:, 0] - centre, t3[:, 1] - centre, t3[:, 2] - centre, half)
            ijk = ijk[hit]
        out[(ijk[:, 0] * n + ijk[:, 1]) * n + ijk[:, 2]] = True
        a = b
    return out.reshape(n, n, n)


def voxelize(mesh, resolution: int, padding: float = 0.05):
    """Solid + surface occupancy of a closed mesh in its documented cube.

    mesh       : trimesh.Trimesh, watertight
    resolution : n, voxels per cube side
    padding    : see `cube`
    Returns occ (n, n, n) bool indexed [i, j, k] = [x, y, z], origin (3,) float64 (the
    cube's min corner), pitch (float).
    """
    n = int(resolution)
    origin, side = cube(mesh.vertices, padding)
    pitch = side / n
    occ = solid_voxels(mesh, origin, pitch, n)
    occ |= surface_voxels(mesh.triangles, origin, pitch, n)
    return occ, origin, pitch


def pack(occ: np.ndarray) -> bytes:
    """(n, n, n) bool -> bytes: np.packbits of the C-order (x slowest, z fastest) flat grid, MSB first."""
    return np.packbits(np.ascontiguousarray(occ, dtype=bool).reshape(-1), bitorder="big").tobytes()


def unpack_bits(data: bytes, n: int) -> np.ndarray:
    """Inverse of `pack`: bytes -> (n, n, n) bool indexed [x, y, z]."""
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=n ** 3, bitorder="big")
    return bits.astype(bool).reshape(n, n, n)


def unpack(row: dict):
    """A `voxels` row -> (occ (n, n, n) bool indexed [x, y, z], origin (3,) float64, pitch float)."""
    n = int(row["resolution"])
    return unpack_bits(row["occupancy"], n), np.asarray(row["origin"], dtype=np.float64), float(row["pitch"])


def voxel_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two same-shape boolean grids (1.0 when both are empty)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"grids differ in shape: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def voxel_of(points: np.ndarray, origin: np.ndarray, pitch: float, n: int):
    """Voxel index (m, 3) int64 of each point and a mask (m,) of points inside the cube."""
    ijk = np.floor((np.asarray(points, dtype=np.float64) - origin) / pitch).astype(np.int64)
    return ijk, np.all((ijk >= 0) & (ijk < n), axis=1)
