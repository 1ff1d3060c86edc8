"""Training seconds per epoch and transfer milliseconds per object on CPU (toy parametric dataset).

python benchmarks/bench_train.py [--quick]
Baseline in the same run: the rigid transfer (no network, no FFD) of the same objects, so the
printed ratio is the cost of deformation over just closing and scoring the template's grasps.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(quick: bool) -> None:
    import numpy as np
    import torch

    torch.set_num_threads(2)
    from deformgrasp.train.api import load_checkpoint, train
    from deformgrasp.train.data import grasp_settings, load
    from deformgrasp.train.toy import build_toy_dataset
    from deformgrasp.train.grasp_transfer import deform, transfer_grasps

    with tempfile.TemporaryDirectory() as tmp:
        n = 5 if quick else 10
        ds = build_toy_dataset(Path(tmp) / "ds", per_family=n, views=4, n_points=1024, n_grasps=40)
        epochs = 2 if quick else 5
        ck = train(ds, Path(tmp) / "run", dict(retrieval_epochs=epochs, deform_epochs=epochs), log_fn=lambda s: None)
        spe = torch.load(ck, weights_only=False)["seconds_per_epoch"]
        models, cfg, ckpt = load_checkpoint(ck, ds)
        objs = load(ds)
        settings = grasp_settings(ds)
        tests = sorted(i for i in objs if objs[i].split == "test")
        tpl = objs[ckpt["template_ids"][0]]
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for i in tests:
            T = objs[i]
            off, box = deform(models["deformnet"], tpl, T.images[0], T.cameras[0], cfg, T.silhouettes[0])
            transfer_grasps(tpl, T.vertices, T.faces, off, box, settings, cfg.max_template_grasps, rng)
        t1 = time.perf_counter()
        for i in tests:
            T = objs[i]
            transfer_grasps(tpl, T.vertices, T.faces, None, box, settings, cfg.max_template_grasps, rng)
        t2 = time.perf_counter()
        n_train = len(ckpt["template_ids"])
        d_ms, r_ms = 1000 * (t1 - t0) / len(tests), 1000 * (t2 - t1) / len(tests)
        print(f"train objects: {n_train}, test objects: {len(tests)}, device: {cfg.torch_device()}")
        print(f"retrieval training: {spe['retrieval']:.2f} s/epoch; deformnet training: {spe['deformnet']:.2f} s/epoch")
        print(f"transfer (deform + close + rfc): {d_ms:.1f} ms/object; rigid baseline: {r_ms:.1f} ms/object; "
              f"ratio {d_ms / r_ms:.2f}")


if __name__ == "__main__":
    main("--quick" in sys.argv)
