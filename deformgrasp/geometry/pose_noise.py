"""Grasp poses under robust force closure's noise model, for trials in physics.

Owns: drawing K perturbed copies of a grasp frame with exactly the noise `robust_force_closure`
assumes (geometry.grasp_quality's module docstring, `Sigmas`), so that a grasp's physical
robustness (`grasp_sim`'s robust_success) and its rfc are estimates of the same quantity under
the same uncertainty, one in physics, one in the force-closure test.

The model, as rfc applies it to a grasp (centre c, closing axis a): the gripper is turned by
expm(skew(sigma_gripper_rot xi_g)) about the grasp centre and moved by a Gaussian of std
hypot(sigma_gripper_trans, sigma_object_trans) per axis (the gripper's and the object's
translation noise are independent isotropic Gaussians, so their difference is one); the object
is turned by expm(skew(sigma_object_rot xi_o)) about its frame's origin, which the grasp sees as
that rotation's inverse. rfc turns only the closing axis; here the whole frame turns (a
physical gripper has an approach direction too). Friction is mu + sigma_friction N(0, 1),
clipped at 0.
"""
from __future__ import annotations

import numpy as np

from .grasp_quality import Sigmas, rotate


def perturbed_poses(pose: np.ndarray, sigmas: Sigmas, k: int, rng: np.random.Generator,
                    friction: float) -> tuple[np.ndarray, np.ndarray]:
    """K noisy copies of one grasp frame and the friction of each.

    pose : (4, 4) grasp frame in the object frame;  k : copies;  rng : the only randomness
    friction : the nominal Coulomb coefficient
    returns : poses (k, 4, 4) float64, frictions (k,) float64 >= 0
    """
    pose = np.asarray(pose, np.float64)
    z = rng.standard_normal((k, 10))  # one draw in a fixed layout: results follow the seed
    s = sigmas
    R, c = pose[:3, :3], pose[:3, 3]
    cols = np.broadcast_to(R.T, (k, 3, 3))  # the frame's axes as rows: x, y, z
    turned = np.stack([rotate(s.gripper_rot * z[:, 0:3], cols[:, i]) for i in range(3)], axis=1)
    centre = c[None, :] + float(np.hypot(s.gripper_trans, s.object_trans)) * z[:, 6:9]
    back = -s.object_rot * z[:, 3:6]
    centre = rotate(back, centre)
    turned = np.stack([rotate(back, turned[:, i]) for i in range(3)], axis=1)
    out = np.tile(np.eye(4), (k, 1, 1))
    out[:, :3, :3] = np.transpose(turned, (0, 2, 1))
    out[:, :3, 3] = centre
    return out, np.maximum(friction + s.friction * z[:, 9], 0.0)
