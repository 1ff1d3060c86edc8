"""Shape template retrieval: an image embedding trained with the lifted structured loss.

Owns: the embedding (a 2D CNN of the render plus an MLP of its camera and metric silhouette
measures), the smoothed lifted-structure loss (Oh Song et al. 2016; the paper's "smoothed
triplet loss"), training it with renders of one shape as positives and renders of every other
shape as negatives, and the K-nearest-template query. Instance discrimination alone says nothing
about WHICH other shape a new one resembles, so training adds a shape-similarity term
(`shape_similarity_loss`): the embedding's neighbour distribution is pulled toward the one the
training shapes' Chamfer distances give, which is what recall@K measures.

At query time the K nearest templates of the library (by distance between L2-normalised
embeddings; a template's embedding is the normalised mean over its views) are returned; which
one is used (the nearest, or the paper's random one of the K) is query.pick, and the evaluation
measures both.
"""
from __future__ import annotations

import numpy as np

from . import require_torch
from .data import VIEW_FEATURES, absolute_view_features, image_tensor, object_silhouettes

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


class RetrievalNet(nn.Module):
    """(image (B, 3, H, W), view features (B, VIEW_FEATURES) or None) -> (B, dim) embedding.

    The image CNN plus a small MLP of the view's camera and silhouette measures in metres
    (data.absolute_view_features): renders are framed to the object, so the image alone does not
    tell a 0.25 m knife from a 0.3 m one; image + camera does.
    """

    def __init__(self, dim: int = 64, width: int = 16):
        super().__init__()

        self.img = ImageEncoder(2 * dim, width)
        self.view = nn.Sequential(nn.Linear(VIEW_FEATURES, 32), nn.ReLU(inplace=True))
        self.fc = nn.Sequential(nn.ReLU(inplace=True), nn.Linear(2 * dim + 32, dim))
        self.n_view = VIEW_FEATURES

    def forward(self, x, views=None):
        if views is None:
            views = torch.zeros(len(x), self.n_view, device=x.device)
        return self.fc(torch.cat([self.img(x), self.view(views)], 1))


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


def shape_similarity_loss(emb, labels, shape_dist, tau: float, temp: float = 0.1):
    """KL(P || Q) between where shape distances and embedding distances send each sample.

    emb (B, d) embeddings (normalised inside), labels (B,) shape index, shape_dist (S, S) tensor of
    Chamfer distances between shapes. For each sample i, over the samples j of OTHER shapes,
    P_ij ~ exp(-shape_dist / tau) and Q_ij ~ exp(-|e_i - e_j|^2 / temp): nearest shapes by geometry
    become nearest in the embedding, which is what template retrieval needs of it.
    """
    e = F.normalize(emb, dim=1)
    d2 = torch.cdist(e, e) ** 2
    other = labels[:, None] != labels[None, :]
    big = torch.finfo(e.dtype).max / 4
    logp = F.log_softmax(torch.where(other, -shape_dist[labels][:, labels] / tau, -big), 1)
    logq = F.log_softmax(torch.where(other, -d2 / temp, -big), 1)
    p = logp.exp()
    return (torch.where(other, p * (logp - logq), torch.zeros_like(p))).sum(1).mean()


def train_embedding(images: np.ndarray, cfg, log=print, views: np.ndarray | None = None,
                    shape_dist: np.ndarray | None = None):
    """Fit the embedding on (S, V, H, W, 3) uint8 renders of S shapes, V views each.

    views : optional (S, V, VIEW_FEATURES) data.absolute_view_features of those renders (zeros when None).
    shape_dist : optional (S, S) Chamfer distances between the shapes: adds cfg.retrieval_shape_weight x
      shape_similarity_loss (its tau: the median nearest-neighbour distance) to the lifted-structure loss.
    Batches hold `retrieval_shapes_per_batch` shapes with `retrieval_views_per_shape` of their views,
    drawn at random each epoch. Returns (model, losses per epoch).
    """

    dev = cfg.torch_device()
    g = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = RetrievalNet(cfg.embed_dim).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.retrieval_lr)
    S, V = images.shape[:2]
    x_all = image_tensor(images)  # (S, V, 3, H, W)
    v_all = (torch.zeros(S, V, VIEW_FEATURES) if views is None else torch.as_tensor(np.asarray(views, np.float32)))
    losses = []
    per = max(2, min(cfg.retrieval_shapes_per_batch, S))
    nv = max(2, min(cfg.retrieval_views_per_shape, V))
    sd = None
    if shape_dist is not None and cfg.retrieval_shape_weight > 0:
        sd = torch.as_tensor(np.asarray(shape_dist, np.float32)).to(dev)
        nn_d = torch.where(torch.eye(S, dtype=torch.bool, device=dev), torch.full_like(sd, float("inf")), sd).min(1).values
        tau = float(nn_d.median().clamp_min(1e-12))
    for epoch in range(cfg.retrieval_epochs):
        model.train()
        order = torch.randperm(S, generator=g)
        total, n = 0.0, 0
        for lo in range(0, S - 1, per):
            idx = order[lo:lo + per]
            if len(idx) < 2:
                continue
            pick = torch.stack([torch.randperm(V, generator=g)[:nv] for _ in idx])  # (b, nv)
            x = augment(x_all[idx[:, None], pick].flatten(0, 1), g).to(dev)
            vf = v_all[idx[:, None], pick].flatten(0, 1).to(dev)
            y = idx.repeat_interleave(nv).to(dev)
            e = model(x, vf)
            loss = lifted_structure_loss(e, y, cfg.margin)
            if sd is not None:
                loss = loss + cfg.retrieval_shape_weight * shape_similarity_loss(e, y, sd, tau)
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
def embed(model, images: np.ndarray, device, views: np.ndarray | None = None, batch: int = 256) -> np.ndarray:
    """(n, H, W, 3) uint8 [and (n, VIEW_FEATURES) view features] -> (n, d) L2-normalised float32 embeddings."""

    model.eval()
    out = []
    for lo in range(0, len(images), batch):
        x = image_tensor(images[lo:lo + batch]).to(device)
        if isinstance(model, RetrievalNet):
            vf = None if views is None else torch.as_tensor(np.asarray(views[lo:lo + batch], np.float32)).to(device)
            e = model(x, vf)
        else:
            e = model(x)
        out.append(F.normalize(e, dim=1).cpu())
    return torch.cat(out).numpy()


def object_views(obj) -> np.ndarray:
    """(views, VIEW_FEATURES) retrieval view features of an ObjectData's renders."""

    return absolute_view_features(obj.cameras, object_silhouettes(obj))


class TemplateIndex:
    """Templates' embeddings (the normalised mean over each template's views) and the K-nearest query."""

    def __init__(self, ids: list[str], embeddings: np.ndarray):
        self.ids = list(ids)
        e = np.asarray(embeddings, np.float32)
        self.emb = e / np.linalg.norm(e, axis=1, keepdims=True).clip(1e-12)

    @classmethod
    def build(cls, model, templates: dict, device) -> "TemplateIndex":
        ids = sorted(templates)
        embs = [embed(model, templates[i].images, device, object_views(templates[i])).mean(0) for i in ids]
        return cls(ids, np.stack(embs))

    def query(self, query_emb: np.ndarray, k: int, exclude: str | None = None):
        """query_emb (d,) -> (ids of the k nearest, their distances), nearest first."""
        d = np.linalg.norm(self.emb - query_emb[None], axis=1)
        order = [i for i in np.argsort(d, kind="stable") if self.ids[i] != exclude][:k]
        return [self.ids[i] for i in order], d[order]
