"""The two scaling tables of bench_pipeline.py: cost against input face count, and 1 against 2 workers.

Not a benchmark on its own (run `bench_pipeline.py --faces ...` or `--workers`).

Face count: a thin-walled open cup (tests/shapes.py) with a handle (single-sided wall and bottom, a tube
for the handle: what ShapeNet mugs look like), tessellated to each face count, runs
through the per-object stage chain in one process; core-seconds per stage, and what
51,000 such models would cost.

Workers: the pipeline (`deformgrasp.app.wiring.run_recipe`) on the benchmark's seeded sample (the objects
`--sample N --seed S` picks in the other modes, through `_data.Sample`) with 1
and 2 local workers, each timed run in a fresh interpreter as `deformgrasp run` is (so both
start their worker pool cold, and neither inherits this benchmark's thread limits), every chunk timed in its worker (start, end, process) through a
wrapper the benchmark puts around the runner's `run_chunk`; per stage it prints wall
time, the workers' busy share, and where the rest went: the parent's set-up before the
first chunk starts, gaps between a worker's chunks, and the tail where one worker idles
while the other finishes the wave's last chunk (stages that read none of each other's tables
run as one wave; see `deformgrasp.pipeline.runner.waves`).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import sys

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from shapes import open_cup_of_faces  # noqa: E402  (the test suite's meshes made in code)

from _data import sample_selection  # noqa: E402
from _results import children_cpu, host_cpu_times, steal_share  # noqa: E402

SHAPENET_MODELS = 51_000


def face_scaling(counts, a) -> None:
    import trimesh
    from bench_pipeline import REPO, Checkout

    from deformgrasp.stages import REGISTRY

    names = [s.name for s in REGISTRY] if not a.stages else a.stages.split(",")
    root = Path(tempfile.mkdtemp(prefix="dg-bench-faces-"))
    side = Checkout("this", REPO, names)
    rows = []
    try:
        for n in [200] + list(counts):  # the first one only warms up (imports, the CoACD child)
            v, f = open_cup_of_faces(n)
            name = f"cup-{len(f)}.ply"  # binary PLY: a 1M-face OBJ takes longer to parse than some stages
            trimesh.Trimesh(v, f, process=False).export(root / name)
            obj = dict(object_id=f"cup-{len(f)}", category="mug", synset="", source="dir", source_path=name,
                       source_scale=1.0, split="train")
            res = side.run(obj, source_root=root)
            if n != 200 or rows:
                rows.append((len(f), res))
            print(f"  {len(f)} faces done", flush=True)
    finally:
        side.close()
        shutil.rmtree(root, ignore_errors=True)
    stages = [s for s in names if any(s in r for _, r in rows)]
    print("\ncore-seconds per object against input face count (thin-walled open cup with a handle)")
    print(f"{'faces':>8s} " + " ".join(f"{s[:10]:>10s}" for s in stages) + f" {'total':>8s} {'51k models':>11s}")
    for n, res in rows:
        cells = [res[s]["cpu"] if s in res and res[s]["cpu"] is not None else float("nan") for s in stages]
        errors = "; ".join(f"{s}: {res[s]['error']}" for s in stages if s in res and res[s]["error"])
        total = float(np.nansum(cells))
        print(f"{n:8d} " + " ".join(f"{c:10.2f}" for c in cells)
              + f" {total:8.2f} {total * SHAPENET_MODELS / 3600:9.0f} h" + (f"  errors: {errors}" if errors else ""))
    print(f"(51k models: core-hours if all {SHAPENET_MODELS} ShapeNetCore models had that many faces)")


# ------------------------------------------------------------------------ workers

def _cpu_seconds() -> float:
    """CPU seconds of this process's threads and of its children, ended ones and the live CoACD
    child (through psutil where installed: the child outlives the chunk, so rusage misses it)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime + children_cpu()


def timed_run_chunk(task):
    """The runner's run_chunk, its start and end recorded (wall clock, pid) in $DG_BENCH_TIMELINE."""
    from deformgrasp.pipeline import worker

    t0, c0 = time.time(), _cpu_seconds()
    res = worker.run_chunk(task)
    t1, c1 = time.time(), _cpu_seconds()
    with open(os.environ["DG_BENCH_TIMELINE"], "a") as fh:
        fh.write(json.dumps(dict(stage=task.step.name, pid=os.getpid(), start=t0, end=t1, cpu=c1 - c0,
                                 n=len(task.ids))) + "\n")
    return res


def _wave_times(timeline: list, marks: dict, workers: int) -> dict:
    """Per wave (stages run side by side): wall, busy share, set-up before the first chunk, gaps
    inside workers, idle tail; per stage: busy seconds and cores per busy worker."""
    waves, stages = {}, {}
    for label, (s0, s1) in marks.items():
        names = label.split("+")
        ev = sorted((e for e in timeline if e["stage"] in names), key=lambda e: e["start"])
        if not ev:
            continue
        wall = s1 - s0
        busy = sum(e["end"] - e["start"] for e in ev)
        by_pid = {}
        for e in ev:
            by_pid.setdefault(e["pid"], []).append(e)
        gaps = sum(b["start"] - a["end"] for es in by_pid.values() for a, b in zip(es, es[1:]))
        ends = sorted(es[-1]["end"] for es in by_pid.values())
        tail = (ends[-1] - ends[0]) if len(ends) > 1 else 0.0
        waves[label] = dict(wall=wall, busy=busy, share=busy / (workers * wall), setup=ev[0]["start"] - s0,
                            gaps=gaps, tail=tail, after=s1 - ends[-1], chunks=len(ev), procs=len(by_pid))
        for n in names:
            es = [e for e in ev if e["stage"] == n]
            b = sum(e["end"] - e["start"] for e in es)
            stages[n] = dict(busy=b, cores=sum(e.get("cpu", 0.0) for e in es) / max(b, 1e-9))
    return dict(waves=waves, stages=stages)


def timed_run(out: str, workers: int, sample: int, seed: int, stages: str, timeline: str) -> None:
    """One timed pipeline run, in a fresh interpreter as `deformgrasp run` is: its worker pool starts
    cold (a pool kept warm from the untimed ingest would hide the start-up from one run only)."""
    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.app.wiring import run_recipe
    from deformgrasp.pipeline import runner
    os.environ["DG_BENCH_TIMELINE"] = timeline
    orig_wave, marks = runner.run_wave, {}

    def wave_marked(*args, **kw):
        t0 = time.time()
        s = orig_wave(*args, **kw)
        marks["+".join(args[3])] = (t0, time.time())
        return s

    runner.run_chunk, runner.run_wave = timed_run_chunk, wave_marked  # measurement only
    t0 = time.perf_counter()
    run_recipe(Path(out), load_recipe(), stages=stages.split(",") if stages else None, sel=sample_selection(sample, seed),
               workers=workers)
    wall = time.perf_counter() - t0
    Path(timeline + ".run.json").write_text(json.dumps(dict(wall=wall, marks=marks)))


def worker_scaling(a) -> float:
    """Prints the figures; returns 1-worker wall / 2-worker wall."""
    from bench_pipeline import PRESET_ENV

    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.app.wiring import run_recipe
    recipe = load_recipe()
    sel = sample_selection(a.sample, a.seed)  # the seeded sample of the other modes
    base = Path(tempfile.mkdtemp(prefix="dg-bench-workers-"))
    # The timed runs see the environment a user's `deformgrasp run` would: without the thread limits
    # this benchmark sets for its one-object-at-a-time figures (the pool sets its workers' own).
    env = {k: v for k, v in os.environ.items() if k not in PRESET_ENV}
    results, steal = {}, {}
    try:
        for workers in (1, 2):
            out, timeline = base / f"w{workers}", str(base / f"timeline-{workers}.jsonl")
            run_recipe(out, recipe, stages=["ingest"], sel=sel)  # untimed
            cpu0 = host_cpu_times()
            subprocess.run([sys.executable, __file__, "--timed", str(out), str(workers), str(a.sample), str(a.seed), a.stages,
                            timeline], env=env, check=True)
            steal[workers] = steal_share(cpu0, host_cpu_times())
            run = json.loads(Path(timeline + ".run.json").read_text())
            marks = {k: tuple(v) for k, v in run["marks"].items()}
            events = [json.loads(x) for x in Path(timeline).read_text().splitlines()]
            staged = sum(m[1] - m[0] for m in marks.values())
            results[workers] = (run["wall"], _wave_times(events, marks, workers), run["wall"] - staged)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    _print_workers(results, a.sample)
    if steal.get(1) is not None:
        print(f"the VM's host took {steal[1]:.1%} of the cores' time during the 1-worker run and {steal[2]:.1%} during "
              f"the 2-worker run (steal, /proc/stat): where they differ, so does the ratio")
    return results[1][0] / results[2][0]


def _print_workers(results: dict, n: int) -> None:
    (w1, t1, f1), (w2, t2, f2) = results[1], results[2]
    print(f"\n{n} objects: 1 worker {w1:.1f} s, 2 workers {w2:.1f} s: {w1 / w2:.2f}x (target 1.8x)")
    print(f"outside the stages (plan, finalize: merge of chunk files): 1 worker {f1:.1f} s, 2 workers {f2:.1f} s")
    print("per wave (stages that run side by side; 2 workers lose the set-up before the first chunk, gaps "
          "between a worker's chunks summed over workers, the tail where one idles, and the time after the last chunk)")
    print(f"{'wave':40s} {'w1 wall':>8s} {'w2 wall':>8s} {'speedup':>8s} {'w2 busy':>8s} "
          f"{'set-up':>7s} {'gaps':>6s} {'tail':>6s} {'after':>6s} {'chunks':>6s}")
    s1, s2 = t1["waves"], t2["waves"]
    for wave in s2:
        a, b = s1.get(wave), s2[wave]
        if not a:
            continue
        print(f"{wave[:40]:40s} {a['wall']:8.2f} {b['wall']:8.2f} {a['wall'] / b['wall']:8.2f} {b['share']:8.0%} "
              f"{b['setup']:7.2f} {b['gaps']:6.2f} {b['tail']:6.2f} {b['after']:6.2f} {b['chunks']:6d}")
    print(f"\n{'stage':12s} {'w1 busy':>8s} {'w2 busy':>8s} {'busy w2/w1':>10s} {'w1 cores':>8s} {'w2 cores':>8s}")
    for stage, b in t2["stages"].items():
        a = t1["stages"].get(stage)
        if a:
            print(f"{stage:12s} {a['busy']:8.2f} {b['busy']:8.2f} {b['busy'] / max(a['busy'], 1e-9):10.2f} "
                  f"{a['cores']:8.2f} {b['cores']:8.2f}")
    lost = {k: sum(s2[w][k] for w in s2) for k in ("setup", "gaps", "tail", "after")}
    busy_ratio = sum(b["busy"] for b in t2["stages"].values()) / max(
        sum(t1["stages"][s]["busy"] for s in t2["stages"] if s in t1["stages"]), 1e-9)
    print(f"2 workers lose: set-up {lost['setup']:.1f} s, gaps {lost['gaps']:.1f} s (summed over workers), "
          f"tails {lost['tail']:.1f} s, after the last chunk {lost['after']:.1f} s; "
          f"the chunks themselves take {busy_ratio:.2f}x their 1-worker time (two processes share the caches "
          f"and memory bandwidth, and on a shared machine each other's cores)")


if __name__ == "__main__":  # the timed run's own interpreter (see worker_scaling)
    if sys.argv[1:2] == ["--timed"]:
        out, workers, sample, seed, stages, timeline = sys.argv[2:8]
        timed_run(out, int(workers), int(sample), int(seed), stages, timeline)
