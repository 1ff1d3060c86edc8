"""Evaluation on the test split: every transfer variant and the generated grasps on the same objects.

Owns the per-object loop. For each test object: its query view (query.py: renders only), the K
templates retrieval returns from the library, and the transfers of `cfg.variants`:
- deformed: DeformNet on the nearest of the K (this project's default);
- rigid: the nearest template's grasps, not moved;
- rigid_scale: the nearest template scaled per axis to fit the query's silhouette (no network); with
  cfg.silhouette_refine it gets the same second fit that deformed gets on top of DeformNet (query.rigid_scale),
  so the two have the same test-time optimisation;
- deformed_random / rigid_random: the same two on one of the K at random (the paper's pick);
- oracle_scale / oracle_ffd: BOUNDS, not methods (oracle.py): the nearest of the K scaled to the target's
  true bbox, and its FFD lattice fitted to the target's true points. They alone are given the target
  (`oracle_deformations`); every other variant is made from the Query and the library alone
  (`query_deformations`), which tests/test_train_leak.py checks by changing the true shape.
Every variant's grasps are placed with the pose a robot is assumed to know, or with the error of the
pose axis (pose.py: cfg.pose_yaw_deg, cfg.pose_center_mm, drawn per object from cfg.pose_seed).
Each transfer's pool (the template's `max_template_grasps` best grasps) and the object's own
generated pool (as many of its grasps-table grasps, best stage rfc first) are scored on the true
mesh by scoring.py: `select` draws rank the oracle top-k, fresh `report` draws give every figure.
Two rankings per transfer: `oracle` (by select-draw rfc on the true shape, as the paper) and
`template` (by the template grasp's own rfc, what a robot can do; the first k are tried).
`samedraws` columns rank and report with the same draws, the biased way (a diagnostic).

Optional physics (`try_grasps`, `evaluate --sim`: train/sim.py): a function (target ObjectData,
centers (n, 3), axes (n, 3), contact widths (n,), NaN where the jaws did not close) -> (n,) success
in [0, 1] that tries grasps on the target in simulation as the grasp_sim stage does. When given, the first 1 and 5 grasps of each pool (generated: by stage rfc; transfers:
by template rfc, the robot's order) are tried, as the `{source}_sim_first1/5` columns.

Also per object: retrieval recall@K (is the library's Chamfer-nearest shape among the K), and
Chamfer distances to the truth of every variant's deformed template, in the object frame (the pose
error moves grasps, not this shape measure), and of the oracle template (the library shape nearest the
TRUE target cloud: diagnostics only, never an input of a transfer).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..core.hashing import object_seed
from ..geometry.raycast import RayCaster
from .chamfer import chamfer_np
from .deformnet import template_box
from .grasp_transfer import close_on_target, ffd_np, move_grasps
from .oracle import oracle_ffd, oracle_scale
from .pose import place, pose_error
from .query import Deformation, deform, lattice_fit, neighbours, pick, query_of, rigid_scale, silhouette_scale
from .report import write_results
from .retrieval import TemplateIndex
from .scoring import by_score, ranked_means, score_pool

TryGrasps = Callable[[object, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Context:
    models: dict
    index: TemplateIndex
    templates: dict
    cfg: object
    settings: dict
    tpl_trees: dict  # template id -> cKDTree of a 1024-point subsample (the oracle search)
    try_grasps: TryGrasps | None = None
    tpl_parts: dict = field(default_factory=dict)  # template id -> part held by each pool grasp (cached)


def subsample(points: np.ndarray, n: int, key: str) -> np.ndarray:
    """n points of a cloud (all when it has fewer), chosen by a generator seeded with `key`."""

    if len(points) <= n:
        return np.asarray(points)
    rng = np.random.default_rng(object_seed(0, "subsample", key))
    return np.asarray(points)[np.sort(rng.choice(len(points), n, replace=False))]


def nearest_by_chamfer(target_points: np.ndarray, ids: list, trees: dict, n: int = 1024) -> str:
    """The id among `ids` whose cloud (trees[id]: a cKDTree of its n-point subsample) is nearest to the
    target by Chamfer (the target's n-point subsample)."""
    t = subsample(target_points, n, "oracle-target")
    tt = cKDTree(t)
    d = [chamfer_np(trees[i].data, t, trees[i], tt) for i in ids]
    return ids[int(np.argmin(d))]


def semantic_retention(template_part: np.ndarray, part: np.ndarray, ok: np.ndarray) -> tuple[int, int]:
    """(retained, counted) over grasps whose template part is a labelled single part and that closed on the target."""
    tp = np.asarray(template_part, dtype=object)
    counted = ok & np.isin(tp, ["", "mixed", "unlabeled"], invert=True)
    return int(np.sum(counted & (np.asarray(part, dtype=object) == tp))), int(counted.sum())


def _figures(row: dict, src: str, report: np.ndarray, orders: dict, same: tuple | None = None) -> None:
    """Write `{src}_{ranking}_{metric}` (and `{src}_samedraws_{k}`) figures into row."""
    for ranking, order in orders.items():
        for metric, value in ranked_means(report, order).items():
            if ranking == "oracle" and metric == "all":
                row[f"{src}_all"] = value
            elif metric != "all":
                row[f"{src}_{ranking}_{metric}"] = value
    if same is not None:  # ranked and reported with one set of draws: the biased way
        for metric, value in ranked_means(same[0], same[1]).items():
            if metric != "all":
                row[f"{src}_samedraws_{metric}"] = value


def _simulate(ctx: Context, T, row: dict, src: str, centers, axes, widths) -> None:
    """First 1 and 5 grasps (in pool order, already the robot's order) tried in simulation."""
    if ctx.try_grasps is None:
        row[f"{src}_sim_first1"] = row[f"{src}_sim_first5"] = float("nan")
        return
    ok = np.asarray(ctx.try_grasps(T, np.asarray(centers)[:5], np.asarray(axes)[:5], np.asarray(widths)[:5]),
                    np.float64)
    row[f"{src}_sim_first1"] = float(ok[:1].mean()) if len(ok) else 0.0
    row[f"{src}_sim_first5"] = float(ok.mean()) if len(ok) else 0.0


def generated_figures(ctx: Context, T, caster, row: dict) -> dict:
    """The target's own grasps (grasps table): a pool of max_template_grasps, best stage rfc first."""
    g = T.grasps
    order = by_score(g["rfc"])[:ctx.cfg.max_template_grasps]
    centers, axes = np.asarray(g["center"], np.float64)[order], np.asarray(g["axis"], np.float64)[order]
    sc = score_pool(caster, T.object_id, centers, axes, np.ones(len(order), bool), ctx.settings,
                    ctx.cfg.eval_rfc_samples, select=False)
    stage = np.asarray(g["rfc"], np.float64)[order]
    ranks = np.arange(len(order))
    _figures(row, "generated", sc["report"], {"oracle": ranks}, (stage, ranks))
    row["generated_pool"] = len(order)
    _simulate(ctx, T, row, "generated", centers, axes, np.asarray(g["width"], np.float64)[order])
    return dict(centers=centers, axes=axes, report=sc["report"], contact_a=np.asarray(g["contact_a"])[order],
                contact_b=np.asarray(g["contact_b"])[order])


def placement(ctx: Context, object_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) the grasps of every variant of this object are placed with (pose.pose_error; identity at 0, 0)."""
    cfg = ctx.cfg
    return pose_error(cfg.pose_yaw_deg, cfg.pose_center_mm, cfg.pose_seed, object_id, ctx.settings.get("up_axis", "z"))


def transfer_figures(ctx: Context, T, caster, row: dict, src: str, S, d: Deformation) -> dict:
    """One transfer's pool on the target: moved, placed (with the pose axis's error), closed, scored; its
    figures go into row."""
    cfg = ctx.cfg
    unplaced = move_grasps(S, cfg.max_template_grasps, d.offsets, d.box, cfg.transfer_axis, ctx.tpl_parts.get(S.object_id))
    ctx.tpl_parts[S.object_id] = unplaced["template_part"]
    moved = place(unplaced, *placement(ctx, T.object_id))
    parts = (T.face_part, T.part_names) if T.face_part is not None else None
    closed = close_on_target(caster, T.vertices, T.faces, moved, ctx.settings["max_width"], parts)
    sc = score_pool(caster, T.object_id, moved["center"], moved["axis"], closed["ok"], ctx.settings,
                    cfg.eval_rfc_samples)
    oracle = by_score(sc["select"])
    _figures(row, src, sc["report"], {"oracle": oracle, "template": np.arange(len(oracle))}, (sc["select"], oracle))
    row[f"{src}_template_id"] = S.object_id
    row[f"{src}_pool"] = len(oracle)
    row[f"{src}_closed"] = float(np.mean(closed["ok"])) if len(oracle) else 0.0
    row[f"{src}_semantic_retained"], row[f"{src}_semantic_counted"] = semantic_retention(
        moved["template_part"], closed["part"], closed["ok"])
    row[f"{src}_seconds_fit"] = float(d.info.get("seconds", 0.0))
    # how far the deformation moved the grasps from where the template has them (0 for rigid transfers)
    rigid = move_grasps(S, cfg.max_template_grasps, None, d.box, cfg.transfer_axis, moved["template_part"])
    row[f"{src}_moved_mm"] = float(1000 * np.linalg.norm(unplaced["center"] - rigid["center"], axis=1).mean()) \
        if len(oracle) else 0.0
    cos = np.abs(np.einsum("ij,ij->i", unplaced["axis"], rigid["axis"])) if len(oracle) else np.ones(1)
    row[f"{src}_turned_deg"] = float(np.degrees(np.arccos(np.clip(cos, 0, 1))).mean())
    width = np.where(closed["ok"], np.asarray(closed["width"], np.float64), np.nan)
    _simulate(ctx, T, row, src, moved["center"], moved["axis"], width)
    return dict(moved=moved, closed=closed, report=sc["report"], deformation=d)


def query_deformations(ctx: Context, q, knn: list[str]) -> dict[str, tuple]:
    """variant -> (template, Deformation) for the configured variants a robot can make: from the Query and
    the library alone (no target here: this is the leak boundary)."""
    cfg, tpl, net = ctx.cfg, ctx.templates, ctx.models["deformnet"]
    near, rand = tpl[knn[0]], tpl[pick(knn, "random", q.object_id)]
    # the silhouette fit of an undeformed template is both DeformNet's start and rigid_scale's first fit: made once
    first: dict[str, Deformation] = {}

    def fit(S):
        if S.object_id not in first:
            first[S.object_id] = silhouette_scale(S, q, cfg)
        return first[S.object_id]

    def deformed(S):
        return deform(net, S, q, cfg, fit(S) if getattr(net, "start", False) else None)

    make = {"deformed": lambda: (near, deformed(near)),
            "rigid": lambda: (near, Deformation(near.object_id, template_box(near, cfg.box_pad))),
            "rigid_scale": lambda: (near, rigid_scale(near, q, cfg, fit(near))),
            "deformed_random": lambda: (rand, deformed(rand)),
            "rigid_random": lambda: (rand, Deformation(rand.object_id, template_box(rand, cfg.box_pad)))}
    # the lattice fits start from their variant's deformation: made once when both are evaluated
    made: dict[str, tuple] = {}

    def get(v):
        if v not in made:
            made[v] = make[v]()
        return made[v]

    make.update(deformed_lattice=lambda: (near, lattice_fit(near, q, cfg, get("deformed")[1])),
                rigid_scale_lattice=lambda: (near, lattice_fit(near, q, cfg, get("rigid_scale")[1])))
    return {v: get(v) for v in cfg.variants if v in make}


def oracle_deformations(ctx: Context, T, knn: list[str]) -> dict[str, tuple]:
    """variant -> (template, Deformation) for the configured ORACLE variants: the nearest of the K fitted
    with the target's true geometry (oracle.py). Bounds only."""
    cfg, near = ctx.cfg, ctx.templates[knn[0]]
    make = {"oracle_scale": lambda: (near, oracle_scale(near, T, cfg)),
            "oracle_ffd": lambda: (near, oracle_ffd(near, T, cfg))}
    return {v: make[v]() for v in cfg.variants if v in make}


def deformations(ctx: Context, T, q, knn: list[str]) -> dict[str, tuple]:
    """Every configured variant's (template, Deformation), in cfg.variants' order."""
    made = {**query_deformations(ctx, q, knn), **oracle_deformations(ctx, T, knn)}
    return {v: made[v] for v in ctx.cfg.variants}


def evaluate_one(ctx: Context, T) -> tuple[dict, dict]:
    """(row of per-object figures, what the panels and histograms need) for test object T."""
    cfg = ctx.cfg
    dev = cfg.torch_device()
    q = query_of(T, cfg.eval_view)
    knn = neighbours(ctx.models["retrieval"], ctx.index, q, cfg.k_retrieved(), dev, exclude=T.object_id)
    oracle = nearest_by_chamfer(T.points, [t for t in sorted(ctx.templates) if t != T.object_id], ctx.tpl_trees)
    row = dict(object_id=T.object_id, category=T.category, recall_at_k=float(oracle in knn),
               category_match=float(ctx.templates[knn[0]].category == T.category), oracle_template_id=oracle)
    caster = RayCaster(T.vertices, T.faces)
    keep = dict(query=q, target=T, generated=generated_figures(ctx, T, caster, row), transfers={})
    tp = subsample(T.points, cfg.eval_points, T.object_id)
    tp_tree = cKDTree(tp)
    clouds = {oracle: subsample(ctx.templates[oracle].points, cfg.eval_points, oracle)}
    for src, (S, d) in deformations(ctx, T, q, knn).items():
        keep["transfers"][src] = dict(transfer_figures(ctx, T, caster, row, src, S, d), template=S)
        cloud = clouds.setdefault(S.object_id, subsample(S.points, cfg.eval_points, S.object_id))
        moved = cloud if d.offsets is None else ffd_np(cloud, d.offsets, d.box)
        row[f"{src}_chamfer"] = chamfer_np(moved, tp, None, tp_tree)
        if "chamfer" in d.info:  # oracle_ffd: the Chamfer it reached on its own fitting clouds
            row[f"{src}_fit_chamfer"] = float(d.info["chamfer"])
    row["oracle_chamfer"] = chamfer_np(clouds[oracle], tp, None, tp_tree)
    # the true size, to compare Chamfers across families (report.bounds' terciles): a diagnostic only
    row["target_diag"] = float(np.linalg.norm(np.ptp(np.asarray(T.vertices, np.float64), 0)))
    return row, keep


def panel_objects(tests: list[str], n: int, seed: int) -> list[str]:
    """n test objects drawn at random (a generator seeded by `seed`), not chosen by any result."""
    rng = np.random.default_rng(object_seed(seed, "panels", "test"))
    return sorted(rng.choice(sorted(tests), min(n, len(tests)), replace=False).tolist()) if tests else []


def differing_objects(rows: list[dict], n: int, a: str = "deformed", b: str = "rigid_scale") -> list[str]:
    """The n objects where variants a and b differ most, PICKED BY RESULT (panel_pick: differ): the first
    ceil(n/2) where a's template-ranked top-5 (report draws) beats b's most, then the n/2 where it loses most;
    ties by the Chamfer difference (b's minus a's: positive where a fits better, as the top-5 difference),
    then by object id. Objects without a finite top-5 difference are not picked."""
    d = np.array([r[f"{a}_template_top5"] - r[f"{b}_template_top5"] for r in rows], np.float64)
    c = np.array([r[f"{b}_chamfer"] - r[f"{a}_chamfer"] for r in rows], np.float64)
    ids = np.array([r["object_id"] for r in rows], dtype=object)
    ok = np.flatnonzero(np.isfinite(d))
    c = np.where(np.isfinite(c), c, 0.0)
    # lexsort sorts by its last key first; object ids as ranks so the order is the same on every machine
    rank = np.argsort(np.argsort(ids[ok].astype(str), kind="stable"), kind="stable")
    wins = ok[np.lexsort((rank, -c[ok], -d[ok]))]
    losses = ok[np.lexsort((rank, c[ok], d[ok]))]
    picked = list(wins[:(n + 1) // 2])
    picked += [i for i in losses if i not in picked][:n - len(picked)]
    return [str(ids[i]) for i in picked]


def make_context(models: dict, templates: dict, cfg, settings: dict, try_grasps: TryGrasps | None = None,
                 index: TemplateIndex | None = None) -> Context:
    """The evaluation's shared state for a library (the retrieval index built here unless given)."""
    if index is None:
        index = TemplateIndex.build(models["retrieval"], templates, cfg.torch_device())
    return Context(models, index, templates, cfg, settings,
                   {t: cKDTree(subsample(templates[t].points, 1024, t)) for t in templates}, try_grasps)


def evaluate_objects(models: dict, objects: dict, templates: dict, cfg, settings: dict, out_dir: Path,
                     log=print, try_grasps: TryGrasps | None = None) -> dict:
    """Every test object of `objects` against the library `templates`; writes the results; returns the summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    index = TemplateIndex.build(models["retrieval"], templates, cfg.torch_device())
    tests = sorted(i for i, o in objects.items() if o.split == "test")
    if not tests:
        raise ValueError("the dataset has no test-split objects to evaluate")
    if cfg.eval_limit > 0:
        tests = panel_objects(tests, cfg.eval_limit, cfg.panel_seed + 1)
    ctx = make_context(models, templates, cfg, settings, try_grasps, index)
    # panel_pick differ picks by result, so every object's pictures are kept until all rows are in
    # (~0.2 MB an object, measured on the toy with pools of 100 and every variant; the shapes are `objects`'s)
    by_result = cfg.panel_pick == "differ" and cfg.panels > 0
    shown = set(tests) if by_result else set(panel_objects(tests, cfg.panels, cfg.panel_seed))
    rows, kept, pooled = [], {}, {}
    for oid in tests:
        row, keep = evaluate_one(ctx, objects[oid])
        rows.append(row)
        pooled.setdefault("generated", []).append(keep["generated"]["report"])
        for src, tr in keep["transfers"].items():
            pooled.setdefault(src, []).append(tr["report"])
        if oid in shown:
            kept[oid] = keep
        log(f"{oid}: top-5 (report draws) generated {row['generated_oracle_top5']:.3f}" + "".join(
            f", {v} {row[f'{v}_oracle_top5']:.3f}/{row[f'{v}_template_top5']:.3f}" for v in cfg.variants))
    picked = differing_objects(rows, cfg.panels) if by_result else sorted(kept)
    return write_results(out_dir, rows, [kept[o] for o in picked], {k: np.concatenate(v) for k, v in pooled.items()},
                         cfg, settings)
