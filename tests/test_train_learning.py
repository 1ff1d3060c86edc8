"""Retrieval and DeformNet learn: the lifted-structure loss falls, training lowers the Chamfer loss."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformgrasp.train.config import load_config  # noqa: E402
from deformgrasp.train.retrieval import ImageEncoder, TemplateIndex, embed, lifted_structure_loss, train_embedding  # noqa: E402


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from deformgrasp.train.data import load
    from deformgrasp.train.toy import build_toy_dataset

    out = build_toy_dataset(tmp_path_factory.mktemp("toy"), per_family=5, views=4, n_points=1024, n_grasps=20)
    return load(out)


def test_lifted_structure_loss_is_zero_for_separated_clusters_and_positive_when_mixed():
    labels = torch.tensor([0, 0, 1, 1])
    apart = torch.tensor([[0.0, 0], [0.01, 0], [10, 0], [10.01, 0]])
    mixed = torch.tensor([[0.0, 0], [10, 0], [0.01, 0], [10.01, 0]])
    assert float(lifted_structure_loss(apart, labels)) == 0.0
    assert float(lifted_structure_loss(mixed, labels)) > 10


def test_triplet_loss_falls_and_views_of_a_shape_retrieve_it(toy):
    ids = sorted(i for i in toy if toy[i].split == "train")
    cfg = load_config(dict(retrieval_epochs=12, retrieval_shapes_per_batch=8))
    model, losses = train_embedding(np.stack([toy[i].images for i in ids]), cfg, log=lambda s: None)
    assert losses[-1] < 0.5 * losses[0]
    index = TemplateIndex.build(model, {i: toy[i] for i in ids}, cfg.torch_device())
    hits = [index.query(embed(model, toy[i].images[1:2], cfg.torch_device())[0], 3)[0][0] == i for i in ids]
    assert np.mean(hits) > 0.5  # chance is 1/16


def test_deformnet_training_lowers_the_chamfer_loss_on_its_pairs(toy):
    from deformgrasp.train.deformnet import DeformNet, PairBatcher, loss_fn, nearest_shapes

    cfg = load_config(dict(train_points=512))
    ids = sorted(i for i in toy if toy[i].split == "train")
    batcher = PairBatcher(toy, cfg, nearest_shapes(toy, ids, 2))
    batch = batcher.batch(ids[:8], np.random.default_rng(0), 512)
    torch.manual_seed(0)
    model = DeformNet()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    with torch.no_grad():
        before = float(loss_fn(model, *batch, cfg.lam)[1])
    for _ in range(40):
        loss, _ = loss_fn(model, *batch, cfg.lam)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        after = float(loss_fn(model, *batch, cfg.lam)[1])
    assert after < 0.8 * before


@pytest.mark.xfail(reason="16 training shapes are too few for DeformNet to beat the nearest template on unseen "
                          "shapes in a short run; to be checked on the full parametric dataset", strict=False)
def test_short_training_lowers_chamfer_on_held_out_shapes(toy):
    from deformgrasp.train.deformnet import nearest_shapes, train_deformnet

    cfg = load_config(dict(lr=1e-3, deform_epochs=40, batch_size=8, train_points=512))
    train_ids = sorted(i for i in toy if toy[i].split == "train")
    held = {t: nearest_shapes({k: toy[k] for k in train_ids + [t]}, train_ids + [t], 1)[t][0]
            for t in sorted(toy) if toy[t].split == "test"}
    _, hist = train_deformnet(toy, cfg, log=lambda s: None, held_out=held)
    assert hist[-1]["held_out_chamfer"] < hist[0]["held_out_chamfer"]
