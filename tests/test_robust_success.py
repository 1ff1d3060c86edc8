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


def test_robust_grasps_take_top_k_and_spread_rows_in_turn():
    why = np.array(["top_k"] * 4 + ["spread"] * 2, dtype=object)
    assert S.robust_rows(why, 5).tolist() == [0, 4, 1, 5, 2]
    assert S.robust_rows(why, 0).tolist() == []
    assert S.robust_rows(why[:3], 9).tolist() == [0, 1, 2]


def test_the_stage_writes_robust_success_for_the_chosen_grasps(tmp_path):
    import trimesh
    from test_geometry_tables import meshes_table
    from test_grasp_sim import hull_row

    from deformgrasp.schemas import get
    from deformgrasp.schemas.rows import rows_to_table
    from deformgrasp.stages import grasps as grasps_stage
    from deformgrasp.stages import run_one

    box = trimesh.creation.box((0.04, 0.05, 0.06))
    meshes = meshes_table("box", box)
    g = run_one(grasps_stage.STAGE, {"object_id": "box"}, tables={"meshes": meshes})
    tables = {"meshes": meshes, "collision": rows_to_table(get("collision"), [hull_row(box)]),
              "grasps": rows_to_table(get("grasps"), g)}
    params = S.GraspSimParams(top_k=3, num_spread=3, robust_trials=3, robust_grasps=4)
    rows = run_one(S.STAGE, {"object_id": "box"}, tables=tables, params=params, seed=2)
    robust = [r for r in rows if r["robust_trials"]]
    assert len(robust) == 4 and all(r["robust_trials"] == 3 for r in robust)
    for r in robust:
        p = r["robust_success"]
        assert p in (0.0, 1 / 3, 2 / 3, 1.0)
        assert r["robust_success_se"] == np.sqrt(p * (1 - p) / 3)
    assert all(np.isnan(r["robust_success"]) for r in rows if not r["robust_trials"])
