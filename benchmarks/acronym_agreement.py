"""grasp_sim's trial against ACRONYM's FleX label on ACRONYM's own grasps: Cohen's kappa.

    python benchmarks/acronym_agreement.py [GRASPS.h5 MESH.obj] [--quick] [--protocol NAME]
        [--mass h5|protocol] [--set key=value ...]

Reads an ACRONYM grasp file (Eppner et al., ICRA 2021; the keys are in
../shared/fixtures/acronym/README.md): its Panda hand poses `grasps/transforms`, the
object's `object/scale`, `object/mass`, `object/com`, `object/inertia` and `object/friction`,
and the label `grasps/qualities/flex/object_in_gripper`. The mesh (ShapeNetSem units) is
scaled by `object/scale`, decomposed by CoACD as the collision stage does for a watertight
mesh, and every grasp is tried with grasp_sim's trial (the named protocol, default the
stage's default), the Franka hand placed at ACRONYM's pose: ACRONYM's hand frame is the grasp
frame 0.105 m back along the approach, so the grasp pose is `T @ translate(0, 0, 0.105)`
(the inverse of deformgrasp.exchange.acronym's). The fingers start fully open (ACRONYM opens
them to 0.08 m), not pre-shaped.

--mass h5 (the default): the object's mass, centre of mass, inertia and friction are the
file's (ACRONYM's density 150); --mass protocol: the protocol's test mass (GraspGen: 1 kg)
with the file's centre of mass, and the inertia scaled to it.

Prints the confusion table (rows: ACRONYM, columns: ours), the held rates, our outcome words
against ACRONYM's label, and a last line `kappa K`. --quick tries a seeded sample of 200
grasps (under 3 minutes on one core here) for CI. Without GRASPS.h5 MESH.obj it takes ACRONYM's
example mug from ../shared/fixtures/acronym beside the clone; where that is missing (a user's
clone) it says so and ends on `kappa n/a`.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
import yaml  # noqa: E402

ACRONYM_TCP = 0.105  # m, hand base to the fingertips' centre (panda.urdf's grasp target)


def cohen_kappa(a: np.ndarray, b: np.ndarray) -> float:
    """Cohen's kappa of two boolean labelings: (observed - chance agreement) / (1 - chance)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    po = float(np.mean(a == b))
    pe = float(a.mean() * b.mean() + (1 - a.mean()) * (1 - b.mean()))
    return 1.0 if pe == 1.0 else (po - pe) / (1.0 - pe)


def read_acronym(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        return dict(transforms=np.asarray(f["grasps/transforms"], np.float64),
                    label=np.asarray(f["grasps/qualities/flex/object_in_gripper"]).astype(bool),
                    scale=float(f["object/scale"][()]), mass=float(f["object/mass"][()]),
                    com=np.asarray(f["object/com"], np.float64),
                    inertia=np.asarray(f["object/inertia"], np.float64),
                    friction=float(f["object/friction"][()]))


def hulls_of_mesh(mesh: trimesh.Trimesh, threshold: float | None = None,
                  max_convex_hull: int | None = None) -> list:
    """CoACD hulls of a watertight mesh at the collision stage's default settings (or another
    concavity threshold and hull cap)."""
    from deformgrasp.geometry.convex import decompose
    from deformgrasp.stages.collision import CollisionParams

    c = CollisionParams()
    options = dict(threshold=c.threshold if threshold is None else threshold,
                   max_convex_hull=c.max_convex_hull if max_convex_hull is None else max_convex_hull,
                   preprocess_mode="off" if mesh.is_watertight else "on",
                   resolution=c.resolution, mcts_nodes=c.mcts_nodes,
                   mcts_iterations=c.mcts_iterations, mcts_max_depth=c.mcts_max_depth,
                   max_ch_vertex=c.max_ch_vertex, merge=True, seed=0)
    return decompose(mesh.vertices, mesh.faces, options, c.timeout_s)


EXAMPLE = Path(__file__).resolve().parent.parent.parent / "shared" / "fixtures" / "acronym"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("grasps", type=Path, nargs="?", default=EXAMPLE / "mug.h5")
    ap.add_argument("mesh", type=Path, nargs="?", default=EXAMPLE / "mug.obj")
    ap.add_argument("--quick", action="store_true", help="a seeded sample of 200 grasps")
    ap.add_argument("--protocol", default=None, help="grasp_sim.protocol (default: the stage's)")
    ap.add_argument("--mass", choices=("h5", "protocol"), default="h5")
    ap.add_argument("--coacd-threshold", type=float, default=None,
                    help="CoACD concavity threshold (default: the collision stage's)")
    ap.add_argument("--max-hulls", type=int, default=None,
                    help="CoACD hull cap (default: the collision stage's; -1: none)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="another grasp_sim parameter, as `deformgrasp --set grasp_sim.KEY=VALUE`")
    a = ap.parse_args(argv)
    if a.grasps == EXAMPLE / "mug.h5" and not EXAMPLE.is_dir():
        print(f"acronym_agreement: ACRONYM's example grasps are not at {EXAMPLE} (they sit beside the clone "
              "in CI); pass GRASPS.h5 MESH.obj")
        print("kappa n/a")
        return 0
    for p in (a.grasps, a.mesh):
        if not p.is_file():
            print(f"acronym_agreement: {p} is not a file", file=sys.stderr)
            return 2

    from deformgrasp.geometry.mass import MassProperties, principal_frame
    from deformgrasp.physics.grippers import gripper_model, translate
    from deformgrasp.physics.session import run_trials
    from deformgrasp.stages.grasp_sim import GraspSimParams

    h = read_acronym(a.grasps)
    kw = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in a.set)}
    if a.protocol:
        kw["protocol"] = a.protocol
    kw.setdefault("gripper", "panda")
    kw.setdefault("preshape_clearance", None)  # ACRONYM opens the hand fully
    if a.mass == "h5":
        kw.setdefault("friction", h["friction"])
    p = GraspSimParams(**kw)
    if p.gripper != "panda":
        print("acronym_agreement: ACRONYM's grasps are Franka hand poses; gripper must be panda",
              file=sys.stderr)
        return 2

    mesh = trimesh.load(a.mesh, force="mesh")
    mesh.apply_scale(h["scale"])
    t0 = time.process_time()
    hulls = hulls_of_mesh(mesh, a.coacd_threshold, a.max_hulls)
    t_hulls = time.process_time() - t0
    mass = h["mass"] if a.mass == "h5" or p.test_mass is None else p.test_mass
    inertia = h["inertia"] * (mass / h["mass"])
    moments, axes = principal_frame(inertia)
    props = MassProperties(mass, h["com"], inertia, moments, axes)

    n = len(h["transforms"])
    idx = np.arange(n)
    if a.quick:
        idx = np.sort(np.random.default_rng(0).choice(n, size=min(200, n), replace=False))
    poses = h["transforms"][idx] @ translate(0.0, 0.0, ACRONYM_TCP)
    widths = np.full(len(idx), 0.08)
    t0 = time.process_time()
    with tempfile.TemporaryDirectory() as folder:
        results = run_trials(hulls, props, poses, widths, gripper_model("panda"),
                             p.trial_protocol(), p.solver(), p.contact(), Path(folder),
                             p.max_hull_vertices)
    t_trials = time.process_time() - t0
    ours = np.array([r.held for r in results])
    theirs = h["label"][idx]

    print(f"{a.grasps}: {len(idx)} of {n} grasps; protocol {p.protocol}, mass {mass:.4g} kg "
          f"({a.mass}), friction {p.friction:g}, grip {p.grip_force:g} N; {len(hulls)} hulls")
    print(f"CPU: hulls {t_hulls:.1f} s, trials {t_trials:.1f} s ({1e3 * t_trials / len(idx):.1f} ms each)")
    print(f"held: ACRONYM {theirs.mean():.3f}, ours {ours.mean():.3f}")
    print(f"{'':>16}{'ours held':>11}{'ours not':>10}")
    for name, row in (("ACRONYM held", theirs), ("ACRONYM not", ~theirs)):
        print(f"{name:>16}{int((row & ours).sum()):>11}{int((row & ~ours).sum()):>10}")
    words = collections.Counter((bool(t), r.outcome) for t, r in zip(theirs, results))
    for label in (True, False):
        print(f"ACRONYM {'held' if label else 'not '}: " + ", ".join(
            f"{w} {c}" for (t, w), c in sorted(words.items(), key=lambda x: -x[1]) if t == label))
    print(f"kappa {cohen_kappa(theirs, ours):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
