"""What transfer may know of a target, and the predictions made from it: retrieval, DeformNet, the silhouette scale.

Owns the leak boundary. A `Query` holds one view of the target as a robot has it: the image
(framed to its object mask), the mask, the camera (intrinsics, extrinsics, distance and view
angles) and the silhouette measured from them. `query_of` builds it from an ObjectData's
render-derived fields only (images, cameras, silhouettes, masks, intrinsics, extrinsics), and
every prediction below takes a Query and the template library, never the target's mesh,
points, voxels or grasps. tests/test_train_leak.py checks that the predictions for an object
are the same whatever its true mesh is, given the same renders.

What the Query still carries, by design: the object frame. The camera looks at the target's
bbox centre, and transferred grasps are placed in the target's bbox-centred, axis-aligned frame,
as in the paper (pose estimation is out of scope; both rigid and deformed transfers share it).
The frame gives position and orientation, not size: since the render stage's metric mode the
camera distance does not depend on the object either.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.hashing import object_seed
from . import require_torch
from .data import (
    absolute_view_features,
    default_focal_px,
    frame_to_mask,
    image_tensor,
    mask_from_rgb,
    object_silhouettes,
    silhouette_features,
    view_camera_mask,
)
from .deformnet import predict_offsets, template_box, view_features
from .retrieval import embed
from .silhouette import refine, refine_lattice

torch = require_torch()


@dataclass(frozen=True)
class Query:
    """One view of a target: image (S, S, 3) uint8 framed to the mask, camera (3,) [distance m, azimuth rad,
    elevation rad], silhouette (SIL_DIM,) metres, and for the silhouette fit the full-resolution mask
    (H, W) bool with its OpenCV K (3, 3) and object-to-camera T (4, 4) (None for a bare image)."""

    object_id: str
    image: np.ndarray
    camera: np.ndarray
    silhouette: np.ndarray
    mask: np.ndarray | None = None
    K: np.ndarray | None = None
    T: np.ndarray | None = None

    def view_features(self) -> np.ndarray:
        """(VIEW_FEATURES,) the retrieval net's camera + silhouette input."""
        return absolute_view_features(self.camera, self.silhouette)


def query_of(obj, view: int) -> Query:
    """The Query of view `view` of an ObjectData, from its render-derived fields alone."""
    v = min(int(view), len(obj.images) - 1)
    cm = view_camera_mask(obj, v)
    return Query(obj.object_id, obj.images[v], np.asarray(obj.cameras[v], np.float32),
                 np.asarray(object_silhouettes(obj)[v], np.float32),
                 None if cm is None else cm["mask"], None if cm is None else cm["K"], None if cm is None else cm["T"])


def query_of_image(rgb: np.ndarray, object_id: str, distance: float, size: int, crop_pad: float = 0.15,
                   elevation_deg: float = 30.0) -> Query:
    """A bare RGB image (H, W, 3) uint8: mask against its background, the render stage's default field of
    view, the given camera distance (m) and elevation; no K / T, so no silhouette fit."""
    m = mask_from_rgb(rgb)
    camera = np.array([distance, 0.0, np.radians(elevation_deg)], np.float32)
    sil = silhouette_features(m, default_focal_px(*m.shape), distance)
    return Query(object_id, frame_to_mask(rgb, m, size, crop_pad), camera, sil)


def neighbours(retrieval, index, query: Query, k: int, device, exclude: str | None = None) -> list[str]:
    """Ids of the k library templates nearest the query's embedding, nearest first (`exclude` left out)."""
    q = embed(retrieval, query.image[None], device, query.view_features()[None])[0]
    return index.query(q, k, exclude=exclude)[0]


def pick(knn: list[str], how: str, object_id: str) -> str:
    """The template used: the nearest of the K, or one of them at random (the paper), seeded by the query's id."""
    if how == "nearest":
        return knn[0]
    return knn[int(np.random.default_rng(object_seed(0, "retrieval", object_id)).integers(len(knn)))]


@dataclass
class Deformation:
    """How a template is moved onto the target: FFD offsets (l, m, n, 3) metres over the lattice `box`
    (2, 3); offsets None is the identity (rigid transfer)."""

    template_id: str
    box: np.ndarray
    offsets: np.ndarray | None = None
    info: dict = field(default_factory=dict)


def start_scale(template, query: Query, cfg, first: Deformation | None = None) -> np.ndarray:
    """(3,) the log scale DeformNet starts from (cfg.deform_start = silhouette): the silhouette fit of the
    undeformed template to the query's mask and camera, the rigid_scale variant's own (zeros without a mask).
    first : that fit (silhouette_scale of this template and query) when already made."""
    first = silhouette_scale(template, query, cfg) if first is None else first
    return np.asarray(first.info.get("log_scale", np.zeros(3)), np.float32)


@torch.no_grad()
def deform(model, template, query: Query, cfg, first: Deformation | None = None) -> Deformation:
    """DeformNet's deformation of `template` toward the query's shape; with cfg.silhouette_refine, refined
    by a per-axis scale fitted to the query's mask (silhouette.refine; info gets its figures and seconds).
    first : silhouette_scale(template, query, cfg) when already made (evaluation shares it with rigid_scale)."""
    dev = cfg.torch_device()
    box = template_box(template, cfg.box_pad)
    start = start_scale(template, query, cfg, first) if getattr(model, "start", False) else None
    view = view_features(query.camera, query.silhouette, float((box[1] - box[0]).max()), start)[None].to(dev)
    x = image_tensor(query.image[None]).to(dev)
    vox = torch.as_tensor(template.voxels, dtype=torch.float32)[None, None].to(dev)
    model.eval()
    off, _ = predict_offsets(model, x, vox, view, torch.as_tensor(box)[None].to(dev))
    out = Deformation(template.object_id, box, off[0].cpu().numpy() * np.float32(cfg.deform_scale))
    if cfg.silhouette_refine and query.mask is not None:
        out = _fit_scale(template, query, cfg, out)
    return out


def silhouette_scale(template, query: Query, cfg) -> Deformation:
    """Rigid transfer with a per-axis scale of the template fitted to the query's mask and camera
    (silhouette.refine from zero offsets; the identity when the query has no mask or camera)."""
    box = template_box(template, cfg.box_pad)
    start = Deformation(template.object_id, box, np.zeros((*cfg.lattice, 3), np.float32))
    return _fit_scale(template, query, cfg, start) if query.mask is not None else start


def rigid_scale(template, query: Query, cfg, first: Deformation | None = None) -> Deformation:
    """The rigid_scale variant: silhouette_scale, then with cfg.silhouette_refine the same second fit that
    `deform` gives DeformNet's output (from where the first stopped, so its prior and clamp are centred
    there), so the baseline gets the deformed variant's test-time budget. With deform_start = silhouette and
    a zero net the two are then equal (tests/test_train_learning.py); info's seconds are both fits'.
    first : silhouette_scale(template, query, cfg) when already made."""
    d = silhouette_scale(template, query, cfg) if first is None else first
    if not (cfg.silhouette_refine and query.mask is not None):
        return d
    out = _fit_scale(template, query, cfg, d)
    out.info.update(seconds=out.info["seconds"] + d.info["seconds"], start_log_scale=d.info["log_scale"])
    return out


def _fit_scale(template, query: Query, cfg, d: Deformation) -> Deformation:
    t0 = time.perf_counter()
    off, info = refine(template.vertices, template.faces, d.offsets, d.box, query.mask, query.K, query.T,
                       steps=cfg.silhouette_steps, scale_prior=cfg.silhouette_scale_prior,
                       translate=cfg.silhouette_translate)
    return Deformation(d.template_id, d.box, off, dict(info, seconds=time.perf_counter() - t0))


def lattice_fit(template, query: Query, cfg, d: Deformation) -> Deformation:
    """The *_lattice variants: deformation d with every control point refitted to the query's mask
    (silhouette.refine_lattice, from d, pulled towards it); d unchanged when the query has no mask.
    info's seconds add the fit's to d's."""
    if query.mask is None:
        return d
    t0 = time.perf_counter()
    off, info = refine_lattice(template.vertices, template.faces, d.offsets, d.box, query.mask, query.K, query.T,
                               steps=cfg.lattice_steps, prior=cfg.lattice_prior)
    return Deformation(d.template_id, d.box, off, dict(
        info, seconds=time.perf_counter() - t0 + d.info.get("seconds", 0.0), start_log_scale=d.info.get("log_scale")))
