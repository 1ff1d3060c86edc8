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
   Winding numbers and ray parity are never used, so open surfaces, single-sided sheets,
   inconsistent winding, loose parts, internal faces and self-intersections all work:
   every node the flood cannot reach is inside.
3. Marching cubes of the field (d - r outside, <0 elsewhere) gives the closed offset
   surface at distance r; it is decimated to `max_faces` when over, then each vertex is
   moved back to its closest surface point plus `half_thickness` * h along the way it
   came, so a thin sheet becomes a solid 2 * half_thickness * h thick instead of
   vanishing, and the fidelity of a closed shape is that of the projection.
Every result is re-validated (trimesh `is_volume` and manifold3d); when decimation or
projection breaks it the step is relaxed, and a coarser grid is the last resort.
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


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, max_input_faces: int | None = None):
    """Validated, merged copy of a raw mesh.

    vertices : (n, 3) float, faces : (m, 3) int  ->  (n', 3) float64, (m', 3) int64
    Merges equal vertices, drops zero-area and duplicate faces. Raises MeshInputError for
    what no cleaning can save (NaN, bad indices, too many faces, nothing left).
    """
    import trimesh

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
    v, f = _tidy(v, f)
    if len(f) == 0:
        raise MeshInputError(f"all {len(faces)} faces have zero area")
    if not np.ptp(v, axis=0).max() > 0:
        raise MeshInputError("all vertices coincide")
    return v, f


def _tidy(v, f):
    """Merge coincident vertices, drop degenerate and duplicate faces and unused vertices."""
    import trimesh

    m = trimesh.Trimesh(v, f, process=True, validate=True)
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


# --------------------------------------------------------------------- the conversion

def offset_surface(dist: SurfaceDistance, lo: np.ndarray, hi: np.ndarray, pitch: float, barrier: float):
    """Closed surface at distance barrier * pitch outside the input, by flood fill.

    dist : distance to the input; lo, hi : (3,) its bounds; pitch : grid cell size.
    Returns vertices (n, 3) float64, faces (m, 3) int64 (marching cubes, wound outward).
    """
    from scipy import ndimage
    from skimage.measure import marching_cubes

    r = barrier * pitch
    pad = 3  # nodes beyond the bbox, so the border is free space all round
    origin = lo - pad * pitch
    shape = tuple(int(s) for s in np.ceil((hi - lo) / pitch).astype(int) + 2 * pad + 1)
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
    near_inside = inside.copy()
    for ax in range(3):
        near_inside |= np.roll(inside, 1, ax) | np.roll(inside, -1, ax)  # the pad keeps rolls from wrapping anything
    front = outside & ~band & near_inside
    if front.any():
        d[front] = dist.closest(origin + np.argwhere(front) * pitch, k=2, bound=3 * pitch)[1]
    d = np.minimum(d, 2.0 * pitch)
    # Outside: d - r > 0. Everywhere else strictly negative, so no value sits on the level.
    phi = np.where(outside, d - r, -np.abs(d - r) - 1e-3 * pitch).astype(np.float32)
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(pitch, pitch, pitch),
                                        gradient_direction="descent", allow_degenerate=False)
    return verts.astype(np.float64) + origin, faces.astype(np.int64)


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int, pitch: float):
    """At most ~max_faces faces, still a valid solid; (n, 3), (m, 3) -> (n', 3), (m', 3).

    Quadric decimation (fast_simplification) does not promise to keep a mesh closed, so
    its result is re-validated; then manifold3d's topology-safe `simplify` is tried with a
    growing tolerance (pitch: the grid cell size, the scale of detail worth keeping).
    None when all fail.
    """
    import fast_simplification

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f32 = np.ascontiguousarray(faces, dtype=np.int32)
    dv, df = fast_simplification.simplify(v, f32, target_count=int(max_faces), agg=7.0)
    if len(df) <= max_faces * 1.05 and not check_volume(dv, df):
        return np.asarray(dv, np.float64), np.asarray(df, np.int64)
    man = _manifold_ok(v, f32)
    if man is None:
        return None
    for tol in (0.25, 0.5, 1.0):  # in cells: manifold3d keeps topology, so only the count can fail
        s = man.simplify(tol * pitch)
        if s.num_tri() <= max_faces * 1.05:
            out = s.to_mesh()  # not _tidy: manifold3d may keep distinct vertices at one point
            dv, df = np.asarray(out.vert_properties, np.float64)[:, :3], np.asarray(out.tri_verts, np.int64)
            return (dv, df) if not check_volume(dv, df) else None
    return None


def _face_normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n


def project_back(vertices: np.ndarray, faces: np.ndarray, dist: SurfaceDistance, offset: float, rounds: int = 3):
    """Move offset-surface vertices to closest surface point + `offset` along their way back.

    vertices : (n, 3) on the offset surface; faces : (m, 3).
    Returns (n, 3) float64 and the number of vertices that had to stay partly out
    because moving them fully would flip a face (folds at sharp concave features).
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


def make_watertight(vertices: np.ndarray, faces: np.ndarray, resolution: int = 128, max_faces: int = 20000,
                    barrier: float = 0.55, half_thickness: float = 0.25, sample_spacing: float = 0.7,
                    max_input_faces: int | None = 2_000_000, min_resolution: int = 32):
    """A closed, consistently wound, positive-volume version of any triangle mesh.

    vertices : (n, 3) float, any units; faces : (m, 3) int.
    resolution : grid cells along the longest bbox side (detail of the flood fill).
    max_faces : the result has at most about this many faces (decimated when over).
    barrier : flood-fill barrier radius in cells; gaps narrower than 2 * barrier cells close.
    half_thickness : cells kept between the result and the input; a sheet ends up twice as thick.
    sample_spacing : surface sample spacing in cells for the distance queries.
    Returns vertices (n', 3) float64, faces (m', 3) int64 in the input's units and frame,
    and info: dict(method, resolution, num_input_faces, num_components, moved_back_partly).
    Raises MeshInputError when the input cannot be used; RuntimeError if nothing valid came out.
    """
    import trimesh

    n_in = int(len(faces))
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
        dist = SurfaceDistance(v, f, sample_spacing * pitch)
        ov, of = offset_surface(dist, lo, hi, pitch, barrier)
        if _volume(ov, of) < 0:
            of = of[:, ::-1].copy()  # a winding convention of marching cubes, not a defect
        # Marching cubes output is large and has no duplicate vertices: the cheap check here,
        # the full one on the (small) final mesh.
        problems = [] if _manifold_ok(ov, of) is not None else ["marching cubes output is not manifold"]
        if not problems and len(of) > max_faces:
            dec = decimate(ov, of, max_faces, pitch)
            if dec is None:
                problems = ["decimation broke the solid"]
            else:
                ov, of = dec
        if not problems:
            pv, moved = project_back(ov, of, dist, half_thickness * pitch)
            if check_volume(pv, of):  # moving vertices keeps topology; guard the float32 rounding anyway
                pv, moved = ov, len(ov)
            problems = check_volume(pv, of)
            if not problems:
                return pv, of, dict(info, method=f"flood_fill_{res}", resolution=res, moved_back_partly=moved)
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
