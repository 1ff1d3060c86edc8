"""`quality` and the score table of `deformgrasp report`: fitted on train, scored everywhere."""
from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from deformgrasp.app.cli import app
from deformgrasp.viz import scores as Q


def _made(n_obj=12, per=10, seed=0):
    """Objects split train/val/test; a grasp holds iff its lever is short (plus noise)."""
    rng = np.random.default_rng(seed)
    rows = []
    for o in range(n_obj):
        split = ("train", "train", "val", "test")[o % 4]
        for i in range(per):
            lever = rng.uniform(0, 0.05)
            rows.append(dict(object_id=f"o{o}", grasp_id=i, split=split,
                             success=bool(lever + rng.normal(0, 0.005) < 0.025),
                             robust_success=float(np.clip(1 - lever / 0.05, 0, 1)),
                             ferrari_canny=rng.random(), com_lever=lever, com_depth=rng.normal(0, 0.01),
                             width_ratio=rng.random(), normal_cos=rng.random(),
                             clearance=rng.uniform(0, 0.01), rfc=rng.random(),
                             collision_free=bool(i % 3)))
    d = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    d["com_depth_abs"] = np.abs(d["com_depth"])
    return d


def test_quality_is_fitted_on_train_rows_only_and_ranks_the_held_grasps():
    d = _made()
    fit = Q.fit_quality(d)
    flipped = dict(d, success=np.where(d["split"] == "train", d["success"], ~d["success"]))
    assert Q.fit_quality(flipped)["coefficients"] == pytest.approx(fit["coefficients"])
    assert fit["train_rows"] == int((d["split"] == "train").sum())
    rep = Q.scores_report(d)
    test = rep["table"][("test", "all")]
    assert test["quality"]["auc"] > 0.9 and test["com_lever"]["auc"] > 0.9  # oriented: short lever
    assert test["com_lever"]["lo"] <= test["com_lever"]["auc"] <= test["com_lever"]["hi"]
    assert test["com_lever"]["rho"] == pytest.approx(1.0)  # robust_success falls with the lever
    assert 0.3 < test["rfc"]["auc"] < 0.7  # noise ranks nothing


def test_auc_is_the_pairwise_probability():
    assert Q.auc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([False, False, True, True])) == 1.0
    assert Q.auc(np.array([0.5, 0.5]), np.array([True, False])) == 0.5


def test_report_prints_the_score_table_and_writes_the_fit(tmp_path):
    d = _made()
    out = tmp_path / "ds"
    from deformgrasp.pipeline.store import part_name

    sim_cols = ["object_id", "grasp_id", "success", "robust_success", "ferrari_canny", "com_lever",
                "com_depth", "width_ratio", "normal_cos", "clearance"]
    n = len(d["success"])
    sim = {c: d[c] for c in sim_cols}
    sim["outcome"] = np.where(d["success"], "held", "slipped")
    sim["selected_by"] = np.array(["spread"] * n)
    tables = {"grasp_sim": sim,
              "grasps": dict(object_id=d["object_id"], grasp_id=d["grasp_id"], rfc=d["rfc"],
                             collision_free=d["collision_free"], ferrari_canny=d["ferrari_canny"]),
              "objects": dict(object_id=np.unique(d["object_id"]),
                              split=np.array([d["split"][d["object_id"] == o][0]
                                              for o in np.unique(d["object_id"])]))}
    for name, cols in tables.items():
        (out / name).mkdir(parents=True)
        pq.write_table(pa.table({k: list(v) for k, v in cols.items()}), out / name / part_name(0, 1, "train"))
    r = CliRunner().invoke(app, ["report", "--out", str(out), "--to", str(tmp_path / "pics")])
    assert r.exit_code == 0, r.output
    assert "quality fitted on train only" in r.output and "test/collision_free" in r.output
    fit = json.loads((tmp_path / "pics" / "quality.json").read_text())
    assert fit["scores"] == list(Q.SCORES) and len(fit["coefficients"]) == len(Q.SCORES)
    assert list((tmp_path / "pics").glob("calibration_*.png"))


def test_grasp_features_of_a_box_grasp_off_its_centre_are_exact():
    import trimesh

    from deformgrasp.geometry.gripper import grasp_pose
    from deformgrasp.geometry.mass import mass_properties
    from deformgrasp.stages import grasp_sim as S

    box = trimesh.creation.box((0.03, 0.04, 0.05))
    mass = mass_properties(box.vertices, box.faces)
    c = np.array([[0.0, 0.012, 0.005]])  # 12 mm along y, 5 mm along z off the centre
    pose = grasp_pose(c, np.array([[1.0, 0, 0]]), np.array([[0, 0, -1.0]]))
    t = pa.table({"contact_a": [[-0.015, 0.012, 0.005]], "contact_b": [[0.015, 0.012, 0.005]],
                  "normal_a": [[-1.0, 0, 0]], "normal_b": [[1.0, 0, 0]],
                  "pose": [pose[0].reshape(-1).tolist()], "friction": [0.5], "width": [0.03]})
    f = S.grasp_features(t, np.array([0]), mass, box.vertices, 0.08)
    assert f["com_lever"][0] == pytest.approx(np.hypot(0.012, 0.005))
    # the approach is -z: the centre of mass, 5 mm below the grasp centre, is 5 mm beyond it
    assert f["com_depth"][0] == pytest.approx(-0.005 * -1.0)
    assert f["width_ratio"][0] == pytest.approx(0.03 / 0.08)
    assert f["normal_cos"][0] == pytest.approx(1.0)
    assert f["ferrari_canny"][0] > 0
