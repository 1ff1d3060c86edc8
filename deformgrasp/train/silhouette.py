"""Test-time silhouette refinement: fit a per-axis scale and translation of the deformed lattice to the query mask
(`refine`), or every control point of it (`refine_lattice`, below: what a scale cannot do).

Owns: projecting the deformed template's surface points with the query view's known camera
(OpenCV K and world(object)-to-camera T, geometry.camera conventions) and fitting, with a few
Levenberg-Marquardt iterations, a per-axis scale s (about the lattice box centre c) and a translation t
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


class Outline:
    """The two-way outline Chamfer both fits minimise: the query mask's outline and the template mesh's contour
    generator seen by the query's camera, in units of the mask's size sqrt(area).

    Contour points outside the mask cost their distance to it (the distance transform of the mask's outside,
    zero inside, so contours hidden inside the silhouette cost nothing); outline points of the mask cost the
    distance to the nearest contour point. `of` returns None for a mask too small to have an outline.
    """

    def __init__(self, faces: np.ndarray, mask: np.ndarray, target: np.ndarray, K: np.ndarray, T: np.ndarray):
        dt = torch.float64
        self.faces = torch.as_tensor(np.asarray(faces, np.int64))
        self.edges, self.adj = (torch.as_tensor(np.array(x, np.int64)) for x in edge_faces(faces))
        self.K, self.T = torch.as_tensor(np.asarray(K, np.float64)), torch.as_tensor(np.asarray(T, np.float64))
        self.eye = -self.T[:3, :3].T @ self.T[:3, 3]
        self.size = float(np.sqrt(mask.sum()))  # pixels
        self.edt = (torch.as_tensor(outside_distance(mask), dtype=dt) - 0.5).clamp_min(0)  # to the mask pixels' squares
        self.bnd = torch.as_tensor(target, dtype=dt)

    @classmethod
    def of(cls, faces, mask, K, T) -> "Outline | None":
        mask = np.asarray(mask, bool)
        target = mask_contour(mask)
        return None if mask.sum() < 4 or len(target) < 3 else cls(faces, mask, target, K, T)

    def contour(self, V):
        """(edge index, fraction along it) of the contour samples of the mesh at vertices V (contour_samples)."""
        return contour_samples(V, self.faces, self.edges, self.adj, self.eye, self.K, self.T)

    def project(self, points):
        return project(points, self.K, self.T)[0]

    def nearest(self, uv):
        """Per outline point of the mask, the index of the nearest of the projected contour points uv."""
        return torch.cdist(self.bnd, uv).argmin(1)

    def residuals(self, uv, nn_idx):
        r1 = _sample(self.edt, uv) / self.size / np.sqrt(len(uv))  # contour -> mask
        r2 = (self.bnd - uv[nn_idx]).norm(dim=1) / self.size / np.sqrt(len(self.bnd))  # mask outline -> contour
        return torch.cat([r1, r2])


def levenberg_marquardt(theta, setup, residuals, n_prior: int, steps: int, clamp):
    """Minimise sum(residuals(theta, *setup(theta))^2) from theta; returns (theta, silhouette loss before, after).

    setup(theta) picks what is held fixed for a step (the contour samples and the outline's nearest ones),
    residuals' last n_prior entries are the prior's (left out of the silhouette loss reported). Each step is
    Gauss-Newton damped by lam x the curvature per parameter (Marquardt's scaling), lam cut by 3 on success and
    raised 10x on failure (6 tries); the Jacobian is forward-mode, one pass per parameter. clamp(theta) keeps
    a step inside the parameters' bounds.
    """

    def cost(th):
        r = residuals(th, *setup(th))
        return float((r ** 2).sum()), float((r[:-n_prior] ** 2).sum())

    cur, sil = cost(theta)
    before = sil
    lam = 1e-3
    for _ in range(steps):
        held = setup(theta)
        r = residuals(theta, *held)
        J = torch.autograd.functional.jacobian(lambda th: residuals(th, *held), theta,
                                               strategy="forward-mode", vectorize=True)
        H, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(6):
            step = -torch.linalg.solve(H + lam * torch.diag(H.diagonal() + 1e-12), g)
            new = clamp(theta + step)
            c_new, s_new = cost(new)
            if c_new < cur:
                theta, cur, sil, lam, improved = new, c_new, s_new, max(lam / 3, 1e-6), True
                break
            lam *= 10
        if not improved or float(step.abs().max()) < 1e-4:
            break
    return theta, before, sil


def refine(vertices: np.ndarray, faces: np.ndarray, offsets: np.ndarray, box: np.ndarray, mask: np.ndarray,
           K: np.ndarray, T: np.ndarray, steps: int = 20, scale_prior: float = 1e-3,
           translation_prior: float = 1e-2, translate: bool = False, max_log_scale: float = 1.0
           ) -> tuple[np.ndarray, dict]:
    """Refined offsets (l, m, n, 3) and a dict (log_scale (3,), translation (3,) m, loss_before, loss_after).

    vertices, faces : the template's mesh (object frame, m); offsets/box: DeformNet's deformation.
    mask : (H, W) bool object mask of the query view; K (3, 3) and T (4, 4) its camera (OpenCV,
    object frame to camera). The deformed mesh's silhouette outline (its contour generator edges,
    chosen anew each step) is matched to the mask's outline: contour points outside the mask cost
    their squared distance to it, outline points of the mask the squared distance to the nearest
    contour point, both in units of the mask's size sqrt(area). scale_prior / translation_prior
    weigh sum(log s)^2 and sum(t / L)^2 (L the box's longest side). Levenberg-Marquardt on the
    3 (6 with translate) parameters, `steps` iterations: a Gauss-Newton step is scaled by the
    curvature the silhouette has in each direction, so an axis the view hardly sees (a blade's
    thickness) stays where the prior holds it instead of drifting. An empty mask returns the
    offsets unchanged.
    """
    info = dict(log_scale=np.zeros(3), translation=np.zeros(3), loss_before=float("nan"), loss_after=float("nan"))
    ol = Outline.of(faces, mask, K, T)
    if ol is None:
        return np.asarray(offsets, np.float32), info
    dt = torch.float64
    box_t = torch.as_tensor(np.asarray(box, np.float64))
    q0 = ffd(torch.as_tensor(np.asarray(vertices, np.float64)), torch.as_tensor(np.asarray(offsets, np.float64)), box_t)
    e = ol.edges
    c = box_t.mean(0)
    L = float((box_t[1] - box_t[0]).max())
    n_par = 6 if translate else 3
    prior = torch.tensor([scale_prior] * 3 + [translation_prior] * (n_par - 3), dtype=dt).sqrt()

    def pose(theta):
        a = theta[:3].clamp(-max_log_scale, max_log_scale)
        t = theta[3:] * L if translate else torch.zeros(3, dtype=dt)
        return torch.exp(a), t

    def setup(theta):
        """Contour samples (as points of the unscaled mesh) and the outline's nearest ones at theta."""
        with torch.no_grad():
            s, t = pose(theta)
            idx, frac = ol.contour(c + s * (q0 - c) + t)
            p0 = q0 if len(idx) == 0 else q0[e[idx, 0]] * (1 - frac)[:, None] + q0[e[idx, 1]] * frac[:, None]
            nn_idx = ol.nearest(ol.project(c + s * (p0 - c) + t))
        return p0, nn_idx

    def residuals(theta, p0, nn_idx):
        s, t = pose(theta)
        return torch.cat([ol.residuals(ol.project(c + s * (p0 - c) + t), nn_idx), prior * theta])

    def clamp(theta):
        theta = theta.clone()
        theta[:3] = theta[:3].clamp(-max_log_scale, max_log_scale)
        return theta

    theta, info["loss_before"], info["loss_after"] = levenberg_marquardt(
        torch.zeros(n_par, dtype=dt), setup, residuals, n_par, steps, clamp)
    ls = theta[:3].numpy().copy()
    tr = (theta[3:] * L).numpy().copy() if translate else np.zeros(3)
    info.update(log_scale=ls, translation=tr)
    return compose_offsets(offsets, box, ls, tr), info


def refine_lattice(vertices: np.ndarray, faces: np.ndarray, offsets: np.ndarray, box: np.ndarray, mask: np.ndarray,
                   K: np.ndarray, T: np.ndarray, steps: int = 15, prior: float = 1e-2, max_offset: float = 0.3
                   ) -> tuple[np.ndarray, dict]:
    """Offsets (l, m, n, 3) with every control point refitted to the query's mask, and a dict (loss_before,
    loss_after, moved: the largest change of a control point in box units).

    What a per-axis scale cannot do (a taper, a bow, a handle higher up): the same two-way outline Chamfer
    as `refine`, now over all 3 x l x m x n control-point offsets added to `offsets` (in units of the box's
    longest side L, each within +-max_offset), with prior x sum(delta^2) pulling towards where `offsets`
    put them. The mesh's vertices move linearly in the offsets (FFD weights fixed per vertex), so each step
    only re-projects. One view constrains a contour point across the line of sight, never along it: what
    the view cannot see (a blade's thickness, the back of a mug) stays where the prior holds it. The result
    is FFD offsets again, so grasps follow with the same `ffd` call. Test-time inputs only, as in `refine`.
    """
    from .ffd import weights

    off0 = np.asarray(offsets, np.float32)
    info = dict(loss_before=float("nan"), loss_after=float("nan"), moved=0.0)
    ol = Outline.of(faces, mask, K, T)
    if ol is None:
        return off0, info
    dt = torch.float64
    box_t = torch.as_tensor(np.asarray(box, np.float64))
    V = torch.as_tensor(np.asarray(vertices, np.float64))
    lat = off0.shape[:3]
    q0 = ffd(V, torch.as_tensor(off0, dtype=dt), box_t)
    W = weights(V[None], box_t[None], lat)[0]  # (vertices, control points): q = q0 + W @ delta
    n_ctrl = W.shape[1]
    L = float((box_t[1] - box_t[0]).max())
    w_prior = float(np.sqrt(prior))

    def setup(theta):
        """The contour samples at theta, as (their undeformed-by-delta points, their FFD weights), and the
        outline's nearest ones."""
        with torch.no_grad():
            d = theta.view(n_ctrl, 3) * L
            idx, frac = ol.contour(q0 + W @ d)
            if len(idx) == 0:
                qs, ws = q0, W
            else:
                a, b, fr = ol.edges[idx, 0], ol.edges[idx, 1], frac[:, None]
                qs, ws = q0[a] * (1 - fr) + q0[b] * fr, W[a] * (1 - fr) + W[b] * fr
            nn_idx = ol.nearest(ol.project(qs + ws @ d))
        return qs, ws, nn_idx

    def residuals(theta, qs, ws, nn_idx):
        uv = ol.project(qs + ws @ (theta.view(n_ctrl, 3) * L))
        return torch.cat([ol.residuals(uv, nn_idx), w_prior * theta])

    theta, info["loss_before"], info["loss_after"] = levenberg_marquardt(
        torch.zeros(n_ctrl * 3, dtype=dt), setup, residuals, n_ctrl * 3, steps,
        lambda th: th.clamp(-max_offset, max_offset))
    delta = theta.view(*lat, 3).numpy()
    info["moved"] = float(np.abs(delta).max())
    return (off0 + delta * L).astype(np.float32), info
