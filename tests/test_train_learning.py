"""Retrieval and DeformNet learn: the lifted-structure loss falls, training lowers the Chamfer loss."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformgrasp.train.config import load_config  # noqa: E402
from deformgrasp.train.retrieval import (  # noqa: E402
    TemplateIndex,
    embed,
    lifted_structure_loss,
    object_views,
    shape_similarity_loss,
    train_embedding,
)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from deformgrasp.train.data import load
    from deformgrasp.train.toy import build_toy_dataset

    out = build_toy_dataset(tmp_path_factory.mktemp("toy"), per_family=5, views=4, n_points=1024, n_grasps=20)
    return load(out)


def _steps_then_chamfer(model, batch, lam: float, steps: int = 40) -> float:
    """Adam (lr 2e-3) on one batch for `steps` steps; the Chamfer term after, in eval mode."""
    from deformgrasp.train.deformnet import loss_fn

    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(steps):
        loss, _ = loss_fn(model, *batch, lam)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        return float(loss_fn(model, *batch, lam)[1])


def test_lifted_structure_loss_is_zero_for_separated_clusters_and_positive_when_mixed():
    labels = torch.tensor([0, 0, 1, 1])
    apart = torch.tensor([[0.0, 0], [0.01, 0], [10, 0], [10.01, 0]])
    mixed = torch.tensor([[0.0, 0], [10, 0], [0.01, 0], [10.01, 0]])
    assert float(lifted_structure_loss(apart, labels)) == 0.0
    assert float(lifted_structure_loss(mixed, labels)) > 10


def test_chamfer_matches_the_dense_definition_in_value_and_gradient():
    from deformgrasp.train.chamfer import chamfer, chamfer_np

    g = torch.Generator().manual_seed(0)
    a = torch.randn(2, 300, 3, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(2, 200, 3, generator=g, dtype=torch.float64)
    d = torch.cdist(a, b) ** 2
    ref = d.min(2).values.mean(1) + d.min(1).values.mean(1)
    assert torch.allclose(chamfer(a, b), ref)
    ga, = torch.autograd.grad(ref.sum(), a)
    gb, = torch.autograd.grad(chamfer(a, b).sum(), a)
    assert torch.allclose(ga, gb)
    assert abs(chamfer_np(a[0].detach().numpy(), b[0].numpy()) - float(ref[0].detach())) < 1e-12


def test_shape_similarity_loss_prefers_embeddings_ordered_like_the_shapes():
    # Shapes 0, 1 are near each other and far from 2: an embedding that agrees scores lower.
    D = torch.tensor([[0.0, 1.0, 10.0], [1.0, 0.0, 10.0], [10.0, 10.0, 0.0]])
    labels = torch.tensor([0, 1, 2])
    agree = torch.tensor([[1.0, 0.0], [0.9, 0.1], [-1.0, 0.0]])
    disagree = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.9, 0.1]])
    assert float(shape_similarity_loss(agree, labels, D, tau=1.0)) < float(shape_similarity_loss(disagree, labels, D, tau=1.0))


def test_triplet_loss_falls_and_views_of_a_shape_retrieve_it(toy):
    ids = sorted(i for i in toy if toy[i].split == "train")
    cfg = load_config(dict(retrieval_epochs=12, retrieval_shapes_per_batch=8))
    views = np.stack([object_views(toy[i]) for i in ids])
    model, losses = train_embedding(np.stack([toy[i].images for i in ids]), cfg, log=lambda s: None, views=views)
    assert losses[-1] < 0.5 * losses[0]
    index = TemplateIndex.build(model, {i: toy[i] for i in ids}, cfg.torch_device())
    hits = [index.query(embed(model, toy[i].images[1:2], cfg.torch_device(), views[k, 1:2])[0], 3)[0][0] == i
            for k, i in enumerate(ids)]
    assert np.mean(hits) > 0.5  # chance is 1/16


def test_deformnet_training_lowers_the_chamfer_loss_on_its_pairs(toy):
    from deformgrasp.train.deform_training import PairBatcher, nearest_shapes
    from deformgrasp.train.deformnet import DeformNet, loss_fn

    cfg = load_config(dict(train_points=256, deform_start="none"))
    ids = sorted(i for i in toy if toy[i].split == "train")
    batcher = PairBatcher(toy, cfg, nearest_shapes(toy, ids, 2))
    batch = batcher.batch(ids[:8], np.random.default_rng(0), 256)
    torch.manual_seed(0)
    model = DeformNet()
    with torch.no_grad():
        before = float(loss_fn(model, *batch, cfg.lam)[1])
    after = _steps_then_chamfer(model, batch, cfg.lam)  # 20 steps gave a 20% drop on some toy draws
    assert after < 0.8 * before


def test_short_training_lowers_chamfer_on_held_out_shapes(toy):
    # Held-out targets (the toy's test split, never trained on) are paired with the same-family
    # training template FARTHEST from them, so there is something to deform; training pairs each
    # training shape with its near shapes and its family's other shapes (what retrieval may return).
    from deformgrasp.train.deform_training import shape_distances, train_deformnet

    cfg = load_config(dict(deform_epochs=30, batch_size=8, train_points=256, lr=2e-3, train_template_k=2,
                           deform_start="none", train_pairs="all"))  # the undeformed start: room to learn
    ids = sorted(toy)
    train_ids = [i for i in ids if toy[i].split == "train"]
    D = shape_distances(toy, ids)
    held = {}
    for t in (i for i in ids if toy[i].split == "test"):
        same = [j for j in train_ids if toy[j].category == toy[t].category]
        held[t] = max(same, key=lambda j: D[ids.index(t), ids.index(j)])
    family = {i: [j for j in train_ids if toy[j].category == toy[i].category and j != i] for i in train_ids}
    _, hist = train_deformnet(toy, cfg, log=lambda s: None, held_out=held, retrieved=family)
    assert hist[0]["epoch"] == 0 and hist[-1]["epoch"] == 30
    best = min(h["held_out_chamfer"] for h in hist[1:])
    assert best < 0.85 * hist[0]["held_out_chamfer"], [round(h["held_out_chamfer"], 5) for h in hist]


@pytest.mark.parametrize("head", ["free", "scale"])
def test_each_head_starts_at_the_identity_and_learns(toy, head):
    """The free field (the paper) and the scale-only head start undeformed and lower the Chamfer loss; the
    scale head's offsets are exactly a per-axis scaling of the lattice (an affine FFD)."""
    from deformgrasp.train.deform_training import PairBatcher, nearest_shapes
    from deformgrasp.train.deformnet import DeformNet, loss_fn, predict_offsets

    cfg = load_config(dict(train_points=256, head=head, deform_start="none"))
    ids = sorted(i for i in toy if toy[i].split == "train")
    batch = PairBatcher(toy, cfg, nearest_shapes(toy, ids, 2)).batch(ids[:8], np.random.default_rng(0), 256)
    torch.manual_seed(0)
    model = DeformNet(head=head)
    with torch.no_grad():
        assert float(predict_offsets(model, *batch[:4])[0].abs().max()) == 0.0
        before = float(loss_fn(model, *batch, cfg.lam)[1])
    assert _steps_then_chamfer(model, batch, cfg.lam) < 0.9 * before
    with torch.no_grad():
        off, local = predict_offsets(model, *batch[:4])
    if head == "scale":
        assert float(local.abs().max()) == 0.0
        unit = model.unit[None] * (batch[3][:, 1] - batch[3][:, 0])[:, None, None, None, :]
        ratio = off / unit  # one factor per axis and sample: the same at every control point
        assert torch.allclose(ratio, ratio[:, :1, :1, :1, :].expand_as(ratio), atol=1e-5)
    else:
        assert torch.equal(off, local)  # the free field is all local: the L1 term covers every offset


def test_silhouette_start_is_the_rigid_scale_fit_and_the_net_starts_there(toy):
    """With deform_start = silhouette, a pair's view features end with the log scale that the rigid_scale
    variant fits to that view (query.silhouette_scale: the query's mask and camera), and the untrained net's
    offsets are exactly that per-axis scaling of the lattice (silhouette.compose_offsets, a NumPy formula)."""
    from deformgrasp.train.deform_training import PairBatcher, nearest_shapes
    from deformgrasp.train.deformnet import START_DIM, build_model, predict_offsets
    from deformgrasp.train.query import query_of, silhouette_scale
    from deformgrasp.train.silhouette import compose_offsets

    cfg = load_config(dict(train_points=256, deform_start="silhouette", deform_start_views=1))
    ids = sorted(i for i in toy if toy[i].split == "train")
    batcher = PairBatcher(toy, cfg, nearest_shapes(toy, ids, 2))
    batch = batcher.batch(ids[:4], np.random.default_rng(0), 256)
    drawn = list(batcher.starts)  # (target, view, template), in the batch's order
    assert [t for t, _, _ in drawn] == ids[:4] and all(v == 0 for _, v, _ in drawn)
    torch.manual_seed(0)
    model = build_model(cfg)
    model.eval()
    with torch.no_grad():
        off, local = predict_offsets(model, *batch[:4])
    assert float(local.abs().max()) == 0.0
    for b, (t, v, s) in enumerate(drawn):
        d = silhouette_scale(toy[s], query_of(toy[t], v), cfg)
        ls = d.info["log_scale"]
        assert np.abs(ls).max() > 1e-3  # the fit moved: the check below is not the identity's
        np.testing.assert_allclose(batch[2][b, -START_DIM:].numpy(), ls, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(off[b].numpy(), d.offsets, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(d.offsets, compose_offsets(np.zeros_like(d.offsets), d.box, ls, np.zeros(3)),
                                   atol=1e-7)


@pytest.mark.parametrize("refine", [True, False])
def test_zero_net_deformed_equals_rigid_scale_with_and_without_the_test_time_refine(toy, refine):
    """The untrained net (output layers zero, silhouette start) IS rigid_scale, so the two evaluation variants
    (evaluation.query_deformations) must give equal offsets: with silhouette_refine both get the second fit
    on top, without it neither does. Each equals the NumPy per-axis scaling (silhouette.compose_offsets) of
    the log scales fitted (the refit's composed on the first's), and with the refine the refit moves the
    scale, so a rigid_scale fitted once could not pass."""
    from deformgrasp.train.deformnet import build_model
    from deformgrasp.train.evaluation import make_context, query_deformations
    from deformgrasp.train.query import query_of, silhouette_scale
    from deformgrasp.train.retrieval import RetrievalNet
    from deformgrasp.train.silhouette import compose_offsets

    cfg = load_config(dict(deform_start="silhouette", silhouette_refine=refine, variants=("deformed", "rigid_scale")))
    train = sorted(i for i in toy if toy[i].split == "train")
    torch.manual_seed(0)
    models = dict(deformnet=build_model(cfg).eval(), retrieval=RetrievalNet(cfg.embed_dim).eval())
    ctx = make_context(models, {i: toy[i] for i in train}, cfg, {})
    refit = []
    for t in sorted(i for i in toy if toy[i].split == "test")[:3]:
        s = next(j for j in train if toy[j].category == toy[t].category)
        q = query_of(toy[t], 0)
        made = query_deformations(ctx, q, [s])
        (_, dd), (_, dr) = made["deformed"], made["rigid_scale"]
        np.testing.assert_allclose(dd.offsets, dr.offsets, rtol=1e-4, atol=1e-6, err_msg=t)
        once = silhouette_scale(toy[s], q, cfg)
        zero = np.zeros_like(once.offsets)
        if refine:
            both = compose_offsets(compose_offsets(zero, once.box, once.info["log_scale"], np.zeros(3)), once.box,
                                   dr.info["log_scale"], np.zeros(3))
            refit.append(np.abs(dr.info["log_scale"]).max())
        else:
            both = compose_offsets(zero, once.box, once.info["log_scale"], np.zeros(3))
        np.testing.assert_allclose(dr.offsets, both, atol=1e-6, err_msg=t)
    if refine:
        assert max(refit) > 1e-3, refit  # the second fit moved: rigid_scale fitted once would differ


def test_family_pairs_keep_every_training_template_in_the_target_family(toy):
    """train_pairs = family: each target's templates (nearest by Chamfer and retrieved) are of its own family;
    with 2 library templates per family and k = 3, `all` must cross families for every target."""
    from deformgrasp.train.deform_training import training_candidates

    ids = sorted(i for i in toy if toy[i].split == "train")
    library = [i for c in sorted({toy[i].category for i in ids}) for i in [j for j in ids if toy[j].category == c][:2]]
    retrieved = {i: library[:3] for i in ids}  # retrieval's mistakes: other families' templates too
    for pairs in ("all", "family"):
        cfg = load_config(dict(train_pairs=pairs, train_template_k=3))
        cand = training_candidates(toy, cfg, library, retrieved)
        assert set(cand) == set(ids) and all(i not in c for i, c in cand.items())
        crossing = [i for i, c in cand.items() if any(toy[s].category != toy[i].category for s in c)]
        assert crossing == ([] if pairs == "family" else ids)
