"""Seconds per object of watertight conversion (single core), against a generalized winding number solid.

    python benchmarks/bench_geometry_watertight.py [--quick] [--record]

Prints, per set (bundled random_urdfs, named bundled objects, the real-mesh fixtures of
../shared when they are there), the median s/object of `make_watertight` and of the baseline
on the same meshes, how many results of each are closed volumes (`check_volume`), and their
fidelity to the source (`surface_fidelity`'s visible mean distance over the bbox diagonal);
then time against input face count for open, noisy spheres (the flood-fill path).

Baseline (competitor: what a user would pick to close a soup without this package): the
generalized winding number (libigl's `fast_winding_number`, Barill et al. 2018) on the nodes of
a grid at the stage's resolution (128 cells along the longest side, 2 cells of padding; --quick
runs both at 64, as the winding number costs a query per grid node), the
solid where it exceeds 0.5, and marching cubes of that field (scikit-image); no decimation, no
projection back. trimesh's repair (merge, fix_normals, fill_holes), the baseline before, closes
none of the open meshes, so its ratio measured nothing. Last line: the baseline's median s / ours.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as in a pipeline worker
os.environ.setdefault("IGL_NUM_THREADS", "1")  # and the baseline on one core too

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import Run, parser  # noqa: E402
from deformgrasp.geometry.watertight import check_volume, make_watertight, surface_fidelity  # noqa: E402
from deformgrasp.sources.bundled import NAMED, data_root  # noqa: E402
from deformgrasp.meshio.geometry import load_mesh  # noqa: E402

FIXTURES = Path(__file__).resolve().parent.parent.parent / "shared" / "fixtures" / "meshes"


def _time(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def winding_number_solid(v, f, resolution: int = 128):
    """The baseline: marching cubes of the generalized winding number at 0.5 on a padded grid of
    `resolution` cells along the longest side. Returns (vertices, faces), wound outward."""
    import igl
    from skimage.measure import marching_cubes

    v = np.asarray(v, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    pitch = float((hi - lo).max()) / resolution
    axes = [np.arange(a - 2 * pitch, b + 2.5 * pitch, pitch) for a, b in zip(lo, hi)]
    q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    w = igl.fast_winding_number(v, np.asarray(f, np.int64), q).reshape([len(a) for a in axes])
    if not (w.min() < 0.5 < w.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    verts, faces, _, _ = marching_cubes(w, level=0.5, spacing=(pitch,) * 3)
    verts += lo - 2 * pitch
    if trimesh.Trimesh(verts, faces, process=False).volume < 0:
        faces = faces[:, ::-1]
    return verts, np.ascontiguousarray(faces, np.int64)


def closed(v, f) -> bool:
    try:
        return len(f) > 0 and not check_volume(v, f)
    except Exception as e:  # manifold3d 4 raises ManifoldError on a non-manifold mesh (check_volume lets it through)
        if type(e).__name__ != "ManifoldError":
            raise
        return False


def fidelity(m, v, f) -> float:
    """Visible mean distance to the source over its diagonal (5,000 samples a direction); nan if empty."""
    return surface_fidelity(m.vertices, m.faces, v, f, count=5000)["visible"] if len(f) else float("nan")


def run_set(name, meshes, res: int) -> tuple[float, float]:
    """Prints the set's figures; returns (our median s, the baseline's)."""
    ours, base, methods, kinds, fid, closed_ours, closed_base = [], [], {}, [], ([], []), 0, 0
    for label, m in meshes:
        t, (v, f, info) = _time(lambda: make_watertight(m.vertices, m.faces, resolution=res))
        closed_ours += closed(v, f)
        ours.append(t)
        kinds.append(info["method"].split("_")[0])
        methods[kinds[-1]] = methods.get(kinds[-1], 0) + 1
        tb, (bv, bf) = _time(lambda: winding_number_solid(m.vertices, m.faces, res))
        base.append(tb)
        closed_base += closed(bv, bf)
        fid[0].append(fidelity(m, v, f))
        fid[1].append(fidelity(m, bv, bf))
    mo, mb = statistics.median(ours), statistics.median(base)
    flood = [t for t, k in zip(ours, kinds) if k == "flood"]
    fl = f"  flood-fill median {statistics.median(flood):6.3f} s" if flood else ""
    print(f"{name:28s} n={len(ours):3d}  median {mo:6.3f} s/object (target <= 0.5: "
          f"{'met' if mo <= 0.5 else 'MISSED'}){fl}  max {max(ours):6.2f} s  methods {methods}")
    print(f"{'':28s} closed volumes: ours {closed_ours}/{len(ours)}, winding number {closed_base}/{len(ours)}; "
          f"median visible fidelity ours {np.nanmedian(fid[0]):.5f}, winding number {np.nanmedian(fid[1]):.5f}; "
          f"winding number median {mb:6.3f} s ({mb / mo:5.2f}x ours)")
    return mo, mb


def open_noisy_sphere(subdivisions, seed=0):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    v = s.vertices * (1 + 0.01 * rng.standard_normal((len(s.vertices), 1)))
    f = s.faces[np.arange(len(s.faces)) % 50 != 0]  # 2% of faces missing: open, needs the flood fill
    return v, f


def main():
    a = parser(__doc__, quick="4 random_urdfs, 2 named objects, 2 fixtures, no spheres, both at resolution 64").parse_args()
    run = Run(a)
    res = 64 if a.quick else 128  # the winding number's grid costs res^3 queries: 2.3M at 128
    print(f"resolution {res} for both (cells along the longest side)")
    root = data_root()
    n_random = 4 if a.quick else 30
    randoms = sorted((root / "random_urdfs").glob("*/*.obj"))[:: 1000 // n_random][:n_random]
    times = [run_set("random_urdfs", [(p.stem, load_mesh(p)) for p in randoms], res)]
    named = ["mug", "duck"] if a.quick else list(NAMED)
    times.append(run_set("named bundled", [(n, load_mesh(root / NAMED[n][0])) for n in named
                                           if (root / NAMED[n][0]).is_file()], res))
    if FIXTURES.is_dir():
        skip = {"empty.obj"} | ({"soup.stl", "cycloidal.ply"} if a.quick else set())
        fx = [p for p in sorted(FIXTURES.iterdir()) if p.suffix in (".ply", ".obj", ".stl", ".glb") and p.name not in skip]
        fx = fx[:2] if a.quick else fx
        times.append(run_set("fixtures" + (" (the first 2)" if a.quick else ""),
                             [(p.name, load_mesh(p)) for p in fx], res))
    else:
        print(f"fixtures: none ({FIXTURES} is not there)")
    if not a.quick:
        print("open noisy sphere, input faces -> seconds (flood fill at 128, decimated to 20k):")
    for sub in (() if a.quick else (5, 6, 7, 8)):
        v, f = open_noisy_sphere(sub)
        t, (ov, of, info) = _time(lambda: make_watertight(v, f))
        tb, (bv, bf) = _time(lambda: winding_number_solid(v, f))
        print(f"  {len(f):8d} faces  {t:6.2f} s  winding number {tb:6.2f} s ({'closed' if closed(bv, bf) else 'OPEN'}, "
              f"{len(bf)} faces)  -> {len(of)} faces, {info['method']}")
    ours, base = (statistics.median(x) for x in zip(*times))
    run.finish(base / ours, "a generalized winding number solid at the same resolution (libigl, marching cubes): "
               "its median s / ours, median over the sets", "competitor")


if __name__ == "__main__":
    main()
