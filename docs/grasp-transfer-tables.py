"""Issue 25's tables in docs/grasp-transfer.md and README.md, generated from the grid's aggregates, never by hand.

    # after `bash docs/grasp-transfer-grid.sh DATASET RUNS ...`: store the inputs under docs/data, write the tables
    python docs/grasp-transfer-tables.py RUNS/aggregate RUNS/aggregate-pose --times RUNS/times.tsv --commit SHA
    python docs/grasp-transfer-tables.py --held HELD_RUNS/aggregate --times HELD_RUNS/times.tsv --commit SHA
    python docs/grasp-transfer-tables.py --check   # exit 1 if either file differs from what the stored data gives

It reads what `deformgrasp aggregate` wrote (paired.parquet, sources.parquet, ratios.parquet, bounds.parquet; the
statistics, SE and t interval, are computed there, deformgrasp/train/aggregate.py, and only formatted here), copies them
with times.tsv and the commit into docs/data/grasp-transfer-grid/ (small: the check runs in CI without the
runs), and rewrites the text between `<!-- grid:begin -->` / `<!-- grid:end -->` in docs/grasp-transfer.md and
`<!-- grid-readme:begin -->` / `<!-- grid-readme:end -->` in README.md. Under the tables, one line per headline
comparison names its cell and the result that would have reversed the finding, computed from the same rows.
Needs pyarrow and the deformgrasp package (its lists of variants and ratios), not torch, so that
tests/test_docs_grasp_transfer.py's check runs everywhere.
"""
from __future__ import annotations

import argparse
import difflib
import json
import math
import shutil
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "grasp-transfer-grid"
HELD = ROOT / "docs" / "data" / "grasp-transfer-held"  # the held-out grid: other shapes, the true pose only
DOC, README = ROOT / "docs" / "grasp-transfer.md", ROOT / "README.md"
MARKERS = {"doc": ("<!-- grid:begin -->", "<!-- grid:end -->"), "readme": ("<!-- grid-readme:begin -->", "<!-- grid-readme:end -->"),
           "held": ("<!-- held:begin -->", "<!-- held:end -->")}
TABLES = ("paired", "sources", "ratios", "bounds")
from deformgrasp.train.aggregate import RATIOS  # noqa: E402  (the lists the tables follow, from the code that makes them)
from deformgrasp.train.config import VARIANTS  # noqa: E402
from deformgrasp.train.report import BOUNDED  # noqa: E402

SOURCES = ("generated", *VARIANTS)
NAMES = {"generated": "generated on the true shape", "deformed": "deformed (DeformNet, nearest of K)",
         "rigid": "rigid (nearest of K)", "rigid_scale": "rigid + silhouette scale",
         "deformed_random": "deformed, random of K (the paper)", "rigid_random": "rigid, random of K",
         "deformed_lattice": "deformed + lattice fit to the silhouette",
         "rigid_scale_lattice": "rigid + silhouette scale + lattice fit (no network)",
         "oracle_scale": "ORACLE scale (true bbox)", "oracle_ffd": "ORACLE FFD (true points)"}
# the cells a figure is read from: (ranking, metric); robot/sim_first5 = physical success of the first 5 tried
CELLS = (("oracle", "top5", "top-5 rfc, oracle ranking"), ("template", "top5", "top-5 rfc, template ranking"),
         ("robot", "sim_first5", "physical, first 5 (robot order)"))
HEADLINE = ("deformed - rigid_scale", "deformed - rigid")
# the lattice fit to the silhouette (rows only where the data has it): against the scale baseline, with the net
# against without it
LATTICE = ("deformed_lattice - rigid_scale", "deformed_lattice - rigid_scale_lattice")
PAIRED = (*HEADLINE, "oracle_ffd - oracle_scale", *LATTICE, "rigid_scale_lattice - rigid_scale")
RATIO_NAMES = tuple(f"{a} / {b}" for a, b in RATIOS)
GOAL_RATIOS = ("deformed / rigid_scale", "deformed_lattice / rigid_scale")  # issue 25's goal is read on these
CHAMFER_GOAL = 0.7  # issue 25: deformed's Chamfer <= 0.7 x rigid_scale's, per family
STORED_METRICS = ("top5", "sim_first5", "chamfer")  # what CELLS, the Chamfer table and the pose rows read
POSE_SOURCES = ("deformed", "rigid", "rigid_scale", "oracle_scale", "oracle_ffd")
# where each is placed between the bounds (bounds.parquet): Chamfer first, the figure the bounds are fitted on
BOUND_FIGURES = (("geometry", "chamfer", "Chamfer"), *CELLS)
BRACKETED = tuple(s for s in BOUNDED if not s.startswith("oracle_"))
BOUNDS_DROPPED = ("seed_means", "library", "se_objects", "z", "p_t")  # not read here: the stored copy stays small


def _read(agg: Path | None) -> dict[str, list[dict]] | None:
    if agg is None or not (agg / "paired.parquet").exists():
        return None
    return {t: pq.read_table(agg / f"{t}.parquet").to_pylist() if (agg / f"{t}.parquet").exists() else [] for t in TABLES}


def store(agg: Path, agg_pose: Path | None, times: Path | None, commit: str, data: Path) -> None:
    """Copy the aggregate tables (and times.tsv, the commit) that render() reads into data/."""
    for d in (agg, agg_pose):
        if d is not None and not (d / "paired.parquet").exists():
            raise SystemExit(f"{d}: no paired.parquet (not a `deformgrasp aggregate` output folder)")
    for old in ("aggregate", "aggregate-pose"):  # only what this writes: a stale pose folder must not survive
        shutil.rmtree(data / old, ignore_errors=True)
    (data / "times.tsv").unlink(missing_ok=True)
    for src, dst in ((agg, data / "aggregate"), (agg_pose, data / "aggregate-pose")):
        if src is not None:
            dst.mkdir(parents=True)
            for t in TABLES:
                if t == "bounds" and src is agg_pose:  # the pose rows' bounds are not shown
                    continue
                if (src / f"{t}.parquet").exists():  # only the metrics the tables show: the copy stays small
                    tab = pq.read_table(src / f"{t}.parquet")
                    if "metric" in tab.column_names:
                        tab = tab.filter(pc.is_in(tab["metric"], pa.array(STORED_METRICS)))
                    if t == "bounds":
                        tab = tab.filter(pc.is_in(tab["source"], pa.array(("oracle_scale", *BRACKETED))))
                        tab = tab.drop_columns([c for c in BOUNDS_DROPPED if c in tab.column_names])
                    pq.write_table(tab, dst / f"{t}.parquet")
    if times is not None:
        shutil.copy(times, data / "times.tsv")
    (data / "commit.txt").write_text(commit.strip() + "\n")


def _fin(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _t(r: dict, fmt: str = "+.3f") -> str:
    return f"[{r['t_lo']:{fmt}}, {r['t_hi']:{fmt}}]" if _fin(r.get("t_lo")) else "[1 seed]"


def _excludes0(r: dict) -> bool:
    return _fin(r.get("t_lo")) and (r["t_lo"] > 0 or r["t_hi"] < 0)


def _f(x, fmt: str = ".3f") -> str:
    return format(x, fmt) if _fin(x) else "n/a"  # an SE of one object (a family of 1) is undefined


def _value(r: dict | None) -> str:
    return "" if r is None else f"{r['mean']:.3f} ± {_f(r['se'])} {_t(r, '.3f')}"


def _diff(r: dict | None) -> str:
    return "" if r is None else f"{r['mean']:+.3f} ± {_f(r['se'])} {_t(r)}" + (" †" if _excludes0(r) else "")


def _index(rows: list[dict], *keys: str) -> dict:
    return {tuple(r[k] for k in keys): r for r in rows}


class Grid:
    """The true-pose grid (head modes, no figure-changing override) and the pose rows, as aggregate wrote them."""

    def __init__(self, main: dict, pose: dict | None):
        keep = [r for r in main["paired"] if r["overrides"] == "{}" and r["head"] == "modes"]
        self.templates = sorted({r["templates_per_family"] for r in keep})
        self.paired = _index(keep, "templates_per_family", "category", "comparison", "ranking", "metric")
        self.sources = _index([r for r in main["sources"] if r["overrides"] == "{}" and r["head"] == "modes"],
                              "templates_per_family", "category", "source", "ranking", "metric")
        self.ratios = _index([r for r in main["ratios"] if r.get("overrides") == "{}" and r.get("head") == "modes"],
                             "templates_per_family", "category", "ratio")
        self.families = sorted({r["category"] for r in keep} - {"all"})
        bd = [r for r in main["bounds"] if r["overrides"] == "{}" and r["head"] == "modes"]
        self.bounds = _index(bd, "templates_per_family", "group", "source", "ranking", "metric")
        # all, the families, then the terciles (their names sort least to most)
        kinds = ("all", "family", "tercile")
        self.bound_groups = sorted({(r["group"], r["kind"]) for r in bd}, key=lambda k: (kinds.index(k[1]), k[0]))
        self.rows = keep + [r for t in ("sources", "ratios") for r in main[t]
                            if r.get("overrides") == "{}" and r.get("head") == "modes"]
        self.pose = [] if pose is None else [r for r in pose["paired"] + pose["sources"] if r["head"] == "modes"]


def _pose_label(overrides: str) -> tuple[tuple, str]:
    o = json.loads(overrides)
    yaw, ctr = float(o.get("pose_yaw_deg", 0)), float(o.get("pose_center_mm", 0))
    parts = ([f"yaw {yaw:g}°"] if yaw else []) + ([f"centre {ctr:g} mm"] if ctr else [])
    return (bool(ctr), yaw, ctr), ", ".join(parts) or "true pose"


def table_sources(g: Grid) -> list[str]:
    cols = [(n, c) for n in g.templates for c in CELLS]
    L = ["| grasps | " + " | ".join(f"{n} / family: {c[2]}" for n, c in cols) + " |", "|---|" + "---|" * len(cols)]
    for s in SOURCES:
        cells = [g.sources.get((n, "all", s, c[0], c[1])) for n, c in cols]
        if any(cells):
            L.append(f"| {NAMES[s]} | " + " | ".join(_value(c) for c in cells) + " |")
    return L


def table_paired(g: Grid) -> list[str]:
    L = ["| comparison | templates / family | seeds | " + " | ".join(c[2] for c in CELLS) + " |",
         "|---|---|---|" + "---|" * len(CELLS)]
    for comp in PAIRED:
        for n in g.templates:
            cells = [g.paired.get((n, "all", comp, c[0], c[1])) for c in CELLS]
            if any(cells):
                seeds = next(c["seeds"] for c in cells if c)
                L.append(f"| {comp} | {n} | {seeds} | " + " | ".join(_diff(c) for c in cells) + " |")
    return L


def table_chamfer(g: Grid) -> list[str]:
    fams = ["all", *g.families]
    L = ["| templates / family | Chamfer (m²) | " + " | ".join(fams) + " |", "|---|---|" + "---|" * len(fams)]
    for n in g.templates:
        for s in SOURCES:
            cells = [g.sources.get((n, f, s, "geometry", "chamfer")) for f in fams]
            if any(cells):
                L.append(f"| {n} | {NAMES[s]} | " + " | ".join(
                    "" if c is None else f"{c['mean']:.2e} ± {_f(c['se'], '.1e')}" for c in cells) + " |")
        for q in RATIO_NAMES:
            cells = [g.ratios.get((n, f, q)) for f in fams]
            if any(cells):
                L.append(f"| {n} | ratio {q} | " + " | ".join("" if c is None else f"{c['mean']:.2f} {_t(c, '.2f')}" + (
                    " ‡" if q in GOAL_RATIOS and _fin(c.get("t_hi")) and c["t_hi"] <= CHAMFER_GOAL else "")
                    for c in cells) + " |")
    return L


def table_pose(g: Grid) -> list[str]:
    if not g.pose:
        return ["No pose rows in the data (the grid's RUNS/aggregate-pose)."]
    n_pose = sorted({r["templates_per_family"] for r in g.pose})
    groups = sorted({(r["templates_per_family"], r["overrides"]) for r in g.pose},
                    key=lambda k: (k[0], _pose_label(k[1])[0]))
    src = _index([r for r in g.pose if "source" in r], "templates_per_family", "overrides", "category", "source",
                 "ranking", "metric")
    pr = _index([r for r in g.pose if "comparison" in r], "templates_per_family", "overrides", "category", "comparison",
                "ranking", "metric")
    L = ["| templates / family | pose error | seeds | " + " | ".join(NAMES[s] for s in POSE_SOURCES)
         + " | deformed - rigid_scale |", "|---|---|---|" + "---|" * (len(POSE_SOURCES) + 1)]
    rows = [(n, "{}", "true pose", g.sources, g.paired, (n,)) for n in n_pose] + [
        (n, o, _pose_label(o)[1], src, pr, (n, o)) for n, o in groups]
    for n, o, label, s_get, p_get, key in rows:
        cells = [s_get.get((*key, "all", s, "template", "top5")) for s in POSE_SOURCES]
        d = p_get.get((*key, "all", "deformed - rigid_scale", "template", "top5"))
        seeds = next((c["seeds"] for c in [*cells, d] if c), "")
        L.append(f"| {n} | {label} | {seeds} | " + " | ".join(
            "" if c is None else f"{c['mean']:.3f} ± {_f(c['se'])}" for c in cells) + f" | {_diff(d)} |")
    return L


def _position(r: dict | None) -> str:
    if r is None or not _fin(r.get("position")):
        return "" if r is None else "n/a"
    ci = f" [{r['position_t_lo']:+.2f}, {r['position_t_hi']:+.2f}]" if _fin(r.get("position_t_lo")) else " [1 seed]"
    gap = {"t_lo": r["gap_t_lo"], "t_hi": r["gap_t_hi"]}
    return f"{r['position']:+.2f}{ci}" + ("" if _excludes0(gap) else " ◦")


def table_bounds(g: Grid) -> list[str]:
    if not g.bounds:
        return ["No bounds in the data (aggregate's bounds.parquet: evaluations with oracle_scale and oracle_ffd)."]
    L = []
    shown = [s for s in BRACKETED if any(k[2] == s for k in g.bounds)]  # the variants this grid ran
    for ranking, metric, name in BOUND_FIGURES:
        rows = []
        for n in g.templates:
            for grp, kind in g.bound_groups:
                lo = g.bounds.get((n, grp, "oracle_scale", ranking, metric))
                if lo is None:
                    continue
                label = grp + (f", {lo['residual_lo']:.1e}–{lo['residual_hi']:.1e}" if kind == "tercile" else "")
                fmt = ".2e" if metric == "chamfer" else ".3f"
                gap = f"{lo['gap']:+{fmt}} " + (f"[{lo['gap_t_lo']:+{fmt}}, {lo['gap_t_hi']:+{fmt}}]"
                                                 if _fin(lo.get("gap_t_lo")) else "[1 seed]")
                rows.append(f"| {n} | {label} | {lo['n']} | {lo['seeds']} | {lo['mean']:{fmt}} | {gap} | " + " | ".join(
                    _position(g.bounds.get((n, grp, s, ranking, metric))) for s in shown) + " |")
        if rows:
            L += ["", f"*{name}*:", "", "| templates / family | group | n | seeds | ORACLE scale | gap ORACLE FFD − "
                  "scale | " + " | ".join(NAMES[s] for s in shown) + " |",
                  "|---|---|---|---|---|---|" + "---|" * len(shown), *rows]
    return L[1:]


STEPS = {"train": ("training", "trainings"), "eval": ("evaluation at the true pose with --sim", "evaluations at the true "
         "pose with --sim"), "pose": ("pose-error evaluation", "pose-error evaluations")}


def _times(path: Path) -> list[str]:
    if not path.exists():
        return ["Wall times: no times.tsv in the data."]
    kinds: dict[tuple, list[int]] = {}
    for line in path.read_text().splitlines():
        name, _, sec = line.partition("\t")
        kinds.setdefault(STEPS.get(name.split("-")[0], ("other step", "other steps")), []).append(int(sec))
    return ["Wall times (RUNS/times.tsv, one torch thread per run; the machine's load is not recorded): " + "; ".join(
        f"{len(v)} {k[len(v) > 1]}, {sum(v):,} s in all ({min(v):,}–{max(v):,} s each)" for k, v in kinds.items()) + "."]


def _facts(g: Grid, data: Path) -> list[str]:
    seeds = sorted({r["seeds"] for r in g.rows})
    draws = sorted({(r["select_draws"], r["report_draws"]) for r in g.rows})
    n_all = {r["n"] for r in g.rows if r["category"] == "all"}
    fam_n = {f: next(r["n"] for r in g.rows if r["category"] == f) for f in g.families}
    libs = {}
    for r in g.rows:
        libs.setdefault(r["templates_per_family"], set()).add(r.get("library", ""))
    lib_txt = "; ".join(f"{n}: " + ", ".join(f"{k} {v}" for k, v in json.loads(sorted(libs[n])[0] or "{}").items())
                        for n in g.templates)
    return [f"Seeds per cell: {', '.join(map(str, seeds))}"
            + ("" if len(seeds) == 1 else " (each table gives its cells' count)") + ". "
            + f"Test objects: {', '.join(map(str, sorted(n_all)))} ("
            + ", ".join(f"{f} {k}" for f, k in fam_n.items()) + "). "
            + "Draws per grasp (select, which ranks the oracle top-k / report, which gives every figure): "
            + ", ".join(f"{a} / {b}" for a, b in draws) + f". Templates per family as drawn: {lib_txt}.",
            "", *_times(data / "times.tsv")]


def _claim(cell: str, r: dict | None) -> str | None:
    if r is None:
        return None
    head = f"- {cell}: {r['mean']:+.3f}, t95 {_t(r)}"
    if not _fin(r.get("t_lo")):
        return head + "; one seed gives no t interval, so neither a gain nor a loss is shown."
    if r["t_lo"] > 0:
        return head + ": a gain; a lower bound at or below 0 would have shown none."
    if r["t_hi"] < 0:
        return head + ": a loss; an upper bound at or above 0 would have shown none."
    return head + ": no difference shown; a lower bound above 0 would have shown a gain, an upper bound below 0 a loss."


def _goal_claims(g: Grid, q: str) -> list[str]:
    L = []
    for n in g.templates:
        for f in ["all", *g.families]:
            r = g.ratios.get((n, f, q))
            if r is None:
                continue
            head = f"- Chamfer {q}, {n} templates, {f}: {r['mean']:.2f}, t95 {_t(r, '.2f')}"
            if not _fin(r.get("t_hi")):
                L.append(head + f"; one seed gives no t interval, so the goal (≤ {CHAMFER_GOAL}) is not shown met.")
            elif r["t_hi"] <= CHAMFER_GOAL:
                L.append(head + f": the goal ≤ {CHAMFER_GOAL} is met; an upper bound above {CHAMFER_GOAL} would have left it unmet.")
            else:
                L.append(head + f": the goal ≤ {CHAMFER_GOAL} is not shown met; an upper bound at or below {CHAMFER_GOAL} would have met it.")
    return L


def claims(g: Grid) -> list[str]:
    L = []
    for comp in (*HEADLINE, *LATTICE):
        for n in g.templates:
            for ranking, metric, name in CELLS:
                L.append(_claim(f"{comp}, {n} templates, {name}", g.paired.get((n, "all", comp, ranking, metric))))
    for q in GOAL_RATIOS:
        L += _goal_claims(g, q)
    for src, n in ((s, n) for s in ("deformed", "deformed_lattice") for n in g.templates):
        r = g.bounds.get((n, "all", src, "geometry", "chamfer"))
        if r is None:
            continue
        head = f"- {src} between the bounds, Chamfer, {n} templates, all: position {_position(r)}"
        if not _fin(r.get("position_t_lo")):
            L.append(head + "; no t interval, so no place between the bounds is shown.")
        elif r["position_t_lo"] > 0:
            L.append(head + ": beyond the best scale; a lower bound at or below 0 would have shown no more than a "
                     "scale.")
        else:
            L.append(head + ": not shown beyond the best scale; a lower bound above 0 would have shown it.")
    return [x for x in L if x]


HOW = ("`python docs/grasp-transfer-tables.py RUNS/aggregate RUNS/aggregate-pose --times RUNS/times.tsv "
       "--commit SHA` after `bash docs/grasp-transfer-grid.sh DATASET RUNS`")
HOW_HELD = ("`python docs/grasp-transfer-tables.py --held RUNS/aggregate --times RUNS/times.tsv --commit SHA` after "
            "`POSES= bash docs/grasp-transfer-grid.sh DATASET RUNS` on the held-out dataset")


def _commit(data: Path) -> str:
    return (data / "commit.txt").read_text().strip() if (data / "commit.txt").exists() else "unknown"


def _shown(data: Path) -> str:
    """data as the docs name it: relative to the repository where it lies inside it."""
    return str(data.relative_to(ROOT) if data.is_relative_to(ROOT) else data)


def _doc(g: Grid, data: Path, how: str) -> list[str]:
    src = (f"Generated by {how}, from the aggregates stored in {_shown(data)}/, measured at commit {_commit(data)}. "
           "Do not edit by hand (tests/test_docs_grasp_transfer.py checks them).")
    fmt = ("Cells: mean over seeds ± pooled SE [t-based 95% interval over the seed means], the formulas under Scoring "
           "(deformgrasp/train/aggregate.py); † marks a paired difference whose t interval excludes 0. The template "
           "ranking and the physical trials are a robot's order (template rfc); ORACLE rows use the true shape.")
    pose = ["**The pose rows** (template-ranked top-5; every transfer placed with the error, drawn per object; generated "
            "grasps at the true pose):", "", *table_pose(g), ""] if g.pose else []
    return [src, "", fmt, "", *_facts(g, data), "",
            "**Every variant** (top-5 rfc from fresh draws in two rankings; physical success of the first 5 tried):", "",
            *table_sources(g), "", "**Paired differences** on the same objects:", "", *table_paired(g), "",
            "**Chamfer to the true shape** per family; ratio rows: the per-seed ratio of mean Chamfers, mean over seeds "
            f"[t interval]; ‡ marks a {' or '.join(GOAL_RATIOS)} interval at or below the goal {CHAMFER_GOAL}:", "",
            *table_chamfer(g), "", "**Between the bounds**: where each transfer falls between ORACLE scale (0) and "
            "ORACLE FFD (1), per family and per tercile of what ORACLE scale leaves unexplained (the mean over seeds of "
            "its Chamfer / the target's bbox diagonal², one tercile per test object). Position = (v − scale) / (FFD − "
            "scale) on the group's means per seed, mean over seeds [t interval]; < 0 is worse than the best scale; "
            "◦ marks a position whose gap's t interval does not exclude 0 (the bounds are not told apart, so it is "
            "not read):", "", *table_bounds(g), "", *pose,
            "**What would have shown the opposite**, per headline cell:", "", *claims(g)]


def render(data: Path, held: Path | None = None) -> dict[str, str]:
    """{'doc', 'readme', 'held': the text between each one's markers}: the grid from data/, the held-out grid
    (another dataset, the true pose only) from held/."""
    hmain = None if held is None else _read(held / "aggregate")
    held_txt = (f"The held-out grid's tables are not generated yet: no aggregates under {_shown(held)}/. They are written "
                f"here by {HOW_HELD}." if hmain is None else "\n".join(_doc(Grid(hmain, None), held, HOW_HELD)))
    main = _read(data / "aggregate")
    if main is None:
        line = (f"The grid's tables are not generated yet: no aggregates under docs/data/grasp-transfer-grid/. "
                f"They are written here by {HOW}.")
        return dict(doc=line, readme=line, held=held_txt)
    commit = _commit(data)
    g = Grid(main, _read(data / "aggregate-pose"))
    doc = _doc(g, data, HOW)
    rd = ["| templates / family | seeds | " + " | ".join(f"deformed − rigid_scale, {c[2]}" for c in CELLS)
          + " | deformed − rigid, template ranking | " + " | ".join(f"Chamfer {q}" for q in GOAL_RATIOS) + " |",
          "|---|---|" + "---|" * (len(CELLS) + 1 + len(GOAL_RATIOS))]
    for n in g.templates:
        cells = [g.paired.get((n, "all", "deformed - rigid_scale", c[0], c[1])) for c in CELLS]
        rg = g.paired.get((n, "all", "deformed - rigid", "template", "top5"))
        qs = [g.ratios.get((n, "all", q)) for q in GOAL_RATIOS]
        seeds = next((c["seeds"] for c in [*cells, rg] if c), "")
        rd.append(f"| {n} | {seeds} | " + " | ".join(_diff(c) for c in cells) + f" | {_diff(rg)} | "
                  + " | ".join("" if q is None else f"{q['mean']:.2f} {_t(q, '.2f')}" for q in qs) + " |")
    readme = [f"Generated from docs/grasp-transfer.md's grid (commit {commit}; `python docs/grasp-transfer-tables.py "
              "--check` in CI). Mean over seeds ± pooled SE [t-based 95% interval], † the interval excludes 0:", "", *rd]
    return dict(doc="\n".join(doc), readme="\n".join(readme), held=held_txt)


def splice(text: str, begin: str, end: str, body: str, name: str) -> str:
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise SystemExit(f"{name}: markers {begin} ... {end} not found")
    return text[: i + len(begin)] + "\n" + body + "\n" + text[j:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("agg", nargs="?", type=Path, help="RUNS/aggregate (deformgrasp aggregate of the true-pose grid)")
    ap.add_argument("agg_pose", nargs="?", type=Path, help="RUNS/aggregate-pose (the pose rows)")
    ap.add_argument("--held", type=Path, help="RUNS/aggregate of the held-out grid (instead of AGG: stored on its own)")
    ap.add_argument("--times", type=Path, help="RUNS/times.tsv")
    ap.add_argument("--commit", help="the commit the grid was measured at (required with AGG or --held)")
    ap.add_argument("--data", type=Path, default=DATA, help="where the inputs are stored and read from")
    ap.add_argument("--held-data", type=Path, default=HELD, help="where the held-out grid's inputs are stored")
    ap.add_argument("--doc", type=Path, default=DOC)
    ap.add_argument("--readme", type=Path, default=README)
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file differs from what the data gives")
    a = ap.parse_args(argv)
    if a.agg is not None or a.held is not None:
        if a.check:
            ap.error("--check reads the stored data only: give no AGG or --held")
        if a.agg is not None and a.held is not None:
            ap.error("store one grid at a time: AGG or --held")
        if not a.commit:
            ap.error("--commit SHA is required with AGG or --held")
        if a.agg is not None:
            store(a.agg, a.agg_pose, a.times, a.commit, a.data)
        else:
            store(a.held, None, a.times, a.commit, a.held_data)
    body = render(a.data, a.held_data)
    stale = []
    for path, keys in ((a.doc, ("doc", "held")), (a.readme, ("readme",))):
        old = path.read_text()
        new = old
        for key in keys:
            new = splice(new, *MARKERS[key], body[key], str(path))
        if new == old:
            continue
        if a.check:
            stale.append(path)
            sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), new.splitlines(True), str(path), "generated", n=0))
        else:
            path.write_text(new)
    if stale:
        print(f"\n{', '.join(map(str, stale))}: the tables differ from what {a.data} and {a.held_data} give; "
              "rerun python docs/grasp-transfer-tables.py (never edit them by hand)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
