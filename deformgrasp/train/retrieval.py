"""Shape template retrieval: an image embedding trained with the lifted structured loss.

Owns: the 2D CNN embedding, the smoothed lifted-structure loss (Oh Song et al. 2016; the
paper's "smoothed triplet loss"), training it with renders of one shape as positives and
renders of every other shape as negatives, and the K-nearest-template query.

At query time the K nearest templates (by distance between L2-normalised embeddings; a
template's embedding is the normalised mean over its views) are returned and the NEAREST is
used (`pick="nearest"`, the default). The paper picks one of the K at random; that only adds
variance at test time, and its benefit, robustness of DeformNet to imperfect templates, is
kept by training DeformNet on random picks among near templates (see deformnet.py).
`pick="random"` reproduces the paper, seeded by the query's id.
"""
from __future__ import annotations

import numpy as np

from . import require_torch

torch = require_torch()
nn = torch.nn
F = torch.nn.functional


class ImageEncoder(nn.Module):
    """(B, 3, H, W) in [-1, 1] -> (B, dim) features; four stride-2 conv blocks and a linear layer."""

    def __init__(self, dim: int = 64, width: int = 16):
        super().__init__()
        c = [3, width, 2 * width, 4 * width, 4 * width]
        layers = []
        for a, b in zip(c[:-1], c[1:]):
            layers += [nn.Conv2d(a, b, 3, stride=2, padding=1), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
        self.conv = nn.Sequential(*layers)
        self.fc = nn.Linear(c[-1] * 2, dim)

    def forward(self, x):
        h = self.conv(x)
        h = torch.cat([h.mean(dim=(2, 3)), h.amax(dim=(2, 3))], 1)
        return self.fc(h)


def lifted_structure_loss(emb, labels, margin: float = 1.0):
    """Smoothed lifted structured loss (Oh Song et al. 2016, eq. 4).

    emb : (B, d) embeddings, labels : (B,) int shape ids. For every positive pair (i, j):
    J_ij = log(sum_{k neg of i} exp(margin - D_ik) + sum_{l neg of j} exp(margin - D_jl)) + D_ij,
    loss = 1 / (2 |P|) sum max(J_ij, 0)^2, with D the Euclidean distance.
    """
    d = torch.cdist(emb, emb).clamp_min(1e-12)
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(len(labels), dtype=torch.bool, device=emb.device)
    pos = same & ~eye
    neg_exp = torch.where(~same, torch.exp(margin - d), torch.zeros_like(d)).sum(1)  # (B,)
    i, j = torch.nonzero(torch.triu(pos, 1), as_tuple=True)
    if len(i) == 0:
        return emb.sum() * 0.0
    J = torch.log(neg_exp[i] + neg_exp[j] + 1e-12) + d[i, j]
    return (F.relu(J) ** 2).sum() / (2 * len(i))


def train_embedding(images: np.ndarray, cfg, log=print):
    """Fit the embedding on (S, V, H, W, 3) uint8 renders of S shapes, V views each.

    Batches hold `retrieval_shapes_per_batch` shapes with all their views. Returns (model, losses per epoch).
    """
    from .data import image_tensor

    dev = cfg.torch_device()
    g = torch.Generator().manual_seed(cfg.seed)
    model = ImageEncoder(cfg.embed_dim).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.retrieval_lr)
    S, V = images.shape[:2]
    x_all = image_tensor(images)  # (S, V, 3, H, W)
    losses = []
    per = max(2, min(cfg.retrieval_shapes_per_batch, S))
    for epoch in range(cfg.retrieval_epochs):
        model.train()
        order = torch.randperm(S, generator=g)
        total, n = 0.0, 0
        for lo in range(0, S - 1, per):
            idx = order[lo:lo + per]
            if len(idx) < 2:
                continue
            x = augment(x_all[idx].flatten(0, 1), g).to(dev)
            y = idx.repeat_interleave(V).to(dev)
            loss = lifted_structure_loss(model(x), y, cfg.margin)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, n = total + loss.item(), n + 1
        losses.append(total / max(n, 1))
        log(f"retrieval epoch {epoch + 1}/{cfg.retrieval_epochs}: lifted-structure loss {losses[-1]:.4f}")
    return model.eval(), losses


def augment(x, g):
    """Small photometric jitter and horizontal shifts; x (B, 3, H, W) in [-1, 1]."""
    b = x.shape[0]
    gain = 1 + 0.1 * (torch.rand(b, 1, 1, 1, generator=g) - 0.5)
    shift = int(torch.randint(-2, 3, (1,), generator=g))
    return torch.roll(x * gain, shifts=shift, dims=3).clamp(-1, 1)


@torch.no_grad()
def embed(model, images: np.ndarray, device, batch: int = 256) -> np.ndarray:
    """(n, H, W, 3) uint8 -> (n, d) L2-normalised float32 embeddings."""
    from .data import image_tensor

    model.eval()
    out = []
    for lo in range(0, len(images), batch):
        e = model(image_tensor(images[lo:lo + batch]).to(device))
        out.append(F.normalize(e, dim=1).cpu())
    return torch.cat(out).numpy()


class TemplateIndex:
    """Templates' embeddings (the normalised mean over each template's views) and the K-nearest query."""

    def __init__(self, ids: list[str], embeddings: np.ndarray):
        self.ids = list(ids)
        e = np.asarray(embeddings, np.float32)
        self.emb = e / np.linalg.norm(e, axis=1, keepdims=True).clip(1e-12)

    @classmethod
    def build(cls, model, templates: dict, device) -> "TemplateIndex":
        ids = sorted(templates)
        embs = [embed(model, templates[i].images, device).mean(0) for i in ids]
        return cls(ids, np.stack(embs))

    def query(self, query_emb: np.ndarray, k: int, exclude: str | None = None):
        """query_emb (d,) -> (ids of the k nearest, their distances), nearest first."""
        d = np.linalg.norm(self.emb - query_emb[None], axis=1)
        order = [i for i in np.argsort(d, kind="stable") if self.ids[i] != exclude][:k]
        return [self.ids[i] for i in order], d[order]

    def pick(self, query_emb: np.ndarray, k: int, how: str = "nearest", seed_key: str = "", exclude=None) -> str:
        ids, _ = self.query(query_emb, k, exclude)
        if how == "nearest":
            return ids[0]
        from ..pipeline.hashing import object_seed

        return ids[int(np.random.default_rng(object_seed(0, "retrieval", seed_key)).integers(len(ids)))]
