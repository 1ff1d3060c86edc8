"""`parts` and `grasp_parts`: labels follow the watertight mesh's faces; contacts take their face's part."""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
import trimesh

from deformgrasp.schemas import arrow as A
from deformgrasp.sources import parametric as P
from deformgrasp.stages import run_one
from deformgrasp.stages.grasp_parts import STAGE as GRASP_PARTS, GraspPartsParams
from deformgrasp.stages.parts import STAGE as PARTS

SCALE, OFFSET = 1.3, np.array([0.01, -0.02, 0.03])


def _table(cols: dict[str, tuple[list, pa.DataType]]) -> pa.Table:
    return pa.table({k: A.to_arrow(v, t) for k, (v, t) in cols.items()})


def _meshes_table(object_id: str, mesh: trimesh.Trimesh) -> pa.Table:
    return _table(dict(object_id=([object_id], A.string), vertices=([mesh.vertices], A.ragged(A.f32, 3)),
                       faces=([mesh.faces], A.ragged(A.i32, 3)), scale=([SCALE], A.f64), offset=([OFFSET], A.fixed(A.f64, 3))))


@pytest.fixture
def mug(tmp_path, monkeypatch):
    """A cached parametric mug, and a 'watertight' version of it: re-triangulated, scaled and moved."""
    monkeypatch.setenv("DEFORMGRASP_CACHE", str(tmp_path))
    src = P.ensure("2")
    row = dict(object_id="parametric-mug-0001", category="mug", source_path="mug/mug-0001.obj", split="train")
    v, f, part = P.make_shape("mug", 1)
    wt = trimesh.Trimesh(v * SCALE + OFFSET, f, process=False).subdivide()  # a different triangulation
    return src, row, wt, part


def test_watertight_faces_take_the_label_of_the_source_part_they_lie_on(mug):
    src, row, wt, _ = mug
    out = run_one(PARTS, row, tables={"meshes": _meshes_table(row["object_id"], wt)}, source_root=src)
    assert len(out) == 1
    r = out[0]
    assert r["labeled"] and r["part_names"] == ["body", "handle"]
    assert r["face_part"].shape == (len(wt.faces),) and r["face_part"].dtype == np.int16
    assert r["label_distance"] < 1e-6  # subdivided faces lie exactly on the source faces
    # Handle faces are the ones outside the body's radius, on +x.
    c = (wt.triangles_center - OFFSET) / SCALE
    r_xy = np.hypot(c[:, 0], c[:, 1])
    body_r = r_xy[r["face_part"] == 0].max()
    assert (r_xy[r["face_part"] == 1] > body_r * 0.8).all()
    assert (r["face_part"] == 1).sum() > 0.2 * len(wt.faces)


def test_object_without_sidecar_labels_gets_one_unlabeled_part(tmp_path):
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    box.export(tmp_path / "box.obj")
    row = dict(object_id="dir-box", category="uncategorized", source_path="box.obj", split="train")
    out = run_one(PARTS, row, tables={"meshes": _meshes_table("dir-box", box)}, source_root=tmp_path)
    assert out[0]["part_names"] == ["unlabeled"] and not out[0]["labeled"]
    assert (out[0]["face_part"] == 0).all() and len(out[0]["face_part"]) == len(box.faces)


def test_grasp_part_is_the_common_part_or_mixed_and_preference_marks_the_handle(mug):
    src, row, wt, _ = mug
    meshes = _meshes_table(row["object_id"], wt)
    p = run_one(PARTS, row, tables={"meshes": meshes}, source_root=src)[0]
    parts = _table(dict(object_id=([row["object_id"]], A.string), face_part=([p["face_part"]], A.ragged(pa.int16())),
                        part_names=([p["part_names"]], pa.list_(A.string))))
    on = {k: wt.triangles_center[p["face_part"] == i][:3] for i, k in enumerate(p["part_names"])}
    a = np.concatenate([on["handle"], on["body"], on["handle"][:1]])
    b = np.concatenate([on["handle"][::-1], on["body"][::-1], on["body"][:1]])
    grasps = _table(dict(object_id=([row["object_id"]] * 7, A.string), grasp_id=(list(range(10, 17)), A.i64),
                         contact_a=(list(a), A.vec3), contact_b=(list(b), A.vec3)))
    tables = {"grasps": grasps, "meshes": meshes, "parts": parts}
    out = run_one(GRASP_PARTS, row, tables=tables)
    assert [r["part"] for r in out] == ["handle"] * 3 + ["body"] * 3 + ["mixed"]
    assert [r["grasp_id"] for r in out] == list(range(10, 17))
    assert [r["preferred"] for r in out] == [True] * 3 + [False] * 4  # default prefer: {mug: handle}
    kept = run_one(GRASP_PARTS, row, tables=tables, params=GraspPartsParams(keep_only_preferred=True))
    assert [r["grasp_id"] for r in kept] == [10, 11, 12]
    # A category with no preference: every grasp is preferred.
    free = run_one(GRASP_PARTS, row, tables=tables, params=GraspPartsParams(prefer={}))
    assert all(r["preferred"] for r in free)
