"""Combining evaluations over seeds (the data-efficiency curve), the one SE formula, and the template library."""
from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

pytest.importorskip("torch")


def _eval_dir(path, seed: int, templates: int, deformed: np.ndarray, rigid: np.ndarray, head="modes",
              draws=(25, 100), rigid_scale_fits=None):
    """An evaluate output folder with given per-object template-ranked top-5 figures (others constant)."""
    path.mkdir(parents=True)
    rows = []
    for i, (d, r) in enumerate(zip(deformed, rigid)):
        row = dict(object_id=f"o{i:02d}", category="mug" if i % 2 else "knife")
        for src, v in (("generated", 0.9), ("deformed", d), ("rigid", r)):
            for ranking in ("oracle", "template"):
                for m in ("top50", "top5", "best"):
                    row[f"{src}_{ranking}_{m}"] = float(v)
            row[f"{src}_all"] = float(v)
        rows.append(row)
    pq.write_table(pa.Table.from_pylist(rows), path / "results.parquet")
    cfg = dict(seed=seed, templates_per_family=templates, head=head, variants=["deformed", "rigid"])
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
    # an evaluation whose rigid_scale got the second fit is not pooled with one from before (no key: one fit)
    e = _eval_dir(tmp_path / "e", 1, 4, np.ones(4), np.zeros(4), rigid_scale_fits=2)
    with pytest.raises(ValueError, match="rigid_scale a different number"):
        aggregate_runs([a, e], tmp_path / "agg")
    f = _eval_dir(tmp_path / "f", 2, 4, np.ones(4), np.zeros(4), rigid_scale_fits=1)
    aggregate_runs([a, f], tmp_path / "agg")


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
