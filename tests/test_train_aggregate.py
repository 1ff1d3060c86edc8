"""Combining evaluations over seeds (the data-efficiency curve), the one SE formula, and the template library."""
from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers import fake_evaluation

pytest.importorskip("torch")


def _eval_dir(path, seed: int, templates: int, deformed: np.ndarray, rigid: np.ndarray, head="modes",
              draws=(25, 100), rigid_scale_fits=None, scaled=False):
    """An evaluate output folder with given per-object template-ranked top-5 figures (others constant);
    scaled: rigid_scale was run too (its figures the rigid ones)."""
    path.mkdir(parents=True)
    rows = []
    for i, (d, r) in enumerate(zip(deformed, rigid)):
        row = dict(object_id=f"o{i:02d}", category="mug" if i % 2 else "knife")
        for src, v in (("generated", 0.9), ("deformed", d), ("rigid", r)) + ((("rigid_scale", r),) if scaled else ()):
            for ranking in ("oracle", "template"):
                for m in ("top50", "top5", "best"):
                    row[f"{src}_{ranking}_{m}"] = float(v)
            row[f"{src}_all"] = float(v)
        rows.append(row)
    pq.write_table(pa.Table.from_pylist(rows), path / "results.parquet")
    cfg = dict(seed=seed, templates_per_family=templates, head=head,
               variants=["deformed", "rigid"] + (["rigid_scale"] if scaled else []))
    summary = dict(config=cfg, overrides={}, draws=dict(select=draws[0], report=draws[1]))
    if rigid_scale_fits is not None:  # None: a summary written before the key existed
        summary["rigid_scale_fits"] = rigid_scale_fits
    (path / "summary.json").write_text(json.dumps(summary))
    return path


def test_seed_mean_spread_and_standard_errors(tmp_path):
    from deformgrasp.train.aggregate import aggregate_runs

    rng = np.random.default_rng(0)
    rigid = rng.uniform(0.3, 0.7, 20)
    diffs = [rng.normal(0.02 * (s + 1), 0.05, 20) for s in range(3)]
    dirs = [_eval_dir(tmp_path / f"s{s}", s, 4, rigid + diffs[s], rigid) for s in range(3)]
    dirs.append(_eval_dir(tmp_path / "n16", 0, 16, rigid + 0.001, rigid))
    out = aggregate_runs(dirs, tmp_path / "agg")
    get = {(r["templates_per_family"], r["category"], r["comparison"], r["ranking"], r["metric"]): r for r in out["paired"]}
    r = get[(4, "all", "deformed - rigid", "template", "top5")]
    per_seed = np.array([d.mean() for d in diffs])
    avg = np.mean(diffs, 0)
    assert r["seeds"] == 3 and r["n"] == 20
    assert r["mean"] == pytest.approx(per_seed.mean())
    assert r["sd_seeds"] == pytest.approx(per_seed.std(ddof=1))
    assert r["se_objects"] == pytest.approx(avg.std(ddof=1) / np.sqrt(20))
    assert r["se"] == pytest.approx(np.hypot(r["se_objects"], r["sd_seeds"] / np.sqrt(3)))
    # the t-based 95% interval over the 3 seed means: t(0.975, 2) = 4.3027 (tables), and scipy's own t-test
    from scipy import stats

    half = 4.302653 * per_seed.std(ddof=1) / np.sqrt(3)
    assert (r["t_lo"], r["t_hi"]) == pytest.approx((per_seed.mean() - half, per_seed.mean() + half), abs=1e-6)
    tt = stats.ttest_1samp(per_seed, 0.0)
    assert r["p_t"] == pytest.approx(tt.pvalue)
    assert (r["t_lo"], r["t_hi"]) == pytest.approx(tuple(tt.confidence_interval(0.95)))
    assert r["select_draws"] == 25 and r["report_draws"] == 100
    one = get[(16, "all", "deformed - rigid", "template", "top5")]
    assert one["seeds"] == 1 and np.isnan(one["sd_seeds"]) and one["se"] == pytest.approx(one["se_objects"])
    assert np.isnan(one["t_lo"]) and np.isnan(one["p_t"])
    assert get[(4, "mug", "deformed - rigid", "template", "top5")]["n"] == 10
    md = (tmp_path / "agg" / "aggregate.md").read_text()
    assert "## deformed - rigid, template ranking" in md and "| modes | 4 |" in md
    assert f"[{r['t_lo']:+.3f}, {r['t_hi']:+.3f}]" in md and "Draws per grasp" in md and "25 / 100" in md
    assert pq.read_table(tmp_path / "agg" / "paired.parquet").num_rows == len(out["paired"])


def test_evaluations_on_other_objects_or_a_repeated_seed_are_refused(tmp_path):
    from deformgrasp.train.aggregate import aggregate_runs

    a = _eval_dir(tmp_path / "a", 0, 4, np.ones(4), np.zeros(4))
    b = _eval_dir(tmp_path / "b", 0, 4, np.ones(4), np.zeros(4))
    with pytest.raises(ValueError, match="same seed"):
        aggregate_runs([a, b], tmp_path / "agg")
    c = _eval_dir(tmp_path / "c", 1, 4, np.ones(5), np.zeros(5))
    with pytest.raises(ValueError, match="other test objects"):
        aggregate_runs([a, c], tmp_path / "agg")
    d = _eval_dir(tmp_path / "d", 1, 4, np.ones(4), np.zeros(4), draws=(100, 100))
    with pytest.raises(ValueError, match="different draw counts"):
        aggregate_runs([a, d], tmp_path / "agg")
    # an evaluation whose rigid_scale got the second fit is not pooled with one from before (no key: one fit);
    # one that did not run rigid_scale pools with either
    old = _eval_dir(tmp_path / "old", 0, 4, np.ones(4), np.zeros(4), scaled=True)
    e = _eval_dir(tmp_path / "e", 1, 4, np.ones(4), np.zeros(4), rigid_scale_fits=2, scaled=True)
    with pytest.raises(ValueError, match="rigid_scale a different number"):
        aggregate_runs([old, e], tmp_path / "agg")
    f = _eval_dir(tmp_path / "f", 2, 4, np.ones(4), np.zeros(4), rigid_scale_fits=1, scaled=True)
    aggregate_runs([old, f], tmp_path / "agg")
    g = _eval_dir(tmp_path / "g", 3, 4, np.ones(4), np.zeros(4), rigid_scale_fits=1)
    aggregate_runs([e, g], tmp_path / "agg")


def test_mean_se_is_sd_over_root_n():
    from deformgrasp.train.scoring import mean_se

    x = np.array([0.1, 0.3, 0.2, 0.6])
    m, se = mean_se(x)
    assert m == pytest.approx(0.3) and se == pytest.approx(np.std(x, ddof=1) / 2)
    assert np.isnan(mean_se([0.5])[1])


def test_template_library_is_per_family_train_only_nested_and_seeded():
    from types import SimpleNamespace as O

    from deformgrasp.train.library import library_counts, template_ids

    objs = {f"{c}-{i:02d}": O(category=c, split="test" if i % 5 == 0 else "train") for c in ("mug", "knife")
            for i in range(30)}
    four, eight = template_ids(objs, 4, seed=0), template_ids(objs, 8, seed=0)
    assert library_counts(objs, four) == {"knife": 4, "mug": 4} and set(four) < set(eight)
    assert all(objs[i].split == "train" for i in eight)
    assert template_ids(objs, 4, seed=1) != four and template_ids(objs, 4, seed=0) == four
    assert len(template_ids(objs, 0, seed=0)) == sum(o.split == "train" for o in objs.values())
    # a new object does not move the others' order
    more = dict(objs, **{"mug-99": O(category="mug", split="train")})
    assert set(template_ids(more, 4, seed=0)) - {"mug-99"} <= set(four) | set(template_ids(objs, 5, seed=0))


def _rich_eval_dir(path, seed: int, cham: dict, sim5: dict, overrides: dict):
    """An evaluate folder of 6 objects (3 mugs, 3 knives) with given per-object Chamfer and sim_first5 per source."""
    path.mkdir(parents=True)
    rows = []
    for i in range(6):
        row = dict(object_id=f"o{i}", category="mug" if i < 3 else "knife")
        for src in ("generated", "deformed", "rigid_scale"):
            for ranking in ("oracle", "template"):
                for m in ("top50", "top5", "best"):
                    row[f"{src}_{ranking}_{m}"] = 0.5
            row[f"{src}_all"] = 0.5
            row[f"{src}_sim_first1"] = row[f"{src}_sim_first5"] = float(sim5[src][i])
            if src != "generated":
                row[f"{src}_chamfer"] = float(cham[src][i])
        rows.append(row)
    pq.write_table(pa.Table.from_pylist(rows), path / "results.parquet")
    cfg = dict(seed=seed, templates_per_family=4, head="modes", variants=["deformed", "rigid_scale"])
    (path / "summary.json").write_text(json.dumps(dict(config=cfg, overrides=overrides, draws=dict(select=100, report=100))))
    return path


def test_physical_success_chamfer_and_chamfer_ratio_over_seeds(tmp_path):
    """sim_first5 (ranking robot) and Chamfer get the same seed statistics; the Chamfer ratio is per seed the ratio
    of the family's mean Chamfers, and its t interval is over those per-seed ratios. Evaluations that differ only
    in threads / panels / which variants pool as seeds of one group."""
    from scipy import stats

    from deformgrasp.train.aggregate import aggregate_runs

    rng = np.random.default_rng(1)
    dirs, ratio_mug, d_sim = [], [], []
    for s in range(3):
        cham = dict(deformed=rng.uniform(1, 2, 6) * 1e-4, rigid_scale=rng.uniform(1.5, 3, 6) * 1e-4)
        sim5 = dict(generated=rng.integers(0, 6, 6) / 5, deformed=rng.integers(0, 6, 6) / 5,
                    rigid_scale=rng.integers(0, 6, 6) / 5)
        ratio_mug.append(cham["deformed"][:3].mean() / cham["rigid_scale"][:3].mean())
        d_sim.append((sim5["deformed"] - sim5["rigid_scale"]).mean())
        dirs.append(_rich_eval_dir(tmp_path / f"s{s}", s, cham, sim5, dict(threads=1, panels=s, variants=["deformed"])))
    out = aggregate_runs(dirs, tmp_path / "agg")
    assert {r["overrides"] for r in out["paired"]} == {"{}"}  # one group of 3 seeds
    p = {(r["category"], r["comparison"], r["ranking"], r["metric"]): r for r in out["paired"]}
    r = p[("all", "deformed - rigid_scale", "robot", "sim_first5")]
    assert r["seeds"] == 3 and r["mean"] == pytest.approx(np.mean(d_sim))
    assert (r["t_lo"], r["t_hi"]) == pytest.approx(tuple(stats.ttest_1samp(d_sim, 0.0).confidence_interval(0.95)))
    src = {(r["category"], r["source"], r["ranking"], r["metric"]): r for r in out["sources"]}
    assert ("all", "generated", "geometry", "chamfer") not in src
    assert src[("mug", "rigid_scale", "geometry", "chamfer")]["n"] == 3
    q = {(r["category"], r["ratio"]): r for r in out["ratios"]}[("mug", "deformed / rigid_scale")]
    assert q["mean"] == pytest.approx(np.mean(ratio_mug)) and q["seeds"] == 3
    assert (q["t_lo"], q["t_hi"]) == pytest.approx(tuple(stats.ttest_1samp(ratio_mug, 0.0).confidence_interval(0.95)))
    assert q["p_t"] == pytest.approx(stats.ttest_1samp(ratio_mug, 1.0).pvalue)  # a ratio is tested against 1
    md = (tmp_path / "agg" / "aggregate.md").read_text()
    assert "## deformed - rigid_scale, robot ranking (physical success" in md and "deformed / rigid_scale" in md
    assert pq.read_table(tmp_path / "agg" / "ratios.parquet").num_rows == len(out["ratios"])


BRACKETED = ("generated", "rigid", "rigid_scale", "deformed", "oracle_scale", "oracle_ffd")


def _bounds_eval_dir(path, seed: int, fig: dict, cham: dict, diag: np.ndarray):
    """An evaluate folder of 12 objects (6 mugs, 6 knives) with both bounds: per source its per-object top-5
    (template ranking; oracle ranking = it + 0.05, sim_first5 = it), Chamfer, and the target's bbox diagonal."""
    objects = [(f"o{i:02d}", "mug" if i < 6 else "knife", diag[i]) for i in range(12)]
    cfg = dict(seed=seed, templates_per_family=4, head="modes", variants=list(BRACKETED[1:]))
    return fake_evaluation(path, objects, BRACKETED, fig, cham, 0.05, True, cfg, overrides={})


def test_terciles_of_the_seed_mean_scale_residual_and_positions_between_the_bounds(tmp_path):
    """One tercile per object from the mean over seeds of oracle_scale Chamfer / diag^2 (the seeds disagree on
    it here, so a per-seed or first-seed assignment fails), and per group the position (v - oracle_scale) /
    (oracle_ffd - oracle_scale) per seed on the group's means, with scipy's t interval over the seeds."""
    from scipy import stats

    from deformgrasp.train.aggregate import aggregate_runs

    rng = np.random.default_rng(7)
    diag = rng.uniform(0.1, 0.3, 12)
    base_res = rng.uniform(1, 3, 12) * 1e-3
    dirs, res, figs, chams = [], [], [], []
    for s in range(3):
        r = base_res * rng.uniform(0.5, 1.5, 12)  # the seed's retrieved template: another residual per seed
        os_ = rng.uniform(0.3, 0.6, 12)
        fig = dict(generated=os_ + 0.3, oracle_scale=os_, oracle_ffd=os_ + rng.uniform(0.05, 0.15, 12),
                   rigid=os_ - rng.uniform(0, 0.1, 12), rigid_scale=os_ + rng.normal(0, 0.02, 12),
                   deformed=os_ + rng.uniform(0, 0.1, 12))
        if s == 0:  # the knives' bounds coincide up to rounding in one seed: 0.1 + 0.2 against 0.3 + 0.0
            fig["oracle_scale"][6:8], fig["oracle_ffd"][6:8] = (0.1, 0.2), (0.3, 0.0)
            fig["oracle_ffd"][8:] = fig["oracle_scale"][8:]
        oc = r * diag ** 2
        cham = {k: oc * rng.uniform(a, b, 12) for k, a, b in (("oracle_scale", 1, 1), ("oracle_ffd", 0.1, 0.3),
                ("rigid", 1.5, 2.5), ("rigid_scale", 0.9, 1.3), ("deformed", 0.7, 1.1))}
        res.append(r), figs.append(fig), chams.append(cham)
        dirs.append(_bounds_eval_dir(tmp_path / f"s{s}", s, fig, cham, diag))
    out = aggregate_runs(dirs, tmp_path / "agg")

    # terciles: by rank of the mean residual (12 distinct values: 4 per tercile)
    rank = stats.rankdata(np.mean(res, 0)) - 1
    want = (rank // 4).astype(int)
    per_seed = [(stats.rankdata(x) - 1) // 4 for x in res]
    assert any((p != want).any() for p in per_seed)  # the seeds disagree: the test can tell the choices apart
    names = ("scale residual 1/3 (least)", "scale residual 2/3", "scale residual 3/3 (most)")
    terc = {r["object_id"]: r for r in out["terciles"]}
    assert [terc[f"o{i:02d}"]["tercile"] for i in range(12)] == [names[k] for k in want]
    agree = np.mean([p == want for p in per_seed], 0)
    assert [terc[f"o{i:02d}"]["tercile_agreement"] for i in range(12)] == pytest.approx(agree)
    assert terc["o03"]["residual"] == pytest.approx(np.mean([x[3] for x in res]))

    get = {(r["group"], r["source"], r["ranking"], r["metric"]): r for r in out["bounds"]}
    assert {r["source"] for r in out["bounds"]} == set(BRACKETED[1:])  # generated is not bracketed
    assert {r["kind"] for r in out["bounds"]} == {"all", "family", "tercile"}
    for g, idx in [("all", np.arange(12)), ("mug", np.arange(6)), (names[2], np.flatnonzero(want == 2))]:
        for ranking, metric, key, shift in [("template", "top5", "fig", 0.0), ("oracle", "top5", "fig", 0.05),
                                            ("robot", "sim_first5", "fig", 0.0), ("geometry", "chamfer", "cham", 0.0)]:
            src = figs if key == "fig" else chams
            mean = {s: np.array([src[k][s][idx].mean() + shift for k in range(3)]) for s in BRACKETED[1:]}
            gap = mean["oracle_ffd"] - mean["oracle_scale"]
            for s in ("rigid", "rigid_scale", "deformed"):
                r = get[(g, s, ranking, metric)]
                pos = (mean[s] - mean["oracle_scale"]) / gap
                assert r["n"] == len(idx) and r["seeds"] == 3
                assert r["mean"] == pytest.approx(mean[s].mean())
                assert r["position"] == pytest.approx(pos.mean())
                ci = stats.ttest_1samp(pos, 0.0).confidence_interval(0.95)
                assert (r["position_t_lo"], r["position_t_hi"]) == pytest.approx(tuple(ci))
                assert r["gap"] == pytest.approx(gap.mean())
                assert (r["gap_t_lo"], r["gap_t_hi"]) == pytest.approx(
                    tuple(stats.ttest_1samp(gap, 0.0).confidence_interval(0.95)))
    # where one seed's bounds coincide, no position is given (not 1e16 from a rounding-sized gap)
    for ranking, shift in (("template", 0.0), ("oracle", 0.05)):  # exactly 0, and -5.6e-17
        knife = (figs[0]["oracle_ffd"][6:] + shift).mean() - (figs[0]["oracle_scale"][6:] + shift).mean()
        assert abs(knife) < 1e-12
        assert np.isnan(get[("knife", "deformed", ranking, "top5")]["position"])
    assert np.isfinite(get[("knife", "deformed", "geometry", "chamfer")]["position"])
    # the bounds themselves sit at 0 and 1 by construction
    assert get[("all", "oracle_scale", "template", "top5")]["position"] == pytest.approx(0.0)
    assert get[("all", "oracle_ffd", "geometry", "chamfer")]["position"] == pytest.approx(1.0)
    assert (tmp_path / "agg" / "bounds.parquet").exists() and "## Between the bounds" in (
        tmp_path / "agg" / "aggregate.md").read_text()
