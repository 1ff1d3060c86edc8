"""Unsigned distance from points to a triangle mesh: exact through voxel lists, or through a k-d tree of samples.

Owns the two distance structures the flood fill uses (`VoxelTriangles`, exact, for meshes
with few triangles per cell; `SurfaceDistance`, lattice samples in a k-d tree, for dense
ones), the exact distance of scattered points (`mesh_distance`, libigl's AABB tree, for the
fidelity figures), the exact point-triangle distance, and the node grid they share. Knows
nothing of what the distances are for.
"""
from __future__ import annotations

import os

import numpy as np


def mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact unsigned distance (n,) from points (n, 3) to the triangle mesh (vertices, faces).

    libigl's `point_mesh_squared_distance` (an AABB tree over the triangles): exact, unlike
    `SurfaceDistance`, and 4-5x cheaper than it for 20,000 points on a mesh of a few thousand
    faces (about the same at 1M faces, where building either structure dominates). Degenerate
    triangles count as their segment or point.
    """
    # A pipeline worker is one core; libigl would otherwise start a thread per core in each worker.
    os.environ.setdefault("IGL_NUM_THREADS", "1")
    import igl

    p = np.ascontiguousarray(points, dtype=np.float64)
    if not len(p):
        return np.zeros(0)
    d2, _, _ = igl.point_mesh_squared_distance(p, np.ascontiguousarray(vertices, dtype=np.float64),
                                               np.ascontiguousarray(faces, dtype=np.int64))
    return np.sqrt(np.maximum(d2, 0.0))


def sample_lattice(triangles: np.ndarray, spacing: float):
    """Deterministic surface samples no farther than 0.58 * spacing from any surface point.

    triangles : (m, 3, 3) float
    Returns points (k, 3) float64 and tri (k,) int64, the triangle each point lies on.
    Each triangle is cut into n^2 similar pieces (n = ceil(longest edge / spacing), so no
    piece edge exceeds `spacing`) and the pieces' centroids are the samples; a tiny
    triangle gives one. Slivers, for which n^2 would far exceed what their area needs,
    are first halved at their longest edge, so the count follows area, not edge length.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    ids = np.arange(len(tri))
    keep_t, keep_i, keep_n = [], [], []
    while len(tri):
        e = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edge k runs from corner k to k+1
        n = np.ceil(e.max(axis=1) / spacing)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        # n^2 pieces against the ~area / (0.43 spacing^2) equilateral ones it needs
        sliver = n * n > 2.0 * np.maximum(1.0, 2.3 * area / spacing**2)
        keep_t.append(tri[~sliver]), keep_i.append(ids[~sliver]), keep_n.append(n[~sliver])
        t, k = tri[sliver], e[sliver].argmax(axis=1)
        rows = np.arange(len(t))
        a, b, c = t[rows, k], t[rows, (k + 1) % 3], t[rows, (k + 2) % 3]
        mid = 0.5 * (a + b)
        tri = np.concatenate([np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
        ids = np.concatenate([ids[sliver], ids[sliver]])
    tri, ids, n = np.concatenate(keep_t), np.concatenate(keep_i), np.concatenate(keep_n)
    n_div = np.maximum(1, n).astype(np.int64)
    pts, out_ids = [], []
    for n in np.unique(n_div):
        sel = np.nonzero(n_div == n)[0]
        # Barycentric (a, b) of the centroids of the "up" and "down" pieces.
        i, j = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 1)
        k = (i + j) <= n - 2
        ab = np.concatenate([np.stack([i + 1 / 3, j + 1 / 3], 1), np.stack([i[k] + 2 / 3, j[k] + 2 / 3], 1)]) / n
        t = tri[sel]
        p = (t[:, None, 0] + ab[None, :, 0, None] * (t[:, None, 1] - t[:, None, 0])
             + ab[None, :, 1, None] * (t[:, None, 2] - t[:, None, 0]))
        pts.append(p.reshape(-1, 3))
        out_ids.append(np.repeat(ids[sel], len(ab)))
    p, t = np.concatenate(pts), np.concatenate(out_ids)
    order = np.argsort(t, kind="stable")  # group by source triangle, independent of the grouping above
    return p[order], t[order]


class SurfaceDistance:
    """Unsigned distance to a triangle mesh through a k-d tree of lattice samples.

    The k nearest samples name candidate triangles; the exact closest point on the best
    of them is returned. A distance is exact when a candidate is the closest triangle,
    and otherwise over by at most 0.58 * spacing.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float):
        from scipy.spatial import cKDTree

        self.triangles = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        self.samples, self.sample_tri = sample_lattice(self.triangles, spacing)
        self.tree = cKDTree(self.samples, balanced_tree=False, compact_nodes=False)

    def closest(self, points: np.ndarray, k: int = 1, bound: float = np.inf):
        """points : (n, 3) -> closest points (n, 3), distances (n,), triangle ids (n,).

        k : candidate triangles tried per point (from its k nearest samples).
        bound : points with no sample within it get distance inf (and triangle -1); a
                finite bound makes far points cheap, which the grid queries rely on.
        """
        import trimesh

        points = np.asarray(points, dtype=np.float64)
        k = min(k, len(self.samples))
        _, idx = self.tree.query(points, k=k, distance_upper_bound=bound)
        idx = np.asarray(idx).reshape(len(points), k)
        hit = idx[:, 0] < len(self.samples)
        idx = np.where(idx < len(self.samples), idx, idx[:, :1])  # a missing k-th neighbour: reuse the first
        if not hit.all():
            p, d, t = (np.full((len(points), 3), np.nan), np.full(len(points), np.inf),
                       np.full(len(points), -1, np.int64))
            if hit.any():
                p[hit], d[hit], t[hit] = self.closest(points[hit], k=k)
            return p, d, t
        best_p = best_d = best_t = None
        for c in range(k):
            t = self.sample_tri[idx[:, c]]
            p = trimesh.triangles.closest_point(self.triangles[t], points)
            d = np.linalg.norm(points - p, axis=1)
            if best_d is None:
                best_p, best_d, best_t = p, d, t
            else:
                better = d < best_d
                best_p[better], best_d[better], best_t[better] = p[better], d[better], t[better]
        return best_p, best_d, best_t


class VoxelTriangles:
    """Exact unsigned distance near a triangle mesh through the grid voxels each triangle touches.

    triangles : (m, 3, 3) float in the input's units; origin (3,), pitch : the grid
    (node (i, j, k) is at origin + (i, j, k) * pitch, voxel (i, j, k) spans nodes i..i+1);
    vox_shape : voxels per axis. Every voxel a triangle meets is listed for it
    (conservatively: its plane crosses the voxel within the triangle's bbox, after long
    triangles are cut to pieces of at most `max_piece` cells), so a point whose closest
    surface point lies within the voxels searched gets its exact distance. Best for
    meshes with few triangles per voxel (`per_voxel`), i.e. most CAD-like sources.
    """

    def __init__(self, triangles: np.ndarray, origin: np.ndarray, pitch: float, vox_shape, max_piece: float = 4.0):
        self.origin, self.pitch = np.asarray(origin, np.float64), float(pitch)
        self.vox_shape = tuple(int(s) for s in vox_shape)
        self.tri = (np.asarray(triangles, np.float64) - self.origin) / self.pitch  # grid units
        self.n_tri = len(self.tri)
        flat, tid = _voxel_pairs(self.tri, self.vox_shape, max_piece)
        key = _unique(flat * self.n_tri + tid)  # sorted by voxel, then triangle
        self.pair_vox, self.pair_tri = key // self.n_tri, key % self.n_tri
        first = np.r_[True, self.pair_vox[1:] != self.pair_vox[:-1]] if len(key) else np.zeros(0, bool)
        self.voxels, self.starts = self.pair_vox[first], np.flatnonzero(first)
        self.ends = np.append(self.starts[1:], len(self.pair_vox))

    @property
    def per_voxel(self) -> float:
        """Mean number of triangles per touched voxel."""
        return len(self.pair_vox) / max(1, len(self.voxels))

    def node_distances(self, shape):
        """Distances (input units) and nearest triangles on the node grid `shape`.

        Returns d (shape) float64, exact at every corner of a touched voxel and inf elsewhere
        (those nodes are at least one pitch from the surface), and tri (shape) int64, the
        nearest triangle there (-1 elsewhere).
        """
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        vx = np.stack(np.unravel_index(self.pair_vox, self.vox_shape), 1)
        nflat = np.ravel_multi_index((vx[:, None, :] + corners[None]).reshape(-1, 3).T, shape)
        key = _unique(nflat * self.n_tri + np.repeat(self.pair_tri, 8))
        nflat, tid = key // self.n_tri, key % self.n_tri
        p = np.stack(np.unravel_index(nflat, shape), 1).astype(np.float64)
        d = np.linalg.norm(p - closest_on_triangles(p, self.tri[tid]), axis=1) * self.pitch
        grid = np.full(int(np.prod(shape)), np.inf)
        np.minimum.at(grid, nflat, d)
        tri = np.full(len(grid), -1, np.int64)
        win = d == grid[nflat]
        tri[nflat[win][::-1]] = tid[win][::-1]  # ties: the lowest triangle id (first write of the reversed order is last)
        return grid.reshape(shape), tri.reshape(shape)

    def distance_to(self, points: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """Exact distances (input units) from points (n, 3) to given triangles (n,) int."""
        g = (np.asarray(points, np.float64) - self.origin) / self.pitch
        return np.linalg.norm(g - closest_on_triangles(g, self.tri[tri]), axis=1) * self.pitch

    def _closest_within(self, g: np.ndarray, reach: int):
        """Grid-unit points (n, 3) -> closest points, distances, triangles; exact where d < reach cells."""
        n = len(g)
        r = np.arange(-reach, reach + 1)
        off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        c = np.floor(g).astype(np.int64)[:, None, :] + off[None]
        ok = ((c >= 0) & (c < np.array(self.vox_shape))).all(-1)
        pid = np.broadcast_to(np.arange(n)[:, None], ok.shape)[ok]
        flat = np.ravel_multi_index(c[ok].T, self.vox_shape)
        pos = np.minimum(np.searchsorted(self.voxels, flat), len(self.voxels) - 1)
        hit = self.voxels[pos] == flat
        pid, pos = pid[hit], pos[hit]
        cnt = self.ends[pos] - self.starts[pos]
        rep = np.repeat(np.arange(len(pos)), cnt)
        idx = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + self.starts[pos][rep]
        key = _unique(pid[rep] * self.n_tri + self.pair_tri[idx])
        pid, tid = key // self.n_tri, key % self.n_tri
        q = closest_on_triangles(g[pid], self.tri[tid])
        d = np.linalg.norm(g[pid] - q, axis=1)
        order = np.lexsort((d, pid))  # per point, nearest first (ties: lower triangle id)
        first = order[np.r_[True, pid[order][1:] != pid[order][:-1]]] if len(order) else order
        out_q, out_d, out_t = np.full((n, 3), np.nan), np.full(n, np.inf), np.full(n, -1, np.int64)
        out_q[pid[first]], out_d[pid[first]], out_t[pid[first]] = q[first], d[first], tid[first]
        far = out_d >= reach
        out_q[far], out_d[far], out_t[far] = np.nan, np.inf, -1
        return out_q, out_d, out_t

    def closest(self, points: np.ndarray, bound: float = np.inf):
        """points (n, 3) -> closest points (n, 3), distances (n,), triangle ids (n,), input units.

        Exact for every point whose distance is under `bound` (searched in growing voxel
        blocks up to it); points beyond get distance inf, triangle -1 and NaN points.
        """
        g = (np.asarray(points, np.float64) - self.origin) / self.pitch
        n = len(g)
        q, d, t = np.full((n, 3), np.nan), np.full(n, np.inf), np.full(n, -1, np.int64)
        todo = np.arange(n)
        limit = bound / self.pitch
        reach = 1
        while len(todo) and len(self.voxels):
            qq, dd, tt = self._closest_within(g[todo], reach)
            done = np.isfinite(dd)
            q[todo[done]], d[todo[done]], t[todo[done]] = qq[done], dd[done], tt[done]
            todo = todo[~done]
            if reach >= limit:
                break
            reach = int(min(2 * reach, np.ceil(limit)))
        far = d * self.pitch >= bound
        q[far], d[far], t[far] = np.nan, np.inf, -1
        return q * self.pitch + self.origin, d * self.pitch, t


def _unique(x: np.ndarray) -> np.ndarray:
    """Sorted distinct values of a 1-D int array (a sort and a mask: numpy's hash-based
    `unique` is several times slower on these arrays)."""
    x = np.sort(x)
    return x[np.r_[True, x[1:] != x[:-1]]] if len(x) else x


def _voxel_pairs(tri: np.ndarray, vox_shape, max_piece: float):
    """(voxel flat ids, triangle ids), with repeats, of the voxels each triangle may touch.

    tri : (m, 3, 3) in grid units. Conservative: a voxel the triangle meets is always listed.
    """
    pieces, ids = [], []
    t, i = tri, np.arange(len(tri))
    while len(t):  # halve at the longest edge until every piece is short (bbox of a few voxels)
        e = t[:, [1, 2, 0]] - t
        e2 = np.einsum("ijk,ijk->ij", e, e)
        k = e2.argmax(axis=1)
        long = e2[np.arange(len(t)), k] > max_piece * max_piece
        pieces.append(t[~long]), ids.append(i[~long])
        t, k, i = t[long], k[long], i[long]
        rows = np.arange(len(t))
        a, b, c = t[rows, k], t[rows, (k + 1) % 3], t[rows, (k + 2) % 3]
        mid = 0.5 * (a + b)
        t = np.concatenate([np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
        i = np.concatenate([i, i])
    t, i = np.concatenate(pieces), np.concatenate(ids)
    top = np.array(vox_shape) - 1
    lo = np.clip(np.floor(t.min(axis=1)).astype(np.int64), 0, top)
    hi = np.clip(np.floor(t.max(axis=1)).astype(np.int64), 0, top)
    s = hi - lo + 1
    cnt = s.prod(axis=1)
    rep = np.repeat(np.arange(len(t)), cnt)
    local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    sy, sz = s[rep, 1], s[rep, 2]
    vox = lo[rep] + np.stack([local // (sy * sz), (local // sz) % sy, local % sz], 1)
    # The plane must cross the voxel: |n . (centre - a)| <= half the voxel's extent along n.
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.where(nn > 0, nn, 1.0)
    reach = 0.5 * np.abs(n).sum(axis=1) * (1 + 1e-9) + 1e-9
    keep = np.abs(np.einsum("ij,ij->i", vox + 0.5 - t[rep, 0], n[rep])) <= reach[rep]
    vox = vox[keep]
    return np.ravel_multi_index(vox.T, vox_shape), i[rep[keep]]


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest point of each triangle to each point (Ericson's Voronoi regions), exact.

    p : (n, 3) float, tri : (n, 3, 3) float -> (n, 3) float64
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        den = va + vb + vc
        q = a + ab * (vb / den)[:, None] + ac * (vc / den)[:, None]  # inside the face
        t_ab, t_ac = d1 / (d1 - d3), d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    # Later regions win; vertex regions last (they take precedence, as in Ericson's cascade).
    q = np.where(((va <= 0) & (d4 >= d3) & (d5 >= d6))[:, None], b + (c - b) * t_bc[:, None], q)
    q = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[:, None], a + ac * t_ac[:, None], q)
    q = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[:, None], a + ab * t_ab[:, None], q)
    q = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, q)
    bad = ~np.isfinite(q).all(axis=1)
    if bad.any():  # a (near-)degenerate triangle: the nearest point of its three edges
        best = np.full(int(bad.sum()), np.inf)
        pb, out = p[bad], q[bad]
        for u, v in ((a, b), (b, c), (c, a)):
            u, e = u[bad], v[bad] - u[bad]
            ee = np.einsum("ij,ij->i", e, e)
            s = np.clip(np.einsum("ij,ij->i", pb - u, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
            x = u + e * s[:, None]
            dx = np.linalg.norm(pb - x, axis=1)
            better = dx < best
            out[better], best[better] = x[better], dx[better]
        q[bad] = out
    return q


# --------------------------------------------------------------------- the conversion

def node_grid(lo: np.ndarray, hi: np.ndarray, pitch: float, pad: int = 3):
    """Node grid around the bbox: origin (3,) and node counts (3,); `pad` free nodes beyond it."""
    origin = np.asarray(lo, np.float64) - pad * pitch
    shape = tuple(int(s) for s in np.ceil((np.asarray(hi) - lo) / pitch).astype(int) + 2 * pad + 1)
    return origin, shape


def surface_distance(vertices: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray, pitch: float,
                     sample_spacing: float = 0.7, dense: float = 0.2):
    """The distance structure for the grid of `pitch` over (lo, hi).

    `VoxelTriangles` (exact, no samples) when the mesh has at most `dense` triangles per
    cell² of surface; else `SurfaceDistance` on lattice samples `sample_spacing` cells apart,
    whose k-d tree is cheaper when many small triangles share each voxel.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if len(f) * pitch * pitch <= dense * area:
        origin, shape = node_grid(lo, hi, pitch)
        return VoxelTriangles(tri, origin, pitch, tuple(s - 1 for s in shape))
    return SurfaceDistance(v, f, sample_spacing * pitch)


def closest_points(dist, points: np.ndarray, bound: float):
    """closest points, distances, triangles from either distance structure (inf beyond `bound`)."""
    if isinstance(dist, VoxelTriangles):
        return dist.closest(points, bound=bound)
    return dist.closest(points, k=2, bound=bound)
