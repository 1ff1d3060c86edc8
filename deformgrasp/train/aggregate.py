"""Tables over several evaluations: training seeds, library sizes (the data-efficiency curve), DeformNet heads.

Owns combining `evaluate` output folders. Evaluations are grouped by (head, templates per family,
test-time overrides); within a group each folder is one training seed, on the same test objects.
For every paired comparison (report.COMPARISONS), ranking and metric it gives:
- mean: the mean over seeds of the per-seed paired mean (= the mean over objects of d_i averaged
  over seeds);
- sd_seeds: the standard deviation (ddof=1) of the per-seed means across seeds: training noise
  (weights, batches and which shapes are the templates);
- se_objects: scoring.mean_se of the seed-averaged per-object differences: test-object sampling;
- se: sqrt(se_objects^2 + sd_seeds^2 / seeds), the standard error the "more than two standard
  errors" statements use (it counts both sources of noise; conservative, as sd_seeds already
  holds some object noise); z = mean / se.
- t_lo, t_hi: the t-based 95% interval over the S seed means, mean ± t(0.975, S - 1) sd_seeds / sqrt(S),
  and p_t the two-sided one-sample t-test of the seed means against 0 (the seed as the unit: with 3
  seeds t(0.975, 2) = 4.30, so "beyond 2 SE" can still be p ~ 0.09; the SE above mixes in the object
  noise, this does not pretend the objects are independent across seeds).
A single seed gives sd_seeds NaN and se = se_objects, the paired SE of one evaluation (and no t interval).
Each row also carries the evaluations' draw counts (summary.json `draws`: select = the dataset's grasps
rfc_samples, report = eval_rfc_samples) and the library's templates per family (`library`, JSON of
summary.json `library_counts`), so that a table states what its figures rest on; a group whose draw
counts, or whose rigid_scale silhouette fits (summary.json `rigid_scale_fits`, where rigid_scale was run), differ
is refused.

Besides the rfc rankings (oracle, template), the same statistics are given for:
- ranking 'robot', metrics sim_first1 / sim_first5: physical success of the first grasps in the robot's
  order (`evaluate --sim`; only where every seed's evaluation tried them);
- ranking 'geometry', metric 'chamfer' (sources only): each transfer's Chamfer to the true shape (m^2);
- ratios.parquet (RATIOS, e.g. deformed / rigid_scale): per seed the ratio of the two sources' mean Chamfer
  over the group's objects (a family's means for a family), then over the seeds its mean, sd_seeds and the
  same t interval (t_lo, t_hi), p_t against a ratio of 1; there is no per-object SE for a ratio of means.
- bounds.parquet (where both bounds were run, issue 25): where the bracketed variants (report.BOUNDED: the
  nearest of the K, as the bounds; the random-of-K variants use another template, so the bounds do not bracket
  them) fall between oracle_scale and oracle_ffd, per group 'all', per family (kind 'family') and per tercile
  of what oracle_scale leaves unexplained (kind 'tercile'), in each of oracle / template top-5, robot
  sim_first5 (where every seed tried it) and geometry chamfer: the value's seed statistics as above, and its
  position = (v - oracle_scale) / (oracle_ffd - oracle_scale) computed per seed on the group's MEANS (per
  object it is noisy: the gap can be ~0 or of either sign), then over the seeds its mean, sd and t interval
  (position_*), with the gap oracle_ffd - oracle_scale beside it (gap_*: a position is read only where the
  gap's interval excludes 0). 0 is the scale bound, 1 the FFD bound, < 0 worse than the best scale.
  The terciles are defined ONCE per test object and shared by every seed of the group: oracle_scale depends
  on the training seed (its template is the seed's retrieved nearest, from the seed's library), so the
  residual used is the mean over the group's seeds of oracle_scale Chamfer / target_diag^2 (report.
  scale_residual), cut at its own 1/3 and 2/3 quantiles over all the group's test objects (report.terciles).
  terciles.parquet gives each object's residual, its sd over seeds, its tercile and tercile_agreement: the
  fraction of seeds whose own residual, cut by that seed's quantiles, puts it in the same tercile.
Overrides that change no figure (PRESENTATION: threads, which variants, the panels) are left out of the
group key, so an evaluation re-run with other panels or a subset of the variants pools with its seeds;
a group's sources are the variants every one of its evaluations ran.
Writes aggregate.md, paired.parquet, sources.parquet, ratios.parquet (and bounds.parquet, terciles.parquet
where both bounds were run) into the output folder.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.stats import t as student_t

from .report import BOUNDED, COMPARISONS, RANKINGS, SIM_METRICS, column, scale_residual, sim_column, terciles
from .scoring import METRICS, mean_se

# test-time overrides that change no figure: every draw and pick is seeded by the object, not by the order of
# the variants or the threads (evaluation.py), so they do not split a group of seeds
PRESENTATION = ("threads", "panels", "panel_seed", "panel_pick", "variants")
# Chamfer ratios reported per family: the fit against the scale-only baseline (issue 25's goal: <= 0.7), and
# what the lattice leaves of the best scale (the room a deformation has)
RATIOS = (("deformed", "rigid_scale"), ("oracle_ffd", "oracle_scale"), ("deformed_lattice", "rigid_scale"),
          ("rigid_scale_lattice", "rigid_scale"))
_EMPTY_RATIOS = pa.schema([("category", pa.string()), ("ratio", pa.string()), ("mean", pa.float64())])


def _load(d: Path) -> dict:
    s = json.loads((d / "summary.json").read_text())
    rows = pq.read_table(d / "results.parquet").to_pylist()
    cfg = s.get("config", {})
    dr = s.get("draws", {})
    return dict(dir=str(d), seed=cfg.get("seed", 0), head=cfg.get("head", "modes"),
                draws=(dr.get("select"), dr.get("report", cfg.get("eval_rfc_samples"))),
                # absent: written before rigid_scale was refitted (one fit); None where rigid_scale was not run
                rigid_scale_fits=s.get("rigid_scale_fits", 1) if "rigid_scale" in cfg.get("variants", []) else None,
                templates=cfg.get("templates_per_family", 0), library=json.dumps(s.get("library_counts", {}), sort_keys=True),
                overrides=json.dumps({k: v for k, v in s.get("overrides", {}).items() if k not in PRESENTATION},
                                     sort_keys=True),
                variants=["generated", *cfg.get("variants", [])], rows=sorted(rows, key=lambda r: r["object_id"]))


def _cats(rows: list[dict]) -> list[str]:
    return ["all", *sorted({r["category"] for r in rows})]


def _stats(per_seed: list[np.ndarray]) -> dict:
    """per_seed : one (objects,) array of per-object values per seed, same objects in the same order."""
    means = np.array([np.nanmean(x) for x in per_seed])
    m, se_obj = mean_se(np.nanmean(np.stack(per_seed), 0))
    t = _seed_t(means)
    S, sd = t["seeds"], t["sd_seeds"]
    se = float(np.hypot(se_obj, sd / np.sqrt(S))) if S > 1 else se_obj
    return dict(t, mean=m, se_objects=se_obj, se=se, z=m / se if se > 0 else float("nan"))


def _seed_t(means: np.ndarray, null: float = 0.0) -> dict:
    """means : (S,) per-seed means. Their spread, the t-based 95% interval over them and p_t, the t-test of
    their mean against `null` (0 for a difference, 1 for a ratio; the module docstring)."""
    S = len(means)
    sd = float(np.std(means, ddof=1)) if S > 1 else float("nan")
    lo = hi = p_t = float("nan")
    if S > 1 and np.isfinite(sd):
        half = float(student_t.ppf(0.975, S - 1)) * sd / np.sqrt(S)
        lo, hi = float(means.mean() - half), float(means.mean() + half)
        gap = means.mean() - null
        p_t = float(2 * student_t.sf(abs(gap) / (sd / np.sqrt(S)), S - 1)) if sd > 0 else (0.0 if gap != 0 else 1.0)
    return dict(sd_seeds=sd, t_lo=lo, t_hi=hi, p_t=p_t, seeds=S, seed_means=[float(x) for x in means])


def _chamfer(rows: list[dict], src: str) -> np.ndarray:
    return np.array([r.get(f"{src}_chamfer", np.nan) for r in rows], np.float64)


# the figures a position between the bounds is given for: (ranking, metric)
BOUND_CELLS = (("oracle", "top5"), ("template", "top5"), ("robot", "sim_first5"), ("geometry", "chamfer"))


def _figure(rows: list[dict], src: str, ranking: str, metric: str) -> np.ndarray:
    """(objects,) src's per-object figure in one of BOUND_CELLS."""
    if ranking == "robot":
        return sim_column(rows, src, metric)
    return _chamfer(rows, src) if ranking == "geometry" else column(rows, src, ranking, metric)


def _prefixed(prefix: str, st: dict) -> dict:
    return {f"{prefix}_{k}": st[k] for k in ("sd_seeds", "t_lo", "t_hi")}


def residual_terciles(runs: list[dict]) -> tuple[np.ndarray, list[str]]:
    """runs : S evaluations of the same objects (same order). (S, objects) oracle_scale's residual per seed, and
    per object its tercile of the mean over the seeds (the module docstring: one assignment for every seed)."""
    per_seed = np.stack([scale_residual(r["rows"]) for r in runs])
    return per_seed, terciles(per_seed.mean(0))


def _bounds_tables(base: dict, runs: list[dict], srcs: list[str]) -> tuple[list[dict], list[dict]]:
    """(bounds rows, terciles rows) of one group; empty where a bound was not run or target_diag is missing."""
    rows0 = runs[0]["rows"]
    if not {"oracle_scale", "oracle_ffd"} <= set(srcs) or not all(
            "target_diag" in x and np.isfinite(x.get("oracle_scale_chamfer", np.nan)) for r in runs for x in r["rows"]):
        return [], []
    per_seed, terc = residual_terciles(runs)
    resid = per_seed.mean(0)
    agree = np.mean([np.array(terciles(x)) == np.array(terc) for x in per_seed], 0)
    terc_rows = [dict(base, object_id=x["object_id"], category=x["category"], residual=float(resid[i]),
                      residual_sd_seeds=float(np.std(per_seed[:, i], ddof=1)) if len(runs) > 1 else float("nan"),
                      tercile=terc[i], tercile_agreement=float(agree[i])) for i, x in enumerate(rows0)]
    groups = {("all", "all"): np.arange(len(rows0))}
    for c in sorted({x["category"] for x in rows0}):
        groups[(c, "family")] = np.array([i for i, x in enumerate(rows0) if x["category"] == c])
    for t in sorted(set(terc)):
        groups[(t, "tercile")] = np.array([i for i, v in enumerate(terc) if v == t])
    out = []
    for (g, kind), idx in groups.items():
        sel = [[r["rows"][i] for i in idx] for r in runs]
        for ranking, metric in BOUND_CELLS:
            figs = {s: [_figure(rs, s, ranking, metric) for rs in sel] for s in BOUNDED if s in srcs}
            # a cell is given where every seed has the figure (sim: tried somewhere; Chamfer: everywhere)
            figs = {s: f for s, f in figs.items()
                    if all((np.isfinite(x).all() if ranking == "geometry" else np.isfinite(x).any()) for x in f)}
            if not {"oracle_scale", "oracle_ffd"} <= set(figs):
                continue
            lo_m = np.array([np.nanmean(x) for x in figs["oracle_scale"]])
            gap = np.array([np.nanmean(x) for x in figs["oracle_ffd"]]) - lo_m
            gap_t = _seed_t(gap)
            for s, f in figs.items():
                with np.errstate(divide="ignore", invalid="ignore"):
                    pos = (np.array([np.nanmean(x) for x in f]) - lo_m) / gap
                # a seed whose bounds coincide (up to rounding: sim_first5 is in fifths, so two means can differ
                # by 1e-17) places nothing between them
                pos[~np.isfinite(pos) | np.isclose(gap, 0.0, rtol=0.0, atol=1e-9 * np.abs(lo_m).max())] = np.nan
                pos_t = _seed_t(pos)
                out.append(dict(base, group=g, kind=kind, source=s, ranking=ranking, metric=metric, **_stats(f),
                                n=len(idx), residual_lo=float(resid[idx].min()), residual_hi=float(resid[idx].max()),
                                position=float(pos.mean()), **_prefixed("position", pos_t),
                                gap=float(gap.mean()), **_prefixed("gap", gap_t)))
    return out, terc_rows


def _group_tables(key: tuple, runs: list[dict]) -> tuple[list[dict], ...]:
    ids = [r["object_id"] for r in runs[0]["rows"]]
    for r in runs[1:]:
        if [x["object_id"] for x in r["rows"]] != ids:
            raise ValueError(f"{r['dir']} was evaluated on other test objects than {runs[0]['dir']}")
    head, templates, overrides = key
    draws = sorted({r["draws"] for r in runs}, key=str)
    if len(draws) > 1:
        raise ValueError(f"the evaluations of group {key} used different draw counts (select, report): {draws}")
    fits = sorted({r["rigid_scale_fits"] for r in runs} - {None})
    if len(fits) > 1:
        raise ValueError(f"the evaluations of group {key} fitted rigid_scale a different number of times: {fits} "
                         "(evaluate them again with one code version)")
    # the templates each family got (fewer than templates_per_family where its train split is smaller)
    libraries = sorted({r["library"] for r in runs})
    base = dict(head=head, templates_per_family=templates, overrides=overrides,
                select_draws=draws[0][0], report_draws=draws[0][1], library=" | ".join(libraries))
    sources, paired, ratios = [], [], []
    srcs = [s for s in runs[0]["variants"] if all(s in r["variants"] for r in runs)]
    for cat in _cats(runs[0]["rows"]):
        sel = [[x for x in r["rows"] if cat == "all" or x["category"] == cat] for r in runs]
        for ranking in RANKINGS:
            for metric in METRICS:
                if metric == "all" and ranking != "oracle":
                    continue
                for s in srcs:
                    if s == "generated" and ranking != "oracle":
                        continue
                    st = _stats([column(rs, s, ranking, metric) for rs in sel])
                    sources.append(dict(base, category=cat, source=s, ranking=ranking, metric=metric, **st, n=len(sel[0])))
                for a, b in COMPARISONS:
                    if a in srcs and b in srcs:
                        st = _stats([column(rs, a, ranking, metric) - column(rs, b, ranking, metric) for rs in sel])
                        paired.append(dict(base, category=cat, comparison=f"{a} - {b}", ranking=ranking, metric=metric,
                                           **st, n=len(sel[0])))
        # physical success in the robot's order, where every seed's evaluation tried it (evaluate --sim)
        tried = [s for s in srcs if all(np.isfinite(sim_column(rs, s, "sim_first5")).any() for rs in sel)]
        for metric in SIM_METRICS:
            for s in tried:
                st = _stats([sim_column(rs, s, metric) for rs in sel])
                sources.append(dict(base, category=cat, source=s, ranking="robot", metric=metric, **st, n=len(sel[0])))
            for a, b in COMPARISONS:
                if a in tried and b in tried:
                    st = _stats([sim_column(rs, a, metric) - sim_column(rs, b, metric) for rs in sel])
                    paired.append(dict(base, category=cat, comparison=f"{a} - {b}", ranking="robot", metric=metric,
                                       **st, n=len(sel[0])))
        fitted = [s for s in srcs if s != "generated" and all(np.isfinite(_chamfer(rs, s)).all() for rs in sel)]
        for s in fitted:
            st = _stats([_chamfer(rs, s) for rs in sel])
            sources.append(dict(base, category=cat, source=s, ranking="geometry", metric="chamfer", **st, n=len(sel[0])))
        for a, b in RATIOS:
            if a in fitted and b in fitted:
                per_seed = np.array([_chamfer(rs, a).mean() / _chamfer(rs, b).mean() for rs in sel])
                ratios.append(dict(base, category=cat, ratio=f"{a} / {b}", metric="chamfer", mean=float(per_seed.mean()),
                                   **_seed_t(per_seed, null=1.0), n=len(sel[0])))
    return (sources, paired, ratios, *_bounds_tables(base, runs, srcs))


def _cell(r: dict | None) -> str:
    if r is None:
        return ""
    sd = "" if not np.isfinite(r["sd_seeds"]) else f", sd {r['sd_seeds']:.3f}"
    star = " **" if np.isfinite(r["z"]) and abs(r["z"]) > 2 else ""
    ci = "" if not np.isfinite(r.get("t_lo", np.nan)) else f" [{r['t_lo']:+.3f}, {r['t_hi']:+.3f}]"
    dag = " †" if ci and (r["t_lo"] > 0 or r["t_hi"] < 0) else ""
    return f"{r['mean']:+.3f} ± {r['se']:.3f}{sd}{star}{ci}{dag}"


def _markdown(paired: list[dict], sources: list[dict], ratios: list[dict] = ()) -> str:
    get = {(r["head"], r["templates_per_family"], r["overrides"], r["category"], r["comparison"], r["ranking"],
            r["metric"]): r for r in paired}
    groups = sorted({(r["head"], r["templates_per_family"], r["overrides"]) for r in paired}, key=lambda g: (g[0], g[2], g[1]))
    L = ["# Grasp transfer over seeds", "",
         "Cells: mean over seeds of the paired mean over test objects ± SE = sqrt(se_objects² + sd_seeds²/seeds), "
         "sd = spread of the per-seed means across seeds; ** marks |mean| > 2 SE; [lo, hi] is the t-based 95% interval "
         "over the seed means (mean ± t(0.975, seeds - 1) sd / sqrt(seeds)), † marks one that excludes 0. "
         "See deformgrasp/train/aggregate.py.", "",
         "Draws per grasp (select: rank the oracle top-k, the dataset's grasps rfc_samples; report: every figure): "
         + ", ".join(sorted({f"{r['select_draws']} / {r['report_draws']}" for r in paired})) + ".", ""]
    heads = {"oracle": (METRICS, "top-50 | top-5 | best | all"), "template": (METRICS, "top-50 | top-5 | best | all"),
             "robot": (SIM_METRICS, "sim first 1 | sim first 5")}
    for comp in dict.fromkeys(r["comparison"] for r in paired):
        for ranking, (metrics, names) in heads.items():
            rows = []
            for g in groups:
                cells = [get.get((*g, "all", comp, ranking, m)) for m in metrics]
                if all(c is None for c in cells):
                    continue
                seeds = next(c["seeds"] for c in cells if c is not None)
                rows.append(f"| {g[0]} | {g[1] or 'all'} | {g[2] if g[2] != '{}' else ''} | {seeds} | "
                            + " | ".join(_cell(c) for c in cells) + " |")
            if rows:
                L += [f"## {comp}, {ranking} ranking" + (" (physical success, evaluate --sim)" if ranking == "robot" else ""),
                      "", f"| head | templates/family | overrides | seeds | {names} |",
                      "|---|---|---|---|" + "---|" * len(metrics), *rows, ""]
    cats = sorted({r["category"] for r in paired} - {"all"})
    def ov(g):
        return g[2] if g[2] != "{}" else ""

    L += ["## deformed - rigid per family, top-5, template ranking", "",
          "| head | templates/family | overrides | " + " | ".join(cats) + " | all |",
          "|---|---|---|" + "---|" * (len(cats) + 1)]
    for g in groups:
        cells = [get.get((*g, c, "deformed - rigid", "template", "top5")) for c in [*cats, "all"]]
        if any(c is not None for c in cells):
            L.append(f"| {g[0]} | {g[1] or 'all'} | {ov(g)} | " + " | ".join(_cell(c) for c in cells) + " |")
    sget = {(r["head"], r["templates_per_family"], r["overrides"], r["source"], r["ranking"]): r
            for r in sources if r["category"] == "all" and r["metric"] == "top5"}
    srcs = list(dict.fromkeys(r["source"] for r in sources))
    L += ["", "## top-5 of each source (oracle / template ranking), mean over seeds ± SE (oracle_*: bounds that use "
          "the true shape)", "",
          "| head | templates/family | overrides | " + " | ".join(srcs) + " |", "|---|---|---|" + "---|" * len(srcs)]
    for g in groups:
        cells = []
        for s in srcs:
            o, t = sget.get((*g, s, "oracle")), sget.get((*g, s, "template"))
            cells.append("" if o is None else f"{o['mean']:.3f} ± {o['se']:.3f}"
                         + ("" if t is None else f" / {t['mean']:.3f} ± {t['se']:.3f}"))
        L.append(f"| {g[0]} | {g[1] or 'all'} | {ov(g)} | " + " | ".join(cells) + " |")
    cham = {(r["head"], r["templates_per_family"], r["overrides"], r["category"], r["source"]): r
            for r in sources if r["metric"] == "chamfer"}
    if cham:
        fams = ["all", *cats]
        L += ["", "## Chamfer to the true shape (m^2), mean over seeds ± SE, per family; ratios: mean of the per-seed "
              "ratios of mean Chamfer [t-based 95% interval]", "",
              "| head | templates/family | overrides | source | " + " | ".join(fams) + " |", "|---|---|---|---|" + "---|" * len(fams)]
        rget = {(r["head"], r["templates_per_family"], r["overrides"], r["category"], r["ratio"]): r for r in ratios}
        for g in groups:
            for s in dict.fromkeys(k[4] for k in cham if k[:3] == g):
                L.append(f"| {g[0]} | {g[1] or 'all'} | {ov(g)} | {s} | " + " | ".join(
                    "" if (c := cham.get((*g, f, s))) is None else f"{c['mean']:.3e} ± {c['se']:.1e}" for f in fams) + " |")
            for q in dict.fromkeys(k[4] for k in rget if k[:3] == g):
                L.append(f"| {g[0]} | {g[1] or 'all'} | {ov(g)} | {q} | " + " | ".join(
                    "" if (c := rget.get((*g, f, q))) is None else f"{c['mean']:.3f}"
                    + ("" if not np.isfinite(c["t_lo"]) else f" [{c['t_lo']:.3f}, {c['t_hi']:.3f}]") for f in fams) + " |")
    return "\n".join(L) + "\n"


def _bounds_markdown(bounds: list[dict]) -> str:
    if not bounds:
        return ""
    get = {(r["head"], r["templates_per_family"], r["overrides"], r["group"], r["ranking"], r["metric"], r["source"]): r
           for r in bounds}
    mid = [s for s in BOUNDED if s not in ("oracle_scale", "oracle_ffd")]
    L = ["", "## Between the bounds: position = (v - oracle_scale) / (oracle_ffd - oracle_scale) on the group's means, "
         "per seed; mean over seeds [t-based 95% interval]; gap = oracle_ffd - oracle_scale [t interval]; terciles of "
         "the mean over seeds of oracle_scale Chamfer / target_diag^2", "",
         "| head | templates/family | overrides | group | n | figure | oracle_scale | gap | " + " | ".join(mid) + " |",
         "|---|---|---|---|---|---|---|---|" + "---|" * len(mid)]
    def ci(m, r, p, f="+.3f"):
        return format(m, f) + ("" if not np.isfinite(r[f"{p}t_lo"]) else f" [{r[f'{p}t_lo']:{f}}, {r[f'{p}t_hi']:{f}}]")
    for k in dict.fromkeys(k[:6] for k in get):
        lo = get[(*k, "oracle_scale")]
        fmt = ".3e" if k[5] == "chamfer" else ".3f"
        cells = ["" if (r := get.get((*k, s))) is None else ci(r["position"], r, "position_") for s in mid]
        L.append(f"| {k[0]} | {k[1] or 'all'} | {k[2] if k[2] != '{}' else ''} | {k[3]} | {lo['n']} | {k[4]} {k[5]} | "
                 f"{format(lo['mean'], fmt)} | {ci(lo['gap'], lo, 'gap_', '+.2e' if k[5] == 'chamfer' else '+.3f')} | "
                 + " | ".join(cells) + " |")
    return "\n".join(L) + "\n"


def aggregate_runs(eval_dirs: list[Path], out_dir: Path) -> dict:
    """Group the evaluations, compute the tables, write them; returns {'paired': rows, 'sources': rows}."""
    runs = [_load(Path(d)) for d in eval_dirs]
    if not runs:
        raise ValueError("no evaluation folders given")
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["head"], r["templates"], r["overrides"]), []).append(r)
    sources, paired, ratios, bounds, terc = [], [], [], [], []
    for key, rs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][2], kv[0][1])):
        seeds = [r["seed"] for r in rs]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"two evaluations of group {key} have the same seed: {[r['dir'] for r in rs]}")
        s, p, q, b, t = _group_tables(key, sorted(rs, key=lambda r: r["seed"]))
        sources += s
        paired += p
        ratios += q
        bounds += b
        terc += t
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(paired), out_dir / "paired.parquet")
    pq.write_table(pa.Table.from_pylist(sources), out_dir / "sources.parquet")
    pq.write_table(pa.Table.from_pylist(ratios, schema=None if ratios else _EMPTY_RATIOS), out_dir / "ratios.parquet")
    for name, rows in (("bounds", bounds), ("terciles", terc)):
        path = out_dir / f"{name}.parquet"
        if rows:
            pq.write_table(pa.Table.from_pylist(rows), path)
        else:  # no bounds in this grid: no stale table from an earlier aggregate into the same folder
            path.unlink(missing_ok=True)
    (out_dir / "aggregate.md").write_text(_markdown(paired, sources, ratios) + _bounds_markdown(bounds))
    return dict(paired=paired, sources=sources, ratios=ratios, bounds=bounds, terciles=terc)
