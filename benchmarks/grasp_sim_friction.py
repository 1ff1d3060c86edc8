"""What the physics label is worth at other object frictions: rfc's ROC AUC for `held`, per friction.

    python benchmarks/grasp_sim_friction.py [--data dataset] [--objects 150] [--frictions 1.0,0.5,0.3] [--quick] [--record]

On the bundled default, `grasp_sim` at ACRONYM's friction 1.0 holds 99.5% of the collision-free
grasps, so `rfc` cannot predict the outcome (AUC 0.49). This runs the stage again on a seeded
sample of a finished dataset's objects (its meshes, collision and grasps tables), the same grasps
at each friction (the stage's own selection, seed 0), and prints per friction: the share held
among collision-free grasps, the ROC AUC of rfc for held among them, and the top-1-by-rfc success.
The first friction is the baseline of the same run (a competitor: ACRONYM's setting, the one a user
copying that dataset picks); the last line is the AUC at the last friction / the AUC at the first.
CPU seconds per object are printed too. Without --data (and with --quick: 8 objects, frictions 1.0
and 0.3) it builds the dataset of its sample itself, in a temporary folder.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.dataset as ds

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import small_dataset  # noqa: E402
from _results import Run, parser  # noqa: E402
from deformgrasp.stages import grasp_sim as S  # noqa: E402
from deformgrasp.stages import run_one  # noqa: E402
from deformgrasp.viz.calibration import roc_auc  # noqa: E402


def _tables(data: Path, sample: list[str]) -> dict:
    """object id -> {meshes, collision, grasps: its rows}: each table read once for the whole sample."""
    whole = {t: ds.dataset(data / t, format="parquet").to_table(filter=ds.field("object_id").isin(sample))
             for t in ("meshes", "collision", "grasps")}
    return {oid: {t: w.filter(pc.field("object_id") == oid) for t, w in whole.items()} for oid in sample}


def main() -> None:
    ap = parser(__doc__, quick="8 objects built in a temporary folder, frictions 1.0 and 0.3")
    ap.add_argument("--data", type=Path, default=None, help="a dataset with meshes, collision and grasps "
                    "(default: build one of the sample)")
    ap.add_argument("--objects", type=int, default=150)
    ap.add_argument("--frictions", default="1.0,0.5,0.3")
    a = ap.parse_args()
    run = Run(a)
    if a.quick:
        a.objects, a.frictions = 8, "1.0,0.3"
    with tempfile.TemporaryDirectory() as tmp:
        if a.data is None:
            a.data = small_dataset(Path(tmp) / "dataset", ["ingest", "watertight", "grasps", "collision"], a.objects)
        aucs = per_friction(a)
    ok = np.isfinite(aucs[0]) and np.isfinite(aucs[-1]) and aucs[0] > 0  # nan where every trial held
    run.finish(aucs[-1] / aucs[0] if ok else None, f"friction {a.frictions.split(',')[0]} (ACRONYM's): "
               f"rfc's ROC AUC for held at {a.frictions.split(',')[-1]} / at it", "competitor")


def per_friction(a) -> list[float]:
    """Prints a row per friction; returns rfc's AUC per friction."""
    ids = sorted(set(ds.dataset(a.data / "collision", format="parquet").to_table(columns=["object_id"])
                     .column(0).to_pylist()))
    sample = sorted(str(i) for i in np.random.default_rng(0).choice(ids, size=min(a.objects, len(ids)), replace=False))
    tables = _tables(a.data, sample)
    scores = {oid: dict(zip(t["grasps"].column("grasp_id").to_pylist(),  # grasp id -> (rfc, collision_free)
                            zip(t["grasps"].column("rfc").to_pylist(), t["grasps"].column("collision_free").to_pylist())))
              for oid, t in tables.items()}
    print(f"{len(sample)} objects of {a.data}, grasp_sim's default selection (seed 0) at each friction")
    print("friction  trials  held (collision_free)  AUC rfc (collision_free)  top-1 held  CPU s/object")
    aucs = []
    for mu in [float(x) for x in a.frictions.split(",")]:
        p = S.GraspSimParams(friction=mu)
        rfc, held, first = [], [], []
        t0 = time.process_time()
        for oid in sample:
            t, g = tables[oid], scores[oid]
            rows = [r for r in run_one(S.STAGE, {"object_id": oid}, tables=t, params=p, seed=0)
                    if g[r["grasp_id"]][1]]
            rfc += [g[r["grasp_id"]][0] for r in rows]
            held += [bool(r["success"]) for r in rows]
            if rows:
                first.append(bool(max(rows, key=lambda r: g[r["grasp_id"]][0])["success"]))
        cpu = (time.process_time() - t0) / len(sample)
        rfc_a, held_a = np.array(rfc), np.array(held)
        aucs.append(roc_auc(rfc_a, held_a))
        print(f"{mu:8.2f}  {len(held_a):6d}  {held_a.mean():21.1%}  {roc_auc(rfc_a, held_a):24.3f}  "
              f"{np.mean(first):10.1%}  {cpu:12.3f}")
    return aucs


if __name__ == "__main__":
    main()
