"""Test-time silhouette refinement: a known per-axis scale is recovered from the target's own mask."""
from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")


def _scene(extent, scale, az, el, size=137):
    import trimesh

    from deformgrasp.geometry.camera import intrinsics_from_fov, look_at, spherical_eye
    from deformgrasp.geometry.raycast import RayCaster
    from deformgrasp.train.toy import render_view

    tgt = trimesh.creation.box(np.asarray(extent) * scale)
    d = 1.75 * np.linalg.norm(np.asarray(extent) * scale) * 0.8
    T = look_at(spherical_eye(az, el, d), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    K = intrinsics_from_fov(size, size, 49.134)
    _, _, mask = render_view(RayCaster(tgt.vertices, tgt.faces), K, T, size, size)
    return mask, K, T


@pytest.mark.parametrize("scale,az", [((1.2, 0.8, 1.15), 40.0), ((0.85, 1.25, 0.8), 130.0), ((1.1, 1.2, 0.85), 250.0)])
def test_refine_recovers_per_axis_scale_of_a_box(scale, az):
    import trimesh

    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.grasp_transfer import ffd_np
    from deformgrasp.train.silhouette import refine

    extent = np.array([0.2, 0.06, 0.04])
    tpl = trimesh.creation.box(extent)
    mask, K, T = _scene(extent, np.array(scale), az, 27.0)
    box = lattice_box(tpl.vertices, 0.15)
    off, info = refine(tpl.vertices, tpl.faces, np.zeros((4, 4, 4, 3), np.float32), box, mask, K, T)
    got = np.exp(info["log_scale"])
    assert np.all(np.abs(np.log(got / np.array(scale))) < 0.06), (got, scale)
    assert info["loss_after"] < 0.1 * info["loss_before"]
    # the returned offsets are that scaling, as FFD offsets (what grasp contacts are moved with)
    moved = ffd_np(tpl.vertices, off, box)
    np.testing.assert_allclose(moved, tpl.vertices * got, atol=1e-5)


def test_compose_offsets_is_scale_after_deformation():
    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.grasp_transfer import ffd_np
    from deformgrasp.train.silhouette import compose_offsets

    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 3)) * [0.1, 0.03, 0.02]
    box = lattice_box(p, 0.15)
    off = rng.normal(size=(4, 4, 4, 3)).astype(np.float32) * 0.005
    ls, t = np.array([0.2, -0.3, 0.1]), np.array([0.01, -0.02, 0.005])
    c = box.astype(np.float64).mean(0)
    want = c + np.exp(ls) * (ffd_np(p, off, box) - c) + t
    np.testing.assert_allclose(ffd_np(p, compose_offsets(off, box, ls, t), box), want, atol=1e-6)


def test_refine_leaves_offsets_alone_on_an_empty_mask():
    import trimesh

    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.silhouette import refine

    tpl = trimesh.creation.box([0.1, 0.05, 0.03])
    off = np.full((4, 4, 4, 3), 0.001, np.float32)
    out, info = refine(tpl.vertices, tpl.faces, off, lattice_box(tpl.vertices), np.zeros((64, 64), bool),
                       np.eye(3), np.eye(4))
    np.testing.assert_array_equal(out, off)
    assert np.all(info["log_scale"] == 0)


def test_normal_axis_rule_keeps_an_antipodal_axis_on_the_stretched_normals():
    """A slab's faces n.p = +-h stretched by S have normals S^-1 n: the 'normal' rule's axis, J^-T n."""
    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.grasp_transfer import ffd_jacobian
    from deformgrasp.train.silhouette import compose_offsets

    rng = np.random.default_rng(1)
    box = lattice_box(rng.normal(size=(50, 3)) * 0.05, 0.15)
    s = np.array([1.6, 0.7, 1.1])
    off = compose_offsets(np.zeros((4, 4, 4, 3)), box, np.log(s), np.zeros(3))
    J = ffd_jacobian(np.array([[0.01, -0.02, 0.005]]), off, box)[0]
    np.testing.assert_allclose(J, np.diag(s), atol=1e-6)
    n = np.array([1.0, 1.0, 0.5]) / 1.5
    want = n / s / np.linalg.norm(n / s)
    got = np.linalg.solve(J.T, n)
    np.testing.assert_allclose(got / np.linalg.norm(got), want, atol=1e-6)


def test_evaluate_with_silhouette_refinement_and_normal_axes(tmp_path):
    from deformgrasp.train import evaluate, train
    from deformgrasp.train.data import load, view_camera_mask
    from deformgrasp.train.toy import build_toy_dataset

    ds = build_toy_dataset(tmp_path / "ds", per_family=5, views=2, n_points=512, n_grasps=10, families=["mug", "hammer"])
    q = view_camera_mask(load(ds)["parametric-mug-0005"], 0)
    assert q["mask"].any() and q["K"].shape == (3, 3) and q["T"].shape == (4, 4)
    ck = train(ds, tmp_path / "run", dict(retrieval_epochs=1, deform_epochs=1, batch_size=4, train_points=128,
                                          eval_points=256, max_template_grasps=10), log_fn=lambda s: None)
    with pytest.raises(ValueError, match="cannot be set"):
        evaluate(ck, ds, tmp_path / "bad", log_fn=lambda s: None, overrides={"lam": 1.0})
    s = evaluate(ck, ds, tmp_path / "eval", log_fn=lambda s: None,
                 overrides={"silhouette_refine": True, "transfer_axis": "normal", "variants": ["deformed", "rigid"]})
    assert s["overrides"]["silhouette_refine"] is True and s["rigid_scale_fits"] == 2  # aggregate pools by it
    assert 0 <= s["deformed_oracle_top50"] <= s["deformed_oracle_top5"] <= s["deformed_oracle_best"] <= 1
    rows = pq.read_table(tmp_path / "eval" / "results.parquet").to_pylist()
    assert all(r["deformed_seconds_fit"] > 0 for r in rows) and all(r["rigid_seconds_fit"] == 0 for r in rows)


def _tapered(mesh, taper):
    """mesh with its y and z half-widths scaled by (1 + taper * x / half-length): a non-affine change."""
    import trimesh

    v = np.array(mesh.vertices, np.float64)
    f = 1 + taper * v[:, 0] / np.abs(v[:, 0]).max()
    return trimesh.Trimesh(v * np.stack([np.ones_like(f), f, f], 1), mesh.faces, process=False)


@pytest.mark.parametrize("az", [35.0, 200.0])
def test_refine_lattice_follows_a_taper_that_a_scale_cannot(az):
    """A box template and a tapered box target (one end 1.8x the other's width): the per-axis scale fit leaves
    the taper; refitting every control point to the same mask must follow it, in the 3D Chamfer to the target
    (which the fit never sees) and in the silhouette loss, without moving what the mask says nothing of."""
    import trimesh
    from scipy.spatial import cKDTree

    from deformgrasp.geometry.camera import intrinsics_from_fov, look_at, spherical_eye
    from deformgrasp.geometry.raycast import RayCaster
    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.grasp_transfer import ffd_np
    from deformgrasp.train.silhouette import refine, refine_lattice
    from deformgrasp.train.toy import render_view

    tpl = trimesh.creation.box([0.2, 0.06, 0.04]).subdivide().subdivide().subdivide()
    tgt = _tapered(tpl, 0.3)
    T = look_at(spherical_eye(az, 55.0, 0.45), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    K = intrinsics_from_fov(137, 137, 49.134)
    _, _, mask = render_view(RayCaster(tgt.vertices, tgt.faces), K, T, 137, 137)
    box = lattice_box(tpl.vertices, 0.15)
    scaled, s_info = refine(tpl.vertices, tpl.faces, np.zeros((4, 4, 4, 3), np.float32), box, mask, K, T)
    fitted, info = refine_lattice(tpl.vertices, tpl.faces, scaled, box, mask, K, T)
    truth = np.asarray(tgt.vertices)  # the subdivided box: its vertices cover the surface every 6 mm
    tree = cKDTree(truth)

    def chamfer(off):
        p = ffd_np(np.asarray(tpl.vertices), off, box)
        return np.mean(tree.query(p)[0] ** 2) + np.mean(cKDTree(p).query(truth)[0] ** 2)

    assert info["loss_after"] < 0.5 * info["loss_before"], info
    assert chamfer(fitted) < 0.8 * chamfer(scaled), (chamfer(fitted), chamfer(scaled))
    # the wide end got wider and the narrow end narrower: the taper's sign, not just a better fit
    v = ffd_np(np.asarray(tpl.vertices), fitted, box)
    wide, narrow = v[:, 0] > 0.08, v[:, 0] < -0.08
    assert np.ptp(v[wide, 1]) > 1.2 * np.ptp(v[narrow, 1])
    assert 0 < info["moved"] <= 0.3


def test_refine_lattice_keeps_a_fitted_shape_and_an_empty_mask():
    """Starting where the mask already agrees, the fit barely moves; with an empty mask it returns its start."""
    import trimesh

    from deformgrasp.train.ffd import lattice_box
    from deformgrasp.train.silhouette import refine_lattice

    extent = np.array([0.2, 0.06, 0.04])
    tpl = trimesh.creation.box(extent).subdivide().subdivide()
    mask, K, T = _scene(extent, np.ones(3), 40.0, 30.0)
    box = lattice_box(tpl.vertices, 0.15)
    start = np.zeros((4, 4, 4, 3), np.float32)
    out, info = refine_lattice(tpl.vertices, tpl.faces, start, box, mask, K, T)
    assert info["moved"] < 0.02 and info["loss_after"] <= info["loss_before"]
    same, _ = refine_lattice(tpl.vertices, tpl.faces, start + 0.001, box, np.zeros((64, 64), bool), K, T)
    np.testing.assert_array_equal(same, start + 0.001)
