"""Meshes that stay closed however a consumer loads them: no two vertices at one place, no zero-area faces.

A `meshes` row is read by code we do not control, and the ordinary way to load one,
`trimesh.Trimesh(vertices, faces)`, merges vertices that round to the same 1e-8 grid point. A
closed solid with two distinct vertices at one position (manifold3d keeps one per body where two
bodies touch at a point) or a zero-area face then loses its closedness on load. Owns: the rule
(`load_problems`), and the repair (`weld_and_split`): weld vertices closer than the tolerance,
collapse the short edge of needle faces thinner than the tolerance, flip the long edge of caps
(thin faces with no short edge), then give each fan of faces
around a pinched vertex its own copy, moved into its fan.
"""
from __future__ import annotations

import numpy as np

from .solid import check_volume


def _edges_heights(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (k, 3, 3) -> edge lengths (k, 3), edge i joining corners i and i+1, and each
    face's height over its longest edge (k,): the thickness the load rule measures."""
    e = np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2)
    area2 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return e, area2 / np.maximum(e.max(axis=1), 1e-300)


def face_heights(t: np.ndarray) -> np.ndarray:
    """Triangles (k, 3, 3) -> (k,) each one's height over its longest edge: the thickness the load rule measures."""
    return _edges_heights(t)[1]


def load_problems(vertices: np.ndarray, faces: np.ndarray, tol: float) -> list[str]:
    """Why these arrays would not load as a closed volume the ordinary way; empty when they do.

    vertices : (n, 3) as stored (float32 for a meshes row), faces : (m, 3) int; tol : the smallest
    allowed distance between two vertices and height of a face (a length in the vertices' units).
    """
    import trimesh
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    out = []
    close = cKDTree(v).query_pairs(tol, output_type="ndarray")
    if len(close):
        out.append(f"{len(close)} pairs of distinct vertices are closer than {tol:g}")
    thin = int((_edges_heights(v[f])[1] < tol).sum())
    if thin:
        out.append(f"{thin} faces are thinner than {tol:g} (zero area or nearly)")
    merged = trimesh.Trimesh(v, f)  # what `trimesh.Trimesh(vertices, faces)` makes of the row
    problems = check_volume(merged.vertices, merged.faces)  # trimesh's is_volume checks, then manifold3d's
    if any("manifold3d" not in p for p in problems):
        out.append("not a volume when loaded with trimesh's default processing (vertex merging)")
    out += [f"after vertex merging: {p}" for p in problems if "manifold3d" in p]
    return out


def cluster_first(points: np.ndarray, tol: float, extra: np.ndarray | None = None) -> np.ndarray:
    """(n,) int: for each point, the lowest index of its cluster, where points closer than tol (and
    the `extra` (k, 2) index pairs) are joined; np.arange(n) when nothing is joined."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    if extra is not None and len(extra):
        pairs = np.concatenate([pairs.reshape(-1, 2), np.asarray(extra, np.int64).reshape(-1, 2)])
    if not len(pairs):
        return np.arange(n)
    _, label = connected_components(coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)),
                                    directed=False)
    first = np.full(label.max() + 1, n)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) with the vertices no face uses dropped and the faces renumbered."""
    used = np.unique(f)
    index = np.full(len(v), -1, np.int64)
    index[used] = np.arange(len(used))
    return v[used], index[f]


def _weld(v: np.ndarray, f: np.ndarray, tol: float, extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices closer than tol (and the `extra` (k, 2) pairs) become one (the lowest index of each
    cluster); collapsed faces go."""
    f = cluster_first(v, tol, extra)[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    return compact(v, f)


def _needle_edges(v: np.ndarray, f: np.ndarray, tol: float) -> np.ndarray:
    """(k, 2) the shortest edge of each face thinner than tol whose shortest edge is under a
    hundredth of its longest (a needle: collapsing that edge removes it, where a cap, thin with no
    short edge, is left to the caller's check)."""
    e, height = _edges_heights(v[f])
    k = e.argmin(axis=1)
    needle = (height < tol) & (e.min(axis=1) < 0.01 * e.max(axis=1))
    rows = np.flatnonzero(needle)
    return np.stack([f[rows, k[rows]], f[rows, (k[rows] + 1) % 3]], axis=1)


def _flip_caps(v: np.ndarray, f: np.ndarray, tol: float) -> np.ndarray:
    """Faces with every cap flipped away: a face thinner than tol with no short edge (its third
    corner lies on its longest edge, as decimation or the projection back onto the source can
    leave one) and the face across that edge become the two faces on the other diagonal of their
    quad, when that diagonal is not an edge already and both new faces are thicker than tol."""
    f = f.copy()
    for face in np.flatnonzero(_edges_heights(v[f])[1] < tol):  # a few faces at most
        e, height = _edges_heights(v[f[face]][None])
        if height[0] >= tol:
            continue  # a flip before made it thick (each flip changes only its own pair)
        k = int(e[0].argmax())
        a, b, c = f[face, k], f[face, (k + 1) % 3], f[face, (k + 2) % 3]
        across = np.flatnonzero((f == a).any(1) & (f == b).any(1))
        across = across[across != face]
        if len(across) != 1:
            continue
        g = across[0]
        d = int(next(x for x in f[g] if x not in (a, b)))
        if ((f == c).any(1) & (f == d).any(1)).any():
            continue
        new = np.array([[a, d, c], [d, b, c]])
        if (_edges_heights(v[new])[1] < tol).any():
            continue
        f[face], f[g] = new
    return f


def _fans(f: np.ndarray, vertex: int, faces_of: np.ndarray) -> list[np.ndarray]:
    """The faces around `vertex` grouped into fans: faces that share an edge through it."""
    ring = {int(i): set(int(x) for x in f[i] if x != vertex) for i in faces_of}
    fans, left = [], set(ring)
    while left:
        todo, fan = [left.pop()], []
        while todo:
            i = todo.pop()
            fan.append(i)
            for j in list(left):
                if ring[i] & ring[j]:
                    left.discard(j)
                    todo.append(j)
        fans.append(np.array(sorted(fan)))
    return fans


def weld_and_split(vertices: np.ndarray, faces: np.ndarray, tol: float):
    """(vertices (n', 3) float64, faces (m', 3) int64) with no two vertices within tol, no needle
    faces thinner than tol (their short edge collapsed), no caps (`_flip_caps`) and every pinched
    vertex split: after welding, a vertex whose faces form k > 1 fans (two bodies touching
    at a point) gets k copies, each moved by 2 tol (at most a tenth of its shortest edge) towards
    its own fan's neighbours. Not a repair for edges shared by more than two faces (bodies touching
    along an edge): the caller checks the result and falls back to a flood fill."""
    v, f = _weld(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), tol)
    for _ in range(3):  # collapsing a needle's short edge can leave another needle beside it
        needles = _needle_edges(v, f, tol)
        if not len(needles):
            break
        v, f = _weld(v, f, tol, needles)
    f = _flip_caps(v, f, tol)
    order = np.argsort(f.ravel(), kind="stable")
    vert_sorted = f.ravel()[order]
    starts = np.searchsorted(vert_sorted, np.arange(len(v) + 1))
    new_v, f = [v], f.copy()
    for vertex in range(len(v)):
        faces_of = np.unique(order[starts[vertex]:starts[vertex + 1]] // 3)
        fans = _fans(f, vertex, faces_of) if len(faces_of) > 2 else []
        if len(fans) < 2:
            continue
        for k, fan in enumerate(fans):
            ring = np.unique(f[fan][f[fan] != vertex])
            pts = np.concatenate(new_v)
            toward = pts[ring].mean(axis=0) - v[vertex]
            step = min(2 * tol, 0.1 * float(np.linalg.norm(pts[ring] - v[vertex], axis=1).min()))
            moved = v[vertex] + step * toward / max(float(np.linalg.norm(toward)), 1e-300)
            if k == 0:
                new_v[0] = new_v[0].copy()
                new_v[0][vertex] = moved
                continue
            idx = sum(len(a) for a in new_v)
            new_v.append(moved[None])
            rows = f[fan]
            rows[rows == vertex] = idx
            f[fan] = rows
    return np.concatenate(new_v), f
