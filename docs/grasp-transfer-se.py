"""The standard-error investigation of docs/grasp-transfer.md: what sets the SE of deformed - rigid.

python docs/grasp-transfer-se.py EVAL_DIR [EVAL_DIR ...]
Reads evaluate output folders (results.parquet) and prints, for each, the paired SE of deformed - rigid
on top-5 with the per-object spread behind it and how far the deformation moved the grasps; then, for the
first folder, the spread per tercile of that movement, the same difference scored the old way (ranked
and reported with the same 25 draws, the `samedraws` columns), and how much the SE itself varies when
only 32 test objects are drawn (the old test split's size): 20,000 subsets of 32, seed 0.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from deformgrasp.train.scoring import mean_se


def se(d: np.ndarray) -> float:
    return mean_se(d)[1]  # the one SE formula of evaluate and aggregate


def main(dirs: list[Path]) -> None:
    print("| evaluation | deform_scale | n | mean moved mm | mean turned deg | sd(d) oracle | SE oracle | sd(d) template | SE template |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d in dirs:
        rows = pq.read_table(d / "results.parquet").to_pylist()
        cfg = json.loads((d / "summary.json").read_text()).get("config", {})
        cells = []
        for ranking in ("oracle", "template"):
            x = np.array([r[f"deformed_{ranking}_top5"] - r[f"rigid_{ranking}_top5"] for r in rows])
            cells += [f"{np.std(x, ddof=1):.4f}", f"{se(x):.4f}"]
        moved = np.mean([r["deformed_moved_mm"] for r in rows])
        turned = np.mean([r["deformed_turned_deg"] for r in rows])
        print(f"| {d.name} | {cfg.get('deform_scale', 1.0)} | {len(rows)} | {moved:.2f} | {turned:.2f} | " + " | ".join(cells) + " |")
    rows = pq.read_table(dirs[0] / "results.parquet").to_pylist()
    moved = np.array([r["deformed_moved_mm"] for r in rows])
    d = np.array([r["deformed_template_top5"] - r["rigid_template_top5"] for r in rows])
    edges = np.quantile(moved, [0, 1 / 3, 2 / 3, 1])
    print(f"\n{dirs[0].name}: per tercile of how far the deformation moved the grasps (template ranking, top-5)")
    print("| moved mm | objects | mean d | sd(d) |")
    print("|---|---|---|---|")
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (moved >= lo) & (moved <= hi)
        print(f"| {lo:.1f}-{hi:.1f} | {sel.sum()} | {d[sel].mean():+.4f} | {np.std(d[sel], ddof=1):.4f} |")
    print(f"correlation of |d| with moved mm: {np.corrcoef(np.abs(d), moved)[0, 1]:.2f}")
    old = np.array([r["deformed_samedraws_top5"] - r["rigid_samedraws_top5"] for r in rows])
    new = np.array([r["deformed_oracle_top5"] - r["rigid_oracle_top5"] for r in rows])
    print(f"\nold scoring (oracle top-5 ranked and reported with the same 25 draws): mean {old.mean():+.4f}, "
          f"sd {np.std(old, ddof=1):.4f}, SE {se(old):.4f}")
    print(f"this protocol (ranked by 25 draws, reported by fresh ones): mean {new.mean():+.4f}, "
          f"sd {np.std(new, ddof=1):.4f}, SE {se(new):.4f}")
    rng = np.random.default_rng(0)
    print("\nthe SE of 32 test objects (20,000 random subsets of this evaluation's objects), top-5:")
    print("| ranking | SE with all objects | 5% | median | 95% | 95% / 5% |")
    print("|---|---|---|---|---|---|")
    for ranking in ("oracle", "template"):
        x = np.array([r[f"deformed_{ranking}_top5"] - r[f"rigid_{ranking}_top5"] for r in rows])
        sub = np.array([se(rng.choice(x, 32, replace=False)) for _ in range(20000)])
        q = np.quantile(sub, [0.05, 0.5, 0.95])
        print(f"| {ranking} | {se(x):.4f} | {q[0]:.4f} | {q[1]:.4f} | {q[2]:.4f} | {q[2] / q[0]:.1f} |")


if __name__ == "__main__":
    main([Path(p) for p in sys.argv[1:]])
