"""Render stage throughput against a bare getCameraImage loop on the same meshes and image size.

stage : run_one(render) per object: loading the textured source visual, every view's
        getCameraImage, depth linearisation, background compositing, three PNG encodes, row dicts.
bare  : the same bodies and cameras, only `p.getCameraImage(...)` in a loop (the renderer's ceiling).
ratio = stage images/s / bare images/s (target >= 0.8). Then both again at 137, 224 and 512 px.

    python benchmarks/bench_render.py [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pybullet_data
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from deformgrasp.geometry import camera  # noqa: E402
from deformgrasp.pipeline.rows import rows_to_table  # noqa: E402
from deformgrasp.render_bullet import PIXEL_SHIFT, Lighting, Scene  # noqa: E402
from deformgrasp.render_visual import load_visual, texture_files  # noqa: E402
from deformgrasp.schemas import get  # noqa: E402
from deformgrasp.stages import run_one  # noqa: E402
from deformgrasp.stages.render import STAGE, RenderParams  # noqa: E402

DATA = Path(pybullet_data.getDataPath())


def meshes_table(rel: str, oid: str):
    m = trimesh.load(str(DATA / rel), force="mesh", process=False)
    lo, hi = m.bounds
    s = 0.1 / float((hi - lo).max())
    off = -(lo + hi) / 2 * s
    v = (m.vertices * s + off).astype(np.float32)
    return pa.table(dict(object_id=pa.array([oid]), vertices=pa.array([v.tolist()], pa.list_(pa.list_(pa.float32(), 3))),
                         faces=pa.array([m.faces.astype(np.int32).tolist()], pa.list_(pa.list_(pa.int32(), 3))),
                         scale=pa.array([s]), offset=pa.array([off.tolist()], pa.list_(pa.float64(), 3)))), s, off


def bare_loop(rel, scale, off, rows, size):
    """getCameraImage alone, same bodies and the cameras the stage used."""
    import pybullet as p

    parts = load_visual(DATA / rel, DATA, scale, off, lambda m: None)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        scene = Scene(parts, texture_files(parts, Path(tmp)), "auto")
    K = camera.intrinsics_from_fov(size, size, RenderParams().fov_deg)
    mats = []
    for r in rows:
        d = r["distance"]
        P = camera.gl_projection(K, size, size, 0.5 * d, 1.5 * d, PIXEL_SHIFT[scene.renderer])
        mats.append((camera.gl_matrix_list(camera.gl_view(np.asarray(r["extrinsics"]))), camera.gl_matrix_list(P)))
    light = Lighting((0.3, 0.3, 1.0))
    t = time.perf_counter()
    for V, P in mats:
        p.getCameraImage(size, size, V, P, lightDirection=list(light.direction), lightColor=list(light.color),
                         lightDistance=light.distance, shadow=0, lightAmbientCoeff=light.ambient,
                         lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular,
                         renderer=p.ER_TINY_RENDERER, physicsClientId=scene.cid)
    return time.perf_counter() - t


def _time(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def run(objects, views, size):
    stage_t = bare_t = table_t = 0.0
    n = 0
    nbytes = 0
    for rel in objects:
        oid = "bundled-" + rel.replace("/", "-")
        table, s, off = meshes_table(rel, oid)
        params = RenderParams(num_views=views, width=size, height=size)
        t = time.perf_counter()
        rows = run_one(STAGE, dict(object_id=oid, source="bundled", source_path=rel), {"meshes": table},
                       params=params, source_root=DATA)
        stage_t += time.perf_counter() - t
        t = time.perf_counter()
        tab = rows_to_table(get("renders"), rows)
        table_t += time.perf_counter() - t
        nbytes += tab.nbytes
        bare_t += bare_loop(rel, s, off, rows, size)
        n += len(rows)
    return n, stage_t, bare_t, table_t, nbytes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    objs = ["duck.obj", "objects/mug.obj"] + [f"random_urdfs/{i:03d}/{i:03d}.obj" for i in range(2 if a.quick else 6)]
    views = 8 if a.quick else 24
    run(objs[:1], 2, 137)  # warm-up: imports, client connection
    n, st, bt, tt, nb = run(objs, views, 137)
    print(f"render stage 137x137: {len(objs)} objects x {views} views = {n} images")
    print(f"  stage (load + render + PNG + rows): {n / st:7.1f} images/s")
    print(f"  bare getCameraImage loop          : {n / bt:7.1f} images/s")
    print(f"  ratio stage / bare                : {bt / st:7.2f}  (target >= 0.80)")
    print(f"  rows_to_table (pipeline, not in stage time): {tt / n * 1e3:.2f} ms/image; {nb / n / 1024:.1f} KiB/row")
    # per-view cost alone: the marginal time of extra views on one loaded object (no per-object load)
    table, _, _ = meshes_table("objects/mug.obj", "m")
    row = dict(object_id="m", source="bundled", source_path="objects/mug.obj")
    t1 = min(_time(lambda: run_one(STAGE, row, {"meshes": table}, params=RenderParams(num_views=1),
                                   source_root=DATA)) for _ in range(3))
    nv = 24 if a.quick else 96
    tn = min(_time(lambda: run_one(STAGE, row, {"meshes": table}, params=RenderParams(num_views=nv),
                                   source_root=DATA)) for _ in range(3))
    rows = run_one(STAGE, row, {"meshes": table}, params=RenderParams(num_views=nv), source_root=DATA)
    tb = min(bare_loop("objects/mug.obj", *meshes_table("objects/mug.obj", "m")[1:], rows, 137) for _ in range(3))
    per = (tn - t1) / (nv - 1)
    print(f"  per view, mug 137px: stage {per * 1e3:.2f} ms, bare {tb / nv * 1e3:.2f} ms, "
          f"per-view ratio {tb / nv / per:.2f}; per-object setup {max(t1 - per, 0) * 1e3:.1f} ms")
    print("size   stage img/s   bare img/s   ratio")
    for size in (137, 224, 512):
        o = objs[:3] if a.quick else objs[:4]
        v = 4 if a.quick else 12
        n, st, bt, _, _ = run(o, v, size)
        print(f"{size:4d}   {n / st:11.1f}   {n / bt:10.1f}   {bt / st:5.2f}")


if __name__ == "__main__":
    main()
