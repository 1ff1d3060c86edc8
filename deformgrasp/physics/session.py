"""All trials of one object: one world, shapes made once, a fresh object and gripper per trial.

Owns: the loop over an object's grasps. Each trial builds its own object body and gripper
from shapes cached in the world and removes both afterwards, so a trial starts from the same
state whether it runs alone or after others (tested): its result depends on the object, the
grasp and the settings only, not on which other grasps were tried.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..geometry.mass import MassProperties
from .body import build_object, hull_shape, probe_body, simplify_hulls
from .grippers import GripperModel, ShapeCache, base_pose, build_gripper
from .protocol import Contact, Protocol, TrialResult
from .trial import run_trial
from .world import Solver, World


def run_trials(hulls: list, mass: MassProperties, poses: np.ndarray, widths: np.ndarray,
               model: GripperModel, protocol: Protocol, solver: Solver, contact: Contact,
               folder: Path, max_hull_vertices: int = 0,
               frictions: np.ndarray | None = None) -> list[TrialResult]:
    """Trials of grasps on one object.

    hulls : list of (vertices (v, 3), faces (f, 3)) convex hulls, object frame, m
    mass : the watertight mesh's mass properties (geometry.mass.mass_properties)
    poses : (n, 4, 4) grasp frames (the grasps table's `pose`), object frame
    widths : (n,) contact distances, m
    folder : where the hulls' OBJ files go (pybullet reads hulls from files)
    max_hull_vertices : simplify each hull to at most this many vertices (0: keep all)
    frictions : (n,) the object's friction in each trial (None: contact.friction in all)
    """
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    bases = base_pose(poses, model)
    if contact.finger_mass_ratio is not None:
        model = dataclasses.replace(model, finger_mass=contact.finger_mass_ratio * mass.mass)
    out = []
    with World(solver.for_object(mass.mass, protocol.grip_force)) as world:
        shapes = ShapeCache(world.client)
        shape = hull_shape(world.client, simplify_hulls(hulls, max_hull_vertices), folder)
        # the placement tests see the full hulls (see run_trial's probe)
        probe = None if max_hull_vertices <= 0 else probe_body(
            world.client, hull_shape(world.client, hulls, Path(folder) / "full"))
        mus = np.full(len(poses), contact.friction) if frictions is None else np.asarray(frictions)
        for pose, base, width, mu in zip(poses, bases, np.asarray(widths, np.float64), mus):
            obj = build_object(world.client, shape, mass, float(mu))
            gripper = build_gripper(world.client, shapes, model, base, 1.0,
                                    contact.pad_spinning_friction, contact.hold_force)
            out.append(run_trial(world, gripper, obj, pose, float(width), protocol, probe))
            gripper.remove()
            obj.remove()
    return out
