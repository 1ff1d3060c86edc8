"""The watertight stage and its algorithm: every messy input becomes a valid, faithful solid."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from deformgrasp.geometry.watertight import MeshInputError, check_volume, make_watertight, surface_fidelity
from deformgrasp.schemas.rows import rows_to_table
from deformgrasp.schemas import get as get_schema
from deformgrasp.stages import BadInput, run_one
from deformgrasp.meshio.geometry import load_mesh
from deformgrasp.stages.watertight import STAGE, WatertightParams

# Fixtures that take long at 128 (a 100-triangle soup spanning the box, a 43k-face assembly) run coarser here.
RESOLUTION = {"soup.stl": 32, "cycloidal.ply": 64}
USABLE = ["bunny.ply", "cycloidal.ply", "fuze.obj", "joined_tetrahedra.obj", "monkey.glb", "multibody.stl",
          "notenoughindices.obj", "plane.ply", "rabbit.obj", "soup.stl", "teapot.stl", "tube.obj", "two_objects.obj"]
# Their source surface lies partly inside the solid (internal faces, a part inside a part, overlapping
# triangles), which the conversion drops on purpose: for them the bound applies to the visible part.
HIDDEN_INSIDE = {"cycloidal.ply", "joined_tetrahedra.obj", "rabbit.obj", "soup.stl", "two_objects.obj"}


def _solid(v, f, **kw):
    out_v, out_f, info = make_watertight(v, f, **kw)
    assert check_volume(out_v, out_f) == [], info
    return out_v, out_f, info


@pytest.mark.parametrize("name", USABLE)
def test_fixture_becomes_faithful_solid(fixtures_dir, name):
    src = load_mesh(fixtures_dir / name)
    v, f, info = _solid(src.vertices, src.faces, resolution=RESOLUTION.get(name, 128))
    assert len(f) <= 20000 * 1.05
    fid = surface_fidelity(src.vertices, src.faces, v, f)
    assert fid["reverse"] <= 0.005 + (0.002 if name == "soup.stl" else 0), fid
    assert fid["visible"] <= 0.005, fid
    if name not in HIDDEN_INSIDE:
        assert fid["forward"] <= 0.005, fid


def test_empty_fixture_is_refused_clearly(fixtures_dir):
    with pytest.raises(BadInput, match="no triangle mesh|no vertices"):
        load_mesh(fixtures_dir / "empty.obj")
    row = dict(object_id="x", category="thing", source_path="empty.obj", source_scale=1.0)
    with pytest.raises(BadInput, match="empty"):
        run_one(STAGE, row, source_root=fixtures_dir)


def test_single_sheet_becomes_thin_solid():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    out_v, out_f, info = _solid(v, f)
    m = trimesh.Trimesh(out_v, out_f)
    thickness = m.volume / 1.0
    assert 0 < thickness < 2 * 0.5 / 128 * 1.01  # 2 * half_thickness cells
    assert np.allclose(m.bounds[:, :2], [[0, 0], [1, 1]], atol=0.01)


def test_open_box_is_closed_faithfully():
    box = trimesh.creation.box()
    keep = np.abs(box.face_normals[:, 2] - 1) > 1e-6  # drop the top face
    v, f, info = _solid(box.vertices, box.faces[keep])
    assert info["method"].startswith("flood_fill")
    assert surface_fidelity(box.vertices, box.faces[keep], v, f)["forward"] < 0.005


def test_inverted_winding_is_turned_outward():
    box = trimesh.creation.box()
    v, f, info = _solid(box.vertices, box.faces[:, ::-1])
    assert info["method"] == "already_closed"
    assert trimesh.Trimesh(v, f).volume == pytest.approx(1.0)


def test_overlapping_boxes_become_their_union():
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([0.5, 0, 0])
    both = trimesh.util.concatenate([a, b])
    v, f, info = _solid(both.vertices, both.faces)
    assert trimesh.Trimesh(v, f).volume == pytest.approx(1.5, rel=0.02)


def test_many_loose_open_parts():
    rng = np.random.default_rng(0)
    parts = []
    for c in rng.uniform(-1, 1, (200, 3)):
        s = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
        s.apply_translation(c)
        parts.append(trimesh.Trimesh(s.vertices, s.faces[::2]))  # every other face: open, loose
    m = trimesh.util.concatenate(parts)
    v, f, info = _solid(m.vertices, m.faces, resolution=64)
    assert info["num_components"] > 100
    assert surface_fidelity(m.vertices, m.faces, v, f)["reverse"] < 0.01


def test_nan_vertices_are_refused():
    box = trimesh.creation.box()
    v = box.vertices.copy()
    v[0] = np.nan
    with pytest.raises(MeshInputError, match="NaN"):
        make_watertight(v, box.faces)


def test_zero_area_faces_are_dropped_and_rest_survives():
    box = trimesh.creation.box()
    f = np.concatenate([box.faces, [[0, 0, 1], [2, 2, 2]]])
    v, f2, info = _solid(box.vertices, f)
    assert info["method"] == "already_closed" and len(f2) == 12
    with pytest.raises(MeshInputError, match="zero area"):
        make_watertight(box.vertices, np.array([[0, 0, 1], [3, 3, 3]]))


def test_points_only_and_too_many_faces_are_refused():
    with pytest.raises(MeshInputError, match="point cloud"):
        make_watertight(np.zeros((5, 3)), np.zeros((0, 3), int))
    box = trimesh.creation.box()
    with pytest.raises(MeshInputError, match="max_input_faces"):
        make_watertight(box.vertices, box.faces, max_input_faces=11)


def test_two_million_face_mesh_is_refused_clearly_and_the_batch_goes_on(tmp_path):
    from deformgrasp.app.wiring import run_recipe as run
    from deformgrasp.app.recipe import load_recipe

    src = tmp_path / "meshes"
    src.mkdir()
    # 2,000,000 faces: a triangulated 1000 x 1000 grid sheet, written as binary PLY.
    n = 1001
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    verts = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    assert len(faces) == 2_000_000
    trimesh.Trimesh(verts, faces, process=False).export(src / "huge.ply")
    trimesh.creation.box().export(src / "box.obj")
    out = tmp_path / "ds"
    run(out, load_recipe(source=f"dir:{src}"), stages=["ingest", "watertight"])
    import pyarrow.parquet as pq

    errors = pq.read_table(out / "errors").to_pylist()
    assert [(e["stage"], e["error"]) for e in errors] == [("watertight", "BadInput")]
    assert "2000000 faces" in errors[0]["message"].replace(",", "") and "max_input_faces" in errors[0]["message"]
    assert pq.read_table(out / "meshes").num_rows == 1  # the box went through


def _bundled(oid):
    from deformgrasp.sources.bundled import candidates, data_root

    row = {c["object_id"]: c for c in candidates(data_root())}[oid]
    return row, data_root()


@pytest.mark.parametrize("oid", ["bundled-mug", "bundled-duck", "bundled-random-000", "bundled-random-123",
                                 "bundled-random-777"])
def test_bundled_object_row_is_metric_centred_solid(oid):
    row, root = _bundled(oid)
    rows = run_one(STAGE, row, source_root=root)
    rows_to_table(get_schema("meshes"), rows)  # fits the declared schema
    r = rows[0]
    assert check_volume(r["vertices"], r["faces"]) == []
    lo, hi = r["vertices"].min(0), r["vertices"].max(0)
    assert np.allclose((lo + hi) / 2, 0, atol=1e-6)  # frame: bbox centre at the origin
    rules = WatertightParams().size_rules
    if row["category"] in rules:  # size rule: the category's longest side
        assert (hi - lo).max() == pytest.approx(rules[row["category"]], rel=1e-5)
    else:  # otherwise Dex-Net's: the smallest side is 0.04 m
        assert (hi - lo).min() == pytest.approx(WatertightParams().default_min_side, rel=1e-4)
    # Stacked random_urdfs parts bury some source surface inside the solid: the bound holds on what stays visible.
    assert r["fidelity_visible"] <= 0.005 and r["fidelity_reverse"] <= 0.005
    src = load_mesh(root / row["source_path"])
    back = (r["vertices"].astype(np.float64) - r["offset"]) / r["scale"]  # object = source * scale + offset
    assert np.allclose(back.min(0), src.vertices.min(0), atol=0.01 * np.ptp(src.vertices, 0).max())


def test_source_size_mode_uses_urdf_scale():
    row, root = _bundled("bundled-random-000")
    r = run_one(STAGE, row, source_root=root, params=WatertightParams(size_mode="source"))[0]
    assert r["scale"] == pytest.approx(row["source_scale"])


def test_rows_are_deterministic():
    row, root = _bundled("bundled-mug")
    a = rows_to_table(get_schema("meshes"), run_one(STAGE, row, source_root=root, params=WatertightParams(resolution=64)))
    b = rows_to_table(get_schema("meshes"), run_one(STAGE, row, source_root=root, params=WatertightParams(resolution=64)))
    assert a.equals(b)


# ------------------------------------------------------------- closed convex parts a hair apart

def _stack(gaps, sizes=((1.0, 1.0, 0.5), (0.6, 0.8, 0.4), (0.9, 0.3, 0.7))):
    """Closed boxes stacked along z with the given gaps between them (pybullet random_urdfs style)."""
    boxes, z = [], 0.0
    for k, size in enumerate(sizes):
        b = trimesh.creation.box(size)
        b.apply_translation([0.05 * k, -0.03 * k, z + size[2] / 2])
        boxes.append(b)
        z += size[2] + (gaps[k] if k < len(gaps) else 0.0)
    return trimesh.util.concatenate(boxes), boxes


def _survives_float32_row(v, f):
    """What a meshes row promises: float32 vertices, all distinct, no zero-area face, and trimesh's
    default processing (which merges coincident vertices) leaves it a volume with nothing merged."""
    v32 = np.asarray(v, np.float32).astype(np.float64)
    assert len(np.unique(v32, axis=0)) == len(v32), "two vertices at one float32 position"
    t = v32[f]
    assert (np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) > 0).all(), "zero-area face"
    m = trimesh.Trimesh(v32, f)  # default processing
    assert m.is_volume and len(m.vertices) == len(v32) and len(m.faces) == len(f)
    assert check_volume(v32, f) == []


@pytest.mark.parametrize("gap", [0.0, 2e-6, 2e-5, 2e-4])
def test_boxes_a_hair_apart_become_one_shell_without_flood_fill(gap):
    both, boxes = _stack([gap, gap])
    v, f, info = _solid(both.vertices, both.faces)
    # exactly touching faces already union into one shell; any gap needs the grown union
    assert info["method"] == ("closed_union" if gap == 0 else "hair_gap_union") and info["resolution"] == 0
    m = trimesh.Trimesh(v, f, process=False)
    assert len(m.split(only_watertight=False)) == 1  # one shell: no faces left at one place
    diag = float(np.linalg.norm(both.extents))
    # every part grows by 2e-4 of the diagonal, so the volume grows by about that times the area
    grown = sum(b.volume for b in boxes) + (2e-4 * diag * sum(b.area for b in boxes) if gap else 0.0)
    assert m.volume == pytest.approx(grown, rel=0.01)
    fid = surface_fidelity(both.vertices, both.faces, v, f)
    assert fid["visible"] < 5e-4 and fid["reverse"] < 5e-4, fid  # the 128^3 flood fill is ~1.3e-3
    _survives_float32_row(v, f)


def test_a_gap_too_wide_for_a_hair_but_closed_by_the_flood_fill_is_filled():
    both, _ = _stack([2e-3, 0.0])  # ~1e-3 of the diagonal: not a hair, still under a flood-fill cell
    _, _, info = _solid(both.vertices, both.faces)
    assert info["method"].startswith("flood_fill")


def test_well_separated_parts_stay_separate_closed_bodies():
    both, _ = _stack([0.3, 0.3])
    v, f, info = _solid(both.vertices, both.faces)
    assert info["method"] == "already_closed"
    assert len(trimesh.Trimesh(v, f, process=False).split(only_watertight=False)) == 3


def test_non_convex_parts_a_hair_apart_go_to_the_flood_fill():
    ring = trimesh.creation.annulus(0.2, 0.5, 0.3)  # closed, not convex
    top = trimesh.creation.box((1.0, 1.0, 0.2))
    top.apply_translation([0, 0, 0.15 + 0.1 + 2e-5])
    both = trimesh.util.concatenate([ring, top])
    _, _, info = _solid(both.vertices, both.faces)
    assert info["method"].startswith("flood_fill")


@pytest.mark.parametrize("oid", ["bundled-random-444", "bundled-random-321", "bundled-random-125",
                                 "bundled-random-000", "bundled-random-990"])
def test_random_urdfs_take_the_hair_gap_union_and_rows_stay_volumes(oid):
    row, root = _bundled(oid)
    r = run_one(STAGE, row, source_root=root)[0]
    assert r["method"] == "hair_gap_union"
    # its surface is 2e-4 of the diagonal off the source (the flood fill's is ~1.4e-3); source faces
    # just under it (stacked parts' touching faces) count as visible, so `visible` is looser
    assert r["fidelity_reverse"] < 5e-4 and r["fidelity_visible"] <= 0.005
    _survives_float32_row(r["vertices"], r["faces"])


def test_fidelity_figures_are_the_same_on_every_call():
    # random_urdfs 613 is a closed union whose source faces are partly hidden inside it; trimesh's
    # `contains` (used to decide which) retries along unseeded random rays, and fidelity_visible
    # went 2.6e-5 / 7.5e-5 between two calls on the same mesh
    row, root = _bundled("bundled-random-613")
    src = load_mesh(root / row["source_path"])
    v, f, _ = make_watertight(src.vertices, src.faces)
    first = surface_fidelity(src.vertices, src.faces, v, f)
    for _ in range(12):  # the old code gave two values in 8 calls
        assert surface_fidelity(src.vertices, src.faces, v, f) == first


def test_a_two_sided_sheet_counts_as_one_piece():
    # ShapeNet draws thin parts two-sided (each face twice, once per winding): no edge has exactly two faces, and
    # counting by face adjacency gave a 288-face bottle 288 components.
    from deformgrasp.geometry.watertight import count_pieces

    grid = trimesh.creation.box().faces  # 12 faces of one connected box surface
    two_sided = np.concatenate([grid, grid[:, ::-1]])
    far = trimesh.creation.box().faces + 8  # a second box, apart
    assert count_pieces(two_sided, 8) == 1
    assert count_pieces(np.concatenate([two_sided, far]), 16) == 2


def test_a_mesh_that_only_closes_on_a_coarser_grid_is_not_refined_back_up():
    # A soup whose flood fill was valid only at a coarser grid than asked: the refinement once asked for the
    # finer grid again, fell back to the coarse one, and looped for ever (the fixture soup.stl hung the tests).
    import deformgrasp.geometry.watertight as W

    calls = []
    real = W._flood_fill

    def coarse_only(v, f, lo, hi, res, *rest, **kw):
        calls.append(res)
        assert len(calls) < 5, f"flood fills asked for: {calls}"  # fail, not hang, on the looping code
        return real(v, f, lo, hi, min(res, 16), *rest[:4], 16, *rest[5:], **kw)

    s = trimesh.creation.icosphere(2)
    keep = s.triangles_center[:, 2] < 0.9  # open: the flood fill runs
    W._flood_fill, saved = coarse_only, W._flood_fill
    try:
        v, f, info = W.make_watertight(s.vertices, s.faces[keep], resolution=32, min_resolution=16,
                                       target_distance=1e-9)
    finally:
        W._flood_fill = saved
    assert calls == [32] and info["resolution"] == 16 and not check_volume(v, f)
