"""Rigid-body mass properties of a watertight mesh: the one place they are computed.

Owns: mass, centre of mass and inertia of a closed mesh of uniform density, and their
principal frame (what physics engines store). The `grasp_sim` stage's pybullet body and the
URDF that `geometry.urdf.write_urdf` writes both come from `mass_properties`, so a user's own
simulation starts from the same numbers as the stage's trials.
Does not own: the convex hulls used for contact (those are `collision` rows); the inertia is
the watertight mesh's, not the hulls' (hulls overlap and bulge, the mesh is the object).

Default density: ACRONYM's 150 kg/m^3 (mass = density x watertight volume).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh import transformations as tf

ACRONYM_DENSITY = 150.0  # kg/m^3
ACRONYM_FRICTION = 1.0


@dataclass(frozen=True)
class MassProperties:
    """mass : kg
    com : (3,) float64 centre of mass, object frame, m
    inertia : (3, 3) float64 inertia tensor about the com, object axes, kg m^2
    principal_moments : (3,) float64 eigenvalues of `inertia`, kg m^2, in the order of
    principal_axes : (3, 3) float64 rotation whose columns are the principal axes in object
        axes (right-handed, det +1): inertia = R diag(moments) R^T. Canonical: the rotation
        closest to the object axes (column j nearest object axis j, pointing its way), and the
        identity when the products of inertia are under 0.1% of the trace (then the moments are
        the diagonal), so a box, a cylinder or a ring keeps its axes.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    principal_moments: np.ndarray
    principal_axes: np.ndarray


def mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float = ACRONYM_DENSITY,
                    volume: float | None = None) -> MassProperties:
    """Mass properties of a closed, outward-wound mesh of uniform `density` (kg/m^3).

    vertices : (V, 3) float, m;  faces : (F, 3) int
    volume   : m^3; the mass is density x volume. None: the mesh's own volume. The stage passes
               the `meshes` row's stored volume, so mass = density x that column exactly; the
               inertia is trimesh's (divergence theorem) scaled to that mass.
    """
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    own = float(mesh.volume)
    if not (np.isfinite(own) and own > 0):
        raise ValueError(f"mesh volume is {own:.3g} m^3; mass properties need a closed, "
                         "outward-wound mesh")
    vol = own if volume is None else float(volume)
    if not (np.isfinite(vol) and vol > 0):
        raise ValueError(f"volume is {vol:.3g} m^3; it must be positive")
    if not density > 0:
        raise ValueError(f"density is {density:g} kg/m^3; it must be positive")
    mesh.density = 1.0
    mass = float(density) * vol
    # trimesh's moment_inertia is about center_mass for density 1 (mass = own volume)
    inertia = np.asarray(mesh.moment_inertia, np.float64) * (mass / own)
    moments, axes = principal_frame(inertia)
    return MassProperties(mass, np.asarray(mesh.center_mass, np.float64), inertia, moments, axes)


def principal_frame(inertia: np.ndarray):
    """(moments (3,), axes (3, 3) rotation) of a symmetric inertia tensor, canonical as
    MassProperties documents (eigenvectors of repeated moments are otherwise arbitrary)."""
    inertia = 0.5 * (np.asarray(inertia, np.float64) + np.asarray(inertia, np.float64).T)
    off = np.abs(inertia - np.diag(np.diag(inertia))).max()
    # Nearly diagonal: keep the object axes. Nearly equal moments (a ring, a cylinder, CoACD's
    # slightly asymmetric hulls of one) otherwise get an arbitrary turn in their plane; the
    # products of inertia dropped here are under 0.1% of the trace.
    if off <= 1e-3 * max(np.trace(inertia), 1e-300):
        return np.maximum(np.diag(inertia).copy(), 0.0), np.eye(3)
    moments, axes = np.linalg.eigh(inertia)
    order = np.zeros(3, int)
    free = [0, 1, 2]
    for j in np.argsort(-np.abs(axes).max(axis=0)):  # most decided eigenvector first
        i = max(free, key=lambda r: abs(axes[r, j]))  # the object axis it is nearest
        order[i] = j
        free.remove(i)
    axes, moments = axes[:, order], moments[order]
    axes = axes * np.sign(np.where(np.diag(axes) == 0, 1.0, np.diag(axes)))
    if np.linalg.det(axes) < 0:  # a reflection: physics wants a rotation
        axes[:, int(np.argmin(np.abs(np.diag(axes))))] *= -1
    return np.maximum(moments, 0.0), axes


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (x, y, z, w), pybullet's order."""
    M = np.eye(4)
    M[:3, :3] = R
    w, x, y, z = tf.quaternion_from_matrix(M)
    return np.array([x, y, z, w])


def rotation_to_rpy(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (3,) URDF roll, pitch, yaw (fixed axes x, y, z: R = Rz Ry Rx), rad."""
    M = np.eye(4)
    M[:3, :3] = R
    return np.array(tf.euler_from_matrix(M, axes="sxyz"))
