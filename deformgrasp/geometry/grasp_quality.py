"""Quality of two-contact (parallel-jaw) grasps: force closure, its robust version, Ferrari-Canny.

Owns: the metrics. Does not own: finding contacts (`raycast.contacts_along_axis`) or
sampling grasps (`antipodal`).

- `force_closure`: Nguyen's two-contact test. At each contact the angle between the
  inward normal and the line to the other contact is at most atan(mu).
- `robust_force_closure` (RFC, Dex-Net 1.0 / Weisz & Allen): the probability of force
  closure under Gaussian noise on the gripper pose, the object pose and friction,
  estimated from S Monte Carlo samples. Every sample closes the jaws again on the
  object. All grasps x samples are one Embree call (2·n·S rays).
- `ferrari_canny`: the L1 epsilon quality: the distance from the origin to the boundary
  of the convex hull of the contact wrenches (8-edge friction cones plus soft-finger
  torsion). qhull computes it per grasp (about 0.4 ms each), so it is run on kept grasps only.

Wrench units. Forces are per unit normal force (dimensionless); torques are multiplied by
`torque_scaling` (1/m), so torque columns are dimensionless too. The soft-finger torsion
limit is that of a flat disc of radius r under uniform pressure, (2/3) mu r per unit normal
force (a length), scaled like every other torque: every column is dimensionless, and the
same grasp gives the same epsilon in metres and in millimetres when r and torque_scaling
are given in that unit. Dex-Net's `grasp_matrix` uses pi r^2 mu (an area) for the torsion,
scaled once: with two contacts epsilon is capped by it, so Dex-Net's epsilon changes with the
length unit (a 4 x 3 x 8 cm box grasp: 0.0039 in metres, 0.20 in millimetres). Dex-Net's own
defaults: finger radius 0.005 m (`grasp_matrix`), `torque_scaling: 1000` in its shipped
config, and when unset 1/median of the bbox's max corner. The grasps stage passes
1/median(bbox extents) (ours, not Dex-Net's): object-relative, so it too follows the unit.

Noise model (defaults from Dex-Net's `robust_ferrari_canny` config, see `Sigmas`):
translations are N(0, σ²) per axis; rotations are expm(skew(ξ)), ξ ~ N(0, σ² I), applied
about the grasp centre (gripper) or the object-frame origin (object); friction is
μ + σ·N(0, 1), clipped at 0. A perturbed object pose T is applied to the grasp as T⁻¹,
which is the same relative pose. Dex-Net passes its friction sigma as a covariance, so
its effective friction std is about 0.32; here σ is a standard deviation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import RayCaster, contacts_along_axis


@dataclass(frozen=True)
class Sigmas:
    """Standard deviations of the RFC noise (metres, radians, friction coefficient)."""

    gripper_trans: float = 0.005
    gripper_rot: float = 0.001
    object_trans: float = 0.01
    object_rot: float = 0.01
    friction: float = 0.1

    def scaled(self, k: float) -> "Sigmas":
        return Sigmas(*(k * v for v in (self.gripper_trans, self.gripper_rot, self.object_trans,
                                         self.object_rot, self.friction)))


def rotate(rotvec: np.ndarray, v: np.ndarray, *more: np.ndarray):
    """Rotate vectors by expm(skew(rotvec)) (Rodrigues' formula, exact).

    rotvec : (..., 3) float   rotation vectors (axis * angle, radians)
    v      : (..., 3) float   vectors, broadcast against rotvec
    more   : further (..., 3) vectors turned by the same rotations (its trigonometry done once)
    returns: (..., 3) float, or a tuple of them when `more` is given
    """
    # written out (einsum dots, cross by components) rather than np.linalg.norm / np.cross: the
    # Monte Carlo arrays are (grasps, samples, 3), where those generic paths cost ~1.5x as much
    rotvec = np.asarray(rotvec)
    theta = np.sqrt(np.einsum("...i,...i->...", rotvec, rotvec))[..., None]
    safe = np.where(theta > 0, theta, 1.0)
    k = rotvec / safe
    cos, sin = np.cos(theta), np.sin(theta)
    one_minus_cos = 1.0 - cos
    k0, k1, k2 = k[..., 0], k[..., 1], k[..., 2]

    def turn(x):
        x = np.asarray(x)
        x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
        kx = np.stack([k1 * x2 - k2 * x1, k2 * x0 - k0 * x2, k0 * x1 - k1 * x0], axis=-1)
        shape = np.broadcast_shapes(k.shape, x.shape)
        kv = np.einsum("...i,...i->...", np.broadcast_to(k, shape), np.broadcast_to(x, shape))[..., None]
        return x * cos + kx * sin + k * (kv * one_minus_cos)

    return tuple(turn(x) for x in (v,) + more) if more else turn(v)


def force_closure(c_a: np.ndarray, c_b: np.ndarray, n_a: np.ndarray, n_b: np.ndarray,
                  mu: float | np.ndarray) -> np.ndarray:
    """Nguyen's force-closure test for two frictional point contacts.

    Parameters
    ----------
    c_a, c_b : (n, 3) float   contact points (NaN rows are never in closure)
    n_a, n_b : (n, 3) float   outward unit surface normals at them
    mu : float or (n,) float  friction coefficient(s)

    Returns
    -------
    fc : (n,) bool
      Both contact lines lie in their friction cones: angle(-n_a, c_b - c_a) <= atan(mu)
      and angle(-n_b, c_a - c_b) <= atan(mu).
    """
    line = np.subtract(c_b, c_a, dtype=np.result_type(c_a, c_b, np.float32))  # float32 stays float32
    with np.errstate(invalid="ignore"):
        length = np.sqrt(np.einsum("...i,...i->...", line, line))
        # angle(n, line) <= atan(mu)  <=>  n . line >= |line| cos(atan(mu)) = |line| / sqrt(1 + mu^2),
        # for the inward normals: no division by |line|, and one sqrt instead of arctan and cos
        bound = length / np.sqrt(1.0 + np.square(np.maximum(mu, 0.0)))
        fc = ((length > 0) & (-np.einsum("...i,...i->...", np.asarray(n_a, line.dtype), line) >= bound)
              & (np.einsum("...i,...i->...", np.asarray(n_b, line.dtype), line) >= bound))
    return np.asarray(fc & np.isfinite(length), dtype=bool)


def contact_angles(c_a, c_b, n_a, n_b) -> np.ndarray:
    """Friction-cone angles (radians) at both contacts: (n, 2) float, NaN for invalid rows."""
    line = np.asarray(c_b, dtype=np.float64) - np.asarray(c_a, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = line / np.linalg.norm(line, axis=-1, keepdims=True)
        cos = np.stack([-np.sum(n_a * u, axis=-1), np.sum(n_b * u, axis=-1)], axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def robust_force_closure(caster: RayCaster, centers: np.ndarray, axes: np.ndarray, mu: float,
                         sigmas: Sigmas = Sigmas(), n_samples: int = 25,
                         rng: np.random.Generator | None = None, max_width: float = 0.05,
                         max_rays_per_call: int = 1 << 21) -> np.ndarray:
    """Robust force closure: P(force closure) under pose and friction noise, by Monte Carlo.

    Parameters
    ----------
    caster : RayCaster
      The object's mesh.
    centers : (n, 3) float
      Grasp centres (object frame).
    axes : (n, 3) float
      Unit closing axes.
    mu : float
      Nominal friction coefficient.
    sigmas : Sigmas
      Noise standard deviations.
    n_samples : int
      S, Monte Carlo samples per grasp (Dex-Net: 25). RFC is then a multiple of 1/S.
    rng : numpy Generator
      The only source of randomness.
    max_width : float
      Gripper opening used when the jaws close again on each sample.
    max_rays_per_call : int
      Memory bound only: above it the samples go to Embree in several calls.

    Returns
    -------
    rfc : (n,) float64 in [0, 1]
    """
    rng = np.random.default_rng(rng)
    # float32 throughout (noise, poses, rays, contacts): half the memory traffic, and ample:
    # 6e-8 relative is nanometres here, and only the force-closure verdict leaves this function
    c0 = np.asarray(centers, dtype=np.float32).reshape(-1, 3)
    a0 = np.asarray(axes, dtype=np.float32).reshape(-1, 3)
    n, S = len(c0), int(n_samples)
    if n == 0 or S == 0:
        return np.zeros(n)
    # One draw for everything, in a fixed layout, so results depend only on the seed.
    z = rng.standard_normal((n, S, 10), dtype=np.float32)  # float32: 2x faster, ample for noise
    s = sigmas
    # The perturbed grasp seen from the perturbed object T = (R, t) is T^-1 applied to the noisy
    # gripper: c' = R^T (c + s_g z_g - s_o z_o), a' = R^T R_g a. z_g and z_o are independent
    # isotropic Gaussians, so s_g z_g - s_o z_o is one with std sqrt(s_g^2 + s_o^2): drawn as one.
    trans = float(np.hypot(s.gripper_trans, s.object_trans))
    a = rotate(s.gripper_rot * z[..., 0:3], a0[:, None, :])
    back = -s.object_rot * z[..., 3:6]
    c, a = rotate(back, c0[:, None, :] + trans * z[..., 6:9], a)
    mu_s = np.maximum(mu + s.friction * z[..., 9], np.float32(0.0)).reshape(-1)
    c, a = c.reshape(-1, 3), a.reshape(-1, 3)
    fc = np.empty(n * S, dtype=bool)
    step = max(1, max_rays_per_call // 2)
    for lo in range(0, n * S, step):
        sl = slice(lo, lo + step)
        ok, ca, cb, na, nb, _ = contacts_along_axis(caster, c[sl], a[sl], max_width)
        fc[sl] = ok & force_closure(ca, cb, na, nb, mu_s[sl])
    return fc.reshape(n, S).mean(axis=1)


def _tangents(normals: np.ndarray):
    """Two unit tangents per unit normal: (n, 3), (n, 3)."""
    # Cross with the world axis least aligned with the normal, for a well-conditioned tangent.
    ref = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    t1 = np.cross(normals, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def grasp_wrenches(c_a, c_b, n_a, n_b, mu: float, *, torque_scaling: float,
                   finger_radius: float = 0.005, n_cone: int = 8,
                   center_of_mass=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Grasp matrix columns of two soft-finger contacts, every column dimensionless.

    Per contact: `n_cone` force edges -n + mu (cos θ t1 + sin θ t2) (unit normal force)
    with their torques about the centre of mass, plus two soft-finger torsion columns
    ±(2/3) mu r (-n): the torsional friction limit of a disc of radius r under uniform
    pressure, ∫ mu p ρ dA = (2/3) mu r f_n. Every torque, torsion included, is multiplied by
    `torque_scaling` (1/length), so the columns do not depend on the length unit.

    Returns
    -------
    G : (n, 2 * (n_cone + 2), 6) float64   wrench columns [force, scaled torque]
    """
    com = np.asarray(center_of_mass, dtype=np.float64)
    cols = []
    theta = 2 * np.pi * np.arange(n_cone) / n_cone
    for p, nrm in ((c_a, n_a), (c_b, n_b)):
        p, nrm = np.asarray(p, dtype=np.float64), np.asarray(nrm, dtype=np.float64)
        inward = -nrm
        t1, t2 = _tangents(inward)
        f = inward[:, None, :] + mu * (np.cos(theta)[None, :, None] * t1[:, None, :]
                                       + np.sin(theta)[None, :, None] * t2[:, None, :])
        tau = torque_scaling * np.cross((p - com)[:, None, :], f)
        torsion = torque_scaling * (2.0 / 3.0) * mu * finger_radius * inward
        zeros = np.zeros_like(inward)
        soft = np.stack([np.concatenate([zeros, torsion], 1),
                         np.concatenate([zeros, -torsion], 1)], axis=1)
        cols.append(np.concatenate([np.concatenate([f, tau], axis=2), soft], axis=1))
    return np.concatenate(cols, axis=1)


def ferrari_canny(c_a, c_b, n_a, n_b, mu: float, *, torque_scaling: float,
                  finger_radius: float = 0.005, n_cone: int = 8,
                  center_of_mass=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Ferrari-Canny L1 epsilon quality of two soft-finger contacts.

    ε is the distance from the origin to the nearest facet of the convex hull of the
    wrench columns (`grasp_wrenches`) when the origin is strictly inside the hull, else 0.
    For an origin inside a convex polytope the nearest boundary point lies on a facet's
    supporting plane, so qhull's facet equations give ε exactly, with no QP per facet.

    Parameters
    ----------
    c_a, c_b, n_a, n_b : (n, 3) float   contacts and outward normals (NaN rows -> 0)
    mu : float                          friction coefficient
    torque_scaling : float              1/length, multiplies every torque (no default: a
                                        fixed value ties ε to the unit; the grasps stage
                                        passes 1 / median(bbox extents))
    finger_radius : float               soft-finger contact radius, same unit as the contacts
                                        (Dex-Net's `grasp_matrix` default, 0.005 m)
    n_cone : int                        friction-cone edges per contact (Dex-Net: 8)
    center_of_mass : (3,) float         torque reference point

    Returns
    -------
    eps : (n,) float64 >= 0, dimensionless
    """
    from scipy.spatial import ConvexHull, QhullError

    G = grasp_wrenches(c_a, c_b, n_a, n_b, mu, torque_scaling=torque_scaling,
                       finger_radius=finger_radius, n_cone=n_cone, center_of_mass=center_of_mass)
    eps = np.zeros(len(G))
    for i, w in enumerate(G):
        if not np.isfinite(w).all():
            continue
        try:
            # "Q0" (no pre-merging) is ~6x faster than qhull's 6-D default "Qx" and gives the
            # same ε to 1e-16 on our tests; on a precision error we retry with the default.
            hull = ConvexHull(w, qhull_options="Q0")
        except QhullError:
            try:
                hull = ConvexHull(w)
            except QhullError:  # the wrenches do not span 6-D: no closure, ε = 0
                continue
        # equations: normal . x + offset <= 0 inside; the origin's distance to facet j is -offset_j.
        d = -hull.equations[:, -1]
        eps[i] = max(0.0, float(d.min()))
    return eps
