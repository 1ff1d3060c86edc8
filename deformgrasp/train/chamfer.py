"""Chamfer distance between point clouds (Fan et al. 2017), the DeformNet loss and reconstruction metric.

The nearest neighbours are found without autograd (one distance matrix for both directions);
the distance is then recomputed on the matched pairs only, which gives the same value and the
same (sub)gradient as differentiating through min over the full distance matrix, at a fraction
of the memory and time.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from . import require_torch

torch = require_torch()


def _nearest(a, b):
    """a (B, N, 3), b (B, M, 3) -> ((B, N) index into b of each a point's nearest, (B, M) index into a of b's)."""
    with torch.no_grad():
        d = torch.cdist(a, b)
        return d.argmin(2), d.argmin(1)


def _gather(b, idx):
    return torch.gather(b, 1, idx[..., None].expand(-1, -1, b.shape[-1]))


def chamfer(a, b):
    """a (B, N, 3), b (B, M, 3) -> (B,) mean squared distance a->b plus b->a (units of the points squared)."""
    i_ab, i_ba = _nearest(a, b)
    ab = ((a - _gather(b, i_ab)) ** 2).sum(-1).mean(1)
    ba = ((b - _gather(a, i_ba)) ** 2).sum(-1).mean(1)
    return ab + ba


def chamfer_np(a, b, tree_a=None, tree_b=None) -> float:
    """Chamfer distance of two numpy clouds (N, 3), (M, 3) as a float (same definition, no batch; float64),
    by k-d tree nearest neighbours (exact; a dense distance matrix of 4096-point clouds took ~40x as long).
    tree_a / tree_b : optional prebuilt scipy cKDTree of a / b."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ta = tree_a if tree_a is not None else cKDTree(a)
    tb = tree_b if tree_b is not None else cKDTree(b)
    return float(np.mean(tb.query(a)[0] ** 2) + np.mean(ta.query(b)[0] ** 2))
