"""Scoring transferred and generated grasps on the true target without reusing a score that chose them.

Owns the evaluation's two rules and its one standard-error formula.

- Two sets of Monte Carlo draws per grasp. `select` (S = the grasps stage's rfc_samples) ranks
  transferred grasps for the oracle top-k (as the paper does, with the true shape); `report`
  (S = eval_rfc_samples) scores every figure that is printed, and chooses nothing. The generated
  grasps are ranked by the grasps stage's own rfc (the draws that also picked them from its
  candidates) and reported with the same fresh draws. So no figure is the score that selected it
  (the maximum of noisy estimates is biased upwards; scored on the same draws, generated grasps,
  the top 100 of up to 400 candidates, looked better than they are).
- Common random numbers: every pool of an object uses the same seeds, so grasp i of each pool
  meets the same noise (robust_force_closure draws (n, S, 10) normals in one call); differences
  between transfers are then the grasps', not the Monte Carlo's. The seeds depend on the object
  only, not on the checkpoint, so two checkpoints' figures on one object share their draws too.

Standard error (`mean_se`): for per-object values x_1..x_n (a figure, or the paired difference
d_i = a_i - b_i of two transfers of the same object), SE = sd(x, ddof=1) / sqrt(n). A paired
difference's SE is this formula applied to the d_i, never a combination of the two sources' SEs.
"""
from __future__ import annotations

import numpy as np

from ..core.hashing import object_seed
from ..geometry.grasp_quality import Sigmas, robust_force_closure

TOPS = (("top50", 50), ("top5", 5), ("best", 1))
METRICS = tuple(n for n, _ in TOPS) + ("all",)


def draws(object_id: str, kind: str) -> np.random.Generator:
    """The generator of an object's `select` or `report` draws (the same for every pool and checkpoint)."""
    if kind not in ("select", "report"):
        raise ValueError(f"unknown draw set {kind!r}")
    return np.random.default_rng(object_seed(0, f"evaluate-{kind}", object_id))


def rfc(caster, centers: np.ndarray, axes: np.ndarray, settings: dict, rng, n_samples: int) -> np.ndarray:
    """(n,) robust force closure of the grasps on the caster's mesh with the dataset's grasp settings."""
    if len(centers) == 0:
        return np.zeros(0)
    return robust_force_closure(caster, centers, axes, settings["mu"], Sigmas(**settings.get("sigmas", {})),
                                n_samples=n_samples, rng=rng, max_width=settings["max_width"])


def score_pool(caster, object_id: str, centers, axes, ok, settings: dict, report_samples: int,
               select: bool = True) -> dict:
    """dict(select (n,) or None, report (n,)): rfc of a pool on the target, 0 where its jaws do not close."""
    ok = np.asarray(ok, bool)
    out = dict(report=np.where(ok, rfc(caster, centers, axes, settings, draws(object_id, "report"), report_samples), 0.0),
               select=None)
    if select:
        out["select"] = np.where(ok, rfc(caster, centers, axes, settings, draws(object_id, "select"),
                                         settings["rfc_samples"]), 0.0)
    return out


def ranked_means(report: np.ndarray, order: np.ndarray) -> dict[str, float]:
    """Means of `report` over the first k grasps of `order` for each TOPS k, and over the whole pool ('all')."""
    r = np.asarray(report, np.float64)[np.asarray(order, int)]
    out = {name: float(r[:k].mean()) if len(r) else 0.0 for name, k in TOPS}
    out["all"] = float(r.mean()) if len(r) else 0.0
    return out


def by_score(score: np.ndarray) -> np.ndarray:
    """Indices best score first (ties in pool order)."""
    return np.argsort(-np.asarray(score, np.float64), kind="stable")


def mean_se(x) -> tuple[float, float]:
    """(mean, standard error sd(x, ddof=1) / sqrt(n)) over per-object values; se NaN for n < 2."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan")
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")
