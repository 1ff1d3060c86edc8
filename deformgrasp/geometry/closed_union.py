"""Inputs made of closed bodies: kept, unioned, or unioned after closing hair-wide gaps.

Owns the paths of `make_watertight` that need no flood fill:
- ``already_closed``: the cleaned input is a valid solid (winding repaired per body);
- ``closed_union``: closed bodies that overlap, unioned by manifold3d;
- ``hair_gap_union``: closed *convex* bodies that touch or sit a hair apart (pybullet's
  random_urdfs: stacked boxes with micrometre gaps and exactly touching faces). A plain
  union leaves them as separate shells whose faces lie at one place, which breaks every
  parity-based inside test downstream, so each body is grown by `HAIR_GAP` x the bbox
  diagonal (its face planes pushed out: the same faces, no rounding) and the grown bodies
  are unioned at a coarser relative precision, so that faces closer than it count as
  coplanar and no sliver survives. The result is `HAIR_GAP` x diagonal outside the source
  surface (0.02% of the diagonal; the 128^3 flood fill is about 0.13% off), at a fraction
  of the flood fill's cost, and keeps the parts' flat faces and sharp edges.
Knows nothing of grids or distances (`watertight`) and of rows (the stage).
"""
from __future__ import annotations

import numpy as np

from .load_safe import compact
from .solid import check_volume

# Each convex body grows by this x bbox diagonal: closes gaps up to twice it.
HAIR_GAP = 2e-4
# manifold3d relative precision of the union: faces nearer than this count as coplanar.
UNION_PRECISION = 1e-4
# Shells left apart must be at least this x diagonal apart (else the gap is a hair: flood fill).
MIN_SHELL_GAP = 1e-3
# No edge shorter, no triangle lower, than this x diagonal: a float32 row keeps every vertex
# distinct and every face non-degenerate (float32 rounding is ~3e-8 x diagonal).
MIN_FEATURE = 1e-6
MAX_BODIES = 2000  # more loose bodies than this: not an assembly of parts; the flood fill is cheaper


def as_closed(mesh):
    """(vertices, faces, method) when the cleaned input already is a solid, else None.

    mesh : trimesh.Trimesh, cleaned (merged vertices, no degenerate faces).
    method is ``already_closed`` or ``closed_union`` (overlapping closed bodies unioned).
    """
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
    if len(parts) > 1 and all(p.volume() > 0 for p in parts) and bboxes_overlap(parts, tol):
        # Overlapping closed bodies are a self-intersecting solid; their union is not.
        u = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
        shells = u.decompose()
        if len(shells) > 1 and bboxes_overlap(shells, tol):
            # Bodies a hair apart survive a union as separate shells, and a ray through the
            # gap sees two faces at one place: `hair_gap_union` or the flood fill closes them.
            return None
        out = u.to_mesh()
        uv = np.asarray(out.vert_properties, np.float64)[:, :3]
        uf = np.asarray(out.tri_verts, np.int64)
        if not check_volume(uv, uf):
            return uv, uf, "closed_union"
        return None
    return v, f, "already_closed"


def bboxes_overlap(parts, tol: float = 0.0) -> bool:
    """Whether any two bodies' bounding boxes overlap or come within `tol` of each other."""
    return bool(_near_pairs(parts, tol))


def hair_gap_union(vertices: np.ndarray, faces: np.ndarray):
    """The union of closed convex bodies that touch or nearly touch, or None where that does not apply.

    vertices : (n, 3) float, faces : (m, 3) int, cleaned (merged vertices, no degenerate faces).
    Applies when every face-connected part is a closed convex polyhedron (any winding).
    Returns (vertices (n', 3) float64, faces (m', 3) int64, "hair_gap_union"): a valid solid
    (`check_volume`), every part grown by HAIR_GAP x diagonal, shells left apart at least
    MIN_SHELL_GAP x diagonal apart, no feature under MIN_FEATURE x diagonal. None when a part
    is open or not convex, or the union misses one of those marks (the flood fill then runs).
    """
    import manifold3d as m3

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    bodies = _convex_bodies(v, f)
    if bodies is None:
        return None
    grown = [_grown_hull(b, HAIR_GAP * diag) for b in bodies]
    if any(g is None for g in grown):
        return None
    u = m3.Manifold.batch_boolean([g.with_precision(UNION_PRECISION) for g in grown], m3.OpType.Add)
    # Slivers the precision left (edges where three near-coplanar faces meet) go here.
    u = u.simplify(10 * MIN_FEATURE * diag)
    shells = u.decompose()
    solid = [s for s in shells if s.volume() > 1e-9 * diag**3]  # flat leftovers of the union are no shells
    if not solid:
        return None
    if len(solid) < len(shells):
        u = m3.Manifold.batch_boolean(solid, m3.OpType.Add)
    search = MIN_SHELL_GAP * diag
    if any(solid[i].min_gap(solid[j], search) < search for i, j in _near_pairs(solid, search)):
        return None
    uv, uf = _unpinched(*welded(u.to_mesh64()), MIN_FEATURE * diag)
    if _smallest_feature(uv, uf) < MIN_FEATURE * diag or check_volume(uv, uf):
        return None
    return uv, uf, "hair_gap_union"


def convex_parts(vertices: np.ndarray, faces: np.ndarray, grow: float = HAIR_GAP):
    """The corner points of every face-connected part, grown as in `hair_gap_union`, or None.

    vertices : (n, 3), faces : (m, 3), cleaned. Returns a list of (k_i, 3) float64 arrays,
    one convex polyhedron each (their hulls are an exact convex decomposition of the
    `hair_gap_union` of the input), or None unless every part is closed and convex.
    grow : x bbox diagonal, the growth of every face plane.
    """
    v = np.asarray(vertices, np.float64)
    bodies = _convex_bodies(v, np.asarray(faces, np.int64))
    if bodies is None:
        return None
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    out = [_grown_corners(b, grow * diag) for b in bodies]
    return None if any(c is None for c in out) else out


def _convex_bodies(v: np.ndarray, f: np.ndarray):
    """The vertex sets (k_i, 3) of the face-connected parts when all are closed and convex, else None."""
    import trimesh
    from scipy.spatial import ConvexHull, QhullError

    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    if (uses % 2).any():  # an edge on one face (or three): some part is open; cheap to rule out
        return None
    adj = trimesh.graph.face_adjacency(f)
    comps = trimesh.graph.connected_components(adj, nodes=np.arange(len(f)), min_len=1)
    if len(comps) > MAX_BODIES:
        return None
    out = []
    for c in comps:
        body = trimesh.Trimesh(v, f[c], process=False)
        body.remove_unreferenced_vertices()
        if not (body.is_watertight and body.is_winding_consistent):
            return None
        try:
            hull_volume = ConvexHull(body.vertices).volume
        except QhullError:  # flat: no volume to keep
            return None
        # closed and as large as its hull: the body is its hull (up to rounding)
        if not abs(body.volume) >= (1 - 1e-6) * hull_volume > 0:
            return None
        out.append(np.asarray(body.vertices, np.float64))
    return out


def _grown_hull(points: np.ndarray, delta: float):
    """manifold3d hull of the convex polyhedron of `points` with every face plane pushed out by delta."""
    import manifold3d as m3

    corners = _grown_corners(points, delta)
    if corners is None:
        return None
    hull = m3.Manifold.hull_points(corners)
    return None if hull.is_empty() else hull


def _grown_corners(points: np.ndarray, delta: float):
    """Corners (k, 3) of the convex polyhedron of `points` with every face plane pushed out by delta."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    try:
        eq = ConvexHull(points).equations.copy()  # rows (n, d): n.x + d <= 0 inside, |n| = 1
    except QhullError:
        return None
    # qhull lists a plane once per triangle of a flat face, each a rounding off the others; such
    # near-copies would cut a true corner into a cluster of close ones. One plane per flat face:
    scale = float(np.ptp(points, axis=0).max())
    _, first = np.unique(np.round(np.c_[eq[:, :3], eq[:, 3:] / scale] * 1e7), axis=0, return_index=True)
    eq = eq[np.sort(first)]
    eq[:, 3] -= delta
    try:
        corners = HalfspaceIntersection(eq, points.mean(axis=0)).intersections
    except QhullError:
        return None
    # A corner where more than three planes meet comes out once per triple, a rounding apart.
    step = 1e-9 * float(np.ptp(corners, axis=0).max())
    _, first = np.unique(np.round(corners / step), axis=0, return_index=True)
    return np.asarray(corners[np.sort(first)], np.float64)


def _near_pairs(parts, tol: float) -> list[tuple[int, int]]:
    """Index pairs (i < j) of manifold3d bodies whose bounding boxes come within tol."""
    if len(parts) < 2:
        return []
    b = np.array([p.bounding_box() for p in parts], dtype=np.float64)  # (k, 6): min xyz, max xyz
    lo, hi = b[:, :3] - tol, b[:, 3:] + tol
    ov = (lo[:, None] < hi[None]).all(-1) & (lo[None] < hi[:, None]).all(-1)
    i, j = np.nonzero(np.triu(ov, 1))
    return list(zip(i.tolist(), j.tolist()))


def welded(out):
    """(vertices (n, 3) float64, faces (m, 3) int64) of a manifold3d Mesh64, its split vertices welded.

    manifold3d hands out a vertex once per original input at seams between inputs and lists
    the copies in merge_from_vert -> merge_to_vert; a meshes row must not hold two vertices
    at one place (trimesh's default processing would merge them), so they are merged here.
    """
    v = np.asarray(out.vert_properties, np.float64)[:, :3]
    f = np.asarray(out.tri_verts, np.int64)
    to = np.arange(len(v))
    to[np.asarray(out.merge_from_vert, np.int64)] = np.asarray(out.merge_to_vert, np.int64)
    return compact(v, to[f])


def _unpinched(v: np.ndarray, f: np.ndarray, tol: float):
    """Vertices with pinch copies moved apart: (n, 3) float64, faces unchanged.

    Where two parts of the union touch at a single point, manifold3d keeps one vertex per
    part at that point (a valid manifold, but a meshes row must hold no two vertices at one
    place). Each copy closer than `tol` to another moves towards the centroid of its own
    neighbours by 10 x tol (at most a tenth of its shortest edge): into its own part, away
    from the other.
    """
    from scipy.spatial import cKDTree

    pairs = cKDTree(v).query_pairs(tol, output_type="ndarray")
    if not len(pairs):
        return v, f
    out = v.copy()
    for i in np.unique(pairs):
        ring = np.unique(f[(f == i).any(axis=1)])
        ring = ring[ring != i]
        toward = v[ring].mean(axis=0) - v[i]
        step = min(10 * tol, 0.1 * float(np.linalg.norm(v[ring] - v[i], axis=1).min()))
        out[i] = v[i] + step * toward / max(float(np.linalg.norm(toward)), 1e-300)
    return out, f


def _smallest_feature(v: np.ndarray, f: np.ndarray) -> float:
    """Shortest edge, lowest triangle (twice the area over the longest edge), or closest two vertices."""
    from scipy.spatial import cKDTree

    if not len(f):
        return 0.0
    t = v[f]
    e = np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2)
    area2 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    nearest = cKDTree(v).query(v, k=2)[0][:, 1].min()  # vertices that share no edge count too
    return float(min(e.min(), (area2 / e.max(axis=1)).min(), nearest))
