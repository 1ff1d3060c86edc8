"""collision stage: CoACD in a child process, coverage, failures as errors, URDF export into pybullet."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from deformgrasp.geometry import convex
from deformgrasp.geometry.urdf import hulls_of, write_urdf
from deformgrasp.stages import BadInput, run_one
from deformgrasp.stages import collision as collision_stage

from helpers import fault_env
from test_geometry_tables import centred, meshes_table, random_urdf

# Small CoACD settings keep each run around a second on a shared core.
FAST = collision_stage.CollisionParams(resolution=500, mcts_iterations=40, mcts_nodes=10, timeout_s=60)


def run(name, mesh, params=FAST, seed=0):
    return run_one(collision_stage.STAGE, {"object_id": name}, tables={"meshes": meshes_table(name, mesh)},
                   params=params, seed=seed)


@pytest.fixture(scope="module")
def annulus():
    return centred(trimesh.creation.annulus(0.02, 0.05, 0.03))


@pytest.fixture(scope="module")
def annulus_row(annulus):
    return run("annulus", annulus)[0]


def test_hulls_cover_the_mesh_and_are_convex(annulus, annulus_row):
    row = annulus_row
    hulls = hulls_of(row)
    assert row["num_hulls"] == len(hulls) > 1  # a ring is not convex
    vo, fo = row["hull_vertex_offsets"], row["hull_face_offsets"]
    assert vo[0] == fo[0] == 0 and vo[-1] == len(row["vertices"]) and fo[-1] == len(row["faces"])
    for v, f in hulls:
        h = trimesh.Trimesh(v, f, process=False)
        assert h.is_volume and h.volume == pytest.approx(h.convex_hull.volume, rel=1e-6)
    assert row["coverage"] >= 0.99
    s, _ = trimesh.sample.sample_surface(annulus, 5000, seed=1)
    assert convex.coverage(s, hulls, 1e-3) >= 0.99
    # the hulls approximate the ring, not its convex hull (the hole stays mostly open)
    assert row["mesh_volume"] <= row["volume"] < 1.5 * row["mesh_volume"]
    assert not any(convex.coverage(np.zeros((1, 3)), [h], 0.0) for h in hulls)  # centre of the hole


def test_same_seed_same_row(annulus, annulus_row):
    again = run("annulus", annulus)[0]
    for k in ("vertices", "faces", "hull_vertex_offsets", "coverage", "volume"):
        assert np.array_equal(again[k], annulus_row[k]), k


def test_coacd_timeout_is_an_error_not_a_hang(annulus):
    with pytest.raises(BadInput, match=r"CoACD timed out after 0.01 s"):
        run("annulus", annulus, FAST.model_copy(update={"timeout_s": 0.01}))


def test_coacd_crash_is_an_error_with_the_signal(annulus, monkeypatch):
    # the child really dies by SIGABRT, as CoACD's failed assertions do
    for k, v in fault_env(DEFORMGRASP_TEST_COACD_ABORT="1").items():
        monkeypatch.setenv(k, v)
    with pytest.raises(BadInput, match=r"CoACD crashed \(exit code -6 / SIGABRT\)"):
        run("annulus", annulus)
    monkeypatch.delenv("DEFORMGRASP_TEST_COACD_ABORT")
    assert run("annulus", trimesh.creation.box((0.05, 0.05, 0.05)))[0]["num_hulls"] == 1


def test_urdf_loads_in_pybullet_and_rests_on_a_plane(annulus, annulus_row, tmp_path):
    import pybullet as p
    import pybullet_data

    path = write_urdf(annulus_row, tmp_path, "annulus", mass=0.2, visual_mesh=annulus)
    cid = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        plane = p.loadURDF("plane.urdf", physicsClientId=cid)
        body = p.loadURDF(str(path), basePosition=[0, 0, 0.1], physicsClientId=cid)
        shapes = p.getCollisionShapeData(body, -1, physicsClientId=cid)
        assert len(shapes) == annulus_row["num_hulls"]
        lo, hi = (np.array(x) for x in p.getAABB(body, -1, physicsClientId=cid))
        # AABB = mesh bbox grown by pybullet's collision margin (4 mm per side here)
        grow = (hi - lo) - annulus.extents
        assert (grow > -1e-4).all() and (grow < 1e-2).all()
        assert p.getDynamicsInfo(body, -1, physicsClientId=cid)[0] == pytest.approx(0.2)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        for _ in range(480):
            p.stepSimulation(physicsClientId=cid)
        lo, hi = (np.array(x) for x in p.getAABB(body, -1, physicsClientId=cid))
        assert abs(lo[2]) < 5e-3  # resting on the plane at z = 0, not fallen through
        assert np.linalg.norm(p.getBaseVelocity(body, physicsClientId=cid)[0]) < 1e-2
        assert plane >= 0
    finally:
        p.disconnect(cid)


def test_random_urdf_object_decomposes():
    mesh = random_urdf(9)
    row = run("urdf9", mesh)[0]
    assert row["num_hulls"] >= 1 and row["coverage"] >= 0.99


def _decompose_box(_):
    box = trimesh.creation.box((0.05, 0.04, 0.03))
    return len(convex.decompose(box.vertices, box.faces, {"preprocess_mode": "off"}, 60))


def test_child_process_works_inside_loky_and_daemonic_dask_workers():
    from joblib import Parallel, delayed

    assert Parallel(n_jobs=2, backend="loky")(delayed(_decompose_box)(i) for i in range(2)) == [1, 1]
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        assert client.submit(_decompose_box, 0).result(timeout=60) == 1


def test_collision_row_fits_schema_and_reads_back(annulus_row):
    from deformgrasp.schemas.rows import rows_to_table, table_to_rows
    from deformgrasp.schemas import get

    t = rows_to_table(get("collision"), [annulus_row])
    back = table_to_rows(t)[0]
    assert [len(h[1]) for h in hulls_of(back)] == [len(h[1]) for h in hulls_of(annulus_row)]
    df = t.to_pandas()  # plain pandas reads it: lists of arrays
    assert len(df["hull_face_offsets"][0]) == annulus_row["num_hulls"] + 1
