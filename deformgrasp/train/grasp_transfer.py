"""Grasp transfer: move a template's grasps with its FFD deformation, then close them on the target.

Owns two steps, kept apart so that the first provably sees nothing of the target:
- `move_grasps`: each template grasp's two contacts move with the same FFD as the surface points;
  its centre (midpoint) and width follow, and its closing axis is by default the template axis
  carried like a surface normal, J^-T axis with J the FFD's Jacobian at the grasp centre (an
  antipodal axis lies along the contact normals, and normals map by J^-T, so a stretch or a local
  lattice mode does not tilt it off them; `axis_rule='contacts'` is the deformed contact a ->
  deformed contact b line). Inputs: the template and a Deformation (query.py) only.
- `close_on_target`: what a parallel-jaw gripper does with the moved grasp on the TRUE target
  mesh: the jaws close along the axis through the centre (`geometry.raycast.contacts_along_axis`);
  a grasp whose jaws do not close (miss, or the object is wider than the opening there) is not ok.
  Scoring (robust force closure with draws that choose nothing) is scoring.py.

The rigid baseline is a Deformation without offsets: the template's grasps kept where they are in
the canonical object frame (both frames are bbox-centred with the source axes, so this is the
bbox-centre alignment). Part labels come from the nearest faces of each mesh's `parts` labels.
"""
from __future__ import annotations

import numpy as np

from ..geometry.part_labels import nearest_faces
from ..geometry.raycast import contacts_along_axis
from . import require_torch
from .ffd import ffd

torch = require_torch()


def ffd_np(points: np.ndarray, offsets: np.ndarray, box: np.ndarray) -> np.ndarray:
    """numpy wrapper of ffd: points (n, 3) -> (n, 3) float64."""
    p = torch.as_tensor(np.asarray(points, np.float64))
    return ffd(p, torch.as_tensor(np.asarray(offsets, np.float64)), torch.as_tensor(np.asarray(box, np.float64))).numpy()


def template_grasps(template, n_max: int) -> np.ndarray:
    """Indices of the template's grasps to transfer (the pool): the n_max best by their rfc on the template."""
    rfc = np.asarray(template.grasps["rfc"], np.float64)
    return np.argsort(-rfc, kind="stable")[:n_max]


def contact_parts(vertices, faces, face_part, names, c_a, c_b, ok) -> np.ndarray:
    """Part held by each grasp: the common part of its contacts' nearest faces, 'mixed', or '' where not ok / unlabeled."""

    out = np.full(len(c_a), "", dtype=object)
    if face_part is None or not names or names == ["unlabeled"] or not np.any(ok):
        return out
    idx = np.flatnonzero(ok)
    tri, _ = nearest_faces(vertices, faces, np.concatenate([c_a[idx], c_b[idx]]))
    lab = np.asarray(names, dtype=object)[np.asarray(face_part)[tri]]
    a, b = lab[:len(idx)], lab[len(idx):]
    out[idx] = np.where(a == b, a, "mixed")
    return out


def ffd_jacobian(points: np.ndarray, offsets: np.ndarray, box: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """(n, 3, 3) Jacobian d ffd(p) / d p at each point (central differences; the FFD is a polynomial)."""
    p = np.asarray(points, np.float64)
    h = eps * np.eye(3)
    q = ffd_np(np.concatenate([p[:, None] + h, p[:, None] - h], 1).reshape(-1, 3), offsets, box).reshape(len(p), 2, 3, 3)
    return np.transpose((q[:, 0] - q[:, 1]) / (2 * eps), (0, 2, 1))  # [i, :, k] = d q / d p_k


def deformed_axes(template, idx, offsets, box, axis_rule: str, ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """(g, 3) unit closing axes of template grasps idx under the deformation (offsets None: identity).

    ca, cb : the deformed contacts. 'contacts': ca -> cb. 'normal': J^-T (template axis), J the FFD's
    Jacobian at the template grasp's centre.
    """
    if axis_rule not in ("contacts", "normal"):
        raise ValueError(f"unknown axis_rule {axis_rule!r}")
    d = np.asarray(cb, np.float64) - np.asarray(ca, np.float64)
    if offsets is not None and axis_rule == "normal" and len(idx):
        g = template.grasps
        a, b = np.asarray(g["contact_a"], np.float64)[idx], np.asarray(g["contact_b"], np.float64)[idx]
        J = ffd_jacobian((a + b) / 2, offsets, box)
        d = np.linalg.solve(np.transpose(J, (0, 2, 1)), (b - a)[..., None])[..., 0]
    return d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]


def move_grasps(template, n_max: int, offsets, box, axis_rule: str = "normal", template_part=None) -> dict:
    """The pool of template grasps (best template rfc first) moved by the deformation (offsets None: rigid).

    Returns dict of arrays over the pool: template_grasp_id, template_rfc, template_part, deformed_contact_a/b
    (g, 3), center, axis (g, 3), deformed_width (g,). Reads the template only. template_part : the pool's
    parts when known already (they do not depend on the deformation), else found from the template's labels.
    """
    g = template.grasps
    idx = template_grasps(template, n_max)
    a0, b0 = np.asarray(g["contact_a"], np.float64)[idx], np.asarray(g["contact_b"], np.float64)[idx]
    ca, cb = a0, b0
    if offsets is not None:
        moved = ffd_np(np.concatenate([a0, b0]), offsets, box)
        ca, cb = moved[:len(idx)], moved[len(idx):]
    parts = template_part if template_part is not None else contact_parts(
        template.vertices, template.faces, template.face_part, template.part_names, a0, b0, np.ones(len(idx), bool))
    return dict(template_grasp_id=np.asarray(g["grasp_id"])[idx], template_rfc=np.asarray(g["rfc"], np.float64)[idx],
                template_part=parts, deformed_contact_a=ca, deformed_contact_b=cb, center=(ca + cb) / 2,
                axis=deformed_axes(template, idx, offsets, box, axis_rule, ca, cb),
                deformed_width=np.linalg.norm(cb - ca, axis=1))


def close_on_target(caster, vertices, faces, moved: dict, max_width: float, target_parts=None) -> dict:
    """Close the jaws of each moved grasp on the target (caster: a RayCaster of vertices, faces).

    Returns dict(ok (g,) bool, contact_a, contact_b (g, 3) NaN where not ok, width (g,), part (g,) object).
    """
    ok, c_a, c_b, _, _, width = contacts_along_axis(caster, moved["center"], moved["axis"], max_width)
    part = (contact_parts(vertices, faces, target_parts[0], target_parts[1], c_a, c_b, ok)
            if target_parts is not None else np.full(len(ok), "", object))
    return dict(ok=ok, contact_a=c_a, contact_b=c_b, width=width, part=part)
