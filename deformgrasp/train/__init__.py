"""Learning grasp transfer from a deformgrasp dataset: template retrieval, DeformNet (FFD offsets), transfer, evaluation.

Needs the optional extra: pip install 'deformgrasp[train]' (torch). The dataset pipeline never
imports this package; it reads only the dataset's Parquet tables. Entry points for the CLI
are the plain functions `train`, `transfer`, `evaluate` and `aggregate` in `deformgrasp.train.api`.
The experiment's protocol is docs/grasp-transfer.md.
"""
from __future__ import annotations

TORCH_HINT = "the training commands need torch: pip install 'deformgrasp[train]'"


class TorchMissing(ImportError):
    """torch is not installed; the message says what to install."""


def require_torch():
    """Import torch or raise TorchMissing with the install line."""
    try:
        import torch
    except ImportError:
        raise TorchMissing(TORCH_HINT) from None
    return torch


def train(dataset_dir, out_dir, config=None, **kw):
    """Train retrieval + DeformNet on a dataset folder; returns the checkpoint path. See train.api.train."""
    require_torch()
    from .api import train as _train

    return _train(dataset_dir, out_dir, config, **kw)


def transfer(checkpoint, dataset_dir, query):
    """Transferred grasps for one object id (or image path) as a pyarrow Table. See train.api.transfer."""
    require_torch()
    from .api import transfer as _transfer

    return _transfer(checkpoint, dataset_dir, query)


def evaluate(checkpoint, dataset_dir, out_dir, **kw):
    """Table 1 figures on the test split: results.md/.parquet, tables/, panels/ in out_dir. See train.api.evaluate."""
    require_torch()
    from .api import evaluate as _evaluate

    return _evaluate(checkpoint, dataset_dir, out_dir, **kw)


def aggregate(eval_dirs, out_dir):
    """Tables over several evaluations (seeds, library sizes, heads). See train.aggregate."""
    require_torch()
    from .api import aggregate as _aggregate

    return _aggregate(eval_dirs, out_dir)
