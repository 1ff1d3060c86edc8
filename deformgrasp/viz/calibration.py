"""What the analytic grasp scores are worth: physics success against rfc (and Ferrari-Canny).

Owns: joining a finished dataset's `grasps` and `grasp_sim` tables (pyarrow, on object_id and
grasp_id), the statistics of `deformgrasp report`, their text tables, and two PNGs
(matplotlib's Agg backend, no display): the calibration curve and the outcome histogram.
Does not own the trials (the grasp_sim stage) or the scores (the grasps stage).

Statistics, each for all tried grasps and split by `collision_free`:
- sim success rate per rfc bin (equal-width bins of rfc in [0, 1]);
- ROC AUC of rfc for predicting sim success (Mann-Whitney, ties counted half), and of
  ferrari_canny when it is not all NaN; also on the `spread` rows alone, which were drawn at
  random within rfc bins rather than chosen for their rfc;
- the success rate of each object's top 1, 5 and 10 tried grasps by rfc, averaged over the
  objects that have that many tried grasps in the group;
- how many trials ended in each outcome.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..physics.protocol import OUTCOMES

GROUPS = ("all", "collision_free", "not collision_free")
_GRASP_COLS = ["object_id", "grasp_id", "rfc", "ferrari_canny", "collision_free"]
_SIM_COLS = ["object_id", "grasp_id", "outcome", "success", "selected_by"]


def _read(out: Path, table: str, columns: list[str]) -> pa.Table:
    folder = Path(out) / table
    parts = sorted(folder.glob("*.parquet"))  # the shards finalize writes ({split}-00000-of-00001.parquet)
    if not parts:
        raise FileNotFoundError(f"no finalized {table!r} table in {out} (run the {table} stage, "
                                "then `deformgrasp finalize`)")
    return pa.concat_tables([pq.read_table(p, columns=columns) for p in parts])


def load(out: Path) -> dict[str, np.ndarray]:
    """The tried grasps: grasp_sim rows joined with their grasps rows, as numpy columns."""
    sim = _read(out, "grasp_sim", _SIM_COLS)
    g = _read(out, "grasps", _GRASP_COLS)
    joined = sim.join(g, keys=["object_id", "grasp_id"], join_type="inner")
    if joined.num_rows < sim.num_rows:
        raise ValueError(f"{sim.num_rows - joined.num_rows} grasp_sim rows have no grasps row "
                         "(stale tables?)")
    cols = {c: joined.column(c).to_numpy(zero_copy_only=False) for c in joined.column_names}
    cols["rfc"] = cols["rfc"].astype(np.float64)
    cols["ferrari_canny"] = cols["ferrari_canny"].astype(np.float64)
    return cols


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """P(score of a random success > score of a random failure), ties counted half; NaN when
    either class is empty or a score is NaN."""
    score, label = np.asarray(score, np.float64), np.asarray(label, bool)
    if np.isnan(score).any() or label.all() or not label.any():
        return float("nan")
    from scipy.stats import rankdata

    ranks = rankdata(score)  # 1-based, ties given their average rank
    n1, n0 = int(label.sum()), int((~label).sum())
    return float((ranks[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def success_by_bin(rfc: np.ndarray, success: np.ndarray, bins: int = 10) -> list[tuple]:
    """[(lo, hi, n, success rate or NaN)] over equal-width rfc bins of [0, 1] (the last one
    closed)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    b = np.clip(np.searchsorted(edges, rfc, side="right") - 1, 0, bins - 1)
    out = []
    for i in range(bins):
        sel = b == i
        n = int(sel.sum())
        out.append((float(edges[i]), float(edges[i + 1]), n,
                    float(success[sel].mean()) if n else float("nan")))
    return out


def top_n_success(object_id: np.ndarray, rfc: np.ndarray, grasp_id: np.ndarray,
                  success: np.ndarray, n: int) -> tuple[int, float]:
    """(objects with at least n tried grasps, mean over them of the success rate of their n
    best by rfc; ties: smaller grasp_id first)."""
    rates = []
    for oid in np.unique(object_id):
        sel = np.flatnonzero(object_id == oid)
        if len(sel) < n:
            continue
        best = sel[np.lexsort((grasp_id[sel], -rfc[sel]))[:n]]
        rates.append(success[best].mean())
    return len(rates), float(np.mean(rates)) if rates else float("nan")


def _group(d: dict, name: str) -> np.ndarray:
    free = d["collision_free"].astype(bool)
    return {"all": np.ones(len(free), bool), "collision_free": free,
            "not collision_free": ~free}[name]


def calibration_report(d: dict, bins: int = 10) -> dict:
    """Every statistic of the module docstring, per group."""
    ok = d["success"].astype(bool)
    fc_on = not np.isnan(d["ferrari_canny"]).all()
    rep = {"ferrari_canny": fc_on, "groups": {}}
    for name in GROUPS:
        m = _group(d, name)
        spread = m & (d["selected_by"] == "spread")
        rep["groups"][name] = {
            "trials": int(m.sum()),
            "success": float(ok[m].mean()) if m.any() else float("nan"),
            "bins": success_by_bin(d["rfc"][m], ok[m], bins),
            "auc_rfc": roc_auc(d["rfc"][m], ok[m]),
            "auc_rfc_spread": roc_auc(d["rfc"][spread], ok[spread]),
            "auc_ferrari_canny": roc_auc(d["ferrari_canny"][m], ok[m]) if fc_on else float("nan"),
            "top": {k: top_n_success(d["object_id"][m], d["rfc"][m], d["grasp_id"][m], ok[m], k)
                    for k in (1, 5, 10)},
            "outcomes": {o: int((d["outcome"][m] == o).sum()) for o in OUTCOMES},
        }
    return rep


def _f(x: float, pct: bool = True) -> str:
    return "-" if np.isnan(x) else (f"{100 * x:5.1f}%" if pct else f"{x:.3f}")


def format_report(rep: dict) -> str:
    """The report as plain-text tables."""
    G = rep["groups"]
    w = 20
    head = "".join(f"{g:>{w}}" for g in GROUPS)
    lines = ["sim success rate per rfc bin (n = trials)", f"{'rfc':<18}" + head]
    for i, (lo, hi, _, _) in enumerate(G["all"]["bins"]):
        cells = "".join(f"{_f(G[g]['bins'][i][3]) + ' (n=' + str(G[g]['bins'][i][2]) + ')':>{w}}"
                        for g in GROUPS)
        lines.append(f"{lo:.1f} - {hi:.1f}" + " " * 9 + cells)
    lines += ["", f"{'':<18}" + head,
              f"{'trials':<18}" + "".join(f"{G[g]['trials']:>{w}}" for g in GROUPS),
              f"{'success':<18}" + "".join(f"{_f(G[g]['success']):>{w}}" for g in GROUPS),
              f"{'AUC rfc':<18}" + "".join(f"{_f(G[g]['auc_rfc'], False):>{w}}" for g in GROUPS),
              f"{'  spread only':<18}" + "".join(f"{_f(G[g]['auc_rfc_spread'], False):>{w}}"
                                                 for g in GROUPS)]
    if rep["ferrari_canny"]:
        lines.append(f"{'AUC ferrari':<18}" + "".join(f"{_f(G[g]['auc_ferrari_canny'], False):>{w}}"
                                                      for g in GROUPS))
    for k in (1, 5, 10):
        lines.append(f"{'top ' + str(k) + ' by rfc':<18}" + "".join(
            f"{_f(G[g]['top'][k][1]) + ' (' + str(G[g]['top'][k][0]) + ' obj)':>{w}}" for g in GROUPS))
    lines += ["", f"{'outcomes':<18}" + head]
    for o in OUTCOMES:
        lines.append(f"{o:<18}" + "".join(f"{G[g]['outcomes'][o]:>{w}}" for g in GROUPS))
    return "\n".join(lines)


def _pyplot():
    import matplotlib  # heavy, and only this module draws

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_calibration(rep: dict, path: Path) -> Path:
    """Sim success rate against rfc bin centre, one line per group; the diagonal is where a
    success rate would equal rfc read as a probability."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.2), dpi=120)
    ax.plot([0, 1], [0, 1], color="0.75", lw=1, ls="--", label="success = rfc")
    for g, style in zip(GROUPS, ("-o", "-s", "-^")):
        b = rep["groups"][g]["bins"]
        x = [0.5 * (lo + hi) for lo, hi, n, _ in b if n]
        y = [r for _, _, n, r in b if n]
        if x:
            ax.plot(x, y, style, ms=4, label=f"{g} (AUC {_f(rep['groups'][g]['auc_rfc'], False)})")
    ax.set(xlim=(0, 1), ylim=(-0.02, 1.02), xlabel="rfc (robust force closure)",
           ylabel="sim success rate (held)", title="Calibration of rfc against pybullet trials")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def draw_outcomes(rep: dict, path: Path) -> Path:
    """Trials per outcome, bars grouped by collision_free."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=120)
    x = np.arange(len(OUTCOMES))
    for i, g in enumerate(GROUPS[1:]):
        counts = [rep["groups"][g]["outcomes"][o] for o in OUTCOMES]
        ax.bar(x + (i - 0.5) * 0.38, counts, width=0.38, label=g)
    ax.set_xticks(x, OUTCOMES, fontsize=8)
    ax.set(ylabel="trials", title="grasp_sim outcomes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
