"""Evaluation on the test split: the paper's Table 1, semantic retention, retrieval and reconstruction figures.

Owns: per test object, retrieving a template from its query render, deforming it, transferring
its grasps (and the rigid baseline), and the summary:
- Table 1 (RFC on the true shape): top-50 average, top-5 average and best, each per object
  then averaged over objects, for the object's own generated grasps (grasps table), the deformed
  grasps and the rigid baseline; ratios deformed/generated and rigid/generated. Transferred
  grasps are ranked by their rfc on the true target, as the paper scores them; an object with
  fewer than 50 grasps averages the ones it has.
- semantic retention: among transferred grasps whose template grasp holds one labelled part
  (not 'mixed'/'unlabeled') and that close on the target, the share holding the same part there.
- paired comparison: deformed - rigid of each Table 1 figure, the mean over objects and its
  standard error (the two transfers of an object share the template and the noise draws), and
  for both transfers the share of grasps whose jaws close on the target and the mean rfc over
  all transferred grasps (the top-k figures pick the best of them on the true shape, so they
  hide grasps that miss).
- retrieval: recall@K (the best template by true Chamfer distance is among the K retrieved),
  the category agreement of the picked template, and the Chamfer distance to the truth of the
  retrieved template, of the deformed template, and of the oracle template.
The deformed and rigid transfers of an object are scored under the same Monte Carlo noise draws
(common random numbers), so their difference is the grasps'. Chamfer figures use `eval_points`
points of each cloud; the oracle template is searched with 1024-point subsamples.
Writes results.md (Markdown tables), results.parquet (one row per test object) and plots
(rfc histograms; template / deformed / target with grasps) with matplotlib's Agg backend.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..core.hashing import object_seed
from .chamfer import chamfer, chamfer_np
from .data import view_camera_mask
from .grasp_transfer import deform, ffd_np, template_grasps, transfer_grasps
from .retrieval import TemplateIndex, embed, object_views

TOPS = (("top50", 50), ("top5", 5), ("best", 1))
SOURCES = ("generated", "deformed", "rigid")


def top_k_mean(rfc: np.ndarray, k: int) -> float:
    r = np.sort(np.asarray(rfc, np.float64))[::-1]
    return float(r[:k].mean()) if len(r) else 0.0


def subsample(points: np.ndarray, n: int, key: str) -> np.ndarray:
    """n points of a cloud (all when it has fewer), chosen by a generator seeded with `key`."""

    if len(points) <= n:
        return np.asarray(points)
    rng = np.random.default_rng(object_seed(0, "subsample", key))
    return np.asarray(points)[np.sort(rng.choice(len(points), n, replace=False))]


def nearest_by_chamfer(target_points: np.ndarray, ids: list, clouds: dict, n: int = 1024) -> str:
    """The id among `ids` whose cloud (clouds[id], (m, 3)) is nearest to the target by Chamfer (n-point subsamples)."""
    import torch

    t = torch.tensor(subsample(target_points, n, "oracle-target"), dtype=torch.float32)[None]  # a copy: the cloud may be a read-only Parquet buffer
    best, best_d = None, float("inf")
    with torch.no_grad():
        for lo in range(0, len(ids), 32):
            chunk = ids[lo:lo + 32]
            c = torch.stack([torch.tensor(clouds[i][:n], dtype=torch.float32) for i in chunk])
            d = chamfer(c, t.expand(len(chunk), -1, -1))
            j = int(d.argmin())
            if float(d[j]) < best_d:
                best, best_d = chunk[j], float(d[j])
    return best


def semantic_retention(template_part: np.ndarray, part: np.ndarray, ok: np.ndarray) -> tuple[int, int]:
    """(retained, counted) over grasps whose template part is a labelled single part and that closed on the target."""
    tp = np.asarray(template_part, dtype=object)
    counted = ok & np.isin(tp, ["", "mixed", "unlabeled"], invert=True)
    return int(np.sum(counted & (np.asarray(part, dtype=object) == tp))), int(counted.sum())


def summarize(rows: list[dict]) -> dict:
    """Means over objects of the Table 1 figures, ratios and retention from per-object rows."""
    s: dict = {"objects": len(rows)}
    for src in SOURCES:
        for name, _ in TOPS:
            s[f"{src}_{name}"] = float(np.mean([r[f"{src}_{name}"] for r in rows])) if rows else float("nan")
    for src in ("deformed", "rigid"):
        for name, _ in TOPS:
            g = s[f"generated_{name}"]
            s[f"{src}_ratio_{name}"] = s[f"{src}_{name}"] / g if g > 0 else float("nan")
        if src == "deformed":  # paired over objects (same template, same noise draws): deformed - rigid
            for name, _ in TOPS:
                d = np.array([r[f"deformed_{name}"] - r[f"rigid_{name}"] for r in rows], np.float64)
                s[f"deformed_minus_rigid_{name}"] = float(d.mean()) if len(d) else float("nan")
                se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
                s[f"deformed_minus_rigid_{name}_se"] = float(se)
        kept = sum(r[f"{src}_semantic_retained"] for r in rows)
        cnt = sum(r[f"{src}_semantic_counted"] for r in rows)
        s[f"{src}_semantic_retention"] = kept / cnt if cnt else float("nan")
        s[f"{src}_semantic_counted"] = cnt
    for k in ("deformed_closed", "rigid_closed", "deformed_mean", "rigid_mean", "recall_at_k", "category_match",
              "chamfer_retrieved", "chamfer_deformed", "chamfer_oracle", "silhouette_seconds"):
        s[k] = float(np.mean([r[k] for r in rows])) if rows else float("nan")
    return s


def write_markdown(path: Path, s: dict, per_category: dict, cfg) -> None:
    L = ["# Grasp transfer by shape deformation: test split", "",
         f"{s['objects']} test objects; K = {cfg.k} ({cfg.pick} of the K retrieved); FFD lattice "
         f"{'x'.join(map(str, cfg.lattice))}; RFC on the true target shape.", "",
         "| grasps | top-50 average | top-5 average | best |", "|---|---|---|---|"]
    names = {"generated": "generated on the true shape", "deformed": "deformed from the template",
             "rigid": "template grasps, rigid only"}
    for src in SOURCES:
        L.append(f"| {names[src]} | {s[f'{src}_top50']:.3f} | {s[f'{src}_top5']:.3f} | {s[f'{src}_best']:.3f} |")
    for src in ("deformed", "rigid"):
        L.append(f"| ratio {src}/generated | {s[f'{src}_ratio_top50']:.3f} | {s[f'{src}_ratio_top5']:.3f} | "
                 f"{s[f'{src}_ratio_best']:.3f} |")
    L.append("| deformed - rigid, mean over objects (± standard error) | " + " | ".join(
        f"{s[f'deformed_minus_rigid_{name}']:+.3f} ± {s[f'deformed_minus_rigid_{name}_se']:.3f}" for name, _ in TOPS) + " |")
    L += ["", "| measure | deformed | rigid |", "|---|---|---|",
          f"| transferred grasps whose jaws close on the target | {s['deformed_closed']:.3f} | "
          f"{s['rigid_closed']:.3f} |",
          f"| mean rfc over all transferred grasps | {s['deformed_mean']:.3f} | {s['rigid_mean']:.3f} |",
          f"| semantic retention (same part on the target) | {s['deformed_semantic_retention']:.3f} | "
          f"{s['rigid_semantic_retention']:.3f} |",
          f"| labelled grasps counted | {s['deformed_semantic_counted']} | {s['rigid_semantic_counted']} |", "",
          "| retrieval / reconstruction | value |", "|---|---|",
          f"| recall@{cfg.k} (best template by Chamfer among the K) | {s['recall_at_k']:.3f} |",
          f"| picked template of the same category | {s['category_match']:.3f} |",
          f"| Chamfer, retrieved template vs truth (m^2) | {s['chamfer_retrieved']:.3e} |",
          f"| Chamfer, deformed template vs truth (m^2) | {s['chamfer_deformed']:.3e} |",
          f"| Chamfer, oracle template vs truth (m^2) | {s['chamfer_oracle']:.3e} |",
          f"| silhouette refinement ({'on' if getattr(cfg, 'silhouette_refine', False) else 'off'}), "
          f"seconds per object | {s['silhouette_seconds']:.3f} |", "",
          "| category | objects | generated top-5 | deformed top-5 | rigid top-5 | generated best | deformed best | "
          "rigid best | deformed retention |", "|---|---|---|---|---|---|---|---|---|"]
    for cat, c in sorted(per_category.items()):
        L.append(f"| {cat} | {c['objects']} | {c['generated_top5']:.3f} | {c['deformed_top5']:.3f} | "
                 f"{c['rigid_top5']:.3f} | {c['generated_best']:.3f} | {c['deformed_best']:.3f} | {c['rigid_best']:.3f} | "
                 f"{c['deformed_semantic_retention']:.3f} |")
    path.write_text("\n".join(L) + "\n")


def plot_histograms(path: Path, pooled: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.linspace(0, 1, 21)
    for src in SOURCES:
        ax.hist(pooled[src], bins=bins, histtype="step", linewidth=2, density=True, label=src)
    ax.set_xlabel("robust force closure on the true shape")
    ax.set_ylabel("density")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_example(path: Path, template, deformed_points, target, tr: dict, n: int = 15) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 4.5))
    order = np.argsort(-tr["rfc"], kind="stable")[:n]
    panels = [("template " + template.object_id, template.points, tr["deformed_contact_a"] * np.nan, None),
              ("deformed template", deformed_points, tr["deformed_contact_a"][order], tr["deformed_contact_b"][order]),
              ("target " + target.object_id + " (true shape)", target.points, tr["contact_a"][order], tr["contact_b"][order])]
    g = template.grasps

    ti = template_grasps(template, len(tr["rfc"]))[order]
    panels[0] = (panels[0][0], template.points, np.asarray(g["contact_a"])[ti], np.asarray(g["contact_b"])[ti])
    lim = np.abs(np.concatenate([template.points, target.points])).max()
    for k, (title, pts, a, b) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        p = pts[:: max(1, len(pts) // 1500)]
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=1, c="0.6")
        for ca, cb in zip(a, b):
            if np.all(np.isfinite(ca)) and np.all(np.isfinite(cb)):
                ax.plot(*np.stack([ca, cb]).T, c="tab:red", lw=1.5)
                ax.scatter(*np.stack([ca, cb]).T, c="tab:red", s=8)
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def evaluate_objects(models: dict, objects: dict, templates: dict, cfg, settings: dict, out_dir: Path,
                     log=print) -> dict:
    """Run retrieval, deformation and transfer on each test object; write the results; return the summary."""

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dev = cfg.torch_device()
    index = TemplateIndex.build(models["retrieval"], templates, dev)
    tests = sorted(i for i, o in objects.items() if o.split == "test")
    if not tests:
        raise ValueError("the dataset has no test-split objects to evaluate")
    rows, pooled, example = [], {s: [] for s in SOURCES}, None
    tpl_sub = {t: subsample(templates[t].points, 1024, t) for t in templates}
    for oid in tests:
        others = [t for t in sorted(templates) if t != oid]
        T = objects[oid]
        v = min(cfg.eval_view, len(T.images) - 1)
        q = embed(models["retrieval"], T.images[v:v + 1], dev, object_views(T)[v:v + 1])[0]
        knn, _ = index.query(q, cfg.k, exclude=oid)
        sid = index.pick(q, cfg.k, cfg.pick, seed_key=oid, exclude=oid)
        S = templates[sid]
        oracle = nearest_by_chamfer(T.points, others, tpl_sub)
        tp = subsample(T.points, cfg.eval_points, oid)
        cds = {t: chamfer_np(subsample(templates[t].points, cfg.eval_points, t), tp) for t in {sid, oracle}}
        sil_info: dict = {}
        offsets, box = deform(models["deformnet"], S, T.images[v], T.cameras[v], cfg,
                              None if T.silhouettes is None else T.silhouettes[v], view_camera_mask(T, v), sil_info)
        deformed_pts = ffd_np(subsample(S.points, cfg.eval_points, sid), offsets, box)
        parts = (T.face_part, T.part_names) if T.face_part is not None else None
        # Common random numbers: both transfers score their grasps under the same noise draws, so
        # their difference is the grasps', not the Monte Carlo's.
        tr = {src: transfer_grasps(S, T.vertices, T.faces, off, box, settings, cfg.max_template_grasps,
                                   np.random.default_rng(object_seed(cfg.seed, "evaluate", oid)), parts,
                                   cfg.transfer_axis)
              for src, off in (("deformed", offsets), ("rigid", None))}
        rfc = {"generated": np.asarray(T.grasps["rfc"], np.float64), "deformed": tr["deformed"]["rfc"],
               "rigid": tr["rigid"]["rfc"]}
        row = dict(object_id=oid, category=T.category, template_id=sid, template_category=S.category,
                   recall_at_k=float(oracle in knn), category_match=float(S.category == T.category),
                   chamfer_retrieved=cds[sid], chamfer_deformed=chamfer_np(deformed_pts, tp),
                   chamfer_oracle=cds[oracle], oracle_template_id=oracle,
                   silhouette_seconds=float(sil_info.get("seconds", 0.0)),
                   silhouette_log_scale=[float(x) for x in sil_info.get("log_scale", np.zeros(3))],
                   silhouette_loss_before=float(sil_info.get("loss_before", np.nan)),
                   silhouette_loss_after=float(sil_info.get("loss_after", np.nan)))
        for src in SOURCES:
            pooled[src].append(rfc[src])
            for name, k in TOPS:
                row[f"{src}_{name}"] = top_k_mean(rfc[src], k)
        for src in ("deformed", "rigid"):
            row[f"{src}_semantic_retained"], row[f"{src}_semantic_counted"] = semantic_retention(
                tr[src]["template_part"], tr[src]["part"], tr[src]["ok"])
            row[f"{src}_closed"] = float(np.mean(tr[src]["ok"])) if len(tr[src]["ok"]) else 0.0
            row[f"{src}_mean"] = float(np.mean(rfc[src])) if len(rfc[src]) else 0.0
        rows.append(row)
        log(f"{oid}: template {sid}, top-5 generated {row['generated_top5']:.3f} deformed {row['deformed_top5']:.3f} "
            f"rigid {row['rigid_top5']:.3f}")
        if example is None or row["deformed_top5"] > example[0]:
            example = (row["deformed_top5"], S, deformed_pts, T, tr["deformed"])
    summary = summarize(rows)
    per_cat = {c: summarize([r for r in rows if r["category"] == c]) for c in sorted({r["category"] for r in rows})}
    write_markdown(out_dir / "results.md", summary, per_cat, cfg)
    pq.write_table(pa.Table.from_pylist(rows), out_dir / "results.parquet")
    plot_histograms(out_dir / "rfc_hist.png", {s: np.concatenate(pooled[s]) for s in SOURCES})
    plot_example(out_dir / "transfer_example.png", example[1], example[2], example[3], example[4])
    return summary
