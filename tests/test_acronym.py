"""ACRONYM's grasp files: the hand frame against ACRONYM's own mug, the exact round trip
(import-grasps then the writer), and `deformgrasp export` of a small dataset read the way
ACRONYM's own tools read a file (acronym_tools load_mesh / load_grasps)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

h5py = pytest.importorskip("h5py", reason="the ACRONYM format needs the [export] extra (h5py)")
trimesh = pytest.importorskip("trimesh")

from deformgrasp.app.wiring import run_recipe  # noqa: E402
from deformgrasp.app.recipe import load_recipe  # noqa: E402
from deformgrasp.exchange import acronym  # noqa: E402
from deformgrasp.geometry.raycast import RayCaster, contacts_along_axis  # noqa: E402
from deformgrasp.physics.grippers import base_pose, panda  # noqa: E402
from deformgrasp.pipeline.job import Selection  # noqa: E402
from deformgrasp.schemas.rows import table_to_rows  # noqa: E402

ACRONYM = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "acronym"
CLI = [sys.executable, "-m", "deformgrasp.app.cli"]


def cli(*args, check=True):
    p = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, env=dict(os.environ))
    if check and p.returncode != 0:
        raise AssertionError(f"deformgrasp {' '.join(map(str, args))} exited {p.returncode}:\n{p.stdout}\n{p.stderr}")
    return p


@pytest.fixture(scope="module")
def mug():
    if not (ACRONYM / "mug.h5").is_file():
        pytest.skip(f"ACRONYM's example mug not found at {ACRONYM} (it sits beside the clone in CI)")
    with h5py.File(ACRONYM / "mug.h5", "r") as h:
        T = h["grasps/transforms"][()]
        held = h["grasps/qualities/flex/object_in_gripper"][()]
        scale = h["object/scale"][()]
    m = trimesh.load(ACRONYM / "mug.obj", force="mesh")
    return T, held, m.vertices * scale, m.faces


def _between_fingers(T, vertices, faces, z, axis=0):
    """(n,) whether the open Panda (0.08 m) closing along the hand's `axis` at height z meets the mesh."""
    centres = T[:, :3, 3] + z * T[:, :3, 2]
    return contacts_along_axis(RayCaster(vertices, faces), centres, T[:, :3, axis], 0.08)[0]


def test_the_hand_offset_puts_acronyms_mug_between_the_fingers_and_out_of_the_palm(mug):
    # ACRONYM's gripper marker: fingers at x = +-0.041 from z = 0.066 (cross bar) to 0.112 (tips).
    T, _, v, f = mug
    zs = np.arange(0.0, 0.1125, 0.0025)
    hit = np.array([_between_fingers(T, v, f, z) for z in zs])
    assert hit[zs >= 0.066].any(axis=0).all()          # every grasp: the mug lies along the fingers
    assert not hit[zs < 0.066].any()                    # and never reaches in to the palm
    at_target = _between_fingers(T, v, f, -acronym.HAND_IN_GRASP[2, 3])  # the grasp centre, 0.105 m
    assert at_target.mean() > 0.9
    assert not _between_fingers(T, v, f, 0.0).any()     # the transform's origin is the hand base, not the TCP
    # x is the closing axis: closing along y at the same point meets the mug less often
    assert _between_fingers(T, v, f, 0.105, axis=1).mean() < at_target.mean() - 0.1


def test_the_acronym_hand_is_the_panda_hand_grasp_sim_places_turned_about_the_approach():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = q * np.sign(np.linalg.det(q)), rng.normal(size=3) * 0.1
    rz = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # -90 deg about z
    hand = acronym.hand_transforms(pose)
    want = base_pose(pose, panda())
    np.testing.assert_allclose(hand[:3, 3], want[:3, 3], atol=1e-12)
    np.testing.assert_allclose(hand[:3, :3] @ rz, want[:3, :3], atol=1e-12)
    np.testing.assert_allclose(hand[:3, 3], pose[:3, 3] - 0.105 * pose[:3, 2], atol=1e-12)


def test_import_then_export_of_acronyms_mug_gives_the_same_transforms_and_labels(mug, tmp_path):
    T, held, _, _ = mug
    out = tmp_path / "mug.grasps.parquet"
    cli("import-grasps", "--format", "acronym", ACRONYM / "mug.h5", ACRONYM / "mug.obj", "--to", out)
    table = pq.read_table(out)
    rows = table_to_rows(table)
    assert len(rows) == 2000 and rows[0]["object_id"] == "acronym-mug"
    # the contacts lie on the closing line through the pose origin, jaw a on the -x side
    ok = np.isfinite([r["width"] for r in rows])
    assert ok.mean() > 0.9
    for r in (r for r, y in zip(rows[:50], ok[:50]) if y):
        x, c = r["pose"][:3, 0], r["pose"][:3, 3]
        assert np.linalg.norm(np.cross(r["contact_a"] - c, x)) < 1e-6
        assert np.dot(r["contact_b"] - r["contact_a"], x) > 0
    grasps = {"pose": np.stack([r["pose"] for r in rows]), "grasp_id": [r["grasp_id"] for r in rows]}
    labels = np.asarray(table.column("object_in_gripper"))
    m = trimesh.creation.box((0.05, 0.05, 0.05))
    h5 = tmp_path / "acronym-mug.h5"
    acronym.write_object_file(h5, grasps=grasps, outcomes=labels, vertices=m.vertices, faces=m.faces,
                              volume=m.volume, density=150.0, friction=1.0, mesh_file="box.obj")
    with h5py.File(h5, "r") as h:
        back = h["grasps/transforms"][()]
        back_labels = h["grasps/qualities/flex/object_in_gripper"][()]
    err = np.abs(back - T).max()
    print(f"round trip of ACRONYM's mug: max |transform difference| = {err:.3g} over {len(T)} grasps")
    assert err < 1e-9
    np.testing.assert_array_equal(back_labels, held)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("acronym") / "ds"
    small = ["grasps.num_grasps=10", "grasps.num_candidates=40", "grasp_sim.top_k=3", "grasp_sim.num_spread=3"]
    run_recipe(out, load_recipe(overrides=small), stages=["ingest", "watertight", "grasps", "collision", "grasp_sim"],
               sel=Selection(limit=2))
    return out


def _load_like_acronym_tools(path: Path, mesh_root: Path):
    """What acronym_tools' load_mesh and load_grasps do with a file: join object/file to the mesh
    root, scale by object/scale; transforms and object_in_gripper index for index."""
    with h5py.File(path, "r") as h:
        mesh = trimesh.load(mesh_root / h["object/file"][()].decode(), force="mesh")
        mesh.apply_scale(h["object/scale"][()])
        return mesh, h["grasps/transforms"][()], h["grasps/qualities/flex/object_in_gripper"][()]


@pytest.mark.slow
def test_export_writes_one_acronym_file_per_object_that_acronyms_loader_reads(small_dataset, tmp_path):
    import deformgrasp

    to = tmp_path / "acronym"
    cli("export", "--format", "acronym", "--out", small_dataset, "--to", to)
    d = deformgrasp.open_dataset(small_dataset)
    ids = sorted(set(d["grasps"].to_table(columns=["object_id"]).column("object_id").to_pylist()))
    assert sorted(p.stem for p in to.glob("*.h5")) == ids
    for oid in ids:
        mesh, T, labels = _load_like_acronym_tools(to / f"{oid}.h5", to)
        stored = d.rows("meshes", oid)[0]
        np.testing.assert_allclose(mesh.vertices, stored["vertices"], atol=1e-7)  # metres, scale 1
        sims = {r["grasp_id"]: r for r in d.rows("grasp_sim", oid)}
        grasps = {r["grasp_id"]: r for r in d.rows("grasps", oid)}
        with h5py.File(to / f"{oid}.h5", "r") as h:
            ids_in_file = h["grasps/grasp_id"][()].tolist()
            rfc = h["grasps/qualities/deformgrasp/rfc"][()]
            mass, com, density = h["object/mass"][()], h["object/com"][()], h["object/density"][()]
            assert h["gripper/type"][()].decode() == "franka_panda"
        assert sorted(ids_in_file) == sorted(sims)       # the default: only grasps with a trial
        for i, gid in enumerate(ids_in_file):
            np.testing.assert_allclose(T[i], grasps[gid]["pose"] @ acronym.HAND_IN_GRASP, atol=1e-12)
            assert labels[i] == int(sims[gid]["outcome"] == "held")
            assert rfc[i] == grasps[gid]["rfc"]
        assert labels.min() >= 0 and set(labels.tolist()) <= {0, 1}
        assert mass == pytest.approx(density * stored["volume"], rel=1e-12)
        assert mass == pytest.approx(next(iter(sims.values()))["mass"], rel=1e-12)
        np.testing.assert_allclose(com, mesh.center_mass, atol=1e-6)

    every = tmp_path / "every"
    cli("export", "--format", "acronym", "--out", small_dataset, "--to", every, "--grasps", "all")
    with h5py.File(every / f"{ids[0]}.h5", "r") as h:
        labels = h["grasps/qualities/flex/object_in_gripper"][()]
    assert len(labels) == len(d.rows("grasps", ids[0]))
    tried = len(d.rows("grasp_sim", ids[0]))
    assert 0 < tried < len(labels) and (labels == acronym.NOT_TRIED).sum() == len(labels) - tried


@pytest.mark.slow
def test_export_and_import_refuse_what_they_cannot_run_with_in_one_sentence(small_dataset, tmp_path):
    bare = tmp_path / "bare"
    run_recipe(bare, load_recipe(overrides=["grasps.num_grasps=10", "grasps.num_candidates=40"]),
               stages=["ingest", "watertight", "grasps"], sel=Selection(limit=1))
    p = cli("export", "--format", "acronym", "--out", bare, "--to", tmp_path / "x", check=False)
    assert p.returncode == 2 and "no grasp_sim table" in p.stderr and "Traceback" not in p.stderr
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(mesh)
    p = cli("import-grasps", "--format", "acronym", junk, mesh, "--to", tmp_path / "g.parquet", check=False)
    assert p.returncode == 2 and "not a readable ACRONYM h5 file" in p.stderr and "Traceback" not in p.stderr


def test_without_h5py_the_commands_name_the_extra_in_one_sentence(tmp_path):
    shadow = tmp_path / "no-h5py"
    shadow.mkdir()
    (shadow / "h5py.py").write_text("raise ModuleNotFoundError(\"No module named 'h5py'\", name='h5py')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(shadow), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run([*CLI, "import-grasps", "--format", "acronym", "x.h5", "x.obj"], capture_output=True,
                       text=True, env=env, cwd=tmp_path)
    assert p.returncode == 2 and "deformgrasp[export]" in p.stderr and "Traceback" not in p.stderr
