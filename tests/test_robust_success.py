"""robust_success: trials under rfc's own noise model, seeded per grasp."""
from __future__ import annotations

import numpy as np

from deformgrasp.geometry.grasp_quality import Sigmas
from deformgrasp.geometry.pose_noise import perturbed_poses
from deformgrasp.stages import grasp_sim as S


def test_noisy_poses_have_rfcs_spread_and_stay_rigid():
    pose = np.eye(4)
    pose[:3, 3] = (0.02, -0.01, 0.03)
    s = Sigmas()
    q, mu = perturbed_poses(pose, s, 4000, np.random.default_rng(0), 1.0)
    R = q[:, :3, :3]
    assert np.allclose(np.einsum("kji,kjl->kil", R, R), np.eye(3), atol=1e-12)  # rotations
    assert np.allclose(np.linalg.det(R), 1.0)
    # translation: the gripper's and the object's noise together, hypot(5 mm, 10 mm) per axis
    # (plus the object's 0.01 rad turn about its origin, 3.7 cm away: 0.3 mm)
    std = q[:, :3, 3].std(axis=0)
    assert np.allclose(std, np.hypot(s.gripper_trans, s.object_trans), rtol=0.06)
    # rotation: the two turns compose, sqrt(0.001^2 + 0.01^2) per axis
    angle = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))
    per_axis = np.sqrt((angle ** 2).mean() / 3)
    assert abs(per_axis - np.hypot(s.gripper_rot, s.object_rot)) < 0.1 * s.object_rot
    assert abs(mu.mean() - 1.0) < 0.01 and abs(mu.std() - s.friction) < 0.01


def test_a_grasps_draws_depend_on_the_seed_and_its_id_not_on_the_other_grasps():
    p = S.GraspSimParams(robust_trials=4)
    poses = np.stack([np.eye(4), np.eye(4)])
    both, mu_both = S.robust_draws(poses, np.array([3, 7]), 11, p)
    alone, mu_alone = S.robust_draws(poses[1:], np.array([7]), 11, p)
    assert np.array_equal(both[4:], alone) and np.array_equal(mu_both[4:], mu_alone)
    other, _ = S.robust_draws(poses[1:], np.array([7]), 12, p)
    assert not np.array_equal(other, alone)
    assert not np.array_equal(both[:4], both[4:])  # same pose, another grasp id: other draws
