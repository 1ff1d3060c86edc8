"""Objects per second through the pipeline with 1 and 2 local workers, and their ratio.

    python benchmarks/bench_pipeline.py [--limit 40] [--stages ingest,watertight,...]

Each configuration runs in a fresh output folder on the same bundled objects; ingest
is run first and not timed, so the figure is the per-object stages' own throughput
(plus the runner's overhead: chunk reads, Parquet writes, the final merge).
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from deformgrasp.app.wiring import run_recipe as run
from deformgrasp.pipeline.job import Selection
from deformgrasp.app.recipe import load_recipe
from deformgrasp.stages import REGISTRY


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--stages", default="watertight,voxels,points,grasps")
    ap.add_argument("--quick", action="store_true", help="16 objects")
    a = ap.parse_args()
    limit = 16 if a.quick else a.limit
    names = [s.name for s in REGISTRY]
    stages = [s for s in a.stages.split(",") if s in names] or ["ingest"]
    recipe = load_recipe()
    sel = Selection(limit=limit)
    base = Path(tempfile.mkdtemp(prefix="dg-bench-"))
    results = {}
    try:
        for workers in (1, 2):
            out = base / f"w{workers}"
            run(out, recipe, stages=["ingest"], sel=sel)
            t0 = time.perf_counter()
            s = run(out, recipe, stages=stages, sel=sel, workers=workers)
            dt = time.perf_counter() - t0
            n = max(st.done + st.failed for st in s.stages) if s.stages else 0
            results[workers] = (n / dt, dt, n)
            print(f"workers={workers}: {n} objects through {','.join(stages)} in {dt:.1f} s = {n / dt:.2f} objects/s")
        r = results[2][0] / results[1][0]
        print(f"ratio 2 workers / 1 worker: {r:.2f}x (target >= 1.8x on 2 cores)")
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
