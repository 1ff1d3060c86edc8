"""DeformNet: image + template voxels -> FFD control-point offsets that deform the template into the imaged shape.

Owns: the network, the loss (Chamfer(deformed template points, target points) + lam * sum |local offset|_1,
both in units of the template's lattice-box longest side, so the loss does not depend on an
object's size), and its training loop.

Architecture (see DeformNet): the query view is a 2D CNN code of the image plus an MLP of its
camera (distance relative to the template's size, view angles: a robot knows them) and of its
silhouette measured in metres at that distance (data.silhouette_features: renders are framed to
the object, so the image alone does not give its size). The template is a 3D CNN code of its
32^3 voxels (the 4^3 cell grid flattened, one cell per control point of the default lattice)
and its box's aspect. One small MLP maps both to a per-axis scaling of the lattice about the box
centre (an affine lattice: exact under FFD) plus a residual offset field spanned by `modes`
learned lattice modes. The output layers start at zero, so training starts from the undeformed
template. The model is deliberately low-dimensional: ~130 training shapes do not support a free
4x4x4x3 field per shape (the earlier fully convolutional head did not generalise).

Training pairs: each training shape is a target; its template is drawn at random among the
`train_template_k` other training shapes nearest to it by Chamfer distance and the templates
retrieval returns for its views (what it will meet at test time, with retrieval's mistakes), and
its image is one of its renders at random (photometric jitter). Adam with cosine decay; the epoch
with the lowest Chamfer on validation objects (with their retrieved templates) is kept.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from . import require_torch
from .chamfer import chamfer
from .data import DEFAULT_FOV_DEG, camera_features, image_tensor, mask_from_rgb, silhouette_features
from .ffd import ffd, lattice_box
from .retrieval import ImageEncoder

torch = require_torch()
nn = torch.nn
F = torch.nn.functional
CAM_DIM = 5


class DeformNet(nn.Module):
    """(image, view features, template voxels, template box) -> (B, l, m, n, 3) lattice offsets in box units.

    offsets = unit_ijk * expm1(log_scale) + local_ijk: a per-axis scaling of the template about its
    box centre (exact under FFD, and the main way members of a family differ) plus a residual
    field over the control points. Both come from one low-dimensional code of the query view
    (a 2D CNN on the image; an MLP on the camera and silhouette features, see `view_features`)
    and of the template (a 3D CNN over its 32^3 voxels whose 4^3 grid of cells is flattened,
    so it knows where the template's parts are, and its box's log extents). The residual is a
    linear map of a `modes`-dimensional bottleneck: a learned basis of a few lattice
    deformation modes (low-dimensional, so ~100 training shapes are enough). Both output
    layers start at zero, so training starts from the undeformed template.
    """

    def __init__(self, lattice=(4, 4, 4), img_dim: int = 64, width: int = 16, hidden: int = 128, modes: int = 16,
                 dropout: float = 0.1):
        super().__init__()
        self.lattice = tuple(lattice)
        self.img = ImageEncoder(img_dim, width)
        self.view = nn.Sequential(nn.Linear(VIEW_DIM + 3, 64), nn.ReLU(inplace=True), nn.Linear(64, 64),
                                  nn.ReLU(inplace=True))
        w = width
        self.vox = nn.Sequential(  # 32^3 -> 16^3 -> 8^3 -> 4^3
            nn.Conv3d(1, w, 4, 2, 1), nn.BatchNorm3d(w), nn.ReLU(inplace=True),
            nn.Conv3d(w, 2 * w, 4, 2, 1), nn.BatchNorm3d(2 * w), nn.ReLU(inplace=True),
            nn.Conv3d(2 * w, 2 * w, 4, 2, 1), nn.BatchNorm3d(2 * w), nn.ReLU(inplace=True))
        self.vox_fc = nn.Sequential(nn.Flatten(), nn.Linear(2 * w * 64, 64), nn.ReLU(inplace=True))
        self.trunk = nn.Sequential(nn.Linear(img_dim + 64 + 64, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                   nn.Linear(hidden, hidden), nn.ReLU(inplace=True))
        self.scale = nn.Linear(hidden, 3)
        self.modes = nn.Linear(hidden, modes)
        self.basis = nn.Linear(modes, int(np.prod(self.lattice)) * 3, bias=False)
        for layer in (self.scale, self.modes):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        u = [torch.linspace(0, 1, n) for n in self.lattice]
        self.register_buffer("unit", torch.stack(torch.meshgrid(*u, indexing="ij"), -1) - 0.5, persistent=False)

    def forward(self, image, voxels, view, box):
        """image (B, 3, H, W), voxels (B, 1, 32, 32, 32), view (B, VIEW_DIM), box (B, 2, 3) metres.

        Returns (offsets (B, l, m, n, 3) in box units, local part of them (same shape)).
        """
        if tuple(voxels.shape[2:]) != (32, 32, 32):
            voxels = F.interpolate(voxels, size=(32, 32, 32), mode="trilinear", align_corners=False)
        ext = torch.log((box[:, 1] - box[:, 0]).clamp_min(1e-6) / box_scale(box)[:, None])  # template aspect
        h = self.trunk(torch.cat([self.img(image), self.view(torch.cat([view, ext], 1)),
                                  self.vox_fc(self.vox(voxels))], 1))
        affine = self.unit[None] * torch.expm1(self.scale(h).clamp(-1.5, 1.5))[:, None, None, None, :]
        local = self.basis(self.modes(h)).view(-1, *self.lattice, 3)
        return affine + local, local


VIEW_DIM = CAM_DIM + 5


def view_features(camera, silhouette, template_size):
    """(..., 3) camera, (..., 5) silhouette (data.silhouette_features), template size (m) -> (..., VIEW_DIM).

    Lengths are relative to the template's size: log(distance / size) and the view angles
    (data.camera_features), log(silhouette width, height, sqrt(area) / size) and its centroid / size.
    """

    cam = camera_features(camera, template_size)
    sil = torch.as_tensor(np.asarray(silhouette, np.float32))
    s = torch.as_tensor(np.asarray(template_size, np.float32))
    rel = torch.log(sil[..., :3].clamp_min(1e-6) / s[..., None] if s.dim() else sil[..., :3].clamp_min(1e-6) / s)
    cen = sil[..., 3:5] / (s[..., None] if s.dim() else s)
    return torch.cat([cam, rel, cen], -1)


def template_box(obj, pad: float) -> np.ndarray:
    """(2, 3) lattice box of a template: its surface points and grasp contacts, padded."""
    g = obj.grasps
    pts = [obj.points] + [g[k] for k in ("contact_a", "contact_b") if k in g]
    return lattice_box(np.concatenate(pts), pad)


def box_scale(box):
    """box (B, 2, 3) tensor -> (B,) longest side, the unit of the loss."""
    return (box[:, 1] - box[:, 0]).max(1).values


def predict_offsets(model, image, voxels, view, box):
    """Offsets in metres (B, l, m, n, 3), and the local (non-affine) part, both the network's box-unit
    output times each box's extent per axis."""
    out, local = model(image, voxels, view, box)
    ext = (box[:, 1] - box[:, 0])[:, None, None, None, :]
    return out * ext, local * ext


REF_POINTS = 1024  # the paper's training cloud size: the Chamfer term is a sum over this many points


def loss_fn(model, image, voxels, view, box, tpl_points, tgt_points, lam: float):
    """(total, chamfer) batch means, in template-box units (lengths / the box's longest side L).

    total = CD_sum + lam * sum_i |dP_i|_1, as in the paper: CD_sum is PSGN's Chamfer summed over
    points (the mean over the cloud x REF_POINTS, so lam keeps its meaning at any train_points),
    and the L1 term is summed over all control points of the LOCAL offsets (the per-axis scaling
    is not penalised: it is the expected way a family's members differ). `chamfer` is the per-point mean.
    """
    off, local = predict_offsets(model, image, voxels, view, box)
    deformed = ffd(tpl_points, off, box)
    L = box_scale(box)
    cd = chamfer(deformed / L[:, None, None], tgt_points / L[:, None, None])
    reg = (local.abs() / L[:, None, None, None, None]).sum(dim=(1, 2, 3, 4))
    return (REF_POINTS * cd + lam * reg).mean(), cd.mean()


def shape_distances(objects: dict, ids: list[str], n: int = 512, seed: int = 0) -> np.ndarray:
    """(len(ids), len(ids)) Chamfer distances (m^2, object frames) of n-point subsamples."""
    rng = np.random.default_rng(seed)
    P = torch.stack([torch.as_tensor(objects[i].points[rng.choice(len(objects[i].points), n)]) for i in ids])
    D = torch.zeros(len(ids), len(ids))
    with torch.no_grad():
        for a in range(len(ids)):
            D[a] = chamfer(P[a:a + 1].expand(len(ids), -1, -1), P)
    return D.numpy()


def nearest_shapes(objects: dict, ids: list[str], k: int, n: int = 512, seed: int = 0) -> dict[str, list[str]]:
    """For each id, the k other ids nearest by Chamfer distance of n-point subsamples."""
    D = torch.as_tensor(shape_distances(objects, ids, n, seed))
    D.fill_diagonal_(float("inf"))
    order = torch.argsort(D, dim=1)[:, :k]
    return {ids[a]: [ids[int(b)] for b in order[a]] for a in range(len(ids))}


class PairBatcher:
    """Random (template, target image) training pairs as batches of tensors."""

    def __init__(self, objects: dict, cfg, candidates: dict[str, list[str]]):
        self.o, self.cfg, self.cand = objects, cfg, candidates
        self.boxes = {i: template_box(objects[i], cfg.box_pad) for i in objects}

    def batch(self, targets: list[str], rng: np.random.Generator, n_points: int, view: int | None = None,
              augment: bool = False):
        """Tensors (image, voxels, view features, box, template points, target points) for `targets`.

        view : the target's render used (None: one at random per target). augment: photometric jitter.
        """

        imgs, vox, views, boxes, tp, gp = [], [], [], [], [], []
        for t in targets:
            s = self.cand[t][int(rng.integers(len(self.cand[t])))]
            T, S = self.o[t], self.o[s]
            v = int(rng.integers(len(T.images))) if view is None else min(view, len(T.images) - 1)
            box = self.boxes[s]
            imgs.append(T.images[v])
            views.append(view_features(T.cameras[v], _sil(T, v), float((box[1] - box[0]).max())))
            vox.append(S.voxels)
            boxes.append(box)
            tp.append(S.points[rng.choice(len(S.points), n_points)])
            gp.append(T.points[rng.choice(len(T.points), n_points)])
        dev = self.cfg.torch_device()
        x = image_tensor(np.stack(imgs))
        if augment:
            g = torch.Generator().manual_seed(int(rng.integers(1 << 31)))
            gain = 1 + 0.2 * (torch.rand(len(x), 1, 1, 1, generator=g) - 0.5)
            bias = 0.1 * (torch.rand(len(x), 3, 1, 1, generator=g) - 0.5)
            x = (x * gain + bias).clamp(-1, 1)
        return (x.to(dev), torch.as_tensor(np.stack(vox), dtype=torch.float32)[:, None].to(dev),
                torch.stack(views).to(dev), torch.as_tensor(np.stack(boxes)).to(dev),
                torch.as_tensor(np.stack(tp)).to(dev), torch.as_tensor(np.stack(gp)).to(dev))


def _sil(obj, v: int) -> np.ndarray:
    """Silhouette features of view v of obj (from the RGB against its background when the table had no mask)."""
    if obj.silhouettes is not None:
        return obj.silhouettes[v]

    m = mask_from_rgb(obj.images[v])
    return silhouette_features(m, 0.5 * max(m.shape) / np.tan(np.radians(DEFAULT_FOV_DEG) / 2), obj.cameras[v][0])


def build_model(cfg) -> "DeformNet":
    return DeformNet(cfg.lattice, modes=cfg.modes, dropout=cfg.dropout)


def train_deformnet(objects: dict, cfg, log=print, held_out: dict | None = None,
                    retrieved: dict[str, list[str]] | None = None):
    """Train on the training split of `objects`. Returns (model, history: list of dict(epoch, train, held_out)).

    Each training target's templates: its `train_template_k` nearest other training shapes by
    Chamfer distance, plus `retrieved[target]` (the templates retrieval returns for its views,
    itself excluded), so DeformNet learns on the template mistakes it will see at test time.

    held_out : optional {target_id: template_id} pairs (objects must hold both; use validation
    objects, never test ones) scored each epoch on the target's view 0; the returned model is
    the epoch with the lowest held-out Chamfer (the last epoch when there is no held-out set).
    Learning rate: Adam at cfg.lr, cosine decay to cfg.lr_final.
    """

    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    ids = sorted(objects)
    train_ids = [i for i in ids if objects[i].split == "train"]
    cand = nearest_shapes(objects, train_ids, max(1, min(cfg.train_template_k, len(train_ids) - 1)), seed=cfg.seed)
    for t, extra in (retrieved or {}).items():
        if t in cand:
            cand[t] = sorted(set(cand[t]) | {s for s in extra if s != t and s in objects})
    if held_out:
        cand.update({t: [s] for t, s in held_out.items()})
    batcher = PairBatcher(objects, cfg, cand)
    dev = cfg.torch_device()
    model = build_model(cfg).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history = []
    best = (float("inf"), None, 0)
    if held_out:  # epoch 0: the undeformed templates (the output layers start at zero)
        h0 = held_out_chamfer(model, batcher, list(held_out), cfg)
        history.append(dict(epoch=0, held_out_chamfer=h0))
    steps = max(1, cfg.deform_epochs)
    for epoch in range(cfg.deform_epochs):
        lr = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * epoch / steps))
        for gr in opt.param_groups:
            gr["lr"] = lr
        model.train()
        order = rng.permutation(train_ids)
        tot, n = 0.0, 0
        for lo in range(0, len(order), cfg.batch_size):
            chunk = list(order[lo:lo + cfg.batch_size])
            if len(chunk) < 2:  # BatchNorm needs two
                continue
            loss, cd = loss_fn(model, *batcher.batch(chunk, rng, cfg.train_points, augment=True), cfg.lam)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot, n = tot + cd.item(), n + 1
        rec = dict(epoch=epoch + 1, train_chamfer=tot / max(n, 1))
        if held_out:
            rec["held_out_chamfer"] = held_out_chamfer(model, batcher, list(held_out), cfg)
            if rec["held_out_chamfer"] < best[0]:
                best = (rec["held_out_chamfer"], copy.deepcopy(model.state_dict()), epoch + 1)
        history.append(rec)
        log(f"deformnet epoch {epoch + 1}/{cfg.deform_epochs}: " + ", ".join(f"{k} {v:.5f}" for k, v in rec.items() if k != "epoch"))
    if best[1] is not None:
        model.load_state_dict(best[1])
        log(f"deformnet: keeping epoch {best[2]} (lowest held-out Chamfer {best[0]:.5f})")
    return model.eval(), history


HELD_OUT_POINTS = 1024


@torch.no_grad()
def held_out_chamfer(model, batcher: PairBatcher, targets: list[str], cfg) -> float:
    """Mean Chamfer (box units) of deformed templates on the given targets, view 0, fixed points
    (HELD_OUT_POINTS of them, at least train_points: inference only, so the figure is not noisy)."""
    model.eval()
    rng = np.random.default_rng(1234)
    vals = []
    n = max(cfg.train_points, HELD_OUT_POINTS)
    for lo in range(0, len(targets), 64):
        chunk = targets[lo:lo + 64]
        _, cd = loss_fn(model, *batcher.batch(chunk, rng, n, view=0), 0.0)
        vals.append(float(cd) * len(chunk))
    model.train()
    return sum(vals) / len(targets)
