"""Training and evaluation settings: one dataclass, defaults in code, overridable from a YAML file or a dict.

Units: metres for lengths; `box_pad` and `max_offset` are fractions of the lattice box.
The experiment's protocol (what each setting means for the comparison) is docs/grasp-transfer.md.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import yaml

HEADS = ("modes", "free", "scale")
DEFORM_STARTS = ("none", "silhouette")
# what a robot can do: the query's renders and the template library only (tests/test_train_leak.py)
# *_lattice: then every control point of the lattice fitted to the query's mask (silhouette.refine_lattice);
# rigid_scale_lattice is that fit without DeformNet, the baseline that says what the network adds to it
QUERY_VARIANTS = ("deformed", "rigid", "rigid_scale", "deformed_random", "rigid_random", "deformed_lattice",
                  "rigid_scale_lattice")
# bounds made with the target's TRUE geometry (train/oracle.py): never a method, always named oracle_
ORACLE_VARIANTS = ("oracle_scale", "oracle_ffd")
VARIANTS = QUERY_VARIANTS + ORACLE_VARIANTS
PANEL_PICKS = ("random", "differ")


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0  # initial weights, batches, and which train-split shapes are the templates
    device: str = "auto"  # auto: cuda when available, else cpu
    threads: int = 0  # torch.set_num_threads when > 0 (a training is reproducible for one thread count)
    image_size: int = 64  # query views are framed to their mask and resized to image_size x image_size
    crop: bool = True  # frame each view to its object mask (a robot's segmentation), pad crop_pad per side
    crop_pad: float = 0.15
    max_views: int = 24  # views per object used (the first ones by view index)
    # the template library: the grasp-annotated shapes transfer draws from. `templates_per_family` of
    # each category's train-split shapes (drawn by `seed`; nested: the first 4 of 8, ...), 0 = all of them.
    # Retrieval and DeformNet train on every train-split shape; test objects are never either.
    templates_per_family: int = 16
    # retrieval (lifted structured embedding)
    embed_dim: int = 64
    margin: float = 1.0
    retrieval_epochs: int = 20
    retrieval_lr: float = 1e-3
    retrieval_shapes_per_batch: int = 16
    retrieval_shape_weight: float = 1.0  # weight of the shape-similarity (Chamfer) term next to the lifted loss
    retrieval_views_per_shape: int = 8  # views of each shape in a batch, drawn at random each epoch
    k: int = 5  # K nearest templates at query time (at most templates_per_family: see k_retrieved)
    pick: str = "nearest"  # transfer's pick: nearest | random (the paper's random one of K, seeded by the query
    #                        id); evaluate measures both (the variants)
    # DeformNet
    head: str = "modes"  # modes: per-axis scale + `modes` learned lattice modes; free: a free (l, m, n, 3)
    #                      offset field (the paper); scale: the per-axis scale alone
    # where DeformNet starts: none = the undeformed template; silhouette = the template scaled per axis by the
    # silhouette fit to the query's mask (rigid_scale's fit, from the query alone), the net predicting the residual
    deform_start: str = "silhouette"
    # with a silhouette start, training pairs use only the first this many views of each target: the fit costs
    # ~0.5 s CPU per (view, template) pair (cached), too much for every view of every pair
    deform_start_views: int = 3
    lattice: tuple = (4, 4, 4)  # control points per axis (4 = cubic Bernstein, the paper's poster)
    box_pad: float = 0.15  # lattice box = bbox of template points and grasp contacts, grown by this x extent per side
    lam: float = 0.05  # weight of the L1 regulariser of the local (non-affine) offsets (paper: 0.05, on all)
    modes: int = 16  # dimension of the local deformation code (a learned basis of lattice modes)
    dropout: float = 0.1
    weight_decay: float = 1e-4
    deform_epochs: int = 30
    batch_size: int = 16  # paper: 16
    lr: float = 1e-3  # Adam, cosine decay ...
    lr_final: float = 5e-5  # ... to this
    train_points: int = 1024  # paper: 1024 points in training
    eval_points: int = 4096  # paper: 16384 at test time; capped by the points table
    train_template_k: int = 5  # DeformNet trains on random picks among the k library templates nearest the target
    # ... from every family (all), or from the target's own family only (family: at 4 templates per family, `all`
    # made 45% of the pairs cross families, carrying 54% of their Chamfer, while retrieval's pick is 87% same-family)
    train_pairs: str = "family"
    # transfer / evaluation
    max_template_grasps: int = 100  # the pool: template grasps transferred (best template rfc first), and as
    #                                 many of the target's own generated grasps (best stage rfc first)
    eval_rfc_samples: int = 100  # fresh Monte Carlo draws that score every reported figure (they choose nothing)
    eval_view: int = 0  # the render of each test object used as the query image
    eval_limit: int = 0  # evaluate this many test objects, drawn at random (panel_seed); 0: all of them
    variants: tuple = VARIANTS  # transfers evaluated on every test object (the generated grasps always are)
    deform_scale: float = 1.0  # a diagnostic: DeformNet's offsets times this (0: rigid, 1: as predicted)
    panels: int = 4  # Figure 1-style PNG panels of this many test objects, drawn at random (panel_seed)
    panel_seed: int = 0
    # which objects get panels: random (drawn by panel_seed, chosen by no result: an unbiased illustration) or
    # differ (PICKED BY RESULT, after every object is evaluated: the panels/2 where deformed's template-ranked
    # top-5 beats rigid_scale's most and the panels/2 where it loses most, ties by Chamfer; the two side by side)
    panel_pick: str = "random"
    # deformed grasps' closing axis (grasp_transfer.move_grasps): normal = the template axis carried like a surface
    # normal (J^-T axis, J the FFD's Jacobian at the grasp centre); contacts = deformed contact a -> deformed b
    transfer_axis: str = "normal"
    # test-time silhouette refinement (train/silhouette.py) of DeformNet's deformation: per-axis scale of the
    # deformed lattice fitted to the query view's object mask with its known camera. On by default since the
    # silhouette start (160 objects, one seed: Chamfer 0.90 -> 0.80 x rigid_scale's, docs/grasp-transfer.md; it
    # had lowered the Chamfer but not Table 1 on version 2 of the families). The rigid_scale variant gets the
    # same second fit on top of its own (query.rigid_scale), so both have the same test-time budget.
    silhouette_refine: bool = True
    silhouette_steps: int = 20  # Levenberg-Marquardt iterations (at most)
    silhouette_scale_prior: float = 1e-2  # weight of sum(log scale)^2, pull towards DeformNet's prediction
    silhouette_translate: bool = False  # also fit a translation (both frames are bbox-centred: off by default)
    # the *_lattice variants' fit of every control point to the mask (silhouette.refine_lattice): Levenberg-Marquardt
    # iterations, and the weight of sum(delta^2) (delta in box units) pulling towards the variant it starts from.
    # 1e-2 was chosen on 24 of the grid's test objects (seed 0, 4 templates; Chamfer / rigid_scale's: deformed 0.73,
    # + lattice 0.66 at 1e-2 against 0.80 at 1e-3; a second-difference penalty on top did no better), so the
    # figures for it are the held-out grid's (docs/grasp-transfer.md)
    lattice_steps: int = 15
    lattice_prior: float = 1e-2
    # the oracle_ffd bound (train/oracle.py): Adam steps, learning rate (box units per step), points per cloud
    oracle_steps: int = 300
    oracle_lr: float = 0.01
    oracle_points: int = 1024
    # the pose axis (train/pose.py): every transfer's grasps placed with the object frame turned by pose_yaw_deg
    # about the up axis (sign drawn) and its centre off by pose_center_mm (random direction), drawn per object
    # from pose_seed; 0 and 0: the true pose (what the paper assumes)
    pose_yaw_deg: float = 0.0
    pose_center_mm: float = 0.0
    pose_seed: int = 0

    def __post_init__(self):
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.deform_start not in DEFORM_STARTS:
            raise ValueError(f"deform_start must be one of {', '.join(DEFORM_STARTS)}, got {self.deform_start!r}")
        if self.train_pairs not in ("all", "family"):
            raise ValueError(f"train_pairs must be all or family, got {self.train_pairs!r}")
        bad = [v for v in self.variants if v not in VARIANTS]
        if bad:
            raise ValueError(f"unknown variant {bad[0]!r}; known: {', '.join(VARIANTS)}")
        if self.pick not in ("nearest", "random"):
            raise ValueError(f"pick must be nearest or random, got {self.pick!r}")
        if self.panel_pick not in PANEL_PICKS:
            raise ValueError(f"panel_pick must be one of {', '.join(PANEL_PICKS)}, got {self.panel_pick!r}")
        if self.panel_pick == "differ" and self.panels > 0 and not {"deformed", "rigid_scale"} <= set(self.variants):
            raise ValueError("panel_pick: differ compares deformed with rigid_scale: both must be in variants")
        if self.pose_yaw_deg < 0 or self.pose_center_mm < 0:
            raise ValueError("pose_yaw_deg and pose_center_mm are error magnitudes: >= 0")
        if self.templates_per_family < 0:
            raise ValueError("templates_per_family must be >= 0 (0: every train-split shape)")

    def k_retrieved(self) -> int:
        """The K used: k, but never more than a family's templates (with 4 per family and K = 5, one of the K
        would always be another family's, and the paper's random pick among them would be unfairly bad)."""
        return min(self.k, self.templates_per_family) if self.templates_per_family > 0 else self.k

    def torch_device(self):
        import torch

        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lattice"] = list(self.lattice)
        d["variants"] = list(self.variants)
        return d


def load_config(config=None) -> TrainConfig:
    """None -> defaults; a dict, a TrainConfig, or a YAML file path (keys as in TrainConfig; unknown keys are errors)."""
    if config is None:
        return TrainConfig()
    if isinstance(config, TrainConfig):
        return config
    if isinstance(config, (str, Path)):
        config = yaml.safe_load(Path(config).read_text()) or {}
        config = config.get("train", config)
    known = {f.name for f in fields(TrainConfig)}
    bad = sorted(set(config) - known)
    if bad:
        raise ValueError(f"unknown train config key {bad[0]!r}; known keys: {', '.join(sorted(known))}")
    c = dict(config)
    if "lattice" in c:
        lat = c["lattice"]
        c["lattice"] = tuple(int(v) for v in (lat if isinstance(lat, (list, tuple)) else (lat, lat, lat)))
    if "variants" in c:
        v = c["variants"]
        c["variants"] = tuple([v] if isinstance(v, str) else v)
    return TrainConfig(**c)
