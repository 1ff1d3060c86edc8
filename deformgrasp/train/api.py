"""The training API: the commands as plain functions (deformgrasp.app.train_commands wires them into typer).

- train(dataset_dir, out_dir, config, retrieval=None) -> checkpoint path: the template library
  (library.py), the retrieval embedding (or the one of an earlier checkpoint: it does not depend
  on the library or DeformNet's head, so trainings that differ only in those can share it), DeformNet.
- transfer(checkpoint, dataset_dir, query) -> pyarrow Table of transferred grasps for one
  object id of the dataset (closed and scored on its true mesh) or an image file (deformed
  grasps only: there is no true mesh to close the jaws on, so rfc is null).
- evaluate(checkpoint, dataset_dir, out_dir, overrides=None, try_grasps=None) -> summary dict;
  writes results.md, results.parquet, tables/*.parquet, rfc_hist.png, panels/*.png (report.py).
- aggregate(eval_dirs, out_dir) -> the multi-seed tables (aggregate.py).
A checkpoint holds the config, the dataset manifest's sha256, the library and training ids, the
torch version and thread count; transfer and evaluate warn when the dataset's manifest differs.
"""
from __future__ import annotations

import json
import logging
import os
import time
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..geometry.raycast import RayCaster
from ..schemas import arrow as A
from . import require_torch
from .aggregate import aggregate_runs
from .config import load_config
from .data import camera_distance_mode, decode_rgb, grasp_settings, load, manifest_sha256, up_axis
from .deform_training import shape_distances, train_deformnet
from .deformnet import build_model
from .evaluation import evaluate_objects
from .grasp_transfer import close_on_target, move_grasps
from .library import library_counts, template_ids
from .query import deform, neighbours, pick, query_of, query_of_image
from .retrieval import RetrievalNet, TemplateIndex, object_views, train_embedding
from .sim import SimTrier
from .scoring import score_pool

torch = require_torch()
log = logging.getLogger("deformgrasp.train")
RETRIEVAL_KEYS = ("image_size", "crop", "crop_pad", "max_views", "embed_dim")  # what a shared embedding must match


def _say(msg: str) -> None:
    log.info(msg)
    print(msg, flush=True)


def _load_objects(dataset_dir, cfg):
    return load(dataset_dir, cfg.image_size, max_views=cfg.max_views, crop=cfg.crop, crop_pad=cfg.crop_pad)


def _shape_distances(objects, train_ids, cfg, reuse):
    """Chamfer distances over the train split: those of checkpoint `reuse` when it computed the same ones."""
    if reuse is not None:
        other = torch.load(reuse, map_location="cpu", weights_only=False)
        sd = other.get("shape_distances")
        if sd is not None and sd["ids"] == train_ids and sd["seed"] == cfg.seed:
            return np.asarray(sd["D"], np.float32)
    return shape_distances(objects, train_ids, seed=cfg.seed)


def _retrieval(objects, train_ids, cfg, sd, log_fn, reuse, dataset_dir):
    """(RetrievalNet, losses, where it came from): trained here, or taken from checkpoint `reuse`."""
    if reuse is None:
        views = min(len(objects[i].images) for i in train_ids)
        net, losses = train_embedding(np.stack([objects[i].images[:views] for i in train_ids]), cfg, log_fn,
                                      np.stack([object_views(objects[i])[:views] for i in train_ids]), sd)
        return net, losses, "trained"
    other = torch.load(reuse, map_location="cpu", weights_only=False)
    if other["dataset_manifest_sha256"] != manifest_sha256(dataset_dir):
        raise ValueError(f"retrieval checkpoint {reuse} was trained on another dataset")
    diff = [k for k in RETRIEVAL_KEYS if other["config"][k] != getattr(cfg, k)]
    if diff:
        raise ValueError(f"retrieval checkpoint {reuse} differs in {', '.join(diff)}")
    net = RetrievalNet(cfg.embed_dim)
    net.load_state_dict(other["retrieval"])
    return net.to(cfg.torch_device()).eval(), other["retrieval_losses"], f"{reuse} (seed {other['config']['seed']})"


def train(dataset_dir, out_dir, config=None, log_fn=_say, retrieval=None) -> Path:
    cfg = load_config(config)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if camera_distance_mode(dataset_dir) != "metric":
        warnings.warn(f"{dataset_dir} was rendered with render.camera_distance=relative: the camera distance is "
                      "proportional to each object's size, so the models are told the target's size (use "
                      "camera_distance: metric for transfer experiments on objects in metres)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects = _load_objects(dataset_dir, cfg)
    train_ids = sorted(i for i, o in objects.items() if o.split == "train")
    if len(train_ids) < 3:
        raise ValueError(f"need at least 3 train-split objects, found {len(train_ids)}")
    library = template_ids(objects, cfg.templates_per_family, cfg.seed)
    dev = cfg.torch_device()
    t0 = time.perf_counter()
    sd = _shape_distances(objects, train_ids, cfg, retrieval)
    retr, rlosses, retr_from = _retrieval(objects, train_ids, cfg, sd, log_fn, retrieval, dataset_dir)
    t1 = time.perf_counter()
    index = TemplateIndex.build(retr, {i: objects[i] for i in library}, dev)
    # Held-out pairs for DeformNet's model selection: validation objects (never test ones) with the
    # template retrieval gives them from the library.
    held = {i: pick(neighbours(retr, index, query_of(objects[i], 0), cfg.k_retrieved(), dev), cfg.pick, i)
            for i in sorted(o for o in objects if objects[o].split == "val")}
    # DeformNet's training templates include what retrieval returns from the library for a training
    # shape's views (itself excluded): the kind of imperfect template it will deform at test time.
    retrieved = {i: sorted({t for v in range(min(4, len(objects[i].images)))
                            for t in neighbours(retr, index, query_of(objects[i], v), cfg.k_retrieved(), dev, exclude=i)})
                 for i in train_ids}
    net, history = train_deformnet(objects, cfg, log_fn, held_out=held or None, retrieved=retrieved, library=library,
                                   distances=(sd, train_ids))
    t2 = time.perf_counter()
    ckpt = dict(config=cfg.to_dict(), dataset_manifest_sha256=manifest_sha256(dataset_dir), dataset_dir=str(dataset_dir),
                template_ids=library, train_ids=train_ids, library_counts=library_counts(objects, library),
                retrieval=retr.state_dict(), deformnet=net.state_dict(), retrieval_from=retr_from,
                shape_distances=dict(ids=train_ids, seed=cfg.seed, D=sd.tolist()),
                retrieval_losses=rlosses, deform_history=history, camera_distance=camera_distance_mode(dataset_dir),
                camera_distance_median=float(np.median(np.concatenate([objects[i].cameras[:, 0] for i in train_ids]))),
                torch_version=torch.__version__, threads=torch.get_num_threads(),
                seconds=dict(retrieval=t1 - t0, deformnet=t2 - t1),
                seconds_per_epoch=dict(retrieval=(t1 - t0) / max(cfg.retrieval_epochs, 1) if retrieval is None else 0.0,
                                       deformnet=(t2 - t1) / max(cfg.deform_epochs, 1)))
    path = out / "checkpoint.pt"
    # written whole or not at all: a resumable grid skips a training whose checkpoint exists
    torch.save(ckpt, out / "checkpoint.pt.partial")
    os.replace(out / "checkpoint.pt.partial", path)
    (out / "train_log.json").write_text(json.dumps({k: ckpt[k] for k in (
        "retrieval_losses", "deform_history", "seconds", "seconds_per_epoch", "config", "library_counts",
        "retrieval_from", "threads", "torch_version")}, indent=1))
    log_fn(f"checkpoint written: {path} (library {ckpt['library_counts']})")
    return path


def load_checkpoint(checkpoint, dataset_dir=None):
    """(models dict, cfg, ckpt) on the config's device; warns when dataset_dir's manifest is not the training one."""

    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=False)
    # checkpoints written before deform_start existed hold a DeformNet without a start
    cfg = load_config({"deform_start": "none", **ckpt["config"]})
    dev = cfg.torch_device()
    retr = RetrievalNet(cfg.embed_dim)
    retr.load_state_dict(ckpt["retrieval"])
    net = build_model(cfg)
    net.load_state_dict(ckpt["deformnet"])
    if dataset_dir is not None and manifest_sha256(dataset_dir) != ckpt["dataset_manifest_sha256"]:
        warnings.warn(f"{dataset_dir}/data_manifest.yaml differs from the dataset the checkpoint was trained on")
    return dict(retrieval=retr.to(dev).eval(), deformnet=net.to(dev).eval()), cfg, ckpt


def _templates(dataset_dir, cfg, ckpt):
    objs = _load_objects(dataset_dir, cfg)
    missing = [i for i in ckpt["template_ids"] if i not in objs]
    if missing:
        raise ValueError(f"{len(missing)} template objects of the checkpoint are not in {dataset_dir} (e.g. {missing[0]})")
    return objs, {i: objs[i] for i in ckpt["template_ids"]}


def transfer(checkpoint, dataset_dir, query):
    """Transferred grasps for `query` (an object id of dataset_dir, or an image file) as a pyarrow Table."""

    models, cfg, ckpt = load_checkpoint(checkpoint, dataset_dir)
    objs, templates = _templates(dataset_dir, cfg, ckpt)
    dev = cfg.torch_device()
    target = objs.get(str(query))
    if target is None:
        p = Path(query)
        if not p.is_file():
            raise ValueError(f"{query!r} is neither an object id of {dataset_dir} nor an image file")
        # a bare image has no camera: the training views' median distance, 30 degrees up
        q = query_of_image(decode_rgb(p.read_bytes()), p.stem, ckpt.get("camera_distance_median", 0.65), cfg.image_size, cfg.crop_pad)
    else:
        q = query_of(target, cfg.eval_view)
    index = TemplateIndex.build(models["retrieval"], templates, dev)
    S = templates[pick(neighbours(models["retrieval"], index, q, cfg.k_retrieved(), dev, exclude=q.object_id), cfg.pick, q.object_id)]
    d = deform(models["deformnet"], S, q, cfg)
    mv = move_grasps(S, cfg.max_template_grasps, d.offsets, d.box, cfg.transfer_axis)
    n = len(mv["center"])
    if target is not None:
        caster = RayCaster(target.vertices, target.faces)
        parts = (target.face_part, target.part_names) if target.face_part is not None else None
        cl = close_on_target(caster, target.vertices, target.faces, mv, grasp_settings(dataset_dir)["max_width"], parts)
        rfc = score_pool(caster, q.object_id, mv["center"], mv["axis"], cl["ok"], grasp_settings(dataset_dir),
                         cfg.eval_rfc_samples, select=False)["report"]
    else:
        cl = dict(ok=np.zeros(n, bool), contact_a=mv["deformed_contact_a"], contact_b=mv["deformed_contact_b"],
                  width=mv["deformed_width"], part=np.full(n, "", object))
        rfc = np.full(n, np.nan)
    cols = dict(object_id=([q.object_id] * n, A.string), grasp_id=(list(range(n)), A.i64), template_id=([S.object_id] * n, A.string),
                template_grasp_id=(list(mv["template_grasp_id"]), A.i64), center=(list(mv["center"]), A.vec3),
                axis=(list(mv["axis"]), A.vec3), contact_a=(list(cl["contact_a"]), A.vec3),
                contact_b=(list(cl["contact_b"]), A.vec3), width=(list(cl["width"]), A.f64),
                closed=(list(cl["ok"]), pa.bool_()), rfc=(list(rfc), A.f64),
                deformed_contact_a=(list(mv["deformed_contact_a"]), A.vec3),
                deformed_contact_b=(list(mv["deformed_contact_b"]), A.vec3), template_rfc=(list(mv["template_rfc"]), A.f64),
                template_part=([str(x) for x in mv["template_part"]], A.string), part=([str(x) for x in cl["part"]], A.string))
    return pa.table({k: A.to_arrow(v, t) for k, (v, t) in cols.items()})


EVAL_OVERRIDES = ("k", "max_template_grasps", "eval_view", "eval_limit", "eval_points", "eval_rfc_samples",
                  "variants", "deform_scale", "panels", "panel_seed", "panel_pick", "transfer_axis", "silhouette_refine",
                  "silhouette_steps", "silhouette_scale_prior", "silhouette_translate", "threads",
                  "oracle_steps", "oracle_lr", "oracle_points", "pose_yaw_deg", "pose_center_mm", "pose_seed",
                  "lattice_steps", "lattice_prior")


def evaluate(checkpoint, dataset_dir, out_dir, log_fn=_say, overrides: dict | None = None, try_grasps=None,
             sim: bool = False) -> dict:
    """overrides : test-time settings replacing the checkpoint's (keys of EVAL_OVERRIDES), e.g.
    {"variants": ["deformed", "rigid"]}. try_grasps : optional simulated grasp trials (evaluation.TryGrasps);
    sim : True tries them with the grasp_sim stage's trial (sim.SimTrier; needs the collision table)."""
    if sim and try_grasps is None:
        try_grasps = SimTrier(dataset_dir)

    models, cfg, ckpt = load_checkpoint(checkpoint, dataset_dir)
    bad = sorted(set(overrides or {}) - set(EVAL_OVERRIDES))
    if bad:
        raise ValueError(f"{bad[0]!r} cannot be set at evaluation; settable: {', '.join(EVAL_OVERRIDES)}")
    if overrides:
        cfg = load_config({**cfg.to_dict(), **overrides})
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    objs, templates = _templates(dataset_dir, cfg, ckpt)
    settings = dict(grasp_settings(dataset_dir), up_axis=up_axis(dataset_dir))
    summary = evaluate_objects(models, objs, templates, cfg, settings, Path(out_dir), log_fn, try_grasps)
    # the draw counts behind every figure, as used: select = the dataset's grasps rfc_samples (scoring.score_pool)
    # how many silhouette fits rigid_scale got (query.rigid_scale; evaluations before it was refitted: 1)
    summary.update(draws=dict(select=settings["rfc_samples"], report=cfg.eval_rfc_samples),
                   rigid_scale_fits=2 if cfg.silhouette_refine else 1,
                   overrides=dict(overrides or {}), checkpoint=str(checkpoint), config=cfg.to_dict(),
                   library_counts=ckpt.get("library_counts", {}), seconds=time.perf_counter() - t0)
    # written whole or not at all (a resumable grid skips an evaluation whose summary.json exists)
    (Path(out_dir) / "summary.json.partial").write_text(json.dumps(summary, indent=1))
    os.replace(Path(out_dir) / "summary.json.partial", Path(out_dir) / "summary.json")
    return summary


def aggregate(eval_dirs, out_dir) -> dict:
    """Tables over several evaluations (seeds, library sizes, heads): see aggregate.py."""
    return aggregate_runs([Path(d) for d in eval_dirs], Path(out_dir))

