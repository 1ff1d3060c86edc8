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


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, max_input_faces: int | None = None):
    """Validated, merged copy of a raw mesh.

    vertices : (n, 3) float, faces : (m, 3) int  ->  (n', 3) float64, (m', 3) int64
    Raises MeshInputError for what no cleaning can save (NaN, bad indices, nothing left).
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
    # process+validate merges equal vertices, drops zero-area and duplicate faces.
    m = trimesh.Trimesh(v, f, process=True, validate=True)
    if len(m.faces) == 0:
        raise MeshInputError(f"all {len(f)} faces have zero area")
    m.remove_unreferenced_vertices()
    if not m.extents.max() > 0:
        raise MeshInputError("all vertices coincide")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


# ---------------------------------------------------------------------- surface samples

def sample_lattice(triangles: np.ndarray, spacing: float):
    """Deterministic surface samples no farther than 0.58 * spacing from any surface point.

    triangles : (m, 3, 3) float
    Returns points (k, 3) float64 and tri (k,) int64, the triangle each point lies on.
    Triangles are split at the midpoint of their longest edge until no edge is longer
    than `spacing`; the pieces' centroids are the samples. The count grows with area
    and edge length, not with the square of the longest edge, so slivers stay cheap.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    ids = np.arange(len(tri))
    done_p, done_t = [], []
    while len(tri):
        e = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edge k runs from corner k to k+1
        small = e.max(axis=1) <= spacing
        done_p.append(tri[small].mean(axis=1))
        done_t.append(ids[small])
        tri, ids, e = tri[~small], ids[~small], e[~small]
        k = e.argmax(axis=1)
        rows = np.arange(len(tri))
        a, b, c = tri[rows, k], tri[rows, (k + 1) % 3], tri[rows, (k + 2) % 3]
        mid = 0.5 * (a + b)
        tri = np.concatenate([np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
        ids = np.concatenate([ids, ids])
    p, t = np.concatenate(done_p), np.concatenate(done_t)
    order = np.argsort(t, kind="stable")  # group by source triangle, independent of split depth
    return p[order], t[order]


class SurfaceDistance:
    """Unsigned distance to a triangle mesh through a k-d tree of lattice samples.

    The nearest sample names a candidate triangle; the exact closest point on it is
    returned, so a distance is exact whenever that triangle is the closest one and an
    overestimate by at most the sample spacing otherwise.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float):
        from scipy.spatial import cKDTree

        self.triangles = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        self.samples, self.sample_tri = sample_lattice(self.triangles, spacing)
        self.tree = cKDTree(self.samples, balanced_tree=False, compact_nodes=False)

    def closest(self, points: np.ndarray, k: int = 1):
        """points : (n, 3) -> closest points (n, 3), distances (n,), triangle ids (n,)."""
        import trimesh

        points = np.asarray(points, dtype=np.float64)
        _, idx = self.tree.query(points, k=k)
        idx = idx.reshape(len(points), k)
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

    Returns vertices (n, 3) float64, faces (m, 3) int64, wound outward.
    """
    from scipy import ndimage
    from skimage.measure import marching_cubes

    r = barrier * pitch
    pad = 3  # nodes beyond the bbox, so the border is free space all round
    origin = lo - pad * pitch
    shape = tuple(int(s) for s in np.ceil((hi - lo) / pitch).astype(int) + 2 * pad + 1)
    # Band: the 8 corner nodes of every voxel holding a sample. A node off the band is
    # over one pitch from every sample along some axis, so (samples being within
    # 0.6 * spacing < (1 - barrier) * pitch of the surface) it is farther than r: free.
    cell = np.floor((dist.samples - origin) / pitch).astype(np.int64)
    band = np.zeros(shape, dtype=bool)
    band[cell[:, 0], cell[:, 1], cell[:, 2]] = True
    band[1:] |= band[:-1]
    band[:, 1:] |= band[:, :-1]
    band[:, :, 1:] |= band[:, :, :-1]
    d = np.full(shape, np.inf)
    d[band] = dist.closest(origin + np.argwhere(band) * pitch)[1]
    labels, _ = ndimage.label(d > r)
    outside = labels == labels[0, 0, 0]
    # Outside nodes next to the inside carry the surface; give them their true distance too.
    inside = ~outside
    front = outside & ~band & ndimage.binary_dilation(inside, np.ones((3, 3, 3), bool))
    if front.any():
        d[front] = dist.closest(origin + np.argwhere(front) * pitch)[1]
    d = np.minimum(d, 2.0 * pitch)
    # Outside: d - r > 0. Everywhere else strictly negative, so no value sits on the level.
    phi = np.where(outside, d - r, -np.abs(d - r) - 1e-3 * pitch).astype(np.float32)
    mask = ndimage.binary_dilation(inside, np.ones((3, 3, 3), bool)) & ~ndimage.binary_erosion(inside, np.ones((3, 3, 3), bool))
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(pitch, pitch, pitch),
                                        gradient_direction="descent", allow_degenerate=False, mask=mask)
    verts = verts.astype(np.float64) + origin
    faces = faces.astype(np.int64)
    return verts, faces


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int):
    """At most ~max_faces faces, still a valid solid; (n, 3), (m, 3) -> (n', 3), (m', 3).

    Quadric decimation (fast_simplification) does not promise to keep a mesh closed, so
    each try is re-validated: its default aggressiveness, then a gentler one, then
    manifold3d's topology-safe `simplify` with a growing tolerance. None when all fail.
    """
    import fast_simplification
    import manifold3d

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f32 = np.ascontiguousarray(faces, dtype=np.int32)
    for agg in (7.0, 3.0):
        dv, df = fast_simplification.simplify(v, f32, target_count=int(max_faces), agg=agg)
        if len(df) <= max_faces * 1.05:
            dv, df = _tidy(dv, df)
            if not check_volume(dv, df):
                return dv, df
    man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=v.astype(np.float32), tri_verts=f32.astype(np.uint32)))
    ext = float(np.ptp(v, axis=0).max())
    tol = ext * 1e-3
    for _ in range(8):
        s = man.simplify(tol)
        if s.num_tri() <= max_faces:
            out = s.to_mesh()
            dv, df = _tidy(np.asarray(out.vert_properties, np.float64)[:, :3], np.asarray(out.tri_verts, np.int64))
            return (dv, df) if not check_volume(dv, df) else None
        tol *= 2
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
    p, d, _ = dist.closest(vertices)
    away = vertices - p
    unit = away / np.maximum(d, 1e-300)[:, None]
    target = p + unit * np.minimum(d, offset)[:, None]
    alpha = np.ones(len(vertices))
    n0 = _face_normals(vertices, faces)
    for _ in range(rounds + 1):
        v = vertices + alpha[:, None] * (target - vertices)
        n1 = _face_normals(v, faces)
        flipped = np.einsum("ij,ij->i", n0, n1) <= 0
        if not flipped.any():
            break
        bad = np.unique(faces[flipped])
        alpha[bad] = 0.0 if _ == rounds - 1 else alpha[bad] * 0.5
    return v, int((alpha < 1).sum())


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
        dec = decimate(cv, cf, max_faces)
        if dec is not None:
            return dec[0], dec[1], dict(info, method=method + "_decimated", resolution=0)

    lo, hi = v.min(axis=0), v.max(axis=0)
    res = int(resolution)
    while True:
        pitch = float((hi - lo).max()) / res
        dist = SurfaceDistance(v, f, sample_spacing * pitch)
        ov, of = _tidy(*offset_surface(dist, lo, hi, pitch, barrier))
        problems = check_volume(ov, of)
        if problems == ["volume %.3g is not positive (inside out)" % _volume(ov, of)]:
            of = of[:, ::-1].copy()  # marching cubes' orientation convention, not a defect
            problems = check_volume(ov, of)
        if not problems and len(of) > max_faces:
            dec = decimate(ov, of, max_faces)
            if dec is None:
                problems = ["decimation broke the solid"]
            else:
                ov, of = dec
        if not problems:
            pv, moved = project_back(ov, of, dist, half_thickness * pitch)
            return pv, of, dict(info, method=f"flood_fill_{res}", resolution=res, moved_back_partly=moved)
        if res // 2 < min_resolution:
            raise RuntimeError(f"no valid volume down to resolution {res}: {'; '.join(problems)}")
        res //= 2


def _volume(v, f) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _tidy(v, f):
    """Merge coincident vertices and drop degenerate faces that marching cubes or decimation left."""
    import trimesh

    m = trimesh.Trimesh(v, f, process=True, validate=True)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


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
    if len(parts) > 1 and all(p.volume() > 0 for p in parts) and _bboxes_overlap(parts):
        # Overlapping closed bodies are a self-intersecting solid; their union is not.
        u = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
        out = u.to_mesh()
        uv = np.asarray(out.vert_properties, np.float64)[:, :3]
        uf = np.asarray(out.tri_verts, np.int64)
        if not check_volume(uv, uf):
            return uv, uf, "closed_union"
        return None
    return v, f, "already_closed"


def _bboxes_overlap(parts) -> bool:
    b = np.array([p.bounding_box() for p in parts], dtype=np.float64)  # (k, 6): min xyz, max xyz
    lo, hi = b[:, :3], b[:, 3:]
    ov = (lo[:, None] < hi[None]).all(-1) & (lo[None] < hi[:, None]).all(-1)
    np.fill_diagonal(ov, False)
    return bool(ov.any())


# ------------------------------------------------------------------------ fidelity

def surface_fidelity(ref_vertices: np.ndarray, ref_faces: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                     count: int = 20000, seed: int = 0) -> dict:
    """Mean surface distances between a reference mesh and a result, over the reference bbox diagonal.

    ref_* : the original (n, 3), (m, 3); vertices, faces : the result.
    Returns dict(forward=mean distance from `count` area-uniform points on the reference
    to the result's surface, reverse=the same from the result to the reference, max_forward,
    diagonal). Deterministic for a fixed seed.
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
    return out
