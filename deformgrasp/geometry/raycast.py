"""Batched ray casting on a triangle mesh with Embree, and parallel-jaw contacts from it.

Owns: `RayCaster` (one Embree scene per mesh; every query is one Embree call for all
rays) and `contacts_along_axis`, the "close the fingers" step every grasp-quality
sample and the grasp-transfer code use. Does not own: what a good grasp is
(`grasp_quality`), how axes are sampled (`antipodal`) or the gripper's shape (`gripper`).

Engine: Embree through `embreex`, the library behind trimesh's
`trimesh.ray.ray_pyembree.RayMeshIntersector`. The scene is built with embreex's own
public API, with trimesh's scale-to-box trick for float32 precision, because trimesh's
wrapper converts and re-normalises every batch in float64 and returns triangle ids
only (measured 1.3 M rays/s through `intersects_first` against 5.6 M rays/s raw on a
20k-face sphere, one core); asking Embree for `tfar` gives the hit points at no extra
cost. There is deliberately no fallback to trimesh's pure-Python engine, which is about
10,000x slower: without embreex this module raises ImportError.

Cost: building the scene is O(F log F); each ray is O(log F). For 20k faces the build is
~3.4 ms of Embree's BVH work plus embreex copying the buffers element by element through
Python-level indexing (its mesh_construction.pyx): ~16 ms as documented, ~7 ms the way
`_embree_scene` hands them over.

Units and frames are whatever the vertices use (the object frame, metres, in deformgrasp).
Normals are the outward face normals of a consistently wound, watertight mesh.
"""
from __future__ import annotations

import numpy as np

from ..core.gc_pause import gc_paused
from .embree_threads import follow_thread_budget

try:  # Embree is a hard requirement: the pure-Python engine would take hours per object.
    from embreex import rtcore_scene as _rtcore_scene
    from embreex.mesh_construction import TriangleMesh as _EmbreeTriangleMesh
except ImportError as _e:  # pragma: no cover - exercised only on a broken install
    _rtcore_scene = None
    _EMBREE_ERROR = _e
else:
    _EMBREE_ERROR = None

# Jaws start this far outside the opening, so a surface exactly at an open jaw is still found.
JAW_MARGIN = 1e-4  # m


def _triangle_tuples(faces: np.ndarray) -> np.ndarray:
    """(F,) object array of (i, j, k) int tuples: see _embree_scene."""
    cols = np.asarray(faces, np.int64).T.tolist()
    with gc_paused():  # 10^4-10^5 new tuples would set off collections that cost more than they do
        return np.fromiter(zip(*cols), dtype=object, count=len(faces))


def _embree_scene(vertices: np.ndarray, faces: np.ndarray):
    """An embreex scene of one triangle mesh (vertices already in Embree's units).

    Why not just TriangleMesh(scene, vertices, faces): embreex copies the index buffer with
    `indices[i][0]`-style indexing of an untyped ndarray (mesh_construction.pyx), which makes a
    row view and a numpy scalar per element: ~12 ms for 20k faces, four times Embree's own BVH
    build. Handed the same triangles as a 1-D object array of int tuples, `indices[i]` is the
    stored tuple and `[0]` a tuple lookup, so the copy takes ~2 ms (including making the tuples)
    and Embree receives the identical buffer (tests compare both scenes hit for hit). Should a
    later embreex reject it, the plain call is used.
    """
    follow_thread_budget()
    scene = _rtcore_scene.EmbreeScene()
    v64 = np.ascontiguousarray(vertices, dtype=np.float64)  # float64 scalars convert fastest
    try:
        _EmbreeTriangleMesh(scene=scene, vertices=v64, indices=_triangle_tuples(faces))
    except (TypeError, ValueError, IndexError):  # pragma: no cover - a stricter embreex
        scene = _rtcore_scene.EmbreeScene()
        _EmbreeTriangleMesh(scene=scene, vertices=v64.astype(np.float32), indices=faces.astype(np.int32))
    return scene


def _require_embree() -> None:
    if _rtcore_scene is None:
        raise ImportError(
            "deformgrasp ray casting needs Embree: `pip install embreex` (trimesh's pure-Python "
            "ray engine is ~10,000x slower and is never used as a fallback); "
            f"import failed: {_EMBREE_ERROR}")


class RayCaster:
    """First-hit ray queries on one triangle mesh, all rays of a batch in one Embree call.

    Parameters
    ----------
    vertices : (V, 3) float
      Mesh vertices.
    faces : (F, 3) int
      Triangles, wound so that face normals point outward.

    Attributes
    ----------
    face_normals : (F, 3) float64
      Unit outward normals; zero rows for degenerate (zero-area) faces.
    scale : float
      Length of the bounding-box diagonal (sets the size of numeric offsets).
    rays_cast : int
      Rays cast so far by this instance (for benchmarks and cost accounting).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_cross: np.ndarray | None = None):
        """face_cross: (F, 3) (v1 - v0) x (v2 - v0) per face, when the caller has them already."""
        _require_embree()
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"need (V, 3) vertices and (F, 3) faces, got {v.shape} and {f.shape}")
        self.vertices, self.faces = v, f
        if face_cross is None:
            tri = v[f]
            cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        else:
            cross = np.asarray(face_cross, dtype=np.float64).reshape(len(f), 3)
        norm = np.linalg.norm(cross, axis=1)
        self.face_areas = 0.5 * norm
        with np.errstate(invalid="ignore", divide="ignore"):
            self.face_normals = np.where(norm[:, None] > 0, cross / norm[:, None], 0.0)
        lo, hi = v.min(axis=0), v.max(axis=0)
        self.scale = float(np.linalg.norm(hi - lo)) or 1.0
        # Scale the mesh to a ~100-unit box: Embree is float32 and objects are centimetres.
        self._origin = lo
        self._k = 100.0 / self.scale
        self._scene = _embree_scene((v - lo) * self._k, f)
        self._face_normals32 = None
        self.rays_cast = 0

    def first_hit(self, origins: np.ndarray, dirs: np.ndarray,
                  max_dist: float | np.ndarray | None = None):
        """The first surface each ray meets.

        Parameters
        ----------
        origins : (n, 3) float
          Ray origins.
        dirs : (n, 3) float
          Unit ray directions (not re-normalised: the caller's are already unit).
        max_dist : None, float or (n,) float
          Ignore hits farther than this along the ray (None: unbounded).

        Returns
        -------
        hit : (n,) bool
          Whether the ray hit the mesh within `max_dist`.
        points : (n, 3) float64
          Hit points (NaN where no hit).
        tri : (n,) int64
          Index of the face hit, -1 where no hit.
        normals : (n, 3) float64
          Outward unit normals of the faces hit (zeros where no hit).
        """
        o, d = np.asarray(origins), np.asarray(dirs)
        # float32 in, float32 out (the Monte Carlo paths: half the memory traffic, and Embree is
        # float32 anyway); anything else runs in float64
        ft = np.float32 if (o.dtype == np.float32 and d.dtype == np.float32) else np.float64
        o = o.astype(ft, copy=False).reshape(-1, 3)
        d = d.astype(ft, copy=False).reshape(-1, 3)
        n = len(o)
        if n == 0:
            return np.zeros(0, bool), np.zeros((0, 3), ft), np.zeros(0, np.int64), np.zeros((0, 3), ft)
        o32 = np.subtract(o, self._origin, dtype=np.float32)
        o32 *= np.float32(self._k)
        kw = {}
        if max_dist is not None:
            dist = np.empty(n, np.float32)
            dist[:] = np.asarray(max_dist, dtype=np.float64) * self._k
            kw["dists"] = dist
        res = self._scene.run(o32, d.astype(np.float32, copy=False), output=1, **kw)
        self.rays_cast += n
        tri = res["primID"].astype(np.int64)
        hit = tri >= 0
        t = res["tfar"].astype(ft, copy=False)  # embreex's own fresh array: finished in place
        t /= ft(self._k)
        points = d * t[:, None]
        points += o
        normals = (self.face_normals if ft is np.float64 else self._normals32())[tri]  # -1: fixed below
        miss = ~hit
        if miss.any():
            points[miss] = np.nan
            normals[miss] = 0.0
        return hit, points, tri, normals

    def any_hit(self, origins: np.ndarray, dirs: np.ndarray, max_dist: float | np.ndarray) -> np.ndarray:
        """(n,) bool: the ray meets the mesh within `max_dist`. Embree's occlusion query (any hit,
        stops at the first found): cheaper than first_hit when where does not matter (collisions)."""
        o = np.asarray(origins).reshape(-1, 3)
        n = len(o)
        if n == 0:
            return np.zeros(0, bool)
        dist = np.empty(n, np.float32)
        dist[:] = np.asarray(max_dist, dtype=np.float64) * self._k
        # An empty segment (max_dist <= 0) meets nothing; Embree's occlusion query would report
        # such a ray (tfar < tnear) as occluded, so it is not cast.
        live = np.flatnonzero(dist > 0)
        out = np.zeros(n, bool)
        if len(live) == 0:
            return out
        o32 = np.subtract(o[live], self._origin, dtype=np.float32)
        o32 *= np.float32(self._k)
        d32 = np.asarray(dirs, np.float32).reshape(-1, 3)[live]
        res = self._scene.run(o32, d32, dists=dist[live], query="OCCLUDED")
        self.rays_cast += len(live)
        out[live] = res == 0  # embreex: 0 = occluded, -1 = nothing on the segment
        return out

    def _normals32(self) -> np.ndarray:
        if self._face_normals32 is None:
            self._face_normals32 = self.face_normals.astype(np.float32)
        return self._face_normals32

    def contacts_along_axis(self, centers: np.ndarray, axes: np.ndarray, max_width: float,
                            margin: float = JAW_MARGIN):
        """Method form of the module's `contacts_along_axis(self, ...)`."""
        return contacts_along_axis(self, centers, axes, max_width, margin)


def contacts_along_axis(caster: RayCaster, centers: np.ndarray, axes: np.ndarray, max_width: float,
                        margin: float = JAW_MARGIN):
    """Close an open parallel jaw along each axis and report where the fingers touch.

    The jaws start at ``centers -/+ axes * (max_width/2 + margin)`` (jaw a on the -axis
    side, jaw b on the +axis side) and move toward each other along the closing line;
    each finger stops at the first surface it meets. A jaw that starts inside the solid
    (the object is wider than the opening on that line) meets a back face first, and the
    grasp is not ok. All 2n rays are one Embree call.

    Parameters
    ----------
    caster : RayCaster
    centers : (n, 3) float
      Points on the closing lines (grasp centres).
    axes : (n, 3) float
      Unit closing directions, from jaw a toward jaw b.
    max_width : float
      Opening of the gripper.
    margin : float
      Extra distance outside the opening the jaws start at.

    Returns
    -------
    ok : (n,) bool
      Both fingers found a front-facing surface on the line and width <= max_width.
    c_a, c_b : (n, 3) float64
      Contacts of jaw a and jaw b (NaN where not ok).
    n_a, n_b : (n, 3) float64
      Outward surface normals at the contacts.
    width : (n,) float64
      |c_b - c_a| (NaN where not ok).
    """
    c, a = np.asarray(centers), np.asarray(axes)
    ft = np.float32 if (c.dtype == np.float32 and a.dtype == np.float32) else np.float64  # see first_hit
    c = c.astype(ft, copy=False).reshape(-1, 3)
    a = a.astype(ft, copy=False).reshape(-1, 3)
    n = len(c)
    half = 0.5 * float(max_width) + margin
    origins = np.concatenate([c - half * a, c + half * a])
    dirs = np.concatenate([a, -a])
    hit, p, _, nrm = caster.first_hit(origins, dirs, max_dist=2.0 * half)
    # Front-facing: the surface faces the incoming finger; otherwise the jaw began inside.
    front = hit & (np.einsum("ij,ij->i", nrm, dirs) < 0.0)
    ok = front[:n] & front[n:]
    c_a, c_b = p[:n], p[n:]
    line = c_b - c_a
    width = np.sqrt(np.einsum("ij,ij->i", line, line))
    # The fingers must meet the surface in the right order (a before b along the axis).
    ok &= np.einsum("ij,ij->i", line, a) > 0.0
    ok &= width <= max_width  # the jaw cannot open past max_width, margin or not
    c_a = np.where(ok[:, None], c_a, ft(np.nan))
    c_b = np.where(ok[:, None], c_b, ft(np.nan))
    return ok, c_a, c_b, nrm[:n], nrm[n:], np.where(ok, width, ft(np.nan))
