"""Seconds per object of watertight conversion (single core), against trimesh's own repair as baseline.

    python benchmarks/bench_geometry_watertight.py [--quick]

Prints the median s/object for bundled pybullet objects and the real-mesh fixtures, and
time against input face count for open, noisy spheres (the flood-fill path). The baseline
is trimesh's repair (merge, fix_normals, fill_holes) on the same meshes: cheap, but it
closes none of the open ones, which is why the stage exists.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as in a pipeline worker

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from deformgrasp.geometry.watertight import check_volume, make_watertight  # noqa: E402
from deformgrasp.sources.bundled import NAMED, data_root  # noqa: E402
from deformgrasp.meshio.geometry import load_mesh  # noqa: E402

FIXTURES = Path(__file__).resolve().parent.parent.parent / "shared" / "fixtures" / "meshes"


def _time(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def baseline(v, f):
    m = trimesh.Trimesh(v, f, process=True)
    trimesh.repair.fix_normals(m)
    trimesh.repair.fill_holes(m)
    return m.is_volume


def run_set(name, meshes):
    ours, base, methods, closed_by_base, kinds = [], [], {}, 0, []
    for label, m in meshes:
        t, (v, f, info) = _time(lambda: make_watertight(m.vertices, m.faces))
        assert not check_volume(v, f), label
        ours.append(t)
        kinds.append(info["method"].split("_")[0])
        methods[info["method"].split("_")[0]] = methods.get(info["method"].split("_")[0], 0) + 1
        tb, ok = _time(lambda: baseline(m.vertices, m.faces))
        base.append(tb)
        closed_by_base += bool(ok)
    mo, mb = statistics.median(ours), statistics.median(base)
    flood = [t for t, m in zip(ours, kinds) if m == "flood"]
    fl = f"  flood-fill median {statistics.median(flood):6.3f} s" if flood else ""
    print(f"{name:28s} n={len(ours):3d}  median {mo:6.3f} s/object (target <= 0.5: "
          f"{'met' if mo <= 0.5 else 'MISSED'}){fl}  max {max(ours):6.2f} s  "
          f"baseline {mb:6.3f} s  ratio {mo / mb:5.1f}x  methods {methods}  (trimesh repair closes {closed_by_base})")


def open_noisy_sphere(subdivisions, seed=0):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    v = s.vertices * (1 + 0.01 * rng.standard_normal((len(s.vertices), 1)))
    f = s.faces[np.arange(len(s.faces)) % 50 != 0]  # 2% of faces missing: open, needs the flood fill
    return v, f


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    root = data_root()
    n_random = 10 if a.quick else 30
    randoms = sorted((root / "random_urdfs").glob("*/*.obj"))[:: 1000 // n_random][:n_random]
    run_set("random_urdfs", [(p.stem, load_mesh(p)) for p in randoms])
    named = ["mug", "duck"] if a.quick else list(NAMED)
    run_set("named bundled", [(n, load_mesh(root / NAMED[n][0])) for n in named if (root / NAMED[n][0]).is_file()])
    if FIXTURES.is_dir():
        skip = {"empty.obj"} | ({"soup.stl", "cycloidal.ply"} if a.quick else set())
        fx = [p for p in sorted(FIXTURES.iterdir()) if p.suffix in (".ply", ".obj", ".stl", ".glb") and p.name not in skip]
        run_set("fixtures" + (" (no soup/cycloidal)" if a.quick else ""), [(p.name, load_mesh(p)) for p in fx])
    print("open noisy sphere, input faces -> seconds (flood fill at 128, decimated to 20k):")
    for sub in ((5, 6) if a.quick else (5, 6, 7, 8)):
        v, f = open_noisy_sphere(sub)
        t, (ov, of, info) = _time(lambda: make_watertight(v, f))
        tb, _ = _time(lambda: baseline(v, f))
        print(f"  {len(f):8d} faces  {t:6.2f} s  baseline {tb:6.2f} s  ratio {t / tb:5.1f}x  -> {len(of)} faces, {info['method']}")


if __name__ == "__main__":
    main()
