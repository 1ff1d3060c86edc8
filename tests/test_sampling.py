"""geometry.sampling.farthest_point_order, which thins hulls for pybullet and grasps for the overview picture."""
from __future__ import annotations

import itertools

import numpy as np

from deformgrasp.geometry.sampling import farthest_point_order


def _radius(points: np.ndarray, idx) -> float:
    """The k-center radius of a choice: the farthest any point is from its nearest chosen point."""
    return float(np.linalg.norm(points[:, None] - points[list(idx)][None], axis=2).min(axis=1).max())


def test_farthest_points_are_within_twice_the_best_k_center_radius_found_by_brute_force():
    rng = np.random.default_rng(7)
    for trial in range(20):
        pts = rng.normal(size=(10, 3)) * rng.uniform(0.1, 2.0, size=3)
        k = 1 + trial % 4
        best = min(_radius(pts, c) for c in itertools.combinations(range(len(pts)), k))
        idx = farthest_point_order(pts, k)
        assert len(set(idx.tolist())) == k
        assert _radius(pts, idx) <= 2 * best + 1e-12  # Gonzalez's greedy bound


def test_farthest_point_order_edges():
    pts = np.arange(12.0).reshape(4, 3)
    assert farthest_point_order(pts, 0).size == 0
    assert farthest_point_order(pts, 9).tolist() == [0, 1, 2, 3]
    assert farthest_point_order(pts, 2, first=1).tolist() == [1, 3]
    assert farthest_point_order(pts, 2).tolist() in ([0, 3], [3, 0])  # an end is farthest from the centroid
