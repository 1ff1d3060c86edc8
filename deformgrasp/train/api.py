"""The training API: the three commands as plain functions (deformgrasp.app.train_commands wires them into typer).

- train(dataset_dir, out_dir, config) -> checkpoint path: retrieval embedding + DeformNet.
- transfer(checkpoint, dataset_dir, query) -> pyarrow Table of transferred grasps for one
  object id of the dataset (closed and scored on its true mesh) or an image file (deformed
  grasps only: there is no true mesh to close the jaws on, so rfc is null).
- evaluate(checkpoint, dataset_dir, out_dir, overrides=None) -> summary dict; writes results.md,
  results.parquet, plots; overrides replace test-time settings of the checkpoint's config.
A checkpoint holds the config, the dataset manifest's sha256 and the template ids (the
dataset's train split); transfer and evaluate warn when the dataset's manifest differs.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..core.hashing import object_seed
from ..schemas import arrow as A
from . import require_torch
from .config import load_config
from .data import (
    DEFAULT_FOV_DEG,
    _decode_resize,
    absolute_view_features,
    grasp_settings,
    load,
    manifest_sha256,
    mask_from_rgb,
    object_silhouettes,
    silhouette_features,
    view_camera_mask,
)
from .deformnet import build_model, shape_distances, train_deformnet
from .evaluation import evaluate_objects
from .grasp_transfer import deform, deformed_axes, ffd_np, template_grasps, transfer_grasps
from .retrieval import RetrievalNet, TemplateIndex, embed, object_views, train_embedding

torch = require_torch()
log = logging.getLogger("deformgrasp.train")


def _say(msg: str) -> None:
    log.info(msg)
    print(msg, flush=True)


def train(dataset_dir, out_dir, config=None, log_fn=_say) -> Path:
    cfg = load_config(config)
    torch.manual_seed(cfg.seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects = load(dataset_dir, cfg.image_size, max_views=cfg.max_views)
    train_ids = sorted(i for i, o in objects.items() if o.split == "train")
    if len(train_ids) < 3:
        raise ValueError(f"need at least 3 train-split objects, found {len(train_ids)}")
    views = min(len(objects[i].images) for i in train_ids)
    t0 = time.perf_counter()
    sd = shape_distances(objects, train_ids, seed=cfg.seed)
    retr, rlosses = train_embedding(np.stack([objects[i].images[:views] for i in train_ids]), cfg, log_fn,
                                    np.stack([object_views(objects[i])[:views] for i in train_ids]), sd)
    t1 = time.perf_counter()
    # Held-out pairs for DeformNet's model selection: validation objects (never test ones) with the
    # template retrieval gives them.
    index = TemplateIndex.build(retr, {i: objects[i] for i in train_ids}, cfg.torch_device())
    held = {}
    for i in sorted(o for o in objects if objects[o].split == "val"):
        q = embed(retr, objects[i].images[:1], cfg.torch_device(), object_views(objects[i])[:1])[0]
        held[i] = index.pick(q, cfg.k, cfg.pick, seed_key=i)
    # DeformNet's training templates include what retrieval returns for each training shape's views
    # (itself excluded), the kind of imperfect template it will deform at test time.
    retrieved = {}
    for i in train_ids:
        nv = min(4, len(objects[i].images))
        qs = embed(retr, objects[i].images[:nv], cfg.torch_device(), object_views(objects[i])[:nv])
        retrieved[i] = sorted({t for q in qs for t in index.query(q, cfg.k, exclude=i)[0]})
    deform, history = train_deformnet(objects, cfg, log_fn, held_out=held or None, retrieved=retrieved)
    t2 = time.perf_counter()
    ratios = [objects[i].cameras[:, 0].mean() / float(np.ptp(objects[i].points, 0).max()) for i in train_ids]
    ckpt = dict(config=cfg.to_dict(), dataset_manifest_sha256=manifest_sha256(dataset_dir), dataset_dir=str(dataset_dir),
                template_ids=train_ids, retrieval=retr.state_dict(), deformnet=deform.state_dict(),
                retrieval_losses=rlosses, deform_history=history, camera_distance_ratio=float(np.median(ratios)),
                camera_distance_median=float(np.median(np.concatenate([objects[i].cameras[:, 0] for i in train_ids]))),
                seconds=dict(retrieval=t1 - t0, deformnet=t2 - t1),
                seconds_per_epoch=dict(retrieval=(t1 - t0) / max(cfg.retrieval_epochs, 1),
                                       deformnet=(t2 - t1) / max(cfg.deform_epochs, 1)))
    path = out / "checkpoint.pt"
    torch.save(ckpt, path)
    (out / "train_log.json").write_text(json.dumps(dict(retrieval_losses=rlosses, deform_history=history,
                                                        seconds=ckpt["seconds"], config=ckpt["config"]), indent=1))
    log_fn(f"checkpoint written: {path}")
    return path


def load_checkpoint(checkpoint, dataset_dir=None):
    """(models dict, cfg, ckpt) on the config's device; warns when dataset_dir's manifest is not the training one."""

    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=False)
    cfg = load_config(ckpt["config"])
    dev = cfg.torch_device()
    retr = RetrievalNet(cfg.embed_dim)
    retr.load_state_dict(ckpt["retrieval"])
    net = build_model(cfg)
    net.load_state_dict(ckpt["deformnet"])
    if dataset_dir is not None and manifest_sha256(dataset_dir) != ckpt["dataset_manifest_sha256"]:
        warnings.warn(f"{dataset_dir}/data_manifest.yaml differs from the dataset the checkpoint was trained on")
    return dict(retrieval=retr.to(dev).eval(), deformnet=net.to(dev).eval()), cfg, ckpt


def _templates(dataset_dir, cfg, ckpt):
    objs = load(dataset_dir, cfg.image_size, max_views=cfg.max_views)
    missing = [i for i in ckpt["template_ids"] if i not in objs]
    if missing:
        raise ValueError(f"{len(missing)} template objects of the checkpoint are not in {dataset_dir} (e.g. {missing[0]})")
    return objs, {i: objs[i] for i in ckpt["template_ids"]}


def transfer(checkpoint, dataset_dir, query):
    """Transferred grasps for `query` (an object id of dataset_dir, or an image file) as a pyarrow Table."""

    models, cfg, ckpt = load_checkpoint(checkpoint, dataset_dir)
    objs, templates = _templates(dataset_dir, cfg, ckpt)
    dev = cfg.torch_device()
    index = TemplateIndex.build(models["retrieval"], templates, dev)
    target = objs.get(str(query))
    if target is None:
        p = Path(query)
        if not p.is_file():
            raise ValueError(f"{query!r} is neither an object id of {dataset_dir} nor an image file")
        image, qid = _decode_resize(p.read_bytes(), cfg.image_size), p.stem
    else:
        v = min(cfg.eval_view, len(target.images) - 1)
        image, qid = target.images[v], target.object_id
    if target is not None:
        camera, sil = target.cameras[v], object_silhouettes(target)[v]
    else:  # a bare image has no camera: the training views' typical distance, 30 degrees up; silhouette from the RGB
        camera = np.array([ckpt.get("camera_distance_median", 0.5), 0.0, np.radians(30.0)], np.float32)
        m = mask_from_rgb(image)
        sil = silhouette_features(m, 0.5 * max(m.shape) / np.tan(np.radians(DEFAULT_FOV_DEG) / 2), camera[0])
    q = embed(models["retrieval"], image[None], dev, absolute_view_features(camera, sil)[None])[0]
    sid = index.pick(q, cfg.k, cfg.pick, seed_key=qid, exclude=qid)
    S = templates[sid]

    offsets, box = deform(models["deformnet"], S, image, camera, cfg, sil,
                          view_camera_mask(target, v) if target is not None else None)
    rng = np.random.default_rng(object_seed(cfg.seed, "transfer", qid))
    if target is not None:
        parts = (target.face_part, target.part_names) if target.face_part is not None else None
        tr = transfer_grasps(S, target.vertices, target.faces, offsets, box, grasp_settings(dataset_dir),
                             cfg.max_template_grasps, rng, parts, cfg.transfer_axis)
    else:
        idx = template_grasps(S, cfg.max_template_grasps)
        ca = ffd_np(np.asarray(S.grasps["contact_a"])[idx], offsets, box)
        cb = ffd_np(np.asarray(S.grasps["contact_b"])[idx], offsets, box)
        w = np.linalg.norm(cb - ca, axis=1)
        axis = deformed_axes(S, idx, offsets, box, cfg.transfer_axis, ca, cb)
        nan = np.full(len(idx), np.nan)
        tr = dict(template_grasp_id=np.asarray(S.grasps["grasp_id"])[idx], deformed_contact_a=ca, deformed_contact_b=cb,
                  center=(ca + cb) / 2, axis=axis, deformed_width=w,
                  template_rfc=np.asarray(S.grasps["rfc"])[idx], ok=np.zeros(len(idx), bool), contact_a=ca, contact_b=cb,
                  width=w, rfc=nan, template_part=np.full(len(idx), "", object), part=np.full(len(idx), "", object))
    n = len(tr["rfc"])
    cols = dict(object_id=([qid] * n, A.string), grasp_id=(list(range(n)), A.i64), template_id=([sid] * n, A.string),
                template_grasp_id=(list(tr["template_grasp_id"]), A.i64), center=(list(tr["center"]), A.vec3),
                axis=(list(tr["axis"]), A.vec3), contact_a=(list(tr["contact_a"]), A.vec3),
                contact_b=(list(tr["contact_b"]), A.vec3), width=(list(tr["width"]), A.f64),
                closed=(list(tr["ok"]), pa.bool_()), rfc=(list(tr["rfc"]), A.f64),
                deformed_contact_a=(list(tr["deformed_contact_a"]), A.vec3),
                deformed_contact_b=(list(tr["deformed_contact_b"]), A.vec3), template_rfc=(list(tr["template_rfc"]), A.f64),
                template_part=([str(x) for x in tr["template_part"]], A.string), part=([str(x) for x in tr["part"]], A.string))
    return pa.table({k: A.to_arrow(v, t) for k, (v, t) in cols.items()})


EVAL_OVERRIDES = ("k", "pick", "max_template_grasps", "eval_view", "eval_points", "transfer_axis", "silhouette_refine",
                  "silhouette_steps", "silhouette_scale_prior", "silhouette_translate")


def evaluate(checkpoint, dataset_dir, out_dir, log_fn=_say, overrides: dict | None = None) -> dict:
    """overrides : test-time settings replacing the checkpoint's (keys of EVAL_OVERRIDES), e.g.
    {"silhouette_refine": False} for the figures without silhouette refinement."""

    models, cfg, ckpt = load_checkpoint(checkpoint, dataset_dir)
    bad = sorted(set(overrides or {}) - set(EVAL_OVERRIDES))
    if bad:
        raise ValueError(f"{bad[0]!r} cannot be set at evaluation; settable: {', '.join(EVAL_OVERRIDES)}")
    if overrides:
        cfg = dataclasses.replace(cfg, **overrides)
    objs, templates = _templates(dataset_dir, cfg, ckpt)
    summary = evaluate_objects(models, objs, templates, cfg, grasp_settings(dataset_dir), Path(out_dir), log_fn)
    summary["overrides"] = dict(overrides or {})
    (Path(out_dir) / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
