"""Chamfer distance between point clouds (Fan et al. 2017), the DeformNet loss and reconstruction metric."""
from __future__ import annotations

from . import require_torch

torch = require_torch()


def chamfer(a, b):
    """a (B, N, 3), b (B, M, 3) -> (B,) mean squared distance a->b plus b->a (units of the points squared)."""
    d = torch.cdist(a, b) ** 2
    return d.min(2).values.mean(1) + d.min(1).values.mean(1)


def chamfer_np(a, b, chunk: int = 4096) -> float:
    """Chamfer distance of two numpy clouds (N, 3), (M, 3) as a float (same definition, no batch)."""
    with torch.no_grad():
        return float(chamfer(torch.tensor(a, dtype=torch.float32)[None], torch.tensor(b, dtype=torch.float32)[None])[0])
