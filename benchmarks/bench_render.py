"""Render stage throughput against a bare getCameraImage loop on the same meshes, cameras and image size.

stage : run_one(render) per object, everything the stage does: reading the meshes row, loading the
        textured source visual (trimesh), writing/loading its textures, creating the pybullet bodies,
        every view's camera + getCameraImage, depth linearisation and quantisation, background
        compositing, three PNG encodes (zlib) and the row dicts.
bare  : the renderer's ceiling. The same bodies are loaded once (untimed), and the exact
        getCameraImage calls the stage makes (same arguments: size, view/projection matrices, clip
        planes, light; replayed from the stage's own camera plan) are timed alone, nothing else.
ratio = bare time / stage time = stage images/s / bare images/s (target >= 0.8).

Both are timed per object as the best of --repeats runs, stage and bare alternating, so that a
burst of load from other users of the (shared) cores hits both alike and is mostly filtered out;
the load average is printed with the results. Default views per object = the stage default (24).
Then the same at 137, 224 and 512 px, and the marginal per-view cost on one object.

    python benchmarks/bench_render.py [--quick] [--repeats N]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pybullet_data
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from deformgrasp.pipeline.hashing import object_seed  # noqa: E402
from deformgrasp.pipeline.rows import rows_to_table  # noqa: E402
from deformgrasp.schemas import get  # noqa: E402
from deformgrasp.stages import run_one  # noqa: E402
from deformgrasp.stages.base import ObjectInput  # noqa: E402
from deformgrasp.stages.render import STAGE, RenderParams, _prepare, load_scene  # noqa: E402

DATA = Path(pybullet_data.getDataPath())


def meshes_table(rel: str, oid: str) -> pa.Table:
    """A `meshes` row as the watertight stage writes it (here the source mesh itself, 0.1 m long side)."""
    m = trimesh.load(str(DATA / rel), force="mesh", process=False)
    lo, hi = m.bounds
    s = 0.1 / float((hi - lo).max())
    off = -(lo + hi) / 2 * s
    v = (m.vertices * s + off).astype(np.float32)
    return pa.table(dict(object_id=pa.array([oid]), vertices=pa.array([v.tolist()], pa.list_(pa.list_(pa.float32(), 3))),
                         faces=pa.array([m.faces.astype(np.int32).tolist()], pa.list_(pa.list_(pa.int32(), 3))),
                         scale=pa.array([s]), offset=pa.array([off.tolist()], pa.list_(pa.float64(), 3))))


class Case:
    """One object: the stage call, and the bare replay of exactly its getCameraImage calls."""

    def __init__(self, rel: str, params: RenderParams, seed: int = 0):
        import pybullet as p

        self.p = p
        self.oid = "bundled-" + rel.replace("/", "-")
        self.row = dict(object_id=self.oid, source="bundled", source_path=rel)
        self.tables = {"meshes": meshes_table(rel, self.oid)}
        self.params, self.seed = params, seed

    def stage(self) -> tuple[float, list[dict]]:
        t = time.perf_counter()
        rows = run_one(STAGE, self.row, self.tables, params=self.params, seed=self.seed, source_root=DATA)
        return time.perf_counter() - t, rows

    def bare_setup(self) -> list[dict]:
        """Load the bodies (untimed) and build the stage's own getCameraImage arguments for every view."""
        s = object_seed(self.seed, STAGE.name, self.oid)  # the rng the stage gets: the same cameras
        inp = ObjectInput(object_id=self.oid, object=dict(self.row), tables=self.tables,
                          rng=np.random.default_rng(s), seed=s, source_root=DATA)
        parts, cams, K = _prepare(inp, self.params, lambda m: None)
        scene = load_scene(parts, self.params)
        W, H = self.params.width, self.params.height
        return [scene.camera_args(K, c.T, W, H, c.near, c.far, c.light) for c in cams]

    def bare(self) -> float:
        calls = self.bare_setup()
        get_image = self.p.getCameraImage
        t = time.perf_counter()
        for kw in calls:
            get_image(**kw)
        return time.perf_counter() - t


def measure(rels, params: RenderParams, repeats: int):
    """Per object best-of-`repeats` (stage s, bare s), alternating; plus one object's rows."""
    out = []
    for rel in rels:
        case = Case(rel, params)
        st, bt = [], []
        for _ in range(repeats):
            t, rows = case.stage()
            st.append(t)
            bt.append(case.bare())
        out.append((rel, min(st), min(bt), rows))
    return out


def load() -> str:
    return "load average %.2f %.2f %.2f on %d cores" % (*os.getloadavg(), os.cpu_count())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=None, help="best of N (default 5, quick 2)")
    a = ap.parse_args()
    rep = a.repeats or (2 if a.quick else 5)
    objs = ["duck.obj", "objects/mug.obj"] + [f"random_urdfs/{i:03d}/{i:03d}.obj" for i in range(2 if a.quick else 6)]
    views = 8 if a.quick else RenderParams().num_views
    print(f"before: {load()}")
    measure(objs[:1], RenderParams(num_views=2), 1)  # warm-up: imports, client connection

    res = measure(objs, RenderParams(num_views=views), rep)
    n = views * len(objs)
    st, bt = sum(r[1] for r in res), sum(r[2] for r in res)
    print(f"render stage 137x137: {len(objs)} objects x {views} views = {n} images, best of {rep} per object")
    print(f"  stage (load + render + PNG + rows): {n / st:7.1f} images/s")
    print(f"  bare getCameraImage loop          : {n / bt:7.1f} images/s")
    print(f"  ratio stage / bare                : {bt / st:7.2f}  (target >= 0.80)")
    print("  per object (ms): " + ", ".join(f"{Path(r).stem} {s * 1e3:.0f}/{b * 1e3:.0f}" for r, s, b, _ in res)
          + "  (stage/bare)")
    rows = [row for r in res for row in r[3]]
    t = time.perf_counter()
    tab = rows_to_table(get("renders"), rows)
    tt = time.perf_counter() - t
    print(f"  rows_to_table (pipeline, not in stage time): {tt / len(rows) * 1e3:.2f} ms/image; "
          f"{tab.nbytes / len(rows) / 1024:.1f} KiB/row")

    # per-view cost alone: the marginal time of extra views on one loaded object (no per-object load)
    nv = 24 if a.quick else 96
    (_, t1, _, _), = measure(["objects/mug.obj"], RenderParams(num_views=1), rep)
    (_, tn, tb, _), = measure(["objects/mug.obj"], RenderParams(num_views=nv), rep)
    per = (tn - t1) / (nv - 1)
    print(f"  per view, mug 137px: stage {per * 1e3:.2f} ms, bare {tb / nv * 1e3:.2f} ms, "
          f"per-view ratio {tb / nv / per:.2f}; per-object setup {max(t1 - per, 0) * 1e3:.1f} ms")

    o = objs[:2] if a.quick else objs[:4]
    print(f"size   stage img/s   bare img/s   ratio   ({len(o)} objects x {views} views, best of {max(rep - 2, 1)})")
    for size in (137, 224, 512):
        res = measure(o, RenderParams(num_views=views, width=size, height=size), max(rep - 2, 1))
        n = views * len(o)
        st, bt = sum(r[1] for r in res), sum(r[2] for r in res)
        print(f"{size:4d}   {n / st:11.1f}   {n / bt:10.1f}   {bt / st:5.2f}")
    print(f"after: {load()}")


if __name__ == "__main__":
    main()
