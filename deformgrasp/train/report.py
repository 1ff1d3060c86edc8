"""The evaluation's tables: per-object rows -> Table 1, paired comparisons, per family; Markdown and Parquet.

Owns the table layouts (their columns are checked by tests/test_train_evaluate_outputs.py):
- results.parquet: one row per test object (evaluation.evaluate_one's figures);
- tables/table1.parquet: category ('all' or a family), source, ranking (oracle | template), metric
  (top50 | top5 | best | all), mean, se, n: every source's figures with the SE of the mean over objects;
- tables/paired.parquet: category, comparison ('deformed - rigid', ...), ranking, metric, mean, se, n, z
  (= mean / se): the paired difference per object, its mean and SE (scoring.mean_se);
  with `--sim`, also ranking 'robot', metric sim_first1 | sim_first5: physical success of the first
  grasps in the robot's order (table1 and paired alike);
- tables/measures.parquet: category, measure, source, value: closing rate, semantic retention,
  Chamfer to the truth, retrieval recall@K, pool sizes;
- tables/bounds.parquet: group ('all', a family, or a tercile of what oracle_scale leaves unexplained:
  its Chamfer over the target's squared bbox diagonal), source, ranking, metric top5, mean, se, chamfer,
  n: where rigid, rigid_scale and deformed fall between the two oracles (written when both were run);
- results.md: the same as Markdown; the summary it returns (api.evaluate writes it as summary.json, with
  the draw counts, config and seconds): the overall figures flat, for scripts.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .panels import plot_histograms, plot_panel
from .scoring import METRICS, mean_se

RANKINGS = ("oracle", "template")
COMPARISONS = (("deformed", "rigid"), ("deformed", "rigid_scale"), ("rigid_scale", "rigid"),
               ("deformed_random", "rigid_random"), ("deformed", "deformed_random"), ("rigid", "rigid_random"),
               # the bounds (train/oracle.py): how much room a deformation has beyond a scale, and what is left
               ("oracle_ffd", "oracle_scale"), ("oracle_scale", "rigid_scale"), ("oracle_ffd", "deformed"),
               # the lattice fitted to the silhouette: against the scale baseline, and with against without the net
               ("deformed_lattice", "rigid_scale"), ("deformed_lattice", "rigid_scale_lattice"),
               ("rigid_scale_lattice", "rigid_scale"), ("deformed_lattice", "deformed"))
NAMES = {"generated": "generated on the true shape", "deformed": "deformed (DeformNet, nearest of K)",
         "rigid": "rigid (nearest of K)", "rigid_scale": "rigid + per-axis scale from the silhouette",
         "deformed_random": "deformed (random one of K, the paper)", "rigid_random": "rigid (random one of K)",
         "deformed_lattice": "deformed, then its lattice fitted to the silhouette",
         "rigid_scale_lattice": "rigid + scale, then its lattice fitted to the silhouette (no network)",
         "oracle_scale": "ORACLE: nearest of K scaled to the true bbox (uses the true shape)",
         "oracle_ffd": "ORACLE: nearest of K, FFD fitted to the true points (uses the true shape)"}


def column(rows: list[dict], src: str, ranking: str, metric: str) -> np.ndarray:
    key = f"{src}_all" if metric == "all" else f"{src}_{ranking}_{metric}"
    return np.array([r.get(key, np.nan) for r in rows], np.float64)


def _groups(rows: list[dict]) -> dict[str, list[dict]]:
    g = {"all": rows}
    for c in sorted({r["category"] for r in rows}):
        g[c] = [r for r in rows if r["category"] == c]
    return g


def table1(rows: list[dict], sources: list[str]) -> list[dict]:
    out = []
    for cat, rs in _groups(rows).items():
        for src in sources:
            for ranking in (("oracle",) if src == "generated" else RANKINGS):
                for metric in METRICS:
                    if metric == "all" and ranking != "oracle":
                        continue
                    m, se = mean_se(column(rs, src, ranking, metric))
                    out.append(dict(category=cat, source=src, ranking=ranking, metric=metric, mean=m, se=se, n=len(rs)))
    return out


SIM_METRICS = ("sim_first1", "sim_first5")


def sim_column(rows: list[dict], src: str, metric: str) -> np.ndarray:
    """(n,) physical success per row (NaN where it was not tried): metric is one of SIM_METRICS."""
    return np.array([r.get(f"{src}_{metric}", np.nan) for r in rows], np.float64)


def sim_rows(rows: list[dict], sources: list[str]) -> tuple[list[dict], list[dict]]:
    """(table1 rows, paired rows) of physical success in the robot's order (ranking 'robot'), when tried."""
    t1, pr = [], []
    if not any(np.isfinite(sim_column(rows, s, "sim_first5")).any() for s in sources):
        return t1, pr
    for cat, rs in _groups(rows).items():
        for metric in SIM_METRICS:
            for src in sources:
                m, se = mean_se(sim_column(rs, src, metric))
                t1.append(dict(category=cat, source=src, ranking="robot", metric=metric, mean=m, se=se, n=len(rs)))
            for a, b in (("deformed", "rigid"), ("deformed", "rigid_scale"), ("generated", "deformed")):
                if a in sources and b in sources:
                    m, se = mean_se(sim_column(rs, a, metric) - sim_column(rs, b, metric))
                    pr.append(dict(category=cat, comparison=f"{a} - {b}", ranking="robot", metric=metric, mean=m,
                                   se=se, n=len(rs), z=m / se if se and np.isfinite(se) and se > 0 else float("nan")))
    return t1, pr


def _sim_markdown(t1: list[dict], pr: list[dict]) -> list[str]:
    rows = [r for r in t1 if r["ranking"] == "robot" and r["category"] == "all"]
    if not rows:
        return []
    L = ["", "Physical success in pybullet (the grasp_sim stage's gripper and protocol) of the first 1 and 5 grasps "
         "in the robot's order (generated: stage rfc; transfers: template rfc), mean ± SE over objects:", "",
         "| grasps | first 1 | first 5 |", "|---|---|---|"]
    get = {(r["source"], r["metric"]): r for r in rows}
    for src in dict.fromkeys(r["source"] for r in rows):
        L.append(f"| {NAMES.get(src, src)} | " + " | ".join(
            f"{_f(get[(src, m)]['mean'])} ± {_f(get[(src, m)]['se'])}" for m in SIM_METRICS) + " |")
    prs = {(r["comparison"], r["metric"]): r for r in pr if r["ranking"] == "robot" and r["category"] == "all"}
    for comp in dict.fromkeys(c for c, _ in prs):
        L.append(f"| {comp} (paired) | " + " | ".join(
            f"{prs[(comp, m)]['mean']:+.3f} ± {_f(prs[(comp, m)]['se'])} (z {_f(prs[(comp, m)]['z'], '.1f')})"
            for m in SIM_METRICS) + " |")
    return L


def paired(rows: list[dict], sources: list[str]) -> list[dict]:
    out = []
    for cat, rs in _groups(rows).items():
        for a, b in COMPARISONS:
            if a not in sources or b not in sources:
                continue
            for ranking in RANKINGS:
                for metric in METRICS:
                    if metric == "all" and ranking != "oracle":
                        continue
                    m, se = mean_se(column(rs, a, ranking, metric) - column(rs, b, ranking, metric))
                    out.append(dict(category=cat, comparison=f"{a} - {b}", ranking=ranking, metric=metric, mean=m,
                                    se=se, n=len(rs), z=m / se if se and np.isfinite(se) and se > 0 else float("nan")))
    return out


def measures(rows: list[dict], sources: list[str]) -> list[dict]:
    out = []
    for cat, rs in _groups(rows).items():
        def add(measure, src, value):
            out.append(dict(category=cat, measure=measure, source=src, value=float(value)))
        add("recall_at_k", "retrieval", np.mean([r["recall_at_k"] for r in rs]))
        add("category_match", "retrieval", np.mean([r["category_match"] for r in rs]))
        add("chamfer", "oracle template", np.mean([r["oracle_chamfer"] for r in rs]))
        for src in sources:
            add("pool", src, np.mean([r[f"{src}_pool"] for r in rs]))
            if src == "generated":
                continue
            add("closed", src, np.mean([r[f"{src}_closed"] for r in rs]))
            add("chamfer", src, np.mean([r[f"{src}_chamfer"] for r in rs]))
            kept, cnt = sum(r[f"{src}_semantic_retained"] for r in rs), sum(r[f"{src}_semantic_counted"] for r in rs)
            add("semantic_retention", src, kept / cnt if cnt else float("nan"))
            add("semantic_counted", src, cnt)
        for src in sources:
            sim = [r.get(f"{src}_sim_first5", np.nan) for r in rs]
            if np.isfinite(sim).any():
                add("sim_first1", src, np.nanmean([r[f"{src}_sim_first1"] for r in rs]))
                add("sim_first5", src, np.nanmean(sim))
    return out


BOUNDED = ("rigid", "rigid_scale", "deformed", "rigid_scale_lattice", "deformed_lattice", "oracle_scale", "oracle_ffd")


TERCILES = ("scale residual 1/3 (least)", "scale residual 2/3", "scale residual 3/3 (most)")


def scale_residual(rows: list[dict]) -> np.ndarray:
    """(n,) what oracle_scale leaves unexplained, per row: the scaled template's Chamfer to the truth over the
    target's squared bbox diagonal (so families compare). Geometry only, never a score."""
    return np.array([r["oracle_scale_chamfer"] / max(r["target_diag"], 1e-9) ** 2 for r in rows], np.float64)


def terciles(x: np.ndarray) -> list[str]:
    """x : (n,) float. Per value, its TERCILES name by the quantiles of x itself (cuts at 1/3 and 2/3)."""
    lo, hi = np.quantile(x, [1 / 3, 2 / 3])
    return [TERCILES[int(v > lo) + int(v > hi)] for v in x]


def residual_tercile(rows: list[dict]) -> list[str]:
    """Per row, its tercile (by the evaluation's own quantiles) of what oracle_scale leaves unexplained."""
    return terciles(scale_residual(rows))


def bounds(rows: list[dict], sources: list[str]) -> list[dict]:
    """Top-5 and Chamfer of the bracketed variants per family and per tercile of oracle_scale's residual."""
    if not {"oracle_scale", "oracle_ffd"} <= set(sources) or not rows or "target_diag" not in rows[0]:
        return []
    groups = dict(_groups(rows))
    for r, t in zip(rows, residual_tercile(rows)):
        groups.setdefault(t, []).append(r)
    out = []
    for g, rs in groups.items():
        for src in (s for s in BOUNDED if s in sources):
            for ranking in RANKINGS:
                m, se = mean_se(column(rs, src, ranking, "top5"))
                out.append(dict(group=g, source=src, ranking=ranking, metric="top5", mean=m, se=se,
                                chamfer=float(np.mean([r[f"{src}_chamfer"] for r in rs])), n=len(rs)))
    return out


def _bounds_markdown(bd: list[dict]) -> list[str]:
    if not bd:
        return []
    srcs = list(dict.fromkeys(r["source"] for r in bd))
    get = {(r["group"], r["source"], r["ranking"]): r for r in bd}
    L = ["", "Between the bounds (ORACLE rows use the true shape): top-5 oracle / template ranking, and mean "
         "Chamfer (m^2), per family and per tercile of what oracle_scale leaves unexplained (its Chamfer / the "
         "target's bbox diagonal^2):", "",
         "| group | n | " + " | ".join(srcs) + " |", "|---|---|" + "---|" * len(srcs)]
    for g in dict.fromkeys(r["group"] for r in bd):
        cells = [f"{_f(get[(g, s, 'oracle')]['mean'])} / {_f(get[(g, s, 'template')]['mean'])}, "
                 f"{_f(get[(g, s, 'oracle')]['chamfer'], '.2e')}" for s in srcs]
        L.append(f"| {g} | {get[(g, srcs[0], 'oracle')]['n']} | " + " | ".join(cells) + " |")
    return L


def _f(x, fmt=".3f"):
    return "n/a" if x is None or not np.isfinite(x) else format(x, fmt)


def markdown(t1: list[dict], pr: list[dict], ms: list[dict], cfg, n: int, settings: dict,
             sim: tuple[list, list] = ([], []), bd: list[dict] = ()) -> str:
    get = {(r["category"], r["source"], r["ranking"], r["metric"]): r for r in t1}
    L = ["# Grasp transfer by shape deformation: test split", "",
         f"{n} test objects; library {cfg.templates_per_family or 'all'} templates per family; K = {cfg.k_retrieved()}; "
         f"DeformNet head {cfg.head}; pools of {cfg.max_template_grasps} grasps; every figure is the mean over "
         f"objects of fresh RFC draws ({cfg.eval_rfc_samples} per grasp) that chose nothing, ± its standard error "
         f"(sd / sqrt(n)). oracle: ranked by {settings['rfc_samples']} other draws on the true shape (the paper); "
         "template: ranked by the template grasp's own rfc (what a robot can do). "
         + (f"Pose: every transfer placed with a {cfg.pose_yaw_deg:g} deg yaw error and a {cfg.pose_center_mm:g} mm "
            f"centre error (drawn per object, pose_seed {cfg.pose_seed}); generated grasps at the true pose. "
            if cfg.pose_yaw_deg or cfg.pose_center_mm else "Pose: the true one (the target's bbox centre and axes). ")
         + "ORACLE rows are bounds made with the target's true shape, not methods.", "",
         "| grasps | ranking | top-50 | top-5 | best | all |", "|---|---|---|---|---|---|"]
    for src in dict.fromkeys(r["source"] for r in t1):
        for ranking in (("oracle",) if src == "generated" else RANKINGS):
            cells = [get.get(("all", src, ranking, m)) for m in METRICS]
            L.append(f"| {NAMES.get(src, src)} | {ranking} | " + " | ".join(
                "" if c is None else f"{_f(c['mean'])} ± {_f(c['se'])}" for c in cells) + " |")
    L += ["", "Paired differences over the same objects (mean ± SE; z = mean / SE):", "",
          "| comparison | ranking | top-50 | top-5 | best | all |", "|---|---|---|---|---|---|"]
    pget = {(r["category"], r["comparison"], r["ranking"], r["metric"]): r for r in pr}
    for comp in dict.fromkeys(r["comparison"] for r in pr):
        for ranking in RANKINGS:
            cells = [pget.get(("all", comp, ranking, m)) for m in METRICS]
            L.append(f"| {comp} | {ranking} | " + " | ".join(
                "" if c is None else f"{c['mean']:+.3f} ± {_f(c['se'])} (z {_f(c['z'], '.1f')})" for c in cells) + " |")
    L += ["", "Per family, top-5 (template ranking for transfers), mean ± SE:", ""]
    cats = [c for c in dict.fromkeys(r["category"] for r in t1) if c != "all"]
    srcs = list(dict.fromkeys(r["source"] for r in t1))
    L += ["| family | n | " + " | ".join(srcs) + " | deformed - rigid |", "|" + "---|" * (len(srcs) + 3)]
    for c in cats:
        cells = [get.get((c, s, "oracle" if s == "generated" else "template", "top5")) for s in srcs]
        d = pget.get((c, "deformed - rigid", "template", "top5"))
        L.append(f"| {c} | {cells[0]['n'] if cells[0] else ''} | " + " | ".join(
            "" if x is None else f"{_f(x['mean'])} ± {_f(x['se'])}" for x in cells) + " | "
            + ("" if d is None else f"{d['mean']:+.3f} ± {_f(d['se'])}") + " |")
    L += ["", "| measure | " + " | ".join(srcs) + " |", "|" + "---|" * (len(srcs) + 1)]
    mget = {(r["category"], r["measure"], r["source"]): r["value"] for r in ms}
    for m in ("pool", "closed", "semantic_retention", "semantic_counted", "chamfer", "sim_first1", "sim_first5"):
        if any(("all", m, s) in mget for s in srcs):
            L.append(f"| {m} | " + " | ".join(_f(mget.get(("all", m, s), np.nan), ".3e" if m == "chamfer" else ".3f")
                                              for s in srcs) + " |")
    L += _bounds_markdown(list(bd))
    L += _sim_markdown(*sim)
    L += ["", f"retrieval: recall@{cfg.k_retrieved()} {_f(mget[('all', 'recall_at_k', 'retrieval')])}, same category "
          f"{_f(mget[('all', 'category_match', 'retrieval')])}; oracle template Chamfer "
          f"{_f(mget[('all', 'chamfer', 'oracle template')], '.3e')} m^2 (the oracle uses the true shape: a diagnostic)."]
    return "\n".join(L) + "\n"


def _parquet(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), path)


def flat_summary(t1: list[dict], pr: list[dict], n: int) -> dict:
    s: dict = {"objects": n}
    for r in t1:
        if r["category"] == "all":
            s[f"{r['source']}_{r['ranking']}_{r['metric']}"] = r["mean"]
            s[f"{r['source']}_{r['ranking']}_{r['metric']}_se"] = r["se"]
    for r in pr:
        if r["category"] == "all":
            key = r["comparison"].replace(" - ", "_minus_") + f"_{r['ranking']}_{r['metric']}"
            s[key], s[key + "_se"] = r["mean"], r["se"]
    return s


def panel_title(row: dict, cfg, n: int, k: int) -> dict:
    """plot_panel's compare and title for the k-th panel (evaluation.differing_objects' order: the wins first):
    how its object was chosen, said on the picture."""
    if cfg.panel_pick == "differ":
        d = row["deformed_template_top5"] - row["rigid_scale_template_top5"]
        side = "wins" if k < (cfg.panels + 1) // 2 else "loses"
        return dict(compare="rigid_scale", title=f"PICKED BY RESULT, not at random: of {n} test objects, one of the "
                    f"{cfg.panels} where deformed and rigid_scale differ most, here where deformed {side} most\n"
                    f"(template-ranked top-5 on the report draws, deformed − rigid_scale {d:+.3f})")
    return dict(compare=None, title=f"drawn at random (panel_seed {cfg.panel_seed}), not picked by any result")


def write_results(out_dir: Path, rows: list[dict], kept: list[dict], pooled: dict, cfg, settings: dict) -> dict:
    """Write every table, the histogram and the panels under out_dir; return the flat summary."""
    sources = ["generated", *cfg.variants]
    t1, pr, ms = table1(rows, sources), paired(rows, sources), measures(rows, sources)
    st1, spr = sim_rows(rows, sources)
    bd = bounds(rows, sources)
    (out_dir / "results.md").write_text(markdown(t1, pr, ms, cfg, len(rows), settings, (st1, spr), bd))
    if bd:
        _parquet(out_dir / "tables" / "bounds.parquet", bd)
    t1, pr = t1 + st1, pr + spr
    pq.write_table(pa.Table.from_pylist(rows), out_dir / "results.parquet")
    _parquet(out_dir / "tables" / "table1.parquet", t1)
    _parquet(out_dir / "tables" / "paired.parquet", pr)
    _parquet(out_dir / "tables" / "measures.parquet", ms)
    plot_histograms(out_dir / "rfc_hist.png", pooled)
    (out_dir / "panels").mkdir(exist_ok=True)
    by_id = {r["object_id"]: r for r in rows}
    for k, keep in enumerate(kept):
        oid = keep["target"].object_id
        plot_panel(out_dir / "panels" / f"{oid}.png", keep, row=by_id[oid], **panel_title(by_id[oid], cfg, len(rows), k))
    summary = flat_summary(t1, pr, len(rows))
    summary["measures"] = {f"{r['measure']}/{r['source']}": r["value"] for r in ms if r["category"] == "all"}
    summary["panels"] = [k["target"].object_id for k in kept]
    summary["panel_pick"] = cfg.panel_pick
    return summary  # api.evaluate writes summary.json, with the run's facts, last
