"""Chamfer distance between point clouds (Fan et al. 2017), the DeformNet loss and reconstruction metric.

The nearest neighbours are found without autograd (one distance matrix for both directions);
the distance is then recomputed on the matched pairs only, which gives the same value and the
same (sub)gradient as differentiating through min over the full distance matrix, at a fraction
of the memory and time.
"""
from __future__ import annotations

import numpy as np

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


def _min_sq(a, b, chunk: int):
    """a (N, 3), b (M, 3) tensors -> (N,) squared distance of each a point to its nearest b point."""
    return torch.cat([torch.cdist(a[lo:lo + chunk], b).min(1).values ** 2 for lo in range(0, len(a), chunk)])


def chamfer_np(a, b, chunk: int = 2048) -> float:
    """Chamfer distance of two numpy clouds (N, 3), (M, 3) as a float (same definition, no batch; float64,
    distance matrices in blocks of `chunk` rows)."""
    with torch.no_grad():
        a = torch.as_tensor(np.asarray(a, np.float64))
        b = torch.as_tensor(np.asarray(b, np.float64))
        return float(_min_sq(a, b, chunk).mean() + _min_sq(b, a, chunk).mean())
