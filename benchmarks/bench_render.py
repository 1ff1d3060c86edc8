"""Render stage throughput against a bare getCameraImage loop on the same meshes, cameras and image size.

stage : run_one(render) per object, everything the stage does: reading the meshes row, loading the
        textured source visual (tinyobjloader for OBJ), writing/loading its textures, creating the
        pybullet bodies, every view's camera + getCameraImage, depth linearisation and quantisation,
        background compositing, three PNG encodes (zlib deflate) and the row dicts.
write : what the pipeline's worker then does with the rows: rows_to_table per object and one
        Parquet chunk (atomic_write_parquet, fsync included) for all objects, as one task writes.
        The headline ratio counts stage + write; the stage alone is printed beside it.
bare  : the renderer's ceiling. The same bodies are loaded once (untimed), and the exact
        getCameraImage calls the stage makes (same arguments: size, view/projection matrices, clip
        planes, light; replayed from the stage's own camera plan) are timed alone, nothing else.
ratio = bare time / stage time = stage images/s / bare images/s (target >= 0.8). The bare loop is a
        ceiling, not a competitor: no renderer of the stage's images can skip those calls.

Both are timed per object as the best of --repeats runs, stage and bare alternating, so that a
burst of load from other users of the (shared) cores hits both alike and is mostly filtered out;
the load average is printed with the results. Default views per object = the stage default (24).
Also printed: the ceiling a stage would reach if its only overhead were what no stage can skip
(pybullet's upload of the shapes and textures, the three deflates, the write), the ratio at
png_level=0, then the same at 137, 224 and 512 px, and the marginal per-view cost on one object.

    python benchmarks/bench_render.py [--quick] [--repeats N] [--record]
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pybullet_data
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import Run, parser  # noqa: E402
from deformgrasp.core.hashing import object_seed  # noqa: E402
from deformgrasp.render.decode import png_bytes  # noqa: E402
from deformgrasp.schemas.rows import rows_to_table  # noqa: E402
from deformgrasp.schemas import get  # noqa: E402
from deformgrasp.stages import run_one  # noqa: E402
from deformgrasp.stages.base import ObjectInput  # noqa: E402
from deformgrasp.render.bullet import Scene  # noqa: E402
from deformgrasp.stages.render import STAGE, RenderParams, _prepare  # noqa: E402

DATA = Path(pybullet_data.getDataPath())


def meshes_table(rel: str, oid: str) -> pa.Table:
    """A `meshes` row as the watertight stage writes it (here the source mesh itself, 0.1 m long side)."""
    m = trimesh.load(str(DATA / rel), force="mesh", process=False)
    lo, hi = m.bounds
    s = 0.1 / float((hi - lo).max())
    off = -(lo + hi) / 2 * s
    v = (m.vertices * s + off).astype(np.float32)
    return pa.table(dict(object_id=pa.array([oid]),
                         vertices=pa.array([v.tolist()], pa.list_(pa.list_(pa.float32(), 3))),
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

    def stage(self) -> tuple[float, float, list[dict]]:
        """(wall s, process CPU s, rows) of one run_one."""
        t, c = time.perf_counter(), time.process_time()
        rows = run_one(STAGE, self.row, self.tables, params=self.params, seed=self.seed, source_root=DATA)
        return time.perf_counter() - t, time.process_time() - c, rows

    def bare_setup(self) -> list[dict]:
        """Load the bodies (untimed) and build the stage's own getCameraImage arguments for every view."""
        s = object_seed(self.seed, STAGE.name, self.oid)  # the rng the stage gets: the same cameras
        inp = ObjectInput(object_id=self.oid, object=dict(self.row), tables=self.tables,
                          rng=np.random.default_rng(s), seed=s, source_root=DATA)
        parts, cams, K = _prepare(inp, self.params, lambda m: None)
        t = time.perf_counter()
        scene = Scene(parts, None, self.params.renderer)
        self.upload = time.perf_counter() - t  # pybullet's own need: shapes from lists, textures from files
        W, H = self.params.width, self.params.height
        return [scene.camera_args(K, c.T, W, H, c.near, c.far, c.light) for c in cams]

    def bare(self) -> tuple[float, float]:
        """(wall s, process CPU s) of the getCameraImage calls alone."""
        calls = self.bare_setup()
        get_image = self.p.getCameraImage
        t, c = time.perf_counter(), time.process_time()
        for kw in calls:
            get_image(**kw)
        return time.perf_counter() - t, time.process_time() - c


def write_seconds(rows_per_object: list[list[dict]], repeats: int) -> tuple[float, float]:
    """(wall, CPU) best-of-N seconds of rows_to_table per object plus one chunk write of them all."""
    import tempfile

    import pyarrow as pa

    from deformgrasp.pipeline.store import atomic_write_parquet

    best = (float("inf"), float("inf"))
    schema = get("renders")
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            tables = [rows_to_table(schema, rows) for rows in rows_per_object]
            atomic_write_parquet(Path(d) / "chunk.parquet", pa.concat_tables(tables))
            best = min(best[0], time.perf_counter() - t), min(best[1], time.process_time() - c)
    return best


class Result:
    """Sums over objects of per-object best-of-N times (wall and process CPU), stage and bare;
    `write` / `write_cpu`: the rows' table conversion and chunk write (write_seconds)."""

    def __init__(self, per_object, views, repeats: int = 3):
        self.per_object, self.views = per_object, views
        self.n = views * len(per_object)
        self.stage, self.bare, self.stage_cpu, self.bare_cpu = (sum(r[i] for r in per_object) for i in (1, 2, 3, 4))
        self.rows = [row for r in per_object for row in r[5]]
        self.upload = sum(r[6] for r in per_object)
        self.write, self.write_cpu = write_seconds([r[5] for r in per_object], repeats)


def measure(rels, params: RenderParams, repeats: int) -> Result:
    """Per object best-of-`repeats` stage and bare times, the two alternating."""
    out = []
    for rel in rels:
        case = Case(rel, params)
        st, bt, up = [], [], []
        for _ in range(repeats):
            w, c, rows = case.stage()
            st.append((w, c))
            bt.append(case.bare())
            up.append(case.upload)
        # the replay is the stage's own cameras: its view matrices are those of the stored extrinsics
        from deformgrasp.geometry import camera

        V = [kw["viewMatrix"] for kw in case.bare_setup()]
        assert V == [camera.gl_matrix_list(camera.gl_view(np.asarray(r["extrinsics"]))) for r in rows]
        out.append((rel, min(w for w, _ in st), min(w for w, _ in bt), min(c for _, c in st),
                    min(c for _, c in bt), rows, min(up)))
    return Result(out, params.num_views, repeats)


def deflate_share(rows, repeats: int = 3) -> float:
    """Seconds per image of the three PNG compressions alone (re-encoding the rows' own images)."""
    from deformgrasp.render.decode import image_array
    from deformgrasp.render.png import finish_png, mask_scanlines, scanlines

    def lines_of(a):
        return mask_scanlines(a) if a.dtype == bool else scanlines(a)

    lines = [lines_of(image_array(r[k])) for r in rows for k in ("rgb", "depth", "mask")]
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for s in lines:
            finish_png(s)
        best = min(best, time.perf_counter() - t)
    return best / len(rows)


def load() -> str:
    return "load average %.2f %.2f %.2f on %d cores" % (*os.getloadavg(), os.cpu_count())


def by_size(objs, views: int, repeats: int) -> None:
    """The ratio at 137, 224 and 512 px."""
    print(f"size   stage+write img/s   bare img/s   ratio   cpu ratio   ({len(objs)} objects x {views} views, "
          f"best of {repeats})")
    for size in (137, 224, 512):
        res = measure(objs, RenderParams(num_views=views, width=size, height=size), repeats)
        sw, sw_cpu = res.stage + res.write, res.stage_cpu + res.write_cpu
        print(f"{size:4d}   {res.n / sw:17.1f}   {res.n / res.bare:10.1f}   {res.bare / sw:5.2f}"
              f"   {res.bare_cpu / sw_cpu:9.2f}")


def main():
    ap = parser(__doc__, quick="2 + 2 objects, 8 views, best of 2")
    ap.add_argument("--repeats", type=int, default=None, help="best of N (default 5, quick 2)")
    a = ap.parse_args()
    run = Run(a)
    rep = a.repeats or (2 if a.quick else 5)
    objs = ["duck.obj", "objects/mug.obj"] + [f"random_urdfs/{i:03d}/{i:03d}.obj" for i in range(2 if a.quick else 6)]
    views = 8 if a.quick else RenderParams().num_views
    print(f"before: {load()}")
    measure(objs[:1], RenderParams(num_views=2), 1)  # warm-up: imports, client connection

    res = measure(objs, RenderParams(num_views=views), rep)
    print(f"render stage 137x137: {len(objs)} objects x {views} views = {res.n} images, best of {rep} per object")
    sw, sw_cpu = res.stage + res.write, res.stage_cpu + res.write_cpu
    headline = res.bare / sw
    print(f"  stage + write (load, render, PNG, rows, Parquet chunk): {res.n / sw:7.1f} images/s")
    print(f"  bare getCameraImage loop                              : {res.n / res.bare:7.1f} images/s")
    print(f"  ratio (stage + write) / bare                          : {res.bare / sw:7.2f}  (target >= 0.80)")
    print(f"  same in process CPU time                              : {res.bare_cpu / sw_cpu:7.2f}  "
          f"(less sensitive to other users)")
    print(f"  stage alone (no write): {res.n / res.stage:7.1f} images/s, ratio {res.bare / res.stage:.2f}; "
          f"write {res.write / res.n * 1e3:.3f} ms/image")
    print("  per object ms (stage/bare): " + ", ".join(f"{Path(r[0]).stem} {r[1] * 1e3:.0f}/{r[2] * 1e3:.0f}"
                                                    for r in res.per_object))
    over = (res.stage - res.bare) / res.n
    z = deflate_share(res.rows)
    floor = res.bare + z * res.n + res.upload + res.write
    print(f"  stage overhead over bare: {over * 1e3:.2f} ms/image, of which deflate (zlib, 3 PNGs) "
          f"{z * 1e3:.2f} ms -> ratio ceiling with deflate as the only overhead {res.bare / (res.bare + z * res.n):.2f}")
    # the work no stage can skip: pybullet takes shapes as Python lists and textures as files,
    # the PNGs must be deflated and the rows written; everything else (parsing, normals, cameras,
    # depth quantisation, filters, rows) has to fit in what is left under the 0.8 target
    spare = (res.bare / 0.8 - floor) / res.n
    print(f"  ceiling with only pybullet's upload ({res.upload / len(res.per_object) * 1e3:.1f} ms/object), "
          f"deflate and the write as overhead: {res.bare / floor:.2f}; left for all other work under 0.8: "
          f"{spare * 1e3:.3f} ms/image (it takes {(res.stage + res.write - floor) / res.n * 1e3:.3f})")
    fast = measure(objs, RenderParams(num_views=views, png_level=0), rep)
    print(f"  png_level=0 (PNGs stored, no deflate): ratio (stage + write) / bare "
          f"{fast.bare / (fast.stage + fast.write):.2f}, "
          f"{sum(len(png_bytes(r[k])) for r in fast.rows for k in ('rgb', 'depth', 'mask')) / fast.n / 1024:.1f} KiB of PNG/image "
          f"against {sum(len(png_bytes(r[k])) for r in res.rows for k in ('rgb', 'depth', 'mask')) / res.n / 1024:.1f} at level 1")
    tab = rows_to_table(get("renders"), res.rows)
    print(f"  {tab.nbytes / res.n / 1024:.1f} KiB/row in memory")

    # per-view cost alone: the marginal time of extra views on one loaded object (no per-object load)
    nv = 24 if a.quick else 96
    one = measure(["objects/mug.obj"], RenderParams(num_views=1), rep)
    many = measure(["objects/mug.obj"], RenderParams(num_views=nv), rep)
    per = (many.stage - one.stage) / (nv - 1)
    print(f"  per view, mug 137px: stage {per * 1e3:.2f} ms, bare {many.bare / nv * 1e3:.2f} ms, "
          f"per-view ratio {many.bare / nv / per:.2f}; per-object setup {max(one.stage - per, 0) * 1e3:.1f} ms")

    by_size(objs[:2] if a.quick else objs[:4], views, rep)
    print(f"after: {load()}")
    run.finish(headline, "a bare getCameraImage loop making the stage's calls (stage + write images/s / bare's)",
               "ceiling")


if __name__ == "__main__":
    main()
