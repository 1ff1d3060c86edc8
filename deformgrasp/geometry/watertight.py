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
    man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=v.astype(np.float32), tri_verts=f32.astype(np.uint32)))
    for tol in (0.25, 0.5, 1.0):  # in cells: manifold3d keeps topology, so only the count can fail
        s = man.simplify(tol * pitch)
        if s.num_tri() <= max_faces * 1.05:
            out = s.to_mesh()
            dv, df = _tidy(np.asarray(out.vert_properties, np.float64)[:, :3], np.asarray(out.tri_verts, np.int64))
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
        ov, of = _tidy(*offset_surface(dist, lo, hi, pitch, barrier))
        problems = check_volume(ov, of)
        if problems == ["volume %.3g is not positive (inside out)" % _volume(ov, of)]:
            of = of[:, ::-1].copy()  # marching cubes' orientation convention, not a defect
            problems = check_volume(ov, of)
        if not problems and len(of) > max_faces:
            dec = decimate(ov, of, max_faces, pitch)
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
