"""The grasp-transfer chain on ShapeNet: dataset -> train -> evaluate on a tiny ShapeNetCore v1 tree with the
paper's categories, unit-normalised like ShapeNet, sized in metres by the size rules."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

pytest.importorskip("torch")

REPO = Path(__file__).resolve().parent.parent
RECIPE = REPO / "docs" / "recipes" / "grasp-transfer-shapenet.yaml"
SYNSETS = {"04074963": ("remote control,remote", "remote"), "03797390": ("mug", "mug"),
           "03624134": ("knife", "knife"), "03261776": ("earphone,earpiece,headphone,phone", None)}
PER_CATEGORY = 6


def _headphones(rng):
    import manifold3d as M

    r, t = rng.uniform(0.07, 0.1), rng.uniform(0.006, 0.012)
    band = M.Manifold.revolve(M.CrossSection.circle(t, 16).translate((r, 0.0)), 48, 180.0)  # arc over +y
    radius = rng.uniform(0.03, 0.045)
    cup = M.Manifold.cylinder(rng.uniform(0.02, 0.03), radius, radius, 32, True)  # segments by position (see parametric)
    cups = [cup.rotate((0.0, 90.0, 0.0)).translate((s * r, -0.01, 0.0)) for s in (-1, 1)]
    m = M.Manifold.batch_boolean([band, *cups], M.OpType.Add).to_mesh()
    return np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts)


def shapenet_transfer_tree(root: Path) -> Path:
    """A ShapeNetCore v1 layout: taxonomy.json and <synset>/<model_id>/model.obj, every mesh unit-diagonal."""
    import trimesh

    from deformgrasp.sources import parametric as P

    root.mkdir(parents=True, exist_ok=True)
    (root / "taxonomy.json").write_text(json.dumps([
        {"synsetId": s, "name": name, "children": [], "numInstances": PER_CATEGORY} for s, (name, _) in SYNSETS.items()]))
    rng = np.random.default_rng(0)
    for syn, (_, family) in SYNSETS.items():
        for i in range(PER_CATEGORY):
            v, f = (P.make_shape(family, i + 1)[:2] if family else _headphones(rng))
            v = v - (v.min(0) + v.max(0)) / 2
            v = v / np.linalg.norm(np.ptp(v, 0))  # ShapeNet: unit bounding-box diagonal
            d = root / syn / f"m{syn[-3:]}{i:02d}"
            d.mkdir(parents=True)
            trimesh.Trimesh(v, f, process=False).export(d / "model.obj")
    return root


def test_dataset_train_evaluate_on_shapenet_categories(tmp_path):
    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.app.wiring import run_recipe
    from deformgrasp.reader import open_dataset
    from deformgrasp.train import evaluate, train

    src = shapenet_transfer_tree(tmp_path / "ShapeNetCore.v1")
    recipe = load_recipe(RECIPE, ["render.num_views=2", "render.width=64", "render.height=64",
                                  "grasps.num_candidates=60", "grasps.num_grasps=16", "points.surface_points=1024",
                                  "watertight.fidelity_samples=100", "splits.train=0.55", "splits.val=0.1",
                                  "splits.test=0.35"], source=f"shapenet:{src}")
    out = tmp_path / "ds"
    summary = run_recipe(out, recipe, stages=["ingest", "watertight", "voxels", "points", "render", "grasps", "parts",
                                              "grasp_parts"])
    ds = open_dataset(out)
    objects = ds.to_table("objects").to_pylist()
    assert {o["category"] for o in objects} == {"remote_control", "mug", "knife", "earphone"}
    # unit-normalised sources come out in metres: each category's longest side is its size rule
    meshes = {r["object_id"]: np.asarray(r["vertices"]) for r in ds.to_table("meshes").to_pylist()}
    rule = {"remote_control": 0.20, "mug": 0.12, "knife": 0.25, "earphone": 0.18}
    for o in objects:
        if o["object_id"] in meshes:
            assert np.ptp(meshes[o["object_id"]], 0).max() == pytest.approx(rule[o["category"]], rel=0.02)
    distances = ds.to_table("renders", columns=["distance"]).column("distance").to_pylist()
    assert all(0.45 <= d < 0.6 for d in distances)  # metric camera distance
    tests = [o for o in objects if o["split"] == "test"]
    assert tests
    # every object went through every stage or became an errors row of it (or of a stage upstream)
    errors = ds.to_table("errors").num_rows if (out / "errors").is_dir() else 0
    for st in summary.stages:
        assert st.done + st.failed + st.upstream_failed == len(objects), st
    assert sum(st.failed for st in summary.stages) == errors
    ck = train(out, tmp_path / "run", dict(retrieval_epochs=1, deform_epochs=1, batch_size=4, train_points=128,
                                           eval_points=256, max_template_grasps=16, templates_per_family=2, threads=1),
               log_fn=lambda s: None)
    s = evaluate(ck, out, tmp_path / "eval", log_fn=lambda s: None, overrides={"panels": 1, "eval_rfc_samples": 16})
    rows = pq.read_table(tmp_path / "eval" / "results.parquet").to_pylist()
    assert s["objects"] == len(rows) >= len(tests) - 2  # an object whose grasps failed is an errors row
    assert {r["category"] for r in rows} <= set(rule)
    assert s["deformed_template_top5"] == pytest.approx(np.mean([r["deformed_template_top5"] for r in rows]))
    assert len(list((tmp_path / "eval" / "panels").glob("*.png"))) == 1
