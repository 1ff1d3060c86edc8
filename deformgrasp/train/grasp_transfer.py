"""Grasp transfer: move a template's grasps with its FFD deformation and close them on the target.

Owns: deforming each template grasp's two contacts with the same FFD as the surface
points, re-deriving its centre (midpoint) and width, and its closing axis: by default the
template axis carried like a surface normal, J^-T axis with J the FFD's Jacobian at the grasp
centre (an antipodal axis lies along the contact normals, and normals map by J^-T, so a
stretch or a local lattice mode does not tilt it off them; `axis_rule='contacts'` is the
deformed contact a -> deformed contact b line), and then putting it on the target the way a parallel-jaw gripper would: the jaws close along
the deformed axis through the deformed centre on the TRUE target mesh
(`geometry.raycast.contacts_along_axis`), and the grasp is scored with the same robust force
closure as the grasps stage (`geometry.grasp_quality.robust_force_closure`, same friction,
opening and sample count, from the dataset manifest). A grasp whose jaws do not close on
the target (miss, or the object is wider than the opening there) gets rfc 0.

The rigid baseline is the same procedure with zero offsets: the template's grasps kept where
they are in the canonical object frame (both frames are bbox-centred with the source axes,
so this is the bbox-centre alignment). Part labels of transferred grasps come from the
target's `parts` faces nearest to the new contacts.
"""
from __future__ import annotations

import time

import numpy as np

from ..geometry.grasp_quality import Sigmas, robust_force_closure
from ..geometry.part_labels import nearest_faces
from ..geometry.raycast import RayCaster, contacts_along_axis
from . import require_torch
from .data import DEFAULT_FOV_DEG, image_tensor, mask_from_rgb, silhouette_features
from .deformnet import predict_offsets, template_box, view_features
from .ffd import ffd
from .silhouette import refine

torch = require_torch()


@torch.no_grad()
def deform(model, template, image: np.ndarray, camera: np.ndarray, cfg, silhouette: np.ndarray | None = None,
           query: dict | None = None, info: dict | None = None):
    """Offsets (l, m, n, 3) metres and the lattice box (2, 3) that deform `template` toward the imaged shape.

    silhouette : (5,) data.silhouette_features of the view; None: measured on `image` against its
    background with the render stage's default field of view.
    query : optional dict(mask (H, W) bool, K (3, 3), T (4, 4)) of the query view (data.view_camera_mask);
    with cfg.silhouette_refine, DeformNet's offsets are refined by a per-axis scale (and, with
    cfg.silhouette_translate, a translation) fitted to the mask (silhouette.refine).
    info : optional dict that receives the refinement's figures (silhouette.refine's info, seconds).
    """

    dev = cfg.torch_device()
    box = template_box(template, cfg.box_pad)
    if silhouette is None:
        m = mask_from_rgb(image)
        silhouette = silhouette_features(m, 0.5 * max(m.shape) / np.tan(np.radians(DEFAULT_FOV_DEG) / 2), camera[0])
    view = view_features(camera, silhouette, float((box[1] - box[0]).max()))[None].to(dev)
    x = image_tensor(image[None]).to(dev)
    vox = torch.as_tensor(template.voxels, dtype=torch.float32)[None, None].to(dev)
    model.eval()
    off, _ = predict_offsets(model, x, vox, view, torch.as_tensor(box)[None].to(dev))
    off = off[0].cpu().numpy()
    if query is not None and getattr(cfg, "silhouette_refine", False):
        t0 = time.perf_counter()
        off, r = refine(template.vertices, template.faces, off, box, query["mask"], query["K"], query["T"],
                        steps=cfg.silhouette_steps, scale_prior=cfg.silhouette_scale_prior,
                        translate=cfg.silhouette_translate)
        if info is not None:
            info.update(r, seconds=time.perf_counter() - t0)
    return off, box


def ffd_np(points: np.ndarray, offsets: np.ndarray, box: np.ndarray) -> np.ndarray:
    """numpy wrapper of ffd: points (n, 3) -> (n, 3) float64."""
    p = torch.as_tensor(np.asarray(points, np.float64))
    return ffd(p, torch.as_tensor(np.asarray(offsets, np.float64)), torch.as_tensor(np.asarray(box, np.float64))).numpy()


def template_grasps(template, n_max: int) -> np.ndarray:
    """Indices of the template's grasps to transfer: the n_max best by their rfc on the template."""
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


def close_on_target(target_vertices, target_faces, centers, axes, settings: dict, rng) -> dict:
    """Close the jaws along each line on the target mesh and score the grasps there."""

    caster = RayCaster(target_vertices, target_faces)
    ok, c_a, c_b, _, _, width = contacts_along_axis(caster, centers, axes, settings["max_width"])
    rfc = robust_force_closure(caster, centers, axes, settings["mu"], Sigmas(**settings.get("sigmas", {})),
                               n_samples=settings["rfc_samples"], rng=rng,
                               max_width=settings["max_width"]) if len(centers) else np.zeros(0)
    return dict(ok=ok, contact_a=c_a, contact_b=c_b, width=width, rfc=np.where(ok, rfc, 0.0))


def ffd_jacobian(points: np.ndarray, offsets: np.ndarray, box: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """(n, 3, 3) Jacobian d ffd(p) / d p at each point (central differences; the FFD is a polynomial)."""
    p = np.asarray(points, np.float64)
    h = eps * np.eye(3)
    q = ffd_np(np.concatenate([p[:, None] + h, p[:, None] - h], 1).reshape(-1, 3), offsets, box).reshape(len(p), 2, 3, 3)
    return np.transpose((q[:, 0] - q[:, 1]) / (2 * eps), (0, 2, 1))  # [i, :, k] = d q / d p_k


def deformed_axes(template, idx, offsets, box, axis_rule: str, ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """(g, 3) unit closing axes of template grasps idx under the deformation (offsets None: identity).

    ca, cb : the deformed contacts. 'contacts': ca -> cb. 'normal': J^-T (template axis), J the FFD's
    Jacobian at the template grasp's centre (see transfer_grasps).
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


def transfer_grasps(template, target_vertices, target_faces, offsets, box, settings: dict, n_max: int,
                    rng: np.random.Generator, target_parts=None, axis_rule: str = "normal") -> dict:
    """Template grasps deformed by (offsets, box) and closed on the target mesh.

    offsets : (l, m, n, 3) metres, or None for the rigid baseline (identity).
    target_parts : optional (face_part (F,), names) of the target mesh.
    axis_rule : 'contacts': the closing axis runs from deformed contact a to deformed contact b;
    'normal': the template axis is carried like a surface normal, J^-T axis with J the FFD's
    Jacobian at the template grasp's centre (an antipodal axis lies along the contact normals, and
    normals map by J^-T, so a stretch does not tilt it off them); centres are the deformed
    contacts' midpoint either way.
    Returns dict of arrays over the transferred grasps: template_grasp_id, deformed_contact_a/b (g, 3),
    center, axis (g, 3), deformed_width (g,), ok, contact_a/b, width, rfc, template_part, part.
    """
    g = template.grasps
    idx = template_grasps(template, n_max)
    ca, cb = np.asarray(g["contact_a"], np.float64)[idx], np.asarray(g["contact_b"], np.float64)[idx]
    if offsets is not None:
        moved = ffd_np(np.concatenate([ca, cb]), offsets, box)
        ca, cb = moved[:len(idx)], moved[len(idx):]
    w = np.linalg.norm(cb - ca, axis=1)
    axes = deformed_axes(template, idx, offsets, box, axis_rule, ca, cb)
    centers = (ca + cb) / 2
    res = close_on_target(target_vertices, target_faces, centers, axes, settings, rng)
    tpl_ok = np.ones(len(idx), bool)
    tpl_part = contact_parts(template.vertices, template.faces, template.face_part, template.part_names,
                             np.asarray(g["contact_a"])[idx], np.asarray(g["contact_b"])[idx], tpl_ok)
    part = (contact_parts(target_vertices, target_faces, target_parts[0], target_parts[1], res["contact_a"],
                          res["contact_b"], res["ok"]) if target_parts is not None else np.full(len(idx), "", object))
    return dict(template_grasp_id=np.asarray(g["grasp_id"])[idx], deformed_contact_a=ca, deformed_contact_b=cb,
                center=centers, axis=axes, deformed_width=w, template_rfc=np.asarray(g["rfc"], np.float64)[idx],
                template_part=tpl_part, part=part, **res)
