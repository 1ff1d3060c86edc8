"""Free-form deformation (Sederberg & Parry 1986): a trivariate Bernstein lattice moving points.

Owns: the lattice box, the Bernstein weights and `ffd`, differentiable in points and offsets.
A lattice of (l, m, n) control points per axis has degrees (l-1, m-1, n-1); the default
4x4x4 is cubic. A point p with local coordinates (s, t, u) = (p - lo) / (hi - lo) moves to

    p' = sum_ijk B_i(s) B_j(t) B_k(u) (P_ijk + dP_ijk) = p + sum_ijk B_i(s) B_j(t) B_k(u) dP_ijk

because the regular lattice P reproduces p exactly (linear precision of the Bernstein basis),
for points outside [0, 1]^3 too; with dP = 0 it is the identity. Outside the box the
deformation extrapolates polynomially, so the box is padded to cover grasp contacts
(`lattice_box`). The same call moves surface points and grasp contacts, which is what makes
grasps follow the shape. Offsets are in the points' units (metres in the object frame).
"""
from __future__ import annotations

from math import comb

import numpy as np

from . import require_torch

DEFAULT_LATTICE = (4, 4, 4)


def _torch():
    return require_torch()


def lattice_box(points: np.ndarray, pad: float = 0.15, min_extent: float = 1e-3) -> np.ndarray:
    """(2, 3) [lo, hi] box around points (n, 3), grown by `pad` x its extent on each side (thin axes to min_extent)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    lo, hi = p.min(0), p.max(0)
    ext = np.maximum(hi - lo, min_extent)
    mid = (lo + hi) / 2
    half = ext * (0.5 + pad)
    return np.stack([mid - half, mid + half]).astype(np.float32)


def bernstein(s, degree: int):
    """s : (..., ) tensor -> (..., degree + 1) Bernstein basis values B_i^degree(s)."""
    torch = _torch()
    i = torch.arange(degree + 1, dtype=s.dtype, device=s.device)
    c = torch.tensor([comb(degree, k) for k in range(degree + 1)], dtype=s.dtype, device=s.device)
    s = s.unsqueeze(-1)
    return c * s**i * (1 - s) ** (degree - i)


def weights(points, box, lattice=DEFAULT_LATTICE):
    """points (B, N, 3), box (B, 2, 3) -> (B, N, l*m*n) trivariate weights, lattice index order (i, j, k)."""
    torch = _torch()
    lo, hi = box[:, 0:1, :], box[:, 1:2, :]
    stu = (points - lo) / (hi - lo)
    bs = [bernstein(stu[..., a], lattice[a] - 1) for a in range(3)]
    w = torch.einsum("bni,bnj,bnk->bnijk", *bs)
    return w.reshape(*points.shape[:2], -1)


def ffd(points, offsets, box, lattice=None):
    """Deform points by control-point offsets.

    points  : (B, N, 3) or (N, 3) tensor, same units as box.
    offsets : (B, l, m, n, 3) or (l, m, n, 3) tensor, control point displacements dP_ijk.
    box     : (B, 2, 3) or (2, 3) tensor, the lattice's [lo, hi].
    Returns the deformed points, shaped like `points`.
    """
    single = points.dim() == 2
    if single:
        points, offsets, box = points[None], offsets[None], box[None]
    lattice = tuple(offsets.shape[1:4]) if lattice is None else tuple(lattice)
    w = weights(points, box.to(points.dtype), lattice)
    out = points + w @ offsets.reshape(offsets.shape[0], -1, 3).to(points.dtype)
    return out[0] if single else out


def lattice_points(box, lattice=DEFAULT_LATTICE):
    """box (B, 2, 3) -> (B, l, m, n, 3) regular control point positions P_ijk."""
    torch = _torch()
    axes = [torch.linspace(0, 1, n, dtype=box.dtype, device=box.device) for n in lattice]
    g = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)  # (l, m, n, 3) in [0, 1]
    lo, hi = box[:, 0], box[:, 1]
    return lo[:, None, None, None] + g[None] * (hi - lo)[:, None, None, None]
