"""No model input is derived from the target's true geometry: given the same renders, transfer's inputs and
predictions for an object are the same whatever its true mesh is."""
from __future__ import annotations

import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

TARGET, OTHER = "parametric-mug-0005", "parametric-hammer-0003"
GEOMETRY_TABLES = ("meshes", "points", "voxels", "grasps", "parts")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from deformgrasp.train import train
    from deformgrasp.train.toy import build_toy_dataset

    root = tmp_path_factory.mktemp("leak")
    ds = build_toy_dataset(root / "ds", per_family=5, views=2, n_points=512, n_grasps=12, families=["mug", "hammer"])
    ck = train(ds, root / "run", dict(retrieval_epochs=1, deform_epochs=1, batch_size=4, train_points=128,
                                      eval_points=256, max_template_grasps=12, templates_per_family=3, threads=1),
               log_fn=lambda s: None)
    return root, ds, ck


def _swap_geometry(src, dst, target: str, other: str, scale: float) -> None:
    """Copy dataset src to dst, then give `target` the geometry rows of `other`, scaled: its true mesh, points,
    voxels, grasps and parts change; its renders (and every other object) stay as they were."""
    shutil.copytree(src, dst)
    for table in GEOMETRY_TABLES:
        files = sorted((dst / table).glob("*.parquet"))  # the split shards: target and donor may sit apart
        donor = next(r for f in files for r in pq.read_table(f).to_pylist() if r["object_id"] == other)
        for f in files:
            t = pq.read_table(f)
            rows = t.to_pylist()
            for k, r in enumerate(rows):
                if r["object_id"] == target:
                    new = dict(donor, object_id=target)
                    for key in ("vertices", "surface", "center", "contact_a", "contact_b", "origin"):
                        if key in new and new[key] is not None:
                            new[key] = (np.asarray(new[key], np.float64) * scale).tolist()
                    rows[k] = new
            pq.write_table(pa.Table.from_pylist(rows, schema=t.schema), f)


def _recording(monkeypatch):
    """Record every input tensor the two networks see."""
    from deformgrasp.train.deformnet import DeformNet
    from deformgrasp.train.retrieval import RetrievalNet

    seen = []
    for cls in (RetrievalNet, DeformNet):
        orig = cls.forward

        def fwd(self, *args, _orig=orig, _name=cls.__name__):
            seen.append((_name, [a.detach().clone() if a is not None else None for a in args]))
            return _orig(self, *args)

        monkeypatch.setattr(cls, "forward", fwd)
    return seen


def test_transfer_inputs_and_deformed_grasps_do_not_depend_on_the_true_mesh(trained, tmp_path, monkeypatch):
    from deformgrasp.train import transfer

    _, ds, ck = trained
    _swap_geometry(ds, tmp_path / "swapped", TARGET, OTHER, scale=1.7)
    seen = _recording(monkeypatch)
    a = transfer(ck, ds, TARGET)
    n_a = len(seen)
    b = transfer(ck, tmp_path / "swapped", TARGET)
    inputs_a, inputs_b = seen[:n_a], seen[n_a:]
    assert len(inputs_a) == len(inputs_b) > 0
    assert {name for name, _ in inputs_a} == {"RetrievalNet", "DeformNet"}
    for (na, xa), (nb, xb) in zip(inputs_a, inputs_b):
        assert na == nb
        assert all((u is None and v is None) or torch.equal(u, v) for u, v in zip(xa, xb)), na
    for col in ("template_id", "template_grasp_id", "center", "axis", "deformed_contact_a", "deformed_contact_b",
                "template_rfc"):
        assert a.column(col).to_pylist() == b.column(col).to_pylist(), col
    # ... while what happens on the true shape did change: the check can see a different target
    assert a.column("closed").to_pylist() != b.column("closed").to_pylist() or \
        a.column("rfc").to_pylist() != b.column("rfc").to_pylist()


def test_query_reads_only_render_fields(trained):
    from dataclasses import replace

    from deformgrasp.train.data import load
    from deformgrasp.train.query import query_of

    _, ds, _ = trained
    objs = load(ds)
    t, o = objs[TARGET], objs[OTHER]
    fake = replace(t, vertices=o.vertices * 2, faces=o.faces, points=o.points * 2, voxels=~t.voxels, grasps=o.grasps,
                   face_part=o.face_part, part_names=o.part_names)
    qa, qb = query_of(t, 0), query_of(fake, 0)
    for f in ("object_id", "image", "camera", "silhouette", "mask", "K", "T"):
        assert np.array_equal(getattr(qa, f), getattr(qb, f)), f


def test_metric_renders_carry_no_size_through_the_camera(trained):
    from deformgrasp.train.data import camera_distance_mode, load

    _, ds, _ = trained
    assert camera_distance_mode(ds) == "metric"
    objs = load(ds)
    size = np.array([np.ptp(o.points, 0).max() for o in objs.values()])
    dist = np.array([o.cameras[:, 0].mean() for o in objs.values()])
    assert size.max() > 2 * size.min()  # hammers and mugs
    assert abs(np.corrcoef(size, dist)[0, 1]) < 0.6  # relative distances would give ~1


def test_training_warns_on_relative_camera_distances(tmp_path):
    from deformgrasp.train import train
    from deformgrasp.train.toy import build_toy_dataset

    ds = build_toy_dataset(tmp_path / "ds", per_family=3, views=1, n_points=256, n_grasps=5, families=["mug"])
    m = ds / "data_manifest.yaml"
    m.write_text(m.read_text().replace("camera_distance: metric", "camera_distance: relative"))
    with pytest.warns(UserWarning, match="told the target's size"):
        train(ds, tmp_path / "run", dict(retrieval_epochs=0, deform_epochs=0, templates_per_family=2),
              log_fn=lambda s: None)
