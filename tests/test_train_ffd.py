"""FFD: identity at zero offsets, exact for affine lattices, gradients match finite differences."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformgrasp.train.ffd import ffd, lattice_box, lattice_points  # noqa: E402


def _setup(lattice=(4, 4, 4), n=200, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.1, 0.1, (n, 3)) * [1.0, 0.5, 0.3]
    box = lattice_box(pts, pad=0.15)
    return torch.as_tensor(pts), torch.as_tensor(box, dtype=torch.float64), lattice


@pytest.mark.parametrize("lattice", [(4, 4, 4), (3, 5, 2)])
def test_zero_offsets_are_the_identity_inside_and_outside_the_box(lattice):
    p, box, _ = _setup(lattice)
    outside = p * 3.0  # far outside the lattice box: the Bernstein polynomial still reproduces p
    for q in (p, outside):
        out = ffd(q, torch.zeros(*lattice, 3, dtype=torch.float64), box)
        assert torch.allclose(out, q, atol=1e-12)


def test_lattice_moved_by_an_affine_map_moves_points_by_the_same_map():
    p, box, lattice = _setup()
    rng = np.random.default_rng(1)
    A = torch.as_tensor(np.eye(3) + 0.3 * rng.standard_normal((3, 3)))
    t = torch.as_tensor(rng.standard_normal(3) * 0.02)
    P = lattice_points(box[None], lattice)[0]  # (4, 4, 4, 3)
    offsets = P @ A.T + t - P
    out = ffd(p, offsets, box)
    assert torch.allclose(out, p @ A.T + t, atol=1e-10)
    # Batched call gives the same as single calls.
    outb = ffd(torch.stack([p, p * 0.5]), torch.stack([offsets, offsets]), torch.stack([box, box]))
    assert torch.allclose(outb[0], out) and torch.allclose(outb[1], ffd(p * 0.5, offsets, box))


def test_ffd_gradient_matches_finite_differences():
    p, box, lattice = _setup((3, 3, 3), n=12)
    off = (0.01 * torch.randn(*lattice, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))).requires_grad_()
    pts = p.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda q, o: ffd(q, o, box), (pts, off), eps=1e-6, atol=1e-6)


def test_a_control_point_offset_moves_nearby_points_most():
    p, box, lattice = _setup()
    off = torch.zeros(*lattice, 3, dtype=torch.float64)
    off[3, 3, 3] = torch.tensor([0.0, 0.0, 0.05], dtype=torch.float64)  # the (+x, +y, +z) corner
    moved = (ffd(p, off, box) - p)[:, 2]
    corner = box[1]
    near = torch.linalg.norm(p - corner, dim=1)
    assert (moved >= 0).all() and moved[near.argmin()] > 5 * moved[near.argmax()]
