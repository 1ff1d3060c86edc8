"""Draw an object's best grasps as line-drawn parallel-jaw grippers on its mesh (paper Figure 1).

Owns: `draw_grasps`, a PNG of the mesh (light, translucent) with the top grasps as
grippers closed to their width, coloured by rfc, with a colour bar. Matplotlib's Agg
backend, so it needs no display. Does not own: which grasps exist (the `grasps` table).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ..geometry.gripper import ParallelJaw
from ..schemas.arrow import to_numpy

_COLUMNS = ("pose", "width", "rfc", "contact_a", "contact_b")


def _as_arrays(grasps: Any) -> dict[str, np.ndarray]:
    """A grasps pa.Table, a list of row dicts or a dict of arrays -> dict of stacked arrays."""
    try:
        if isinstance(grasps, pa.Table):
            return {c: np.asarray(to_numpy(grasps.column(c))) for c in _COLUMNS}
    except ImportError:  # pragma: no cover
        pass
    if isinstance(grasps, (list, tuple)):
        return {c: np.stack([np.asarray(r[c]) for r in grasps]) for c in _COLUMNS}
    return {c: np.asarray(grasps[c]) for c in _COLUMNS}


def gripper_lines(pose: np.ndarray, width: np.ndarray,
                  gripper: ParallelJaw = ParallelJaw()) -> np.ndarray:
    """Line segments of closed grippers: two fingers, the palm bar and a stem.

    pose : (n, 4, 4) float, width : (n,) float
    returns : (n, 4, 2, 3) float segments in the object frame
    """
    w = np.asarray(width, dtype=np.float64)[:, None]
    tip, root = gripper.tip_past_center, gripper.tip_past_center - gripper.finger_length
    zero = np.zeros_like(w)
    pts = np.stack([  # (n, 8, 3) in the gripper frame
        np.hstack([-w / 2, zero, zero + tip]), np.hstack([-w / 2, zero, zero + root]),
        np.hstack([w / 2, zero, zero + tip]), np.hstack([w / 2, zero, zero + root]),
        np.hstack([-w / 2, zero, zero + root]), np.hstack([w / 2, zero, zero + root]),
        np.hstack([zero, zero, zero + root]),
        np.hstack([zero, zero, zero + root - gripper.finger_length / 2]),
    ], axis=1)
    P = np.asarray(pose, dtype=np.float64)
    world = np.einsum("nij,nkj->nki", P[:, :3, :3], pts) + P[:, None, :3, 3]
    return world.reshape(-1, 4, 2, 3)


def draw_grasps(vertices: np.ndarray, faces: np.ndarray, grasps: Any, path: str | Path,
                top: int = 20, gripper: ParallelJaw = ParallelJaw(), title: str | None = None,
                max_faces: int = 6000) -> Path:
    """Write a PNG of the mesh with its `top` best grasps.

    vertices : (V, 3) float, faces : (F, 3) int   the object's mesh (object frame, metres)
    grasps : grasps rows: a pa.Table, a list of row dicts or a dict of arrays, with at least
             pose, width, rfc, contact_a, contact_b
    path : output PNG; returns it
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    # matplotlib draws polygons one by one: decimate big meshes, for the picture only.
    if len(f) > max_faces:
        try:
            import fast_simplification

            v, f = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32),
                                                1 - max_faces / len(f))
        except Exception:
            f = f[np.linspace(0, len(f) - 1, max_faces).astype(int)]
    g = _as_arrays(grasps)
    order = np.argsort(-g["rfc"], kind="stable")[:top][::-1]  # best drawn last, on top

    fig = plt.figure(figsize=(7, 6), dpi=120)
    ax = fig.add_subplot(projection="3d")
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    # Lambert shading from one light so the shape reads without hiding the grippers.
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    shade = 0.55 + 0.45 * np.clip(nrm @ light, 0, 1)
    face_rgba = np.column_stack([0.80 * shade, 0.82 * shade, 0.86 * shade, np.full(len(f), 0.45)])
    ax.add_collection3d(Poly3DCollection(tri, facecolors=face_rgba, edgecolor="none"))
    cmap, norm = plt.get_cmap("viridis"), matplotlib.colors.Normalize(0.0, 1.0)
    if len(order):
        segs = gripper_lines(g["pose"][order], g["width"][order], gripper)
        colors = np.repeat(cmap(norm(g["rfc"][order])), 4, axis=0)
        ax.add_collection3d(Line3DCollection(segs.reshape(-1, 2, 3), colors=colors, linewidths=1.6))
        c = np.concatenate([g["contact_a"][order], g["contact_b"][order]])
        ax.scatter(*c.T, c=np.tile(g["rfc"][order], 2), cmap=cmap, norm=norm, s=10,
                   depthshade=False)
        pts = np.concatenate([v, segs.reshape(-1, 3)])
    else:
        pts = v
    lo, hi = pts.min(0), pts.max(0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.tick_params(labelsize=6)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, label="robust force closure")
    ax.set_title(title or f"top {len(order)} grasps by rfc")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
