"""Watertight conversion: any triangle soup in, a closed, consistently wound volume out.

Owns the algorithm and its checks; knows nothing of rows, files or recipes (the
`watertight` stage is the glue). All arrays are in the source's own units and axes.

Method (unsigned distance + flood fill, in the spirit of ManifoldPlus):
1. Clean: merge duplicate vertices, drop zero-area and duplicate faces. If the result
   already is a volume (`check_volume` finds nothing; winding is repaired first when the
   mesh is closed) it is kept as is: method ``already_closed`` (``closed_union`` when
   several closed bodies overlap and are unioned by manifold3d to remove the overlap).
2. Otherwise build a grid of pitch h = longest side / `resolution`, compute the exact
   unsigned distance d to the input surface on the grid nodes near it, and flood the
   nodes with d > r (r = `barrier` * h) from the padded border: that is "outside".
   Distances come from `VoxelTriangles` (each triangle listed in the voxels it meets;
   exact point-triangle distances to the triangles of a node's 8 voxels, no samples)
   for meshes with few triangles per cell², else from `SurfaceDistance` (a k-d tree of
   surface samples naming candidate triangles), which is cheaper for dense meshes.
   Winding numbers and ray parity are never used, so open surfaces, single-sided sheets,
   inconsistent winding, loose parts, internal faces and self-intersections all work:
   every node the flood cannot reach is inside.
3. Marching cubes of the field (d - r outside, <0 elsewhere) gives the closed offset
   surface at distance r; it is decimated to `max_faces` when over, then each vertex is
   moved back to its closest surface point plus `half_thickness` * h along the way it
   came, so a thin sheet becomes a solid 2 * half_thickness * h thick instead of
   vanishing, and the fidelity of a closed shape is that of the projection.
Every result is re-validated (trimesh `is_volume` and manifold3d, `check_volume`, once
per attempt); when decimation or projection breaks it the step is relaxed, and a
coarser grid is the last resort.

Cost at 128 (one core): 0.2-0.6 s for most sources (benchmarks/bench_geometry_watertight.py);
the distance band is O(surface cells x triangles per voxel), marching cubes and the flood
are O(grid), decimation O(marching-cubes faces).
"""
from __future__ import annotations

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
    import manifold3d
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


def _manifold_ok(v: np.ndarray, f: np.ndarray):
    """The cheap check for big intermediate meshes: manifold3d accepts it; returns it or None."""
    import manifold3d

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
    v, f = _tidy(v, f, winding)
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


# ---------------------------------------------------------------------- surface samples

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

def _grid(lo: np.ndarray, hi: np.ndarray, pitch: float, pad: int = 3):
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
        origin, shape = _grid(lo, hi, pitch)
        return VoxelTriangles(tri, origin, pitch, tuple(s - 1 for s in shape))
    return SurfaceDistance(v, f, sample_spacing * pitch)


def _closest(dist, points: np.ndarray, bound: float):
    """closest points, distances, triangles from either distance structure (inf beyond `bound`)."""
    if isinstance(dist, VoxelTriangles):
        return dist.closest(points, bound=bound)
    return dist.closest(points, k=2, bound=bound)


def offset_surface(dist, lo: np.ndarray, hi: np.ndarray, pitch: float, barrier: float):
    """Closed surface at distance barrier * pitch outside the input, by flood fill.

    dist : `VoxelTriangles` on this grid or `SurfaceDistance` (see `surface_distance`);
    lo, hi : (3,) the input's bounds; pitch : grid cell size.
    Returns vertices (n, 3) float64, faces (m, 3) int64 (marching cubes, wound outward).
    """
    from scipy import ndimage
    from skimage.measure import marching_cubes

    r = barrier * pitch
    origin, shape = _grid(lo, hi, pitch)
    if isinstance(dist, VoxelTriangles):
        # Band: the corners of every voxel a triangle meets, with exact distances. A node
        # off it has no surface in its 8 voxels, so it is over one pitch > r away: free.
        d, nearest = dist.node_distances(shape)
        band = np.isfinite(d)
    else:
        # Band: the 8 corner nodes of every voxel holding a sample. A node off the band is
        # over one pitch from every sample along some axis, so (samples being within
        # 0.58 * spacing < (1 - barrier) * pitch of the surface) it is farther than r: free.
        cell = np.floor((dist.samples - origin) / pitch).astype(np.int64)
        band = np.zeros(shape, dtype=bool)
        band[cell[:, 0], cell[:, 1], cell[:, 2]] = True
        band[1:] |= band[:-1]
        band[:, 1:] |= band[:, :-1]
        band[:, :, 1:] |= band[:, :, :-1]
        d = np.full(shape, np.inf)
        d[band] = dist.closest(origin + np.argwhere(band) * pitch, k=2, bound=2 * pitch)[1]
    # 6-connected flood of the free nodes from the border: what it reaches is outside.
    labels, _ = ndimage.label(d > r)
    outside = labels == labels[0, 0, 0]
    inside = ~outside
    # Outside nodes next to the inside carry the surface; they need true distances too.
    near_inside = ndimage.binary_dilation(inside)  # 6-neighbours; the pad keeps the border free
    front = outside & ~band & near_inside
    if front.any() and isinstance(dist, VoxelTriangles):
        # Off the band, so at least one pitch away; the nearest triangles of its (band)
        # neighbours give the distance (exact unless the nearest is none of theirs, then
        # over by less than the neighbour's; clipped at 2 pitch below anyway).
        idx = np.argwhere(front)
        best = np.full(len(idx), np.inf)
        for ax in range(3):
            for step in (-1, 1):
                nb = idx.copy()
                nb[:, ax] += step
                t = nearest[nb[:, 0], nb[:, 1], nb[:, 2]]
                ok = t >= 0
                if ok.any():
                    dd = dist.distance_to(origin + idx[ok] * pitch, t[ok])
                    best[ok] = np.minimum(best[ok], dd)
        d[front] = np.maximum(best, pitch)
    elif front.any():
        d[front] = _closest(dist, origin + np.argwhere(front) * pitch, 3 * pitch)[1]
    d = np.minimum(d, 2.0 * pitch)
    # Outside: d - r > 0. Everywhere else strictly negative, so no value sits on the level.
    phi = np.where(outside, d - r, -np.abs(d - r) - 1e-3 * pitch).astype(np.float32)
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(pitch, pitch, pitch),
                                        gradient_direction="descent", allow_degenerate=False)
    return verts.astype(np.float64) + origin, faces.astype(np.int64)


def _quadric(vertices, faces, max_faces: int):
    """fast_simplification to ~max_faces, unchecked (it does not promise a closed result)."""
    import fast_simplification

    dv, df = fast_simplification.simplify(np.ascontiguousarray(vertices, dtype=np.float64),
                                          np.ascontiguousarray(faces, dtype=np.int32),
                                          target_count=int(max_faces), agg=7.0)
    return np.asarray(dv, np.float64), np.asarray(df, np.int64)


def _manifold_simplify(vertices, faces, max_faces: int, pitch: float):
    """manifold3d's topology-safe simplify with a growing tolerance (cells); unchecked, or None."""
    man = _manifold_ok(vertices, faces)
    if man is None:
        return None
    for tol in (0.25, 0.5, 1.0):  # in cells: manifold3d keeps topology, so only the count can fail
        s = man.simplify(tol * pitch)
        if s.num_tri() <= max_faces * 1.05:
            out = s.to_mesh()  # not _tidy: manifold3d may keep distinct vertices at one point
            return np.asarray(out.vert_properties, np.float64)[:, :3], np.asarray(out.tri_verts, np.int64)
    return None


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int, pitch: float):
    """At most ~max_faces faces, still a valid solid; (n, 3), (m, 3) -> (n', 3), (m', 3).

    Quadric decimation (fast_simplification) does not promise to keep a mesh closed, so
    its result is re-validated; then manifold3d's topology-safe `simplify` is tried with a
    growing tolerance (pitch: the grid cell size, the scale of detail worth keeping).
    None when all fail.
    """
    dv, df = _quadric(vertices, faces, max_faces)
    if len(df) <= max_faces * 1.05 and not check_volume(dv, df):
        return dv, df
    out = _manifold_simplify(vertices, faces, max_faces, pitch)
    return out if out is not None and not check_volume(*out) else None


def _face_normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n


def project_back(vertices: np.ndarray, faces: np.ndarray, dist, offset: float, rounds: int = 3):
    """Move offset-surface vertices to closest surface point + `offset` along their way back.

    vertices : (n, 3) on the offset surface; faces : (m, 3); dist : `VoxelTriangles` or
    `SurfaceDistance`. Returns (n, 3) float64 and the number of vertices that had to stay
    partly out because moving them fully would flip a face (folds at sharp concave features).
    """
    p, d, _ = dist.closest(vertices, bound=8 * offset + 4 * np.ptp(vertices, axis=0).max() / 128)
    found = np.isfinite(d) & (d > 0)
    unit = (vertices - p) / np.where(found, d, 1.0)[:, None]
    target = np.where(found[:, None], p + unit * np.minimum(d, offset)[:, None], vertices)
    alpha = np.ones(len(vertices))
    n0 = _face_normals(vertices, faces)
    for i in range(rounds):
        v = vertices + alpha[:, None] * (target - vertices)
        flipped = np.einsum("ij,ij->i", n0, _face_normals(v, faces)) <= 0
        if not flipped.any():
            return v, int((alpha < 1).sum())
        bad = np.unique(faces[flipped])
        alpha[bad] = alpha[bad] * 0.5 if i < rounds - 1 else 0.0  # halve, and at last give up
    return vertices + alpha[:, None] * (target - vertices), int((alpha < 1).sum())


def _finish(ov: np.ndarray, of: np.ndarray, dist, pitch: float, max_faces: int, half_thickness: float):
    """The offset surface within the face budget and moved back, or (None, problems).

    Tries, in order and only as far as needed: the marching-cubes mesh itself (when within
    budget), else quadric decimation, else manifold3d's simplify. Each is moved back
    (`project_back`) and checked once with `check_volume`; if the moved mesh fails, the
    unmoved one is checked (moving keeps topology; this guards float32 rounding).
    Returns ((vertices, faces, moved_back_partly) or None, problems).
    """
    def candidates():
        if len(of) <= max_faces:
            yield ov, of
            return
        dv, df = _quadric(ov, of, max_faces)
        if len(df) <= max_faces * 1.05:
            yield dv, df
        out = _manifold_simplify(ov, of, max_faces, pitch)
        if out is not None:
            yield out

    problems = ["marching cubes output is not manifold" if len(of) <= max_faces else "decimation broke the solid"]
    for dv, df in candidates():
        pv, moved = project_back(dv, df, dist, half_thickness * pitch)
        problems = check_volume(pv, df)
        if not problems:
            return (pv, df, moved), []
        if not check_volume(dv, df):
            return (dv, df, len(dv)), []
    return None, problems


def make_watertight(vertices: np.ndarray, faces: np.ndarray, resolution: int = 128, max_faces: int = 20000,
                    barrier: float = 0.55, half_thickness: float = 0.25, sample_spacing: float = 0.7,
                    max_input_faces: int | None = 2_000_000, min_resolution: int = 32):
    """A closed, consistently wound, positive-volume version of any triangle mesh.

    vertices : (n, 3) float, any units; faces : (m, 3) int.
    resolution : grid cells along the longest bbox side (detail of the flood fill).
    max_faces : the result has at most about this many faces (decimated when over).
    barrier : flood-fill barrier radius in cells; gaps narrower than 2 * barrier cells close.
    half_thickness : cells kept between the result and the input; a sheet ends up twice as thick.
    sample_spacing : surface sample spacing in cells for the distance queries on dense meshes.
    Returns vertices (n', 3) float64, faces (m', 3) int64 in the input's units and frame,
    and info: dict(method, resolution, num_input_faces, num_components, moved_back_partly).
    Raises MeshInputError when the input cannot be used; RuntimeError if nothing valid came out.
    """
    import trimesh

    n_in = int(len(faces))
    # Winding matters only to a mesh that is already closed (the flood fill uses unsigned
    # distances), and fixing it is the slow part of cleaning big open meshes: fix it only then.
    v, f = clean_mesh(vertices, faces, max_input_faces, winding=False)
    mesh = trimesh.Trimesh(v, f, process=False)
    if mesh.is_watertight:
        v, f = clean_mesh(vertices, faces, max_input_faces)
        mesh = trimesh.Trimesh(v, f, process=False)
    info = dict(num_input_faces=n_in, num_components=int(trimesh.graph.connected_components(
        mesh.face_adjacency, nodes=np.arange(len(f)), min_len=1).__len__()), moved_back_partly=0)

    closed = _as_closed(mesh)
    if closed is not None:
        cv, cf, method = closed
        if len(cf) <= max_faces:
            return cv, cf, dict(info, method=method, resolution=0)
        dec = decimate(cv, cf, max_faces, float(np.ptp(cv, axis=0).max()) / resolution)
        if dec is not None:
            return dec[0], dec[1], dict(info, method=method + "_decimated", resolution=0)

    lo, hi = v.min(axis=0), v.max(axis=0)
    res = int(resolution)
    # Marching cubes gives about 2 faces per cell of offset surface, 4 per cell of a sheet's
    # area. Where that is beyond any decimation budget (triangle soups), start coarser.
    while res // 2 >= min_resolution and 4 * mesh.area / (float((hi - lo).max()) / res) ** 2 > 50 * max_faces:
        res //= 2
    while True:
        pitch = float((hi - lo).max()) / res
        dist = surface_distance(v, f, lo, hi, pitch, sample_spacing)
        ov, of = offset_surface(dist, lo, hi, pitch, barrier)
        if _volume(ov, of) < 0:
            of = of[:, ::-1].copy()  # a winding convention of marching cubes, not a defect
        out, problems = _finish(ov, of, dist, pitch, max_faces, half_thickness)
        if out is not None:
            pv, pf, moved = out
            return pv, pf, dict(info, method=f"flood_fill_{res}", resolution=res, moved_back_partly=moved)
        if res // 2 < min_resolution:
            raise RuntimeError(f"no valid volume down to resolution {res}: {'; '.join(problems)}")
        res //= 2


def _volume(v, f) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _as_closed(mesh):
    """(vertices, faces, method) when the cleaned input already is a solid, else None."""
    import manifold3d
    import trimesh

    if not mesh.is_watertight:
        return None
    m = mesh.copy()
    if not m.is_volume:
        trimesh.repair.fix_normals(m, multibody=True)  # per body: consistent, outward
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    if check_volume(v, f):
        return None
    man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=v.astype(np.float32), tri_verts=f.astype(np.uint32)))
    parts = man.decompose()
    tol = 1e-3 * float(np.linalg.norm(np.ptp(v, axis=0)))
    if len(parts) > 1 and all(p.volume() > 0 for p in parts) and _bboxes_overlap(parts, tol):
        # Overlapping closed bodies are a self-intersecting solid; their union is not.
        u = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
        if len(u.decompose()) > 1 and _bboxes_overlap(u.decompose(), tol):
            # Bodies a hair apart (stacked parts with micrometre gaps) survive a union as
            # separate shells, and a ray through the gap sees two faces at one place, which
            # breaks every parity-based inside test downstream: close them by flood fill.
            return None
        out = u.to_mesh()
        uv = np.asarray(out.vert_properties, np.float64)[:, :3]
        uf = np.asarray(out.tri_verts, np.int64)
        if not check_volume(uv, uf):
            return uv, uf, "closed_union"
        return None
    return v, f, "already_closed"


def _bboxes_overlap(parts, tol: float = 0.0) -> bool:
    """Whether any two bodies' bounding boxes overlap or come within `tol` of each other."""
    b = np.array([p.bounding_box() for p in parts], dtype=np.float64)  # (k, 6): min xyz, max xyz
    lo, hi = b[:, :3] - tol, b[:, 3:] + tol
    ov = (lo[:, None] < hi[None]).all(-1) & (lo[None] < hi[:, None]).all(-1)
    np.fill_diagonal(ov, False)
    return bool(ov.any())


# ------------------------------------------------------------------------ fidelity

def surface_fidelity(ref_vertices: np.ndarray, ref_faces: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                     count: int = 20000, seed: int = 0, hidden_margin: float = 0.005) -> dict:
    """Mean surface distances between a reference mesh and a solid made from it, over the reference bbox diagonal.

    ref_vertices, ref_faces : the original (n, 3), (m, 3); vertices, faces : the result (a volume).
    count : area-uniform samples per direction; seed : their seed (deterministic).
    hidden_margin : a reference sample inside the result deeper than this (fraction of the
        diagonal) is internal structure the conversion drops on purpose (internal faces,
        parts inside parts).
    Returns dict of floats:
      forward  mean distance from reference samples to the result surface (all samples);
      reverse  mean distance from result samples to the reference surface;
      visible  `forward` over the samples that are not hidden;
      hidden_fraction  share of the reference area that is hidden;
      max_forward, diagonal (in input units).
    """
    import trimesh

    ref = trimesh.Trimesh(ref_vertices, ref_faces, process=False)
    res = trimesh.Trimesh(vertices, faces, process=False)
    diag = float(np.linalg.norm(ref.bounds[1] - ref.bounds[0]))
    out = dict(diagonal=diag)
    for name, a, b in (("forward", ref, res), ("reverse", res, ref)):
        pts, _ = trimesh.sample.sample_surface(a, count, seed=seed)
        spacing = max(np.sqrt(b.area / max(count, 1)), diag * 1e-3)
        _, d, _ = SurfaceDistance(b.vertices, b.faces, spacing).closest(pts, k=3)
        out[name] = float(d.mean() / diag)
        if name == "forward":
            out["max_forward"] = float(d.max() / diag)
            deep = d > hidden_margin * diag
            hidden = np.zeros(len(pts), bool)
            if deep.any():
                hidden[deep] = res.contains(pts[deep])
            out["hidden_fraction"] = float(hidden.mean())
            out["visible"] = float(d[~hidden].mean() / diag) if (~hidden).any() else 0.0
    return out
