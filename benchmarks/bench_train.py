"""Training seconds per epoch and transfer milliseconds per object on CPU (toy parametric dataset).

python benchmarks/bench_train.py [--quick] [--record]
Baselines in the same run, so the printed ratios survive a busy machine (the absolute figures do not):
- transfer: the rigid transfer of the same objects (retrieval, the template's grasps closed on the target
  and scored, no network, no FFD), so the ratio is the cost of DeformNet + FFD + the J^-T axes; the rigid
  transfer is a competitor (the paper's own baseline, what a user without the network would run); the last
  line is deformed ms / rigid ms. Also the rigid + silhouette-scale variant (a Levenberg-Marquardt fit per
  object);
- training: seconds per epoch of retrieval and of DeformNet with each head (modes, free, scale), the
  heads' as a ratio to the default (modes).
One thread (torch.set_num_threads(1)), as the experiments in docs/grasp-transfer.md.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import Run, parser  # noqa: E402


def transfer_ms(models, cfg, objs, templates, settings, tests, variant: str) -> float:
    """Mean milliseconds per test object of one variant: query, retrieval, deformation, move, close, score."""
    from deformgrasp.geometry.raycast import RayCaster
    from deformgrasp.train.deformnet import template_box
    from deformgrasp.train.grasp_transfer import close_on_target, move_grasps
    from deformgrasp.train.query import Deformation, deform, neighbours, query_of, rigid_scale
    from deformgrasp.train.retrieval import TemplateIndex
    from deformgrasp.train.scoring import score_pool

    dev = cfg.torch_device()
    index = TemplateIndex.build(models["retrieval"], templates, dev)
    t0 = time.perf_counter()
    for oid in tests:
        T = objs[oid]
        q = query_of(T, 0)
        S = templates[neighbours(models["retrieval"], index, q, cfg.k_retrieved(), dev, exclude=oid)[0]]
        d = {"deformed": lambda: deform(models["deformnet"], S, q, cfg),
             "rigid_scale": lambda: rigid_scale(S, q, cfg),
             "rigid": lambda: Deformation(S.object_id, template_box(S, cfg.box_pad))}[variant]()
        mv = move_grasps(S, cfg.max_template_grasps, d.offsets, d.box, cfg.transfer_axis)
        caster = RayCaster(T.vertices, T.faces)
        cl = close_on_target(caster, T.vertices, T.faces, mv, settings["max_width"])
        score_pool(caster, oid, mv["center"], mv["axis"], cl["ok"], settings, cfg.eval_rfc_samples)
    return 1000 * (time.perf_counter() - t0) / len(tests)


def main() -> None:
    a = parser(__doc__, quick="5 objects per family, 2 epochs").parse_args()
    run, quick = Run(a), a.quick
    import torch

    torch.set_num_threads(1)
    from deformgrasp.train.api import _templates, load_checkpoint, train
    from deformgrasp.train.data import grasp_settings
    from deformgrasp.train.toy import build_toy_dataset

    with tempfile.TemporaryDirectory() as tmp:
        n = 5 if quick else 10
        ds = build_toy_dataset(Path(tmp) / "ds", per_family=n, views=4, n_points=1024, n_grasps=40, val=True)
        epochs = 2 if quick else 5
        spe = {}
        for head in ("modes", "free", "scale"):
            ck = train(ds, Path(tmp) / head, dict(retrieval_epochs=epochs if head == "modes" else 0, deform_epochs=epochs,
                                                  head=head, templates_per_family=3, threads=1),
                       log_fn=lambda s: None, retrieval=None if head == "modes" else Path(tmp) / "modes" / "checkpoint.pt")
            spe[head] = torch.load(ck, weights_only=False)["seconds_per_epoch"]
        models, cfg, ckpt = load_checkpoint(Path(tmp) / "modes" / "checkpoint.pt", ds)
        objs, templates = _templates(ds, cfg, ckpt)
        settings = grasp_settings(ds)
        tests = sorted(i for i in objs if objs[i].split == "test")
        ms = {v: transfer_ms(models, cfg, objs, templates, settings, tests, v) for v in ("rigid", "deformed", "rigid_scale")}
        print(f"train objects: {len(ckpt['train_ids'])} (library {len(templates)}), test objects: {len(tests)}, "
              f"device: {cfg.torch_device()}, threads: {torch.get_num_threads()}")
        print(f"retrieval training: {spe['modes']['retrieval']:.2f} s/epoch")
        print("deformnet training: " + ", ".join(
            f"{h} {spe[h]['deformnet']:.2f} s/epoch (x{spe[h]['deformnet'] / spe['modes']['deformnet']:.2f})" for h in spe))
        print(f"transfer per object (query, retrieval, move, close, {cfg.eval_rfc_samples}-draw rfc): rigid baseline "
              f"{ms['rigid']:.1f} ms; deformed {ms['deformed']:.1f} ms (x{ms['deformed'] / ms['rigid']:.2f}); "
              f"rigid + silhouette scale {ms['rigid_scale']:.1f} ms (x{ms['rigid_scale'] / ms['rigid']:.2f})")
    run.finish(ms["deformed"] / ms["rigid"], "the rigid transfer of the same objects (no network, no FFD): deformed "
               "ms per object / rigid ms", "competitor")


if __name__ == "__main__":
    main()
