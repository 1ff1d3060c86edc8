"""Training settings: one dataclass, defaults in code, overridable from train_config.yaml or a dict.

Units: metres for lengths; `box_pad` and `max_offset` are fractions of the lattice box.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import yaml


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    device: str = "auto"  # auto: cuda when available, else cpu
    image_size: int = 64  # renders are resized to image_size x image_size
    max_views: int = 24  # views per object used (the first ones by view index)
    # retrieval (lifted structured embedding)
    embed_dim: int = 64
    margin: float = 1.0
    retrieval_epochs: int = 30
    retrieval_lr: float = 1e-3
    retrieval_shapes_per_batch: int = 16
    retrieval_shape_weight: float = 1.0  # weight of the shape-similarity (Chamfer) term next to the lifted loss
    retrieval_views_per_shape: int = 8  # views of each shape in a batch, drawn at random each epoch
    k: int = 5  # K nearest templates at query time
    pick: str = "nearest"  # nearest | random (the paper's random one of K, seeded by the query id)
    # DeformNet
    lattice: tuple = (4, 4, 4)  # control points per axis (4 = cubic Bernstein, the paper's poster)
    box_pad: float = 0.15  # lattice box = bbox of template points and grasp contacts, grown by this x extent per side
    lam: float = 0.05  # weight of the L1 regulariser of the local (non-affine) offsets (paper: 0.05, on all)
    modes: int = 16  # dimension of the local deformation code (a learned basis of lattice modes)
    dropout: float = 0.1
    weight_decay: float = 1e-4
    deform_epochs: int = 80
    batch_size: int = 16  # paper: 16
    lr: float = 1e-3  # Adam, cosine decay ...
    lr_final: float = 5e-5  # ... to this
    train_points: int = 1024  # paper: 1024 points in training
    eval_points: int = 4096  # paper: 16384 at test time; capped by the points table
    train_template_k: int = 5  # DeformNet trains on random picks among the k shapes nearest to the target (Chamfer)
    # transfer / evaluation
    max_template_grasps: int = 100  # template grasps transferred, best by their template rfc first
    eval_view: int = 0  # the render of each test object used as the query image
    # deformed grasps' closing axis (grasp_transfer.transfer_grasps): normal = the template axis carried like a surface
    # normal (J^-T axis, J the FFD's Jacobian at the grasp centre); contacts = deformed contact a -> deformed b
    transfer_axis: str = "normal"
    # test-time silhouette refinement (train/silhouette.py): per-axis scale of the deformed lattice fitted to the
    # query view's object mask with its known camera; needs the renders' intrinsics/extrinsics. Off by default:
    # on the parametric families it lowers the Chamfer to the truth (3.3e-5 -> 2.6e-5 m^2 on the test split)
    # but not Table 1 (deformed - rigid -0.004 +- 0.008 top-50, see README)
    silhouette_refine: bool = False
    silhouette_steps: int = 20  # Levenberg-Marquardt iterations (at most)
    silhouette_scale_prior: float = 1e-2  # weight of sum(log scale)^2, pull towards DeformNet's prediction
    silhouette_translate: bool = False  # also fit a translation (both frames are bbox-centred: off by default)

    def torch_device(self):
        import torch

        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lattice"] = list(self.lattice)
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
    return TrainConfig(**c)
