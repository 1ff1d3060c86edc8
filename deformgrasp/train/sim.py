"""Physical success of grasps on a test target: the grasp_sim stage's trial, for `evaluate --sim`.

A transferred grasp is a centre and a closing axis on the true target (the jaws already closed
on it by evaluation). To try it as the grasp_sim stage tries the target's own grasps, it needs
what a grasps row has: an approach (the first collision-free one, found the grasps stage's way),
a pose and a contact width; then the target's CoACD hulls (`collision` table) and its mass (the
watertight mesh at grasp_sim's density) go to `physics.session.run_trials` with grasp_sim's
settings, read from the dataset's manifest. So generated, deformed and rigid grasps meet the same
gripper, protocol and object, and "held" means what it means in the `grasp_sim` table.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds

from ..geometry.gripper import find_approach, grasp_pose
from ..geometry.raycast import RayCaster
from ..geometry.urdf import hulls_of
from ..stages.grasp_sim import PROTOCOLS, GraspSimParams
from ..stages.grasps import GraspsParams
from .data import stage_settings


def _params(model, settings: dict):
    """The stage's parameters as the dataset's manifest records them (the realized `params` over the
    recipe's section); names this version no longer has (an older stage's) are left out."""
    merged = {**settings, **(settings.get("params") or {})}
    return model(**{k: v for k, v in merged.items() if k in model.model_fields})


def _grippers(grasps: dict, sim: dict) -> tuple[dict, dict]:
    """The two stages' settings with the gripper named: a grasps section that names none is from before grasps
    version 4, which had only the parallel jaw (as viz.grasps.gripper_of reads it; the Franka hand's default would
    refuse its 0.085 m max_width or try its grasps with another hand); grasp_sim's, left out, is the grasps'."""
    named = {**grasps, **(grasps.get("params") or {})}
    if grasps and "gripper" not in named:
        grasps = {**grasps, "gripper": "parallel_jaw"}
    named = {**sim, **(sim.get("params") or {})}
    if "gripper" not in named and "gripper" not in PROTOCOLS.get(named.get("protocol", "graspgen"), {}):
        sim = {**sim, "gripper": _params(GraspsParams, grasps).gripper}
    return grasps, sim


class SimTrier:
    """try_grasps for evaluation: (target ObjectData, centers (n, 3), axes (n, 3), widths (n,)) ->
    (n,) 1.0 where the grasp held through the tugs, else 0.0 (also for a grasp that did not close,
    width NaN, which is not tried)."""

    def __init__(self, dataset_dir):
        self.dataset_dir = Path(dataset_dir)
        grasps, sim = _grippers(stage_settings(dataset_dir, "grasps"), stage_settings(dataset_dir, "grasp_sim"))
        self.sim = _params(GraspSimParams, sim)
        self.grasps = _params(GraspsParams, grasps)
        table = self.dataset_dir / "collision"
        if not table.exists():
            raise FileNotFoundError(f"{table} is missing: --sim tries grasps on the targets' CoACD hulls; "
                                    f"run `deformgrasp stage collision --out {self.dataset_dir}` first")
        self._collision = ds.dataset(table, format="parquet")
        self.trials = 0
        self._target: tuple = (None, None)  # (object id, (caster, mass, hulls)): every pool of an object meets it

    def hulls(self, object_id: str) -> list:
        t = self._collision.to_table(filter=ds.field("object_id") == object_id,
                                     columns=["vertices", "faces", "hull_vertex_offsets", "hull_face_offsets"])
        if t.num_rows == 0:
            raise KeyError(f"{object_id} has no collision row (it is an errors row of the collision stage?)")
        return hulls_of(t.slice(0, 1).to_pylist()[0])

    def _target_of(self, T) -> tuple:
        """(ray caster, mass properties, hulls) of a target, made once for all its pools."""
        if self._target[0] != T.object_id:
            v, f = np.asarray(T.vertices, np.float64), np.asarray(T.faces, np.int64)
            self._target = (T.object_id, (RayCaster(v, f), self.sim.mass_of(v, f),
                                          self.hulls(T.object_id)))
        return self._target[1]

    def __call__(self, T, centers, axes, widths) -> np.ndarray:
        from ..physics.grippers import gripper_model
        from ..physics.session import run_trials

        centers, axes = np.asarray(centers, np.float64), np.asarray(axes, np.float64)
        widths = np.asarray(widths, np.float64)
        ok = np.zeros(len(centers))
        tried = np.flatnonzero(np.isfinite(widths) & (widths > 0))
        if len(tried) == 0:
            return ok
        caster, mass, hulls = self._target_of(T)
        g = self.grasps
        approach, _, _ = find_approach(caster, centers[tried], axes[tried], g.gripper_geometry(), g.n_approaches,
                                       g.collision_spacing, toward=mass.com)
        poses = grasp_pose(centers[tried], axes[tried], approach)
        with tempfile.TemporaryDirectory() as folder:
            results = run_trials(hulls, mass, poses, widths[tried],
                                 gripper_model(self.sim.gripper, self.sim.jaw()), self.sim.trial_protocol(),
                                 self.sim.solver(), self.sim.contact(), Path(folder), self.sim.max_hull_vertices)
        self.trials += len(tried)
        ok[tried] = [float(r.held) for r in results]
        return ok
