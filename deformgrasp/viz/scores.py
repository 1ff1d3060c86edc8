"""Which scores rank physical success: every score's ROC AUC and Spearman rho, and `quality`.

Owns: the scores `deformgrasp report` ranks (rfc and the grasp_sim features, each oriented so
that higher should mean better, see SCORES), fitting `quality` on the train split, the per-split
statistics and the calibration plot of the best score. Does not own the features (the grasp_sim
stage writes them) or the rfc report (`calibration`).

- quality: a logistic regression of the nominal outcome (`success`) on the standardised
  scores, fitted on the rows of `train` objects only by Newton's method with a small ridge
  (QUALITY_RIDGE); NaN features are set to the train median first. Evaluated on every split:
  on `val` and `test` it is scored on objects that did not fit it. The coefficients, the train
  means and scales, the row counts and the dataset folder go to quality.json beside the PNGs.
- ROC AUC against success (ties half), with a 95% bootstrap interval that resamples objects
  (grasps of one object are not independent), BOOT times, seeded.
- Spearman rho against robust_success, on rows that have one.
Each for all tried grasps and for the collision-free ones, per split.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# name -> sign: the physical expectation of the direction (+1: higher is better)
SCORES = {
    "rfc": 1.0,            # the grasps stage's robust force closure
    "ferrari_canny": 1.0,  # epsilon: the smallest wrench the grasp cannot resist
    "com_lever": -1.0,     # a long lever from the centre of mass to the contact line turns it
    "com_depth_abs": -1.0,  # the centre of mass far along the approach from the grasp centre
    "normal_cos": 1.0,     # contact normals square to the pads: far inside the friction cone
    "clearance": 1.0,      # room between the open hand and the object
    "width_ratio": -1.0,   # a narrow grasp leaves room for pose error within the opening
}
QUALITY_RIDGE = 1e-2
BOOT = 200
_SIM = ["object_id", "grasp_id", "success", "robust_success", "ferrari_canny", "com_lever",
        "com_depth", "width_ratio", "normal_cos", "clearance"]


def _read(out: Path, table: str, columns: list[str]) -> pa.Table:
    parts = sorted((Path(out) / table).glob("*.parquet"))
    if not parts:
        raise FileNotFoundError(f"no finalized {table!r} table in {out}")
    return pa.concat_tables([pq.read_table(p, columns=columns) for p in parts])


def load(out: Path) -> dict[str, np.ndarray]:
    """Tried grasps with their features, rfc, collision_free and the object's split."""
    names = set(pq.read_schema(sorted((Path(out) / "grasp_sim").glob("*.parquet"))[0]).names)
    if "com_lever" not in names:
        raise KeyError("the grasp_sim table has no features (grasp_sim before version 2): "
                       "rerun `deformgrasp stage grasp_sim --force grasp_sim`")
    sim = _read(out, "grasp_sim", _SIM)
    g = _read(out, "grasps", ["object_id", "grasp_id", "rfc", "collision_free"])
    o = _read(out, "objects", ["object_id", "split"])
    t = sim.join(g, keys=["object_id", "grasp_id"]).join(o, keys="object_id")
    d = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
    for c in ("rfc", "ferrari_canny", "com_lever", "com_depth", "width_ratio", "normal_cos",
              "clearance", "robust_success"):
        d[c] = d[c].astype(np.float64)
    d["com_depth_abs"] = np.abs(d["com_depth"])
    d["success"] = d["success"].astype(bool)
    d["collision_free"] = d["collision_free"].astype(bool)
    return d


def _matrix(d: dict, rows: np.ndarray, median: np.ndarray | None = None) -> np.ndarray:
    X = np.stack([SCORES[k] * d[k][rows] for k in SCORES], axis=1)
    if median is not None:
        X = np.where(np.isnan(X), median[None, :], X)
    return X


def fit_quality(d: dict) -> dict:
    """The logistic fit on the train split (see the module docstring)."""
    train = np.flatnonzero(d["split"] == "train")
    if len(train) == 0 or d["success"][train].all() or not d["success"][train].any():
        raise ValueError("quality needs train rows with both outcomes")
    raw = _matrix(d, train)
    median = np.nanmedian(raw, axis=0)
    median = np.where(np.isnan(median), 0.0, median)
    X = np.where(np.isnan(raw), median[None, :], raw)
    mean, scale = X.mean(axis=0), X.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    Z = np.column_stack([np.ones(len(X)), (X - mean) / scale])
    y = d["success"][train].astype(float)
    w = np.zeros(Z.shape[1])
    ridge = QUALITY_RIDGE * np.eye(Z.shape[1])
    ridge[0, 0] = 0.0
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-Z @ w))
        H = Z.T @ (Z * (p * (1 - p))[:, None]) + ridge
        step = np.linalg.solve(H, Z.T @ (y - p) - ridge @ w)
        w += step
        if np.abs(step).max() < 1e-8:
            break
    return dict(scores=list(SCORES), signs=[SCORES[k] for k in SCORES], intercept=float(w[0]),
                coefficients=w[1:].tolist(), mean=mean.tolist(), scale=scale.tolist(),
                median=median.tolist(), train_rows=int(len(train)),
                train_objects=int(len(set(d["object_id"][train]))), ridge=QUALITY_RIDGE,
                label="success (the nominal grasp_sim outcome held)")


def quality(d: dict, fit: dict) -> np.ndarray:
    X = _matrix(d, np.arange(len(d["success"])), np.asarray(fit["median"]))
    z = fit["intercept"] + ((X - np.asarray(fit["mean"])) / np.asarray(fit["scale"])) @ np.asarray(
        fit["coefficients"])
    return 1.0 / (1.0 + np.exp(-z))


def auc(score: np.ndarray, label: np.ndarray) -> float:
    from scipy.stats import rankdata

    ok = np.isfinite(score)
    score, label = score[ok], label[ok]
    n1, n0 = int(label.sum()), int((~label).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    r = rankdata(score)
    return float((r[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def auc_interval(score, label, objects, rng) -> tuple[float, float]:
    """95% bootstrap interval of the AUC, resampling objects."""
    uniq, inv = np.unique(objects, return_inverse=True)
    members = [np.flatnonzero(inv == i) for i in range(len(uniq))]
    vals = []
    for _ in range(BOOT):
        rows = np.concatenate([members[i] for i in rng.integers(len(uniq), size=len(uniq))])
        vals.append(auc(score[rows], label[rows]))
    vals = np.asarray(vals)
    vals = vals[np.isfinite(vals)]
    return (float("nan"), float("nan")) if not len(vals) else tuple(np.quantile(vals, [0.025, 0.975]))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return float("nan")
    return float(spearmanr(a[ok], b[ok]).statistic)


def scores_report(d: dict) -> dict:
    fit = fit_quality(d)
    d = dict(d, quality=quality(d, fit))
    rng = np.random.default_rng(0)
    names = list(SCORES) + ["quality"]
    rep = {"fit": fit, "table": {}}
    for split in ("train", "val", "test"):
        for group in ("all", "collision_free"):
            rows = d["split"] == split
            if group == "collision_free":
                rows &= d["collision_free"]
            idx = np.flatnonzero(rows)
            if not len(idx):
                continue
            y = d["success"][idx]
            entry = {"rows": int(len(idx)), "held": float(y.mean()),
                     "robust_rows": int(np.isfinite(d["robust_success"][idx]).sum())}
            for k in names:
                s = (SCORES.get(k, 1.0) * d[k])[idx]
                lo, hi = auc_interval(s, y, d["object_id"][idx], rng)
                entry[k] = dict(auc=auc(s, y), lo=lo, hi=hi,
                                rho=spearman(s, d["robust_success"][idx]))
            rep["table"][(split, group)] = entry
    rep["quality"] = d["quality"]
    rep["data"] = d
    return rep


def format_scores(rep: dict) -> str:
    names = list(SCORES) + ["quality"]
    lines = ["scores against the nominal outcome (ROC AUC [95% by object]) and robust_success "
             "(Spearman rho); quality fitted on train only",
             f"{'split/group':<22}{'rows':>6}{'held':>6}  " + "".join(f"{n:>22}" for n in names)]
    for (split, group), e in rep["table"].items():
        cells = "".join(f"{e[n]['auc']:>6.3f} [{e[n]['lo']:.2f},{e[n]['hi']:.2f}] {e[n]['rho']:>+4.2f}"
                        .rjust(22) for n in names)
        lines.append(f"{split + '/' + group:<22}{e['rows']:>6}{e['held']:>6.2f}  " + cells)
    f = rep["fit"]
    lines.append("quality = logistic(" + f"{f['intercept']:+.3f} " + " ".join(
        f"{c:+.3f}*z({'-' if s < 0 else ''}{n})" for n, s, c in zip(f["scores"], f["signs"],
                                                                     f["coefficients"])) + ")")
    return "\n".join(lines)


def best_score(rep: dict) -> str:
    e = rep["table"].get(("test", "collision_free")) or next(iter(rep["table"].values()))
    names = [n for n in list(SCORES) + ["quality"] if np.isfinite(e[n]["auc"])]
    return max(names, key=lambda n: e[n]["auc"])


def draw_score_calibration(rep: dict, path: Path, name: str) -> Path:
    """Held rate per decile of a score on the test split (all and collision-free)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = dict(rep["data"], quality=rep["quality"])
    fig, ax = plt.subplots(figsize=(5, 4))
    for group in ("all", "collision_free"):
        rows = d["split"] == "test"
        if group == "collision_free":
            rows &= d["collision_free"]
        s = (SCORES.get(name, 1.0) * d[name])[rows]
        y = d["success"][rows]
        ok = np.isfinite(s)
        s, y = s[ok], y[ok]
        if len(s) < 10:
            continue
        edges = np.unique(np.quantile(s, np.linspace(0, 1, 11)))
        b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(edges) - 2)
        xs = [s[b == i].mean() for i in range(len(edges) - 1) if (b == i).any()]
        ys = [y[b == i].mean() for i in range(len(edges) - 1) if (b == i).any()]
        ax.plot(xs, ys, "o-", label=f"{group} (n={len(s)})")
    if name == "quality":
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="calibrated")
    shown = f"-{name}" if SCORES.get(name, 1.0) < 0 else name  # oriented: higher is better
    ax.set(xlabel=f"{shown} (test split, mean per decile)", ylabel="held rate", ylim=(-0.02, 1.02),
           title=f"calibration of {name}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def write_fit(rep: dict, path: Path, out: Path) -> Path:
    fit = dict(rep["fit"], dataset=str(Path(out).resolve()),
               fitted_by="deformgrasp report (deformgrasp.viz.scores.fit_quality)")
    Path(path).write_text(json.dumps(fit, indent=2))
    return Path(path)
