"""`grasp_sim`: try grasps in pybullet and record what happens, as ACRONYM and GraspGen do.

Reads `meshes` (volume, and the watertight mesh for mass properties), `collision` (the CoACD
hulls the object is made of) and `grasps` (pose, width, rfc); writes one row per grasp tried.
The physics (grippers, the hull body, the protocol, the outcome words) is
`deformgrasp.physics`; this module chooses the grasps, maps parameters and builds rows.

Which grasps (`top_k`, `num_spread`): the object's top_k grasps by rfc (what a user who
keeps the best grasps would get, and what the report's top-1/5/10 success rates need), plus
`num_spread` drawn across the rest of the rfc range: the range from the lowest to the highest
remaining rfc is cut into num_spread equal bins and one grasp is drawn at random (obj.rng)
from each non-empty bin, then the count is topped up at random from what is left. The spread
rows are a random sample within each rfc bin, so the report's calibration curve can be read
on them without the selection that chose the top_k.

robust_success (`robust_trials`, `robust_grasps`): 4 more trials of 4 of those grasps, each
under rfc's pose and friction noise (geometry.pose_noise). Features of every tried grasp
(`grasp_features`) for `deformgrasp report`'s scores.

Cost, measured on 60 bundled objects at the default (docs/grasp-sim-protocol.md): about 0.75
core-s per object (20 nominal trials, ~0.47 s; 16 robust trials at ~14 ms each), against 0.27
for version 1.
"""
from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from ..geometry.gripper import ParallelJaw
from ..geometry.grasp_quality import Sigmas
from ..geometry.mass import ACRONYM_DENSITY, ACRONYM_FRICTION, mass_properties
from ..geometry.urdf import hulls_of
from ..physics.protocol import hull_count_problem
from ..physics.protocol import GRASPGEN_TUGS, Contact, Protocol, Solver
from ..schemas import arrow as A
from .base import BadInput, ObjectInput, Params, Stage


# Named protocols (docs/grasp-sim-protocol.md gives each number's source). A preset fills the
# parameters a recipe leaves out; a parameter the recipe sets wins over it.
PROTOCOLS: dict[str, dict] = {
    # GraspGen / GraspDataGen (NVlabs 2025, scripts/graspgen/grasp_sim.py): 1 kg object,
    # friction 1, 250 Hz, close and hold 1 s, five 0.5 s tugs of 1 g x mass, Franka hand. The
    # grip force is the finger joints' effort limit of pybullet_data's panda.urdf (20 N).
    "graspgen": dict(test_mass=1.0, friction=1.0, time_step=1 / 250,
                     max_grip_dv=1.0, grip_force=20.0, close_s=1.0, tug_s=0.5, tug_accel=9.81,
                     tug_directions=[list(d) for d in GRASPGEN_TUGS], shake_s=0.0),
    # ACRONYM (Eppner et al. 2021, FleX; code never released): density 150, friction 1, close
    # then shake, Franka hand; the shake's amplitude, frequency and length are not published.
    "acronym": dict(test_mass=None, density=ACRONYM_DENSITY, friction=1.0,
                    time_step=1 / 240, max_grip_dv=1.0, grip_force=20.0, close_s=1.0,
                    tug_directions=[], shake_s=1.0),
    # grasp_sim version 1's numbers (before issue 23): the grasps stage's 5 cm jaw, ACRONYM's
    # density with GraspGen's tugs, 5 N (judged as version 2 judges: stops, moved, penetrated)
    "legacy": dict(gripper="parallel_jaw", test_mass=None, density=ACRONYM_DENSITY,
                   friction=1.0, time_step=1 / 240, max_grip_dv=4.0, grip_force=5.0,
                   close_s=1.0, tug_s=0.5, tug_accel=9.81, tug_directions=[list(d) for d in GRASPGEN_TUGS], shake_s=0.0),
}


class GraspSimParams(Params):
    protocol: Literal["graspgen", "acronym", "legacy"] = Field(
        "graspgen",
        description="the named protocol whose numbers fill every parameter below that the "
                    "recipe leaves out (docs/grasp-sim-protocol.md): graspgen (the default, "
                    "GraspGen's 1 kg and five tugs), acronym (density 150 and a shake), legacy "
                    "(grasp_sim version 1)")
    gripper: Literal["parallel_jaw", "panda"] = Field(
        "panda", description="left out: grasps.gripper, the one the grasps were sampled for (a "
                             "recipe naming another is refused; protocol legacy names "
                             "parallel_jaw); panda: the Franka hand of pybullet_data (0.08 m "
                             "opening); parallel_jaw: Dex-Net's 5 cm box jaw (its sizes below)")
    top_k: int = Field(10, ge=0, description="try the object's top_k grasps by rfc")
    num_spread: int = Field(10, ge=0, description="and this many more drawn across the rfc range")
    # robust_success: K trials of a grasp under rfc's noise (geometry.pose_noise)
    robust_trials: int = Field(4, ge=0, description="K, noisy trials per robust grasp (0: no "
                               "robust_success)")
    robust_grasps: int = Field(4, ge=0, description="this many of the grasps tried also get "
                               "robust_success: top_k and spread rows in turn (K and this "
                               "keep the main job within 17 minutes on 2 cores)")
    sigma_gripper_trans: float = Field(0.005, ge=0, description="m (= grasps.sigma_gripper_trans)")
    sigma_gripper_rot: float = Field(0.001, ge=0, description="rad (= grasps.sigma_gripper_rot)")
    sigma_object_trans: float = Field(0.01, ge=0, description="m (= grasps.sigma_object_trans)")
    sigma_object_rot: float = Field(0.01, ge=0, description="rad (= grasps.sigma_object_rot)")
    sigma_friction: float = Field(0.1, ge=0, description="(= grasps.sigma_friction), std of "
                                  "the trial's friction")
    # The parallel jaw: the grasps stage's sizes (its defaults; keep them equal to grasps.*)
    max_width: float = Field(0.05, gt=0, description="opening, m (= grasps.max_width)")
    finger_thickness: float = Field(0.01, gt=0, description="m (= grasps.finger_thickness)")
    finger_width: float = Field(0.02, gt=0, description="m (= grasps.finger_width)")
    finger_length: float = Field(0.04, gt=0, description="m (= grasps.finger_length)")
    tip_past_center: float = Field(0.01, ge=0, description="m (= grasps.tip_past_center)")
    palm_thickness: float = Field(0.01, gt=0, description="m (= grasps.palm_thickness)")
    # Object and contact
    test_mass: float | None = Field(1.0, gt=0, description="kg, every object's mass in the "
                                    "trial (GraspGen 1.0); None: density x volume")
    density: float = Field(ACRONYM_DENSITY, gt=0, description="kg/m^3 when test_mass is None "
                                                              "(ACRONYM 150)")
    friction: float = Field(ACRONYM_FRICTION, ge=0, description="Coulomb friction of object "
                                                                "on pad (ACRONYM 1.0)")
    pad_spinning_friction: float = Field(
        0.005, ge=0, description="m; torsional friction = this x friction x normal force "
                                 "(a soft-finger patch of Dex-Net's 5 mm finger radius)")
    max_hull_vertices: int = Field(32, ge=0, description="simplify each hull to at most this "
                                                         "many vertices; 0: as CoACD made it")
    hold_force: float = Field(300.0, gt=0, description="N, the constraint holding the hand "
                                                       "(VGN 300)")
    finger_mass_ratio: float = Field(
        1.0, gt=0, description="finger mass / object mass (a numerical choice: force-driven, "
                               "held fingers' inertia does not enter the outcome, and pybullet "
                               "converges when they weigh about what the object does)")
    # Solver
    time_step: float = Field(1 / 250, gt=0, description="s, the longest step (GraspGen 1/250)")
    solver_iterations: int = Field(20, ge=1, description="pybullet solver iterations per step")
    max_grip_dv: float = Field(1.0, gt=0, description="m/s; light objects get a shorter step: "
                                                      "dt <= max_grip_dv x mass / grip_force (at "
                                                      "4.0, 13 g under 20 N: pads 2 mm deep)")
    # Protocol (deformgrasp.physics.trial.Protocol documents each step)
    penetration_tol: float = Field(0.001, ge=0, description="m; deeper initial overlap of the "
                                                            "open gripper: initial_collision")
    preshape_clearance: float | None = Field(0.005, ge=0, description="m; start the fingers "
                                             "this far outside the contacts (None: fully open)")
    close_speed: float = Field(0.1, gt=0, description="m/s per finger while approaching")
    grip_force: float = Field(20.0, gt=0, description="N per finger once both touch (panda.urdf's "
                                                      "finger effort limit)")
    grip_ramp_s: float = Field(0.05, ge=0, description="s for the grip force to ramp up")
    close_s: float = Field(1.0, gt=0, description="s, the longest closing (GraspGen 1.0)")
    stall_speed: float = Field(0.002, gt=0, description="m/s; slower fingers have stalled")
    stall_steps: int = Field(4, ge=1, description="steps below stall_speed that end closing")
    settle_s: float = Field(0.05, ge=0, description="s held still before the tugs")
    tug_s: float = Field(0.5, ge=0, description="s per tug, at most (GraspGen 0.5)")
    tug_accel: float = Field(9.81, ge=0, description="m/s^2; tug force = this x mass (1 g)")
    tug_directions: list[tuple[float, float, float]] = Field(
        list(GRASPGEN_TUGS), description="grasp frame, normalised (GraspGen's)")
    shake_s: float = Field(0.0, ge=0, description="s of ACRONYM-style shaking after the tugs "
                                                  "(0: off)")
    shake_amplitude: float = Field(0.01, ge=0, description="m")
    shake_frequency: float = Field(2.0, gt=0, description="Hz")
    lost_distance: float = Field(0.01, gt=0, description="m moved and pads off: lost, stop")
    early_stop: bool = Field(True, description="end a trial once its outcome is certain")
    check_steps: int = Field(4, ge=1, description="steps between checks during the tugs")
    # 24 since version 3: at 8 a tug ended on an object still speeding up from rest, and the
    # labels agreed less with the converged reference (docs/grasp-sim-protocol.md)
    min_tug_steps: int = Field(24, ge=1, description="steps each tug lasts at least")
    rest_speed: float = Field(0.01, gt=0, description="m/s; slower (between checks) is at rest")
    rest_spin: float = Field(0.5, gt=0, description="rad/s; slower turning is at rest")
    rest_checks: int = Field(2, ge=1, description="checks at rest in a row that end a tug")
    tug_end: Literal["rest", "projected"] = Field(
        "rest", description="when a tug ends early: 'rest' (at rest rest_checks checks in a row) "
                            "or 'projected' (the displacement projected to the tug's end stays "
                            "within projection_margin x the limits, rest_checks checks in a row)")
    projection_margin: float = Field(0.5, gt=0, le=1, description="share of max_motion and "
                                     "max_rotation the projected displacement must stay under")
    stop_when_moved: bool = Field(False, description="end the trial once the object moved or "
                                  "turned past max_motion or max_rotation (decided: not held)")
    max_penetration: float = Field(0.002, gt=0, description="m; a deeper overlap of gripper and "
                                   "object while closing or holding: penetrated, not held")
    max_motion: float = Field(0.01, gt=0, description="m; the object's centre of mass moving "
                              "more than this relative to the hand under the load: moved, not held")
    max_rotation: float = Field(0.26, gt=0, description="rad; the object turning more than this "
                                "relative to the hand under the load: moved, not held")

    @model_validator(mode="before")
    @classmethod
    def _fill_from_protocol(cls, data):
        if not isinstance(data, dict):
            return data
        name = data.get("protocol", "graspgen")
        if name not in PROTOCOLS:
            return data  # the Literal names the choices
        return {**PROTOCOLS[name], **data}

    @model_validator(mode="after")
    def _tries_some_grasp(self):
        if self.top_k == 0 and self.num_spread == 0:
            raise ValueError("top_k and num_spread are both 0: grasp_sim would try no grasp; set either to at "
                             "least 1")
        return self

    def mass_of(self, vertices, faces, volume: float | None = None):
        """The trial's mass properties of a watertight mesh: test_mass (the mesh's shape and
        centre of mass, its inertia scaled to that mass), or density x volume."""
        if self.test_mass is None:
            return mass_properties(vertices, faces, self.density, volume)
        vol = mass_properties(vertices, faces, 1.0, volume).mass
        return mass_properties(vertices, faces, self.test_mass / vol, volume)

    def trial_protocol(self) -> Protocol:
        names = [f.name for f in dataclasses.fields(Protocol)]
        kw = {n: getattr(self, n) for n in names}
        kw["tug_directions"] = tuple(tuple(float(x) for x in d) for d in self.tug_directions)
        return Protocol(**kw)

    def solver(self) -> Solver:
        return Solver(self.time_step, self.solver_iterations, self.max_grip_dv)

    def contact(self) -> Contact:
        return Contact(self.friction, self.pad_spinning_friction, self.hold_force,
                       self.finger_mass_ratio)

    def sigmas(self) -> Sigmas:
        return Sigmas(self.sigma_gripper_trans, self.sigma_gripper_rot, self.sigma_object_trans,
                      self.sigma_object_rot, self.sigma_friction)

    def jaw(self) -> ParallelJaw:
        return ParallelJaw(self.max_width, self.finger_thickness, self.finger_width,
                           self.finger_length, self.tip_past_center, self.palm_thickness)


def select_grasps(rfc: np.ndarray, grasp_id: np.ndarray, top_k: int, num_spread: int,
                  rng: np.random.Generator):
    """Indices of the grasps to try and why each was chosen (see the module docstring).

    rfc, grasp_id : (n,) arrays;  returns (m,) int indices, (m,) str 'top_k' | 'spread',
    in the order top_k (best first), then spread (by rfc descending)
    """
    rfc = np.nan_to_num(np.asarray(rfc, np.float64), nan=-np.inf)
    order = np.lexsort((np.asarray(grasp_id), -rfc))  # rfc descending, then grasp_id
    top, rest = order[:top_k], order[top_k:]
    picked: list[int] = []
    if num_spread > 0 and len(rest):
        lo, hi = rfc[rest].min(), rfc[rest].max()
        edges = np.linspace(lo, hi, num_spread + 1)
        bin_of = np.clip(np.searchsorted(edges, rfc[rest], side="right") - 1, 0, num_spread - 1)
        for b in range(num_spread):
            members = rest[bin_of == b]
            if len(members):
                picked.append(int(members[rng.integers(len(members))]))
        left = np.setdiff1d(rest, picked)
        extra = min(num_spread - len(picked), len(left))
        if extra > 0:
            picked += [int(i) for i in rng.choice(left, size=extra, replace=False)]
    spread = np.asarray(picked, np.int64)
    spread = spread[np.lexsort((np.asarray(grasp_id)[spread], -rfc[spread]))] if len(spread) else spread
    idx = np.concatenate([top, spread]).astype(np.int64)
    return idx, np.array(["top_k"] * len(top) + ["spread"] * len(spread), dtype=object)


def robust_rows(why: np.ndarray, n: int) -> np.ndarray:
    """Positions (in the tried order) of the n grasps that get robust_success: top_k and
    spread rows taken in turn (the best by rfc, a random one across the rfc range, the second
    best, ...), so that the robust label covers the rfc range and not only the top."""
    top = [i for i, w in enumerate(why) if w == "top_k"]
    spread = [i for i, w in enumerate(why) if w != "top_k"]
    turns = [i for pair in zip(top, spread) for i in pair]
    longer = top if len(top) > len(spread) else spread
    turns += longer[min(len(top), len(spread)):]
    return np.asarray(turns[:n], np.int64)


def robust_draws(poses: np.ndarray, grasp_ids: np.ndarray, seed: int, p: GraspSimParams):
    """robust_trials noisy copies of each grasp frame and their frictions (geometry.pose_noise),
    each grasp's drawn from its own generator seeded by (the object's seed, which is the
    recipe seed's and the object id's, grasp id): a grasp's draws do not depend on which
    other grasps were tried. Returns poses (n * K, 4, 4) in grasp order, frictions (n * K,)."""
    from ..geometry.pose_noise import perturbed_poses

    k = p.robust_trials
    out, mus = [np.zeros((0, 4, 4))], [np.zeros(0)]
    for pose, gid in zip(poses, grasp_ids):
        q, m = perturbed_poses(pose, p.sigmas(), k, np.random.default_rng([seed, int(gid)]),
                               p.friction)
        out.append(q)
        mus.append(m)
    return np.concatenate(out), np.concatenate(mus)


def grasp_features(g, idx: np.ndarray, mass, mesh_vertices: np.ndarray, max_opening: float) -> dict:
    """Physical features of the tried grasps (each (m,) float64; docs/grasp-sim-protocol.md):

    ferrari_canny : the grasps stage's epsilon (geometry.grasp_quality.ferrari_canny with its
        defaults: soft fingers of 5 mm, 8 cone edges, torques scaled by 1 / median extent)
        about the trial's centre of mass, for every tried grasp (0.4 ms each)
    com_lever : m, distance from the centre of mass to the contact line (the line through
        both contacts): the lever arm a load through the centre of mass has about the grasp
    com_depth : m, the centre of mass along the approach from the grasp centre (positive:
        beyond it, away from the palm)
    width_ratio : the grasp's contact width over the gripper's opening
    normal_cos : the smaller of the two contacts' |normal . closing axis| (1: both faces
        square to the pads; at or below cos(atan(mu)) the grasp is outside the friction cone)
    """
    from ..geometry.grasp_quality import ferrari_canny

    col = lambda name: np.asarray(A.to_numpy(g.column(name)), np.float64)[idx]  # noqa: E731
    ca, cb = col("contact_a").reshape(-1, 3), col("contact_b").reshape(-1, 3)
    na, nb = col("normal_a").reshape(-1, 3), col("normal_b").reshape(-1, 3)
    pose = col("pose").reshape(-1, 4, 4)
    mu = float(np.nanmedian(col("friction"))) if len(idx) else 1.0
    extents = np.ptp(np.asarray(mesh_vertices, np.float64), axis=0)
    eps = ferrari_canny(ca, cb, na, nb, mu, torque_scaling=1.0 / float(np.median(extents)),
                        center_of_mass=mass.com) if len(idx) else np.zeros(0)
    axis, centre = pose[:, :3, 0], pose[:, :3, 3]
    d = mass.com[None, :] - centre
    along = np.einsum("ij,ij->i", d, axis)[:, None] * axis
    normal_cos = np.minimum(np.abs(np.einsum("ij,ij->i", na, axis)),
                            np.abs(np.einsum("ij,ij->i", nb, axis)))
    return dict(ferrari_canny=np.asarray(eps, np.float64),
                com_lever=np.linalg.norm(d - along, axis=1),
                com_depth=np.einsum("ij,ij->i", d, pose[:, :3, 2]),
                width_ratio=col("width") / max_opening, normal_cos=normal_cos)


def _inputs(obj: ObjectInput, p: GraspSimParams):
    """The object's grasps table, meshes row, hulls and trial mass properties; BadInput where
    one of them cannot make a trial."""
    g = obj.table("grasps")
    if g.num_rows == 0:
        raise BadInput("object has no grasps to try")
    mesh = obj.row("meshes")
    hulls = hulls_of(obj.row("collision"))
    problem = hull_count_problem(len(hulls))
    if problem:
        raise BadInput(problem)
    try:
        mass = p.mass_of(mesh["vertices"], mesh["faces"], float(mesh["volume"]))
    except ValueError as e:
        raise BadInput(f"meshes row: {e}") from None
    return g, mesh, hulls, mass


def robust_labels(robust: list, rob: np.ndarray, n: int, k: int):
    """robust_success, its standard error and the trial count K of each of the n tried grasps,
    from the robust trials (len(rob) x k, grasp by grasp) of the grasps at positions rob; NaN,
    NaN and 0 for the others."""
    held = np.array([r.held for r in robust], float).reshape(len(rob), max(k, 1))
    rs = np.full(n, np.nan)
    rs[rob] = held.mean(axis=1) if len(rob) else rs[:0]
    k_of = np.zeros(n, np.int64)
    k_of[rob] = k
    return rs, np.sqrt(rs * (1 - rs) / max(k, 1)), k_of


def grasp_sim(obj: ObjectInput, p: GraspSimParams) -> list[dict]:
    # pybullet is imported where trials run: it prints a banner on import, and every command
    # imports the stage registry (this module)
    from ..physics.grippers import base_pose, gripper_model
    from ..physics.session import run_trials

    g, mesh, hulls, mass = _inputs(obj, p)
    grasp_id = np.asarray(A.to_numpy(g.column("grasp_id")), np.int64)
    idx, why = select_grasps(A.to_numpy(g.column("rfc")), grasp_id, p.top_k, p.num_spread, obj.rng)
    poses = np.asarray(A.to_numpy(g.column("pose")), np.float64).reshape(-1, 4, 4)[idx]
    widths = np.asarray(A.to_numpy(g.column("width")), np.float64)[idx]
    model = gripper_model(p.gripper, p.jaw())
    if "gripper" in g.column_names and g.num_rows and g.column("gripper")[0].as_py() != p.gripper:
        obj.warn(f"the grasps were sampled for the {g.column('gripper')[0].as_py()} gripper, "
                 f"tried with the {p.gripper} (grasp_sim.gripper)")
    if p.gripper == "parallel_jaw" and (widths > p.max_width).any():
        obj.warn(f"{int((widths > p.max_width).sum())} grasps are wider than grasp_sim.max_width="
                 f"{p.max_width:g} m (is it equal to grasps.max_width?)")
    solver = p.solver()
    n_robust = min(p.robust_grasps, len(idx)) if p.robust_trials > 0 else 0
    rob = robust_rows(why, n_robust)
    noisy, mus = robust_draws(poses[rob], grasp_id[idx[rob]], obj.seed, p)
    with tempfile.TemporaryDirectory(dir=obj.scratch) as folder:
        results = run_trials(hulls, mass, np.concatenate([poses, noisy]),
                             np.concatenate([widths, np.repeat(widths[rob], p.robust_trials)]),
                             model, p.trial_protocol(), solver, p.contact(), Path(folder),
                             p.max_hull_vertices,
                             np.concatenate([np.full(len(poses), p.friction), mus]))
    results, robust = results[:len(poses)], results[len(poses):]
    rs, se, k_of = robust_labels(robust, rob, len(idx), p.robust_trials)
    dt = solver.for_object(mass.mass, p.grip_force).time_step
    feats = grasp_features(g, idx, mass, mesh["vertices"], model.max_opening)
    bases = base_pose(poses, model)
    return [dict(object_id=obj.object_id, grasp_id=int(grasp_id[i]), selected_by=str(w),
                 gripper=p.gripper, outcome=r.outcome, success=r.held,
                 final_width=float(r.final_width), close_linear_motion=r.close_linear,
                 close_angular_motion=r.close_angular, shake_linear_motion=r.shake_linear,
                 shake_angular_motion=r.shake_angular, initial_penetration=float(r.penetration),
                 max_penetration=float(r.max_penetration),
                 robust_success=float(rs[j]), robust_success_se=float(se[j]),
                 robust_trials=int(k_of[j]),
                 clearance=float(r.clearance),
                 **{k: float(v[j]) for k, v in feats.items()},
                 base_pose=b, mass=float(mass.mass), time_step=float(dt), sim_steps=int(r.steps))
            for j, (i, w, r, b) in enumerate(zip(idx, why, results, bases))]


STAGE = Stage(name="grasp_sim", table="grasp_sim", reads=("meshes", "collision", "grasps"),
              params=GraspSimParams, process=grasp_sim, version=3,
              doc="physics trials of grasps in pybullet (GraspGen's protocol by default: Franka hand, 1 kg, five tugs)")
