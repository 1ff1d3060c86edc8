"""Transfer and evaluation run end to end on a tiny dataset; the pipeline itself never needs torch."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


def test_pipeline_imports_no_torch_and_train_says_what_to_install():
    code = ("import sys; sys.modules['torch'] = None\n"
            "import deformgrasp.stages, deformgrasp.app.recipe, deformgrasp.app.cli, deformgrasp.train\n"
            "from deformgrasp.train import TorchMissing, train\n"
            "try:\n    train('x', 'y')\nexcept TorchMissing as e:\n    print('MSG', e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(__import__("pathlib").Path(__file__).parent.parent))
    assert r.returncode == 0, r.stderr
    assert "pip install 'deformgrasp[train]'" in r.stdout


def test_train_transfer_evaluate_end_to_end(tmp_path):
    pytest.importorskip("torch")
    import pyarrow.parquet as pq

    from deformgrasp.train import evaluate, train, transfer
    from deformgrasp.train.toy import build_toy_dataset

    ds = build_toy_dataset(tmp_path / "ds", per_family=5, views=3, n_points=1024, n_grasps=20, families=["mug", "hammer"])
    ck = train(ds, tmp_path / "run", dict(retrieval_epochs=2, deform_epochs=2, batch_size=4, train_points=256,
                                          eval_points=512, max_template_grasps=20, templates_per_family=3),
               log_fn=lambda s: None)
    import torch

    meta = torch.load(ck, weights_only=False)
    assert meta["config"]["lattice"] == [4, 4, 4] and len(meta["dataset_manifest_sha256"]) == 64
    # the library: 3 of each family's 4 train-split shapes; DeformNet and retrieval trained on all 8
    assert meta["library_counts"] == {"hammer": 3, "mug": 3} and len(meta["train_ids"]) == 8
    assert set(meta["template_ids"]) < set(meta["train_ids"])
    g = transfer(ck, ds, "parametric-mug-0005")
    assert g.num_rows == 20 and {"contact_a", "contact_b", "rfc", "template_id", "part"} <= set(g.column_names)
    rfc = np.asarray(g.column("rfc").to_pylist())
    assert ((rfc >= 0) & (rfc <= 1)).all()
    # Checked with trimesh, not the transfer's own ray caster: the closed grasps' contacts lie on the
    # target's surface, on the grasp's axis, their distance the stored width.
    import trimesh

    from deformgrasp.train.data import load

    target = load(ds)["parametric-mug-0005"]
    rows = [r for r in g.to_pylist() if r["closed"]]
    assert rows
    a, b = (np.asarray([r[k] for r in rows]) for k in ("contact_a", "contact_b"))
    mesh = trimesh.Trimesh(np.asarray(target.vertices), np.asarray(target.faces), process=False)
    for c in (a, b):
        assert trimesh.proximity.closest_point(mesh, c)[1].max() < 1e-5 * max(mesh.extents)
    axis = np.asarray([r["axis"] for r in rows])
    d = b - a
    assert np.allclose(np.abs(np.sum(d * axis, 1)), np.linalg.norm(d, axis=1), atol=1e-6)
    assert np.allclose(np.linalg.norm(d, axis=1), [r["width"] for r in rows], atol=1e-5)
    # A bare image (no camera, no true mesh): deformed grasps only, rfc unknown.
    from PIL import Image

    Image.fromarray(load(ds)["parametric-hammer-0005"].images[0]).save(tmp_path / "query.png")
    gi = transfer(ck, ds, tmp_path / "query.png")
    assert gi.num_rows == 20 and all(r is None or np.isnan(r) for r in gi.column("rfc").to_pylist())
    assert np.isfinite(np.asarray(gi.column("center").to_pylist())).all()
    s = evaluate(ck, ds, tmp_path / "eval", log_fn=lambda s: None, overrides={"variants": ["deformed", "rigid"]})
    assert s["objects"] == 2
    # the summary's figures against the per-object rows of results.parquet, computed here
    per_object = pq.read_table(tmp_path / "eval" / "results.parquet").to_pydict()
    for src in ("generated", "deformed", "rigid"):
        assert 0 <= s[f"{src}_oracle_top50"] <= s[f"{src}_oracle_top5"] <= s[f"{src}_oracle_best"] <= 1
        for k in ("oracle_top50", "oracle_top5", "oracle_best"):
            assert s[f"{src}_{k}"] == pytest.approx(np.mean(per_object[f"{src}_{k}"])), (src, k)
    retained, counted = sum(per_object["deformed_semantic_retained"]), sum(per_object["deformed_semantic_counted"])
    assert counted > 0 and s["measures"]["semantic_retention/deformed"] == pytest.approx(retained / counted)
    md = (tmp_path / "eval" / "results.md").read_text()
    assert "| generated on the true shape |" in md and "semantic_retention" in md
    assert pq.read_table(tmp_path / "eval" / "results.parquet").num_rows == 2
    assert (tmp_path / "eval" / "rfc_hist.png").stat().st_size > 1000


def test_package_entry_points_stay_functions_after_their_modules_load():
    """`deformgrasp.train.evaluate` / `.transfer` are functions; no submodule of the same name may
    replace them on import (a notebook calls train, then evaluate, in one process)."""
    pytest.importorskip("torch")
    import importlib

    import deformgrasp.train as T

    for mod in ("api", "evaluation", "grasp_transfer", "retrieval", "deformnet", "data", "silhouette"):
        importlib.import_module(f"deformgrasp.train.{mod}")
    assert all(callable(getattr(T, name)) and not hasattr(getattr(T, name), "__path__") and
               type(getattr(T, name)).__name__ == "function" for name in ("train", "transfer", "evaluate"))
