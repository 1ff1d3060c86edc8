"""DeformNet: image + template voxels -> FFD control-point offsets that deform the template into the imaged shape.

Owns: the network, the loss (Chamfer(deformed template points, target points) + lam * sum |offset|_1,
both in units of the template's lattice-box longest side, so the loss does not depend on an
object's size), and its training loop.

Architecture: a 2D CNN encodes the query image (plus its camera: distance relative to the
template's size and the view angles, which a robot knows, since renders are framed to the
object and the image alone does not give its size); a 3D CNN encodes the template's 32^3
voxels down to a 4^3 grid of features, one cell per control point of the default lattice
(the "vector field in grid" of the paper); the image code is tiled onto that grid and 3D
convolutions decode one 3-vector per control point (resampled trilinearly for other lattice
sizes), added to a global per-axis scaling of the lattice predicted from the same code. Both
last layers start at zero, so training starts from the undeformed template.

Training pairs: each training shape is a target; its template is drawn at random among the
`train_template_k` other training shapes nearest to it by Chamfer distance (what retrieval
gives at test time, with its imperfection), and its image is one of its renders at random.
"""
from __future__ import annotations

import numpy as np

from . import require_torch
from .chamfer import chamfer
from .ffd import ffd, lattice_box
from .retrieval import ImageEncoder

torch = require_torch()
nn = torch.nn
F = torch.nn.functional
CAM_DIM = 5


class DeformNet(nn.Module):
    def __init__(self, lattice=(4, 4, 4), img_dim: int = 128, width: int = 16):
        super().__init__()
        self.lattice = tuple(lattice)
        self.img = ImageEncoder(img_dim, width)
        self.cam = nn.Sequential(nn.Linear(CAM_DIM, 32), nn.ReLU(inplace=True))
        w = width
        self.vox = nn.Sequential(  # 32^3 -> 16^3 -> 8^3 -> 4^3
            nn.Conv3d(1, w, 4, 2, 1), nn.BatchNorm3d(w), nn.ReLU(inplace=True),
            nn.Conv3d(w, 2 * w, 4, 2, 1), nn.BatchNorm3d(2 * w), nn.ReLU(inplace=True),
            nn.Conv3d(2 * w, 4 * w, 4, 2, 1), nn.BatchNorm3d(4 * w), nn.ReLU(inplace=True))
        self.head = nn.Sequential(
            nn.Conv3d(4 * w + img_dim + 32, 64, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv3d(64, 64, 3, padding=1), nn.ReLU(inplace=True), nn.Conv3d(64, 3, 1))
        # A global per-axis scale about the box centre: exact under FFD (an affine lattice), and the
        # main way members of a family differ, so the network has an easy path to it.
        self.scale = nn.Linear(img_dim + 32, 3)
        for layer in (self.head[-1], self.scale):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        u = [torch.linspace(0, 1, n) for n in self.lattice]
        self.register_buffer("unit", torch.stack(torch.meshgrid(*u, indexing="ij"), -1) - 0.5, persistent=False)

    def forward(self, image, voxels, cam):
        """image (B, 3, H, W), voxels (B, 1, n, n, n) float, cam (B, 5) -> (B, l, m, n, 3) offsets in box units."""
        v = self.vox(voxels)
        if tuple(v.shape[2:]) != self.lattice:
            v = F.interpolate(v, size=self.lattice, mode="trilinear", align_corners=True)
        code = torch.cat([self.img(image), self.cam(cam)], 1)
        affine = self.unit[None] * torch.expm1(self.scale(code))[:, None, None, None, :]
        grid = code[:, :, None, None, None].expand(-1, -1, *self.lattice)
        out = self.head(torch.cat([v, grid], 1))  # (B, 3, l, m, n)
        return affine + out.permute(0, 2, 3, 4, 1)


def template_box(obj, pad: float) -> np.ndarray:
    """(2, 3) lattice box of a template: its surface points and grasp contacts, padded."""
    g = obj.grasps
    pts = [obj.points] + [g[k] for k in ("contact_a", "contact_b") if k in g]
    return lattice_box(np.concatenate(pts), pad)


def box_scale(box):
    """box (B, 2, 3) tensor -> (B,) longest side, the unit of the loss."""
    return (box[:, 1] - box[:, 0]).max(1).values


def predict_offsets(model, image, voxels, cam, box):
    """Offsets in metres (B, l, m, n, 3): the network's box-unit output times each box's extent per axis."""
    out = model(image, voxels, cam)
    return out * (box[:, 1] - box[:, 0])[:, None, None, None, :], out


REF_POINTS = 1024  # the paper's training cloud size: the Chamfer term is a sum over this many points


def loss_fn(model, image, voxels, cam, box, tpl_points, tgt_points, lam: float):
    """(total, chamfer) batch means, in template-box units (lengths / the box's longest side L).

    total = CD_sum + lam * sum_i |dP_i|_1, as in the paper: CD_sum is PSGN's Chamfer summed over
    points (the mean over the cloud x REF_POINTS, so lam keeps its meaning at any train_points),
    and the L1 term is summed over all control points. `chamfer` is the per-point mean.
    """
    off, _ = predict_offsets(model, image, voxels, cam, box)
    deformed = ffd(tpl_points, off, box)
    L = box_scale(box)
    cd = chamfer(deformed / L[:, None, None], tgt_points / L[:, None, None])
    reg = (off.abs() / L[:, None, None, None, None]).sum(dim=(1, 2, 3, 4))
    return (REF_POINTS * cd + lam * reg).mean(), cd.mean()


def nearest_shapes(objects: dict, ids: list[str], k: int, n: int = 512, seed: int = 0) -> dict[str, list[str]]:
    """For each id, the k other ids nearest by Chamfer distance of n-point subsamples."""
    rng = np.random.default_rng(seed)
    P = torch.stack([torch.as_tensor(objects[i].points[rng.choice(len(objects[i].points), n)]) for i in ids])
    D = torch.zeros(len(ids), len(ids))
    with torch.no_grad():
        for a in range(len(ids)):
            D[a] = chamfer(P[a:a + 1].expand(len(ids), -1, -1), P)
    D.fill_diagonal_(float("inf"))
    order = torch.argsort(D, dim=1)[:, :k]
    return {ids[a]: [ids[int(b)] for b in order[a]] for a in range(len(ids))}


class PairBatcher:
    """Random (template, target image) training pairs as batches of tensors."""

    def __init__(self, objects: dict, cfg, candidates: dict[str, list[str]]):
        self.o, self.cfg, self.cand = objects, cfg, candidates
        self.boxes = {i: template_box(objects[i], cfg.box_pad) for i in objects}

    def batch(self, targets: list[str], rng: np.random.Generator, n_points: int):
        from .data import camera_features, image_tensor

        imgs, vox, cams, boxes, tp, gp = [], [], [], [], [], []
        for t in targets:
            s = self.cand[t][int(rng.integers(len(self.cand[t])))]
            T, S = self.o[t], self.o[s]
            v = int(rng.integers(len(T.images)))
            box = self.boxes[s]
            imgs.append(T.images[v])
            cams.append(camera_features(T.cameras[v], float((box[1] - box[0]).max())))
            vox.append(S.voxels)
            boxes.append(box)
            tp.append(S.points[rng.choice(len(S.points), n_points)])
            gp.append(T.points[rng.choice(len(T.points), n_points)])
        dev = self.cfg.torch_device()
        return (image_tensor(np.stack(imgs)).to(dev), torch.as_tensor(np.stack(vox), dtype=torch.float32)[:, None].to(dev),
                torch.stack(cams).to(dev), torch.as_tensor(np.stack(boxes)).to(dev),
                torch.as_tensor(np.stack(tp)).to(dev), torch.as_tensor(np.stack(gp)).to(dev))


def train_deformnet(objects: dict, cfg, log=print, held_out: dict | None = None):
    """Train on `objects` (the training split). Returns (model, history: list of dict(epoch, train, held_out)).

    held_out : optional {target_id: template_id} pairs (objects must hold both) scored each epoch.
    """
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    ids = sorted(objects)
    train_ids = [i for i in ids if objects[i].split == "train"]
    cand = nearest_shapes(objects, train_ids, max(1, min(cfg.train_template_k, len(train_ids) - 1)), seed=cfg.seed)
    if held_out:
        cand.update({t: [s] for t, s in held_out.items()})
    batcher = PairBatcher(objects, cfg, cand)
    dev = cfg.torch_device()
    model = DeformNet(cfg.lattice).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    drop = int(round(cfg.lr_drop_at * cfg.deform_epochs))
    history = []
    if held_out:  # epoch 0: the undeformed templates (the last layer starts at zero)
        history.append(dict(epoch=0, held_out_chamfer=held_out_chamfer(model, batcher, list(held_out), cfg)))
    for epoch in range(cfg.deform_epochs):
        if epoch == drop:
            for gr in opt.param_groups:
                gr["lr"] = cfg.lr_final
        model.train()
        order = rng.permutation(train_ids)
        tot, n = 0.0, 0
        for lo in range(0, len(order), cfg.batch_size):
            chunk = list(order[lo:lo + cfg.batch_size])
            if len(chunk) < 2:  # BatchNorm needs two
                continue
            loss, cd = loss_fn(model, *batcher.batch(chunk, rng, cfg.train_points), cfg.lam)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot, n = tot + cd.item(), n + 1
        rec = dict(epoch=epoch + 1, train_chamfer=tot / max(n, 1))
        if held_out:
            rec["held_out_chamfer"] = held_out_chamfer(model, batcher, list(held_out), cfg)
        history.append(rec)
        log(f"deformnet epoch {epoch + 1}/{cfg.deform_epochs}: " + ", ".join(f"{k} {v:.5f}" for k, v in rec.items() if k != "epoch"))
    return model.eval(), history


@torch.no_grad()
def held_out_chamfer(model, batcher: PairBatcher, targets: list[str], cfg) -> float:
    """Mean Chamfer (box units) of deformed templates on the given targets, view 0, fixed points."""
    model.eval()
    rng = np.random.default_rng(1234)
    _, cd = loss_fn(model, *batcher.batch(targets, rng, cfg.train_points), 0.0)
    model.train()
    return float(cd)
