"""`evaluate` writes the tables (Markdown and Parquet) with the protocol's columns, and the Figure 1-style panels;
scoring never reports a figure with the draws that chose it; pools are of equal size; simulation plugs in."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

from deformgrasp.train.config import VARIANTS  # noqa: E402  (after the torch skip: config needs none)

SOURCES = ("generated", *VARIANTS)
POOL = 12


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    from deformgrasp.train import evaluate, train
    from deformgrasp.train.toy import build_toy_dataset

    root = tmp_path_factory.mktemp("eval")
    ds = build_toy_dataset(root / "ds", per_family=10, views=2, n_points=512, n_grasps=POOL + 4,
                           families=["mug", "remote"], val=True)
    ck = train(ds, root / "run", dict(retrieval_epochs=1, deform_epochs=1, batch_size=4, train_points=128,
                                      eval_points=256, max_template_grasps=POOL, templates_per_family=3, threads=1),
               log_fn=lambda s: None)
    tried = []

    def try_grasps(target, centers, axes, widths):  # SimTrier's place (tested in test_grasp_sim); here: did the jaws close
        from deformgrasp.geometry.raycast import RayCaster, contacts_along_axis

        tried.append((target.object_id, len(centers)))
        return contacts_along_axis(RayCaster(target.vertices, target.faces), centers, axes, 0.085)[0].astype(float)

    s = evaluate(ck, ds, root / "eval", log_fn=lambda s: None,
                 overrides={"panels": 2, "eval_rfc_samples": 32, "oracle_steps": 30},
                 try_grasps=try_grasps)
    return root, ds, ck, s, tried


def test_tables_hold_the_protocol_columns(evaluated):
    root, *_ = evaluated
    out = root / "eval"
    t1 = pq.read_table(out / "tables" / "table1.parquet")
    assert t1.column_names == ["category", "source", "ranking", "metric", "mean", "se", "n"]
    rows = t1.to_pylist()
    assert {r["source"] for r in rows} == set(SOURCES)
    assert {r["category"] for r in rows} == {"all", "mug", "remote"}
    assert {(r["ranking"], r["metric"]) for r in rows if r["source"] == "deformed"} == {
        ("oracle", "top50"), ("oracle", "top5"), ("oracle", "best"), ("oracle", "all"),
        ("template", "top50"), ("template", "top5"), ("template", "best"),
        ("robot", "sim_first1"), ("robot", "sim_first5")}  # physical success in the robot's order
    pr = pq.read_table(out / "tables" / "paired.parquet")
    assert pr.column_names == ["category", "comparison", "ranking", "metric", "mean", "se", "n", "z"]
    comps = {r["comparison"] for r in pr.to_pylist()}
    assert {"deformed - rigid", "deformed - rigid_scale", "rigid_scale - rigid", "deformed_random - rigid_random",
            "deformed - deformed_random"} <= comps
    ms = pq.read_table(out / "tables" / "measures.parquet")
    assert ms.column_names == ["category", "measure", "source", "value"]
    assert {"closed", "semantic_retention", "chamfer", "recall_at_k", "pool", "sim_first1", "sim_first5"} <= set(
        ms.column("measure").to_pylist())
    per_object = pq.read_table(out / "results.parquet")
    assert per_object.num_rows == 4
    for src in SOURCES:
        for col in ("oracle_top50", "oracle_top5", "oracle_best", "all", "pool", "sim_first1", "sim_first5"):
            assert f"{src}_{col}" in per_object.column_names, (src, col)
    for src in SOURCES[1:]:
        for col in ("template_top5", "template_best", "samedraws_top5", "closed", "chamfer", "template_id"):
            assert f"{src}_{col}" in per_object.column_names, (src, col)
    md = (out / "results.md").read_text()
    assert "| generated on the true shape | oracle |" in md and "| deformed - rigid | template |" in md
    assert json.loads((out / "summary.json").read_text())["objects"] == 4


def test_the_paired_se_is_the_sd_of_per_object_differences_over_root_n(evaluated):
    root, *_ = evaluated
    rows = pq.read_table(root / "eval" / "results.parquet").to_pylist()
    d = np.array([r["deformed_template_top5"] - r["rigid_template_top5"] for r in rows])
    got = next(r for r in pq.read_table(root / "eval" / "tables" / "paired.parquet").to_pylist()
               if r["category"] == "all" and r["comparison"] == "deformed - rigid" and r["ranking"] == "template"
               and r["metric"] == "top5")
    assert got["mean"] == pytest.approx(d.mean()) and got["n"] == 4
    assert got["se"] == pytest.approx(d.std(ddof=1) / 2.0)


def test_pools_are_equal_and_rankings_differ_only_in_order(evaluated):
    root, *_ = evaluated
    for r in pq.read_table(root / "eval" / "results.parquet").to_pylist():
        assert {r[f"{s}_pool"] for s in SOURCES} == {POOL}
        for s in SOURCES[1:]:
            # the whole pool's mean does not depend on the order; the oracle's best-first order can only help top-k
            assert r[f"{s}_oracle_top50"] == pytest.approx(r[f"{s}_template_top50"])  # pool < 50: all of it
            assert r[f"{s}_oracle_top50"] == pytest.approx(r[f"{s}_all"])


def test_panels_are_drawn_for_random_test_objects_with_a_fixed_seed(evaluated):
    from deformgrasp.train.evaluation import panel_objects

    root, *_, s, _ = evaluated
    pngs = sorted(p.stem for p in (root / "eval" / "panels").glob("*.png"))
    assert len(pngs) == 2 and all((root / "eval" / "panels" / f"{p}.png").stat().st_size > 5000 for p in pngs)
    tests = [r["object_id"] for r in pq.read_table(root / "eval" / "results.parquet").to_pylist()]
    assert pngs == panel_objects(tests, 2, 0) == s["panels"]  # a function of the test ids and the seed alone
    assert panel_objects(tests, 2, 0) == panel_objects(list(reversed(tests)), 2, 0)


def _extremes(rows: list[dict], n: int) -> list[str]:
    """The objects panel_pick differ must show, by plain sorting: the ceil(n/2) largest deformed - rigid_scale
    template-ranked top-5 differences, then the n/2 smallest, ties by Chamfer difference, then id."""
    d = {r["object_id"]: (r["deformed_template_top5"] - r["rigid_scale_template_top5"],
                          r["rigid_scale_chamfer"] - r["deformed_chamfer"]) for r in rows}
    wins = sorted(d, key=lambda o: (-d[o][0], -d[o][1], o))[:(n + 1) // 2]
    return wins + [o for o in sorted(d, key=lambda o: (d[o][0], d[o][1], o)) if o not in wins][:n // 2]


def test_panels_picked_by_result_are_the_extremes_of_deformed_minus_rigid_scale(evaluated, tmp_path):
    """panel_pick differ: the panels are of the objects whose deformed - rigid_scale top-5 (template ranking,
    report draws) is largest and smallest in results.parquet, both signs, and their PNGs are written."""
    from deformgrasp.train import evaluate
    from deformgrasp.train.evaluation import differing_objects, panel_objects

    root, ds, ck, *_ = evaluated
    with pytest.raises(ValueError, match="both must be in variants"):
        evaluate(ck, ds, tmp_path / "bad", log_fn=lambda s: None,
                 overrides={"panel_pick": "differ", "variants": ["deformed", "rigid"]})
    s = evaluate(ck, ds, tmp_path / "eval", log_fn=lambda s: None,
                 overrides={"panels": 2, "panel_pick": "differ", "eval_rfc_samples": 32,
                            "variants": ["deformed", "rigid_scale"]})
    rows = pq.read_table(tmp_path / "eval" / "results.parquet").to_pylist()
    diff = np.array([r["deformed_template_top5"] - r["rigid_scale_template_top5"] for r in rows])
    cham = np.array([r["rigid_scale_chamfer"] - r["deformed_chamfer"] for r in rows])
    ids = [r["object_id"] for r in rows]
    # the arg-max and arg-min of the difference column (ties by the Chamfer difference), by numpy
    assert s["panel_pick"] == "differ" and s["panels"] == _extremes(rows, 2) == [
        ids[np.lexsort((-cham, -diff))[0]], ids[np.lexsort((cham, diff))[0]]]
    assert np.ptp(diff) > 0  # the toy's transfers do differ: the check is not of ties alone
    pngs = sorted(p.stem for p in (tmp_path / "eval" / "panels").glob("*.png"))
    assert pngs == sorted(s["panels"]) and all((tmp_path / "eval" / "panels" / f"{p}.png").stat().st_size > 5000
                                              for p in pngs)
    # the rule itself, on made-up rows with ties and both signs (an odd n gives the extra one to the wins)
    made = [dict(object_id=f"o{i}", deformed_template_top5=t, rigid_scale_template_top5=0.5, deformed_chamfer=c,
                 rigid_scale_chamfer=2.0) for i, (t, c) in enumerate([(0.5, 1.0), (0.9, 1.5), (0.9, 1.0), (0.1, 1.0),
                                                                      (0.1, 3.0), (0.6, 1.0), (float("nan"), 0.0)])]
    assert differing_objects(made, 3) == _extremes(made[:-1], 3) == ["o2", "o1", "o4"]
    assert differing_objects(made, 20) == _extremes(made[:-1], 20)  # every finite one once, the NaN left out
    assert panel_objects([r["object_id"] for r in rows], 2, 0) != [] and differing_objects(made, 0) == []


def test_simulation_plug_in_tries_the_first_five_of_each_pool(evaluated):
    root, *_, tried = evaluated
    assert len(tried) == 4 * len(SOURCES) and {n for _, n in tried} == {5}
    rows = pq.read_table(root / "eval" / "results.parquet").to_pylist()
    assert all(r["generated_sim_first1"] == 1.0 for r in rows)  # the object's own grasps close on it
    assert all(0 <= r["rigid_sim_first5"] <= 1 for r in rows)
    pr = [r for r in pq.read_table(root / "eval" / "tables" / "paired.parquet").to_pylist() if r["ranking"] == "robot"]
    d = {(r["category"], r["comparison"], r["metric"]): r for r in pr}
    got = d[("all", "deformed - rigid", "sim_first5")]
    diff = [r["deformed_sim_first5"] - r["rigid_sim_first5"] for r in rows]
    assert got["mean"] == pytest.approx(np.mean(diff)) and got["n"] == len(rows)
    assert "Physical success in pybullet" in (root / "eval" / "results.md").read_text()


def test_sim_trials_run_for_every_variant_with_a_pose_error(evaluated, tmp_path):
    """`evaluate --sim`'s trier (train/sim.SimTrier: pybullet, the grasp_sim stage's protocol) with every variant,
    the oracles included, and a pose error: each pool's first five go to it, a grasp that did not close is no
    trial, and every {source}_sim_first1/5 is a fraction. Each toy object's collision row is its convex hull."""
    import shutil

    import pyarrow as pa
    import trimesh

    from deformgrasp.train import evaluate
    from deformgrasp.train.config import VARIANTS
    from deformgrasp.train.sim import SimTrier

    root, ds, ck, *_ = evaluated
    ds2 = tmp_path / "ds"
    shutil.copytree(ds, ds2)
    rows = []
    for r in (r for f in sorted((ds / "meshes").glob("*.parquet")) for r in pq.read_table(f).to_pylist()):
        h = trimesh.Trimesh(np.asarray(r["vertices"], np.float64).reshape(-1, 3),
                            np.asarray(r["faces"], np.int64).reshape(-1, 3)).convex_hull
        rows.append(dict(object_id=r["object_id"], vertices=np.asarray(h.vertices, np.float32).tolist(),
                         faces=np.asarray(h.faces, np.int32).tolist(), hull_vertex_offsets=[0, len(h.vertices)],
                         hull_face_offsets=[0, len(h.faces)]))
    (ds2 / "collision").mkdir()
    pq.write_table(pa.Table.from_pylist(rows), ds2 / "collision" / "test-00000-of-00001.parquet")
    trier = SimTrier(ds2)
    # the toy's manifest is a grasps section of before version 4 (max_width 0.085, no gripper): the jaw's
    assert trier.grasps.gripper == trier.sim.gripper == "parallel_jaw"
    from deformgrasp.train.sim import _grippers  # a version 4 section keeps its hand; a protocol's own stays

    assert _grippers({"gripper": "panda", "max_width": 0.08}, {}) == ({"gripper": "panda", "max_width": 0.08},
                                                                      {"gripper": "panda"})
    assert _grippers({"gripper": "parallel_jaw"}, {"protocol": "legacy"})[1] == {"protocol": "legacy"}
    calls = []

    def tried(T, centers, axes, widths):
        calls.append(int(np.sum(np.isfinite(widths) & (np.asarray(widths) > 0))))
        return trier(T, centers, axes, widths)

    s = evaluate(ck, ds2, tmp_path / "eval", log_fn=lambda s: None, try_grasps=tried,
                 overrides={"eval_limit": 1, "panels": 0, "eval_rfc_samples": 16, "oracle_steps": 10,
                            "variants": list(VARIANTS), "pose_yaw_deg": 15.0, "pose_center_mm": 5.0})
    assert s["objects"] == 1 and len(calls) == len(SOURCES)  # generated + every variant, one object
    assert trier.trials == sum(calls) > 0
    (row,) = pq.read_table(tmp_path / "eval" / "results.parquet").to_pylist()
    for src in SOURCES:
        assert 0 <= row[f"{src}_sim_first1"] <= 1 and 0 <= row[f"{src}_sim_first5"] <= 1, src


def test_report_draws_are_fresh_and_common_to_every_pool():
    from deformgrasp.geometry.raycast import RayCaster
    from deformgrasp.sources import parametric as P
    from deformgrasp.train.scoring import draws, score_pool

    v, f, _ = P.make_shape("remote", 1)
    v = v - (v.min(0) + v.max(0)) / 2
    caster = RayCaster(v, f)
    settings = dict(mu=0.5, max_width=0.085, rfc_samples=25, sigmas={})
    centers = np.zeros((6, 3)) + [[0.0, 0.0, 0.0]]
    centers[:, 0] = np.linspace(-0.03, 0.03, 6)
    axes = np.tile([0.0, 0.0, 1.0], (6, 1))
    a = score_pool(caster, "x", centers, axes, np.ones(6, bool), settings, 200)
    assert not np.array_equal(draws("x", "select").standard_normal(8), draws("x", "report").standard_normal(8))
    # common random numbers: a pool that differs in its last grasp only scores the first five identically
    other = centers.copy()
    other[5] = [0.01, 0.005, 0.0]
    b = score_pool(caster, "x", other, axes, np.ones(6, bool), settings, 200)
    np.testing.assert_array_equal(a["report"][:5], b["report"][:5])
    c = score_pool(caster, "x", centers, axes, np.ones(6, bool), settings, 200)
    np.testing.assert_array_equal(a["report"], c["report"])
    np.testing.assert_array_equal(a["select"], c["select"])
    assert not np.array_equal(a["report"], score_pool(caster, "y", centers, axes, np.ones(6, bool), settings, 200)["report"])
    # a grasp whose jaws did not close scores 0 with both draw sets
    d = score_pool(caster, "x", centers, axes, np.array([True] * 5 + [False]), settings, 200)
    assert d["report"][5] == 0 and d["select"][5] == 0 and np.array_equal(d["report"][:5], a["report"][:5])


def test_ranking_by_the_reported_draws_is_biased_upwards_and_the_protocol_is_not():
    """The maximum of noisy estimates, reported with the same draws, exceeds its fresh re-score on average;
    ranking with one set and reporting with an independent set removes the bias."""
    from deformgrasp.train.scoring import by_score, ranked_means

    rng = np.random.default_rng(0)
    p = rng.uniform(0.2, 0.8, (400, 100))  # 400 objects, 100 grasps of true quality p
    same, fresh, truth = [], [], []
    for q in p:
        select = rng.binomial(25, q) / 25
        report = rng.binomial(100, q) / 100
        order = by_score(select)
        same.append(ranked_means(select, order)["top5"])
        fresh.append(ranked_means(report, order)["top5"])
        truth.append(ranked_means(q, order)["top5"])
    assert np.mean(same) > np.mean(truth) + 0.05  # the winner's curse
    assert abs(np.mean(fresh) - np.mean(truth)) < 0.005


def test_the_draw_counts_recorded_are_the_ones_scoring_uses(evaluated, monkeypatch):
    """select draws = the dataset's grasps rfc_samples (the toy's 16), report draws = eval_rfc_samples (32 here):
    summary.json says so, and score_pool calls robust_force_closure with exactly those counts."""
    import deformgrasp.train.scoring as S
    from deformgrasp.train.data import grasp_settings
    from deformgrasp.train.toy import RFC_SAMPLES

    root, ds, *_ = evaluated
    summary = json.loads((root / "eval" / "summary.json").read_text())
    assert summary["draws"] == {"select": RFC_SAMPLES, "report": 32}
    used = []
    monkeypatch.setattr(S, "robust_force_closure", lambda *a, n_samples, **k: used.append(n_samples) or np.zeros(len(a[1])))
    S.score_pool(None, "x", np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1)), np.ones(2, bool), grasp_settings(ds), 32)
    assert sorted(used) == sorted([summary["draws"]["select"], summary["draws"]["report"]])


def test_oracle_rows_are_labelled_as_oracles(evaluated):
    root, *_ = evaluated
    md = (root / "eval" / "results.md").read_text()
    assert "| ORACLE: nearest of K scaled to the true bbox (uses the true shape) | oracle |" in md
    assert "| ORACLE: nearest of K, FFD fitted to the true points (uses the true shape) | template |" in md
    assert "| oracle_ffd - oracle_scale | oracle |" in md
    rows = pq.read_table(root / "eval" / "results.parquet").to_pylist()
    assert all(np.isfinite(r["oracle_ffd_fit_chamfer"]) and r["oracle_ffd_chamfer"] > 0 for r in rows)


def test_bounds_table_groups_by_family_and_by_the_size_free_scale_residual(evaluated):
    from deformgrasp.train.report import residual_tercile

    root, *_ = evaluated
    bd = pq.read_table(root / "eval" / "tables" / "bounds.parquet").to_pylist()
    n = {r["group"]: r["n"] for r in bd}
    assert n["all"] == 4 and n["mug"] + n["remote"] == 4
    assert sum(v for g, v in n.items() if g.startswith("scale residual")) == 4
    from deformgrasp.train.report import BOUNDED

    # the variants of the nearest of the K (the bounds' template), never the random-of-K ones
    assert {r["source"] for r in bd} == set(BOUNDED)
    assert not any(r["source"].endswith("_random") for r in bd)
    # terciles of Chamfer / diagonal^2, not of Chamfer: a large object with a large Chamfer can fit best
    rows = [dict(oracle_scale_chamfer=c, target_diag=d) for c, d in
            [(4e-4, 1.0), (1e-4, 0.1), (2e-4, 0.1), (3e-4, 0.1), (1e-5, 0.1), (5e-4, 1.0)]]
    t = residual_tercile(rows)
    assert t[0].startswith("scale residual 1/3") and t[5].startswith("scale residual 1/3")
    assert t[3].startswith("scale residual 3/3") and t[2].startswith("scale residual 3/3")
    assert t[1].startswith("scale residual 2/3") and t[4].startswith("scale residual 2/3")
