"""`collision`: CoACD convex decomposition of the watertight mesh, for physics and URDF export.

Reads `meshes`; writes one `collision` row. CoACD runs in a child process with a time
limit (`deformgrasp.geometry.convex`), so a crash or a hang costs this object an errors
row and nothing else. Hulls approximate the shape anyway, so the mesh is first decimated to
`input_faces` (CoACD's time grows with the input's size: about 5 s at 20k faces, under 1 s at
2k here). A watertight input keeps CoACD's remeshing (preprocess) off; decimation can
break that, and then CoACD's own manifold preprocess runs. Its seed is derived from the
object's seed. Coverage is measured against the full watertight mesh.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from ..geometry.convex import CoacdFailed, coverage, decompose
from ..geometry.mesh import mesh_from_row
from ..geometry.sampling import sample_surface
from .base import BadInput, ObjectInput, Params, Stage


class CollisionParams(Params):
    # Defaults trade some hull tightness for ~10x speed against CoACD's own (0.05, -1, 2000, 20, 150, 3):
    # at those, CoACD alone took 5-25 s per bundled object here, more than every other stage together.
    input_faces: int = Field(2000, ge=100, description="decimate the watertight mesh to this many faces for CoACD")
    threshold: float = Field(0.08, gt=0, le=1, description="CoACD concavity threshold (smaller: more, tighter hulls)")
    max_convex_hull: int = Field(16, description="cap on hull count after merging; -1: no cap")
    resolution: int = Field(500, ge=100, description="CoACD surface sampling resolution")
    mcts_nodes: int = Field(8, ge=1, description="CoACD MCTS child nodes")
    mcts_iterations: int = Field(30, ge=1, description="CoACD MCTS iterations")
    mcts_max_depth: int = Field(2, ge=1, description="CoACD MCTS depth")
    max_ch_vertex: int = Field(256, ge=4, description="max vertices per hull")
    timeout_s: float = Field(120, gt=0, description="wall-clock limit of one CoACD run; over it is an errors row")
    threads: int = Field(1, ge=1, description="OpenMP threads of the CoACD child (the pipeline parallelises objects)")
    coverage_points: int = Field(4096, ge=1, description="surface samples used to measure coverage")
    coverage_tol_m: float = Field(0.001, ge=0, description="a sample within this distance of a hull counts as covered")


def collision(obj: ObjectInput, params: CollisionParams) -> list[dict]:
    mesh = mesh_from_row(obj.row("meshes"))
    if len(mesh.faces) < 4:
        raise BadInput(f"meshes row has {len(mesh.faces)} faces; a closed mesh needs at least 4")
    v_in, f_in, closed = _decimated(mesh, params.input_faces)
    options = dict(threshold=params.threshold, max_convex_hull=params.max_convex_hull,
                   preprocess_mode="off" if closed else "auto",
                   resolution=params.resolution, mcts_nodes=params.mcts_nodes,
                   mcts_iterations=params.mcts_iterations, mcts_max_depth=params.mcts_max_depth,
                   max_ch_vertex=params.max_ch_vertex, merge=True, seed=int(obj.seed % 2**31))
    try:
        hulls = decompose(v_in, f_in, options, params.timeout_s, threads=params.threads,
                          workdir=obj.scratch)
    except CoacdFailed as e:
        raise BadInput(str(e)) from None
    vo = np.concatenate([[0], np.cumsum([len(v) for v, _ in hulls])])
    fo = np.concatenate([[0], np.cumsum([len(f) for _, f in hulls])])
    verts = np.concatenate([v for v, _ in hulls])
    faces = np.concatenate([f + vo[h] for h, (_, f) in enumerate(hulls)])
    samples, _, _ = sample_surface(mesh.vertices, mesh.faces, params.coverage_points, obj.rng)
    vol = float(sum(_hull_volume(v, f) for v, f in hulls))
    return [dict(object_id=obj.object_id, num_hulls=len(hulls), vertices=verts.astype(np.float32),
                 faces=faces.astype(np.int32), hull_vertex_offsets=vo.astype(np.int32),
                 hull_face_offsets=fo.astype(np.int32), volume=vol, mesh_volume=float(mesh.volume),
                 coverage=coverage(samples, hulls, params.coverage_tol_m))]


def _decimated(mesh, target: int):
    """(vertices, faces, still_watertight) with at most about `target` faces."""
    import fast_simplification
    import trimesh

    if len(mesh.faces) <= target:
        return mesh.vertices, mesh.faces, True
    v, f = fast_simplification.simplify(mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32),
                                        target_reduction=1.0 - target / len(mesh.faces))
    small = trimesh.Trimesh(v.astype(np.float64), f.astype(np.int64), process=False)
    return small.vertices, small.faces, bool(small.is_watertight and small.is_winding_consistent)


def _hull_volume(v: np.ndarray, f: np.ndarray) -> float:
    # divergence theorem over outward triangles: sum of signed tetra volumes from the origin
    t = v[f]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


STAGE = Stage(name="collision", table="collision", reads=("meshes",), params=CollisionParams, process=collision,
              doc="CoACD convex decomposition (child process, time-limited) for physics and URDF")
