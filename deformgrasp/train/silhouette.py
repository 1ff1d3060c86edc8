"""Test-time silhouette refinement: fit a per-axis scale and translation of the deformed lattice to the query mask.

Owns: projecting the deformed template's surface points with the query view's known camera
(OpenCV K and world(object)-to-camera T, geometry.camera conventions) and fitting, with a few
dozen Adam steps, a per-axis scale s (about the lattice box centre c) and a translation t
applied on top of DeformNet's deformation, so that the projected points match the query
image's object mask:

    q' = c + s * (ffd(p, offsets, box) - c) + t

Objective (pixels, divided by the mask's size sqrt(area) so that it does not depend on the
image's scale): a 2D Chamfer of the deformed template MESH's silhouette outline and the
mask's outline, both directions — the outline candidates are the mesh's contour generator
edges (one adjacent face towards the camera, one away; chosen anew each step, sampled about
every pixel), contour -> mask is the distance transform of the mask's outside sampled at
each contour point (zero inside, so contours hidden inside the silhouette cost nothing),
mask -> contour the distance of each sub-pixel outline point of the mask to the nearest
contour point — squared and averaged, plus a quadratic pull towards the network's
prediction (log s = 0, t = 0, t in units of the box's longest side): one silhouette does not
see every axis (a knife's thickness, a translation along the optical axis), and the prior
keeps what it cannot see where DeformNet put it.

The result is again FFD offsets (the composition is exact: scaling and translating every
control point scales and translates every point the lattice moves), so grasp contacts follow
the refined deformation with the same `ffd` call as before. Inputs at test time: the query
view's mask, K and T, and the template; never the target's shape.
"""
from __future__ import annotations

import numpy as np

from . import require_torch
from .ffd import ffd

torch = require_torch()


def mask_contour(mask: np.ndarray) -> np.ndarray:
    """(n, 2) float64 (u, v) points of the mask's outline at sub-pixel precision: the 0.5 level of the mask
    (skimage find_contours, the image padded so that outlines touching its border close), i.e. halfway
    between inside and outside pixel centres, where the rasterised silhouette's edge lies on average."""
    from skimage.measure import find_contours

    m = np.pad(np.asarray(mask, np.float64), 1)
    cs = find_contours(m, 0.5)
    if not cs:
        return np.zeros((0, 2))
    rc = np.concatenate(cs) - 1.0
    return np.ascontiguousarray(rc[:, ::-1])


def outside_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: distance in pixels from each pixel to the nearest mask pixel (0 inside the mask)."""
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(~np.asarray(mask, bool)).astype(np.float32)


def _sample(img, uv):
    """Bilinear samples of img (H, W) tensor at uv (n, 2) pixel coordinates (pixel centres at integers),
    clamped to the border; outside the image the distance keeps growing linearly with the overshoot."""
    H, W = img.shape
    u = uv[:, 0].clamp(0, W - 1)
    v = uv[:, 1].clamp(0, H - 1)
    over = (uv[:, 0] - u).abs() + (uv[:, 1] - v).abs()
    u0 = u.detach().floor().clamp(0, W - 2).long()
    v0 = v.detach().floor().clamp(0, H - 2).long()
    fu, fv = u - u0, v - v0
    a = img[v0, u0] * (1 - fu) + img[v0, u0 + 1] * fu
    b = img[v0 + 1, u0] * (1 - fu) + img[v0 + 1, u0 + 1] * fu
    return a * (1 - fv) + b * fv + over


def project(points, K, T):
    """points (n, 3) tensor, K (3, 3), T (4, 4) tensors -> (uv (n, 2) pixels, z (n,))."""
    pc = points @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2].clamp_min(1e-6)
    uv = (pc[:, :2] / z[:, None]) @ K[:2, :2].T + K[:2, 2]
    return uv, z


def compose_offsets(offsets: np.ndarray, box: np.ndarray, log_scale: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """FFD offsets (l, m, n, 3) of 'ffd(., offsets, box), then scale by exp(log_scale) about the box centre, then
    translate by translation (metres)': offsets * s + (s - 1) * (P - c) + t, exact."""
    off = np.asarray(offsets, np.float64)
    box = np.asarray(box, np.float64)
    s = np.exp(np.asarray(log_scale, np.float64))
    lat = off.shape[:3]
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in lat], indexing="ij"), -1) - 0.5
    rel = g * (box[1] - box[0])  # control points minus the box centre
    return (off * s + (s - 1) * rel + np.asarray(translation, np.float64)).astype(np.float32)


def edge_faces(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior edges of a triangle mesh: (E, 2) vertex indices and (E, 2) the two faces sharing each."""
    import trimesh

    m = trimesh.Trimesh(np.zeros((int(np.max(faces)) + 1, 3)), np.asarray(faces), process=False, validate=False)
    return np.asarray(m.face_adjacency_edges), np.asarray(m.face_adjacency)


def contour_samples(V, faces, edges, adj, eye, K, T, spacing_px: float = 1.0, max_samples: int = 4000):
    """Where the silhouette outline of the mesh (V (n, 3) tensor, current pose) can lie: its contour
    generator edges (one adjacent face turned towards the eye, the other away), sampled about every
    `spacing_px` projected pixels. Returns (edge index (k,), fraction along the edge (k,)) as tensors."""
    with torch.no_grad():
        tri = V[faces]
        n = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
        front = ((tri.mean(1) - eye) * n).sum(1) < 0
        on = torch.nonzero(front[adj[:, 0]] != front[adj[:, 1]]).flatten()
        if len(on) == 0:
            return on, torch.zeros(0, dtype=V.dtype)
        uv0, _ = project(V[edges[on, 0]], K, T)
        uv1, _ = project(V[edges[on, 1]], K, T)
        count = ((uv1 - uv0).norm(dim=1) / spacing_px).ceil().clamp_min(1).long() + 1
        if int(count.sum()) > max_samples:
            count = (count.double() * max_samples / float(count.sum())).ceil().clamp_min(2).long()
        idx = torch.repeat_interleave(on, count)
        start = torch.cumsum(count, 0) - count
        k = torch.arange(int(count.sum())) - torch.repeat_interleave(start, count)
        frac = k.double() / (torch.repeat_interleave(count, count) - 1).clamp_min(1).double()
        return idx, frac.to(V.dtype)


def refine(vertices: np.ndarray, faces: np.ndarray, offsets: np.ndarray, box: np.ndarray, mask: np.ndarray,
           K: np.ndarray, T: np.ndarray, steps: int = 80, lr: float = 0.02, scale_prior: float = 1e-4,
           translation_prior: float = 1e-2, translate: bool = False, max_log_scale: float = 1.0
           ) -> tuple[np.ndarray, dict]:
    """Refined offsets (l, m, n, 3) and a dict (log_scale (3,), translation (3,) m, loss_before, loss_after).

    vertices, faces : the template's mesh (object frame, m); offsets/box: DeformNet's deformation.
    mask : (H, W) bool object mask of the query view; K (3, 3) and T (4, 4) its camera (OpenCV,
    object frame to camera). The deformed mesh's silhouette outline (its contour generator edges,
    chosen anew each step) is matched to the mask's outline: contour points outside the mask cost
    their squared distance to it, outline points of the mask the squared distance to the nearest
    contour point, both in units of the mask's size sqrt(area). scale_prior / translation_prior
    weigh sum(log s)^2 and sum(t / L)^2 (L the box's longest side). Adam, cosine-decayed learning
    rate. An empty mask returns the offsets unchanged.
    """
    mask = np.asarray(mask, bool)
    info = dict(log_scale=np.zeros(3), translation=np.zeros(3), loss_before=float("nan"), loss_after=float("nan"))
    target = mask_contour(mask)
    if mask.sum() < 4 or len(target) < 3:
        return np.asarray(offsets, np.float32), info
    dt = torch.float64
    box_t = torch.as_tensor(np.asarray(box, np.float64))
    q0 = ffd(torch.as_tensor(np.asarray(vertices, np.float64)), torch.as_tensor(np.asarray(offsets, np.float64)), box_t)
    f = torch.as_tensor(np.asarray(faces, np.int64))
    e, adj = (torch.as_tensor(np.array(x, np.int64)) for x in edge_faces(faces))
    c = box_t.mean(0)
    L = float((box_t[1] - box_t[0]).max())
    Kt, Tt = torch.as_tensor(np.asarray(K, np.float64)), torch.as_tensor(np.asarray(T, np.float64))
    eye = -Tt[:3, :3].T @ Tt[:3, 3]
    size = float(np.sqrt(mask.sum()))  # pixels
    edt = (torch.as_tensor(outside_distance(mask), dtype=dt) - 0.5).clamp_min(0)  # to the mask pixels' squares
    bnd = torch.as_tensor(target, dtype=dt)
    a = torch.zeros(3, dtype=dt, requires_grad=True)
    t = torch.zeros(3, dtype=dt, requires_grad=True)
    params = [a, t] if translate else [a]

    def loss_fn():
        s = torch.exp(a.clamp(-max_log_scale, max_log_scale))
        with torch.no_grad():  # the contour at the current pose, as points of the unscaled mesh
            idx, frac = contour_samples(c + s * (q0 - c) + t * L, f, e, adj, eye, Kt, Tt)
            p0 = q0 if len(idx) == 0 else q0[e[idx, 0]] * (1 - frac)[:, None] + q0[e[idx, 1]] * frac[:, None]
        uv, _ = project(c + s * (p0 - c) + t * L, Kt, Tt)
        out = _sample(edt, uv) / size  # contour -> mask
        with torch.no_grad():  # nearest contour point of each outline point; the distance keeps its gradient
            nn_idx = torch.cdist(bnd, uv).argmin(1)
        d2 = (bnd - uv[nn_idx]).norm(dim=1) / size  # mask outline -> contour
        sil = (out ** 2).mean() + (d2 ** 2).mean()
        return sil + scale_prior * (a ** 2).sum() + translation_prior * (t ** 2).sum(), sil

    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, steps), eta_min=0.05 * lr)
    with torch.enable_grad():
        for k in range(steps):
            opt.zero_grad()
            loss, sil = loss_fn()
            if k == 0:
                info["loss_before"] = float(sil.detach())
            loss.backward()
            opt.step()
            sched.step()
        with torch.no_grad():
            _, sil = loss_fn()
    ls = a.detach().clamp(-max_log_scale, max_log_scale).numpy().copy()
    tr = (t.detach() * L).numpy().copy()
    info.update(log_scale=ls, translation=tr, loss_after=float(sil))
    return compose_offsets(offsets, box, ls, tr), info
