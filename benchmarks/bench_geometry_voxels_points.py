"""Seconds per object of the voxels + points stages (and collision), against raw Embree throughput.

    python benchmarks/bench_geometry_voxels_points.py [--quick] [--record]

Objects: pybullet_data random_urdfs (bodies unioned with manifold3d, centred, longest
side 0.1 m), stage defaults, one core. Baseline (a ceiling, not a competitor: no inside
test can cast fewer rays), measured in the same run on the same mesh: one Embree
`intersects_first` call with as many random rays as the stages' inside tests cast first
hits (one per voxel column, one per query point inside the mesh bbox). The later hits of
the multi-hit loop along each ray are not counted in it, so the ratio includes that loop,
and everything else the stages do (sampling, packing, rows). Last line: median
(voxels + points) s / the ceiling's s on the random_urdfs.
Then time against face count on tori of about 10k, 100k and 1M faces.
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import trimesh  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import Run, parser  # noqa: E402
from deformgrasp.geometry.inside import intersector  # noqa: E402
from deformgrasp.schemas.arrow import f32, f64, fixed, i32, ragged, string, to_arrow  # noqa: E402
from deformgrasp.stages import collision, points, run_one, voxels  # noqa: E402

COLS = {"object_id": string, "vertices": ragged(f32, 3), "faces": ragged(i32, 3), "volume": f64, "area": f64,
        "scale": f64, "offset": fixed(f64, 3), "method": string, "fidelity": f64}


def centred(m: trimesh.Trimesh, longest=0.1) -> trimesh.Trimesh:
    m = m.copy()
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(longest / m.extents.max())
    return trimesh.Trimesh(np.asarray(m.vertices, np.float32).astype(np.float64), m.faces, process=False)


def random_urdf(i: int) -> trimesh.Trimesh:
    import manifold3d as m3
    import pybullet_data

    src = trimesh.load(str(Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{i:03d}" / f"{i:03d}.obj"),
                       force="mesh")
    parts = [m3.Manifold(m3.Mesh(vert_properties=np.asarray(b.vertices, np.float32),
                                 tri_verts=np.asarray(b.faces, np.uint32))) for b in src.split(only_watertight=False)]
    out = m3.Manifold.batch_boolean(parts, m3.OpType.Add).to_mesh()
    return centred(trimesh.Trimesh(out.vert_properties[:, :3], out.tri_verts))


def table(name, m):
    row = dict(object_id=name, vertices=np.asarray(m.vertices, np.float32), faces=np.asarray(m.faces, np.int32),
               volume=float(m.volume), area=float(m.area), scale=1.0, offset=np.zeros(3), method="bench",
               fidelity=0.0)
    return pa.table({k: to_arrow([row[k]], t) for k, t in COLS.items()})


def timed(fn, repeat=1):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def rays_cast(m, pparams, vparams) -> int:
    # the stages' first-depth ray count: one per voxel column, one per query point in the bbox
    n_cols = sum(n * n for n in vparams.resolutions)
    q = pparams.uniform_points * np.prod(m.extents / (m.extents.max() * (1 + pparams.box_padding)))
    return int(n_cols + q + pparams.near_surface_points * 0.9)


def embree_baseline(m, n_rays, rng):
    ray = intersector(m)
    o = rng.uniform(*m.bounds, (n_rays, 3))
    d = rng.normal(size=(n_rays, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray.intersects_first(o[:10], d[:10])  # build the scene outside the timing
    return timed(lambda: ray.intersects_first(o, d), repeat=3)[0]


def one(name, m, vparams, pparams, rng):
    t = table(name, m)
    run_one(voxels.STAGE, {"object_id": name}, {"meshes": t}, vparams)  # warm imports
    tv, _ = timed(lambda: run_one(voxels.STAGE, {"object_id": name}, {"meshes": t}, vparams))
    tp, _ = timed(lambda: run_one(points.STAGE, {"object_id": name}, {"meshes": t}, pparams))
    base = embree_baseline(m, rays_cast(m, pparams, vparams), rng)
    return tv, tp, base


def main():
    args = parser(__doc__, quick="5 objects, tori of 10k and 100k faces, 1 collision").parse_args()
    run = Run(args)
    n_obj, n_col = (5, 1) if args.quick else (20, 3)
    vparams, pparams = voxels.VoxelsParams(), points.PointsParams()
    rng = np.random.default_rng(0)
    print(f"voxels {vparams.resolutions} + points (surface {pparams.surface_points}, uniform {pparams.uniform_points}, "
          f"near {pparams.near_surface_points}) on {n_obj} random_urdfs, one core")
    tv, tp, tb = [], [], []
    meshes = [random_urdf(i) for i in range(n_obj)]
    for i, m in enumerate(meshes):
        a, b, c = one(f"urdf{i}", m, vparams, pparams, rng)
        tv.append(a), tp.append(b), tb.append(c)
    med = statistics.median
    total = [a + b for a, b in zip(tv, tp)]
    print(f"  faces median {int(med([len(m.faces) for m in meshes]))}")
    print(f"  median s/object: voxels {med(tv):.4f}  points {med(tp):.4f}  voxels+points {med(total):.4f}"
          f"  (target <= 0.1)")
    print(f"  raw embree, same ray count: {med(tb):.4f} s  ->  ratio (voxels+points)/embree {med(total) / med(tb):.1f}x")

    print("time vs face count (torus, voxels+points at defaults):")
    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
    for f in sizes:
        k = int(round(np.sqrt(f / 2)))
        m = centred(trimesh.creation.torus(0.05, 0.015, major_sections=k, minor_sections=k))
        a, b, c = one(f"torus{f}", m, vparams, pparams, rng)
        print(f"  {len(m.faces):>8d} faces: voxels {a:.3f} s  points {b:.3f} s  embree baseline {c:.4f} s  "
              f"ratio {(a + b) / c:.1f}x")

    cparams = collision.CollisionParams()
    tc = []
    for i, m in enumerate(meshes[:n_col]):
        t = table(f"urdf{i}", m)
        s, rows = timed(lambda: run_one(collision.STAGE, {"object_id": f"urdf{i}"}, {"meshes": t}, cparams))
        tc.append(s)
        print(f"  collision urdf{i}: {len(m.faces)} faces, {rows[0]['num_hulls']} hulls, "
              f"coverage {rows[0]['coverage']:.3f}, {s:.2f} s")
    print(f"collision (CoACD defaults, threshold {cparams.threshold}) median s/object: {med(tc):.2f}")
    run.finish(med(total) / med(tb), "raw Embree first hits for the same ray count: median (voxels + points) s / "
               "raw s on the random_urdfs", "ceiling")


if __name__ == "__main__":
    main()
