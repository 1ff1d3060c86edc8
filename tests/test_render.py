"""The `render` stage: exact cameras, depth/mask agreement, determinism, and bad inputs that never crash."""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pybullet_data
import pytest
import trimesh
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from deformgrasp.geometry import camera
from deformgrasp.schemas.rows import rows_to_table, table_to_rows
from deformgrasp.render.decode import back_project, decode_view
from deformgrasp.render.png import decode_png, depth_to_png, encode_png, encode_rgb_png
from deformgrasp.viz.views import contact_sheet
from deformgrasp.schemas import get
from deformgrasp.stages import BadInput, run_one
from deformgrasp.stages.render import STAGE, RenderParams

DATA = Path(pybullet_data.getDataPath())
SIZE = 0.1  # longest bbox side of the test objects, metres
FEW = RenderParams(num_views=6)


def meshes_table(source: Path, object_id: str) -> tuple[pa.Table, trimesh.Trimesh]:
    """A `meshes` row as the watertight stage would write it (here: the source mesh itself), and
    that mesh in the object frame: longest side SIZE, origin at the bbox centre."""
    from deformgrasp.meshio.geometry import z_up

    m = trimesh.load(str(source), force="mesh", process=False)
    src = z_up(source, m.vertices)  # as every loader of the project reads it (glTF is Y-up)
    lo, hi = src.min(axis=0), src.max(axis=0)
    scale = SIZE / float((hi - lo).max())
    offset = -(lo + hi) / 2 * scale
    v = (src * scale + offset).astype(np.float32)
    t = pa.table(dict(object_id=pa.array([object_id]),
                      vertices=pa.array([v.tolist()], pa.list_(pa.list_(pa.float32(), 3))),
                      faces=pa.array([m.faces.astype(np.int32).tolist()], pa.list_(pa.list_(pa.int32(), 3))),
                      scale=pa.array([scale]), offset=pa.array([offset.tolist()], pa.list_(pa.float64(), 3))))
    return t, trimesh.Trimesh(v.astype(np.float64), m.faces, process=False)


def render(root: Path, rel: str, object_id: str = "bundled-x", params: RenderParams = FEW, seed: int = 0,
           mesh_source: Path | None = None):
    table, mesh = meshes_table(mesh_source or root / rel, object_id)
    rows = run_one(STAGE, dict(object_id=object_id, source="bundled", source_path=rel), {"meshes": table},
                   params=params, seed=seed, source_root=root)
    return rows, mesh


OBJECTS = ["duck.obj", "objects/mug.obj", "random_urdfs/000/000.obj"]


@pytest.fixture(scope="module")
def rendered():
    return {rel: render(DATA, rel) for rel in OBJECTS}


@pytest.mark.parametrize("rel", OBJECTS)
def test_depth_back_projects_onto_mesh(rendered, rel):
    rows, mesh = rendered[rel]
    for r in rows:
        v = decode_view(r)
        pts = back_project(v["depth"], v["K"], v["T_world_to_cam"])
        assert len(pts) > 100
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts[::5])
        assert np.median(dist) < 0.01 * SIZE, f"view {r['view']}: median {np.median(dist):.2e} m"


@pytest.mark.parametrize("rel", OBJECTS)
def test_mask_equals_valid_depth(rendered, rel):
    for r in rendered[rel][0]:
        v = decode_view(r)
        assert v["mask"].any()
        assert np.array_equal(v["mask"], v["depth"] > 0)


@pytest.mark.parametrize("rel", OBJECTS)
def test_mesh_vertices_project_inside_mask(rendered, rel):
    rows, mesh = rendered[rel]
    for r in rows:
        v = decode_view(r)
        uv, z = camera.project(mesh.vertices, v["K"], v["T_world_to_cam"])
        assert (z > 0).all()
        ui = np.rint(uv).astype(int)
        h, w = v["mask"].shape
        inside = (ui[:, 0] >= 0) & (ui[:, 0] < w) & (ui[:, 1] >= 0) & (ui[:, 1] < h)
        assert inside.all(), "the object leaves the frame"
        near = binary_dilation(v["mask"])  # one pixel of slack: silhouette vertices sit on the edge
        assert near[ui[:, 1], ui[:, 0]].mean() >= 0.99


def _egl_or_skip():
    from deformgrasp.render.bullet import client

    try:
        client("egl")
    except RuntimeError as e:
        pytest.skip(f"EGL cannot render here: {e}")


def _ray_cast_view(mesh: trimesh.Trimesh, K: np.ndarray, T: np.ndarray, w: int, h: int):
    """(hit mask (h, w), z-depth (h, w)) of Embree rays through every pixel centre of the OpenCV camera."""
    from deformgrasp.geometry.raycast import RayCaster

    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    R, t = T[:3, :3], T[:3, 3]
    eye = -R.T @ t
    dirs = d_cam @ R  # camera -> world: R^T d
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    hit, pts, _, _ = RayCaster(mesh.vertices, mesh.faces).first_hit(np.repeat(eye[None], len(dirs), 0), dirs)
    z = np.zeros(len(dirs))
    z[hit] = (pts[hit] @ R.T + t)[:, 2]
    return hit.reshape(h, w), z.reshape(h, w)


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_renders_match_ray_casting_through_pixel_centres(renderer):
    """Each renderer's pixels obey the stored K exactly: silhouette and depth agree with Embree rays
    cast through the pixel centres, and the same check is clearly worse half a pixel off (so it
    would catch a wrong pixel-centre convention). EGL runs here on Mesa's software EGL when present."""
    if renderer == "egl":
        _egl_or_skip()
    rows, mesh = render(DATA, "objects/mug.obj", params=RenderParams(num_views=4, renderer=renderer))
    assert {r["renderer"] for r in rows} == {renderer}
    for r in rows:
        v = decode_view(r)
        h, w = v["mask"].shape

        def disagreement(K):
            hit, z = _ray_cast_view(mesh, K, v["T_world_to_cam"], w, h)
            both = hit & v["mask"]
            return (hit ^ v["mask"]).sum() / max(hit.sum(), 1), np.median(np.abs(z[both] - v["depth"][both]))

        frac, dz = disagreement(v["K"])
        # measured 0.0% for both renderers; a camera half a pixel off disagrees on ~3%
        assert frac < 0.01, f"{renderer} view {r['view']}: silhouettes differ on {frac:.1%} of the object"
        assert dz < 1e-3 * SIZE, f"{renderer} view {r['view']}: median depth error {dz:.2e} m"
        Kx = v["K"].copy()
        Kx[0, 2] += 0.5
        assert disagreement(Kx)[0] > 0.01, "the check cannot tell half a pixel apart"


def test_mask_is_pybullets_segmentation_of_the_object(rendered):
    """The stored mask (derived from the depth buffer) is exactly the object's segmentation."""
    import pybullet as p

    from deformgrasp.render.bullet import client

    rows, mesh = rendered["objects/mug.obj"]
    cid, _ = client("tiny")
    p.resetSimulation(physicsClientId=cid)
    vs = p.createVisualShape(p.GEOM_MESH, vertices=mesh.vertices.tolist(), indices=mesh.faces.reshape(-1).tolist(),
                             physicsClientId=cid)
    p.createMultiBody(0, -1, vs, physicsClientId=cid)
    from deformgrasp.render.bullet import PIXEL_SHIFT

    for r in rows[:3]:
        v = decode_view(r)
        h, w = v["mask"].shape
        T = v["T_world_to_cam"]
        near, far = 0.5 * r["distance"], 2.0 * r["distance"]
        P = camera.gl_projection(v["K"], w, h, near, far, PIXEL_SHIFT["tiny"])
        img = p.getCameraImage(w, h, camera.gl_matrix_list(camera.gl_view(T)), camera.gl_matrix_list(P),
                               renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
        seg = np.asarray(img[4]).reshape(h, w) >= 0
        # the stored render is of the source visual; this one of the same vertices in the object frame
        assert (seg ^ v["mask"]).sum() <= 0.01 * seg.sum()


def test_views_follow_r2n2_ranges_and_camera_geometry(rendered):
    rows, mesh = rendered["objects/mug.obj"]
    diag = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    for r in rows:
        assert 0 <= r["azimuth_deg"] < 360 and 25 <= r["elevation_deg"] < 30
        assert 0.65 * 1.75 <= r["distance"] / diag < 0.95 * 1.75
        T = np.asarray(r["extrinsics"])
        eye = -T[:3, :3].T @ T[:3, 3]
        assert np.isclose(np.linalg.norm(eye), r["distance"])
        K = np.asarray(r["intrinsics"])
        assert np.isclose(K[0, 2], (r["width"] - 1) / 2) and np.isclose(K[0, 0], K[1, 1])
        assert np.isclose(2 * np.degrees(np.arctan(r["width"] / 2 / K[0, 0])), 2 * np.degrees(np.arctan(16 / 35)))


def test_opencv_extrinsics_match_pybullet_view_matrix():
    import pybullet as p

    eye, target, up = [0.3, -0.2, 0.25], [0.01, 0.02, -0.01], [0, 0, 1]
    V = np.asarray(p.computeViewMatrix(eye, target, up)).reshape(4, 4).T  # pybullet is column-major
    assert np.allclose(camera.cv_from_gl_view(V), camera.look_at(eye, target, up), atol=1e-6)


def test_rows_fit_schema_and_round_trip(rendered):
    rows, _ = rendered["duck.obj"]
    table = rows_to_table(get("renders"), rows)
    assert table.num_rows == len(rows)
    back = table_to_rows(table)
    assert back[0]["rgb"] == rows[0]["rgb"]
    assert np.array_equal(back[0]["extrinsics"], rows[0]["extrinsics"])
    assert rows[0]["renderer"] == "tiny"  # no GPU on the test machines: auto must fall back


def test_png_columns_are_stored_without_a_second_compression(rendered, tmp_path):
    """PNG bytes are deflated already: the shard stores them as they are, everything else zstd."""
    import pyarrow.parquet as pq

    from deformgrasp.pipeline.store import atomic_write_parquet

    rows, _ = rendered["duck.obj"]
    table = rows_to_table(get("renders"), rows)
    atomic_write_parquet(tmp_path / "r.parquet", table)
    md = pq.ParquetFile(tmp_path / "r.parquet").metadata.row_group(0)
    codec = {md.column(i).path_in_schema.split(".")[0]: md.column(i).compression for i in range(md.num_columns)}
    assert {codec[c] for c in ("rgb", "depth", "mask")} == {"UNCOMPRESSED"}
    assert {v for k, v in codec.items() if k not in ("rgb", "depth", "mask")} == {"ZSTD"}
    back = pq.read_table(tmp_path / "r.parquet")
    assert back.equals(table) and back.schema.field("rgb").metadata == table.schema.field("rgb").metadata


def test_same_seed_identical_bytes_other_object_other_views():
    a, _ = render(DATA, "random_urdfs/001/001.obj", "bundled-random-001")
    b, _ = render(DATA, "random_urdfs/001/001.obj", "bundled-random-001")
    c, _ = render(DATA, "random_urdfs/001/001.obj", "bundled-random-001b")
    for ra, rb in zip(a, b):
        assert ra["rgb"] == rb["rgb"] and ra["depth"] == rb["depth"] and ra["mask"] == rb["mask"]
        assert np.array_equal(ra["extrinsics"], rb["extrinsics"])
    assert [r["azimuth_deg"] for r in a] != [r["azimuth_deg"] for r in c]


def test_png_level_changes_only_the_compression():
    """png_level trades PNG size for speed; the decoded images must stay the same pixels."""
    from deformgrasp.render.decode import decode_view

    fast, _ = render(DATA, "duck.obj", params=FEW.model_copy(update=dict(png_level=0)))
    small, _ = render(DATA, "duck.obj", params=FEW.model_copy(update=dict(png_level=3)))
    for a, b in zip(fast, small):
        va, vb = decode_view(a), decode_view(b)
        for k in ("rgb", "depth", "mask"):
            assert np.array_equal(va[k], vb[k]), k
    size = lambda rows: sum(len(r[k]["bytes"]) for r in rows for k in ("rgb", "depth", "mask"))  # noqa: E731
    assert size(fast) > size(small)


def test_bytes_do_not_depend_on_what_the_client_rendered_before():
    """Bodies are removed (not reset) between objects while textures and meshes stay under a
    budget: an object's bytes must be the same after a textured one, a plain one, or a fresh reset."""
    from deformgrasp.render import bullet as render_bullet

    def bytes_of(rel):
        rows, _ = render(DATA, rel, params=RenderParams(num_views=2))
        return [(r["rgb"], r["depth"], r["mask"]) for r in rows]

    render_bullet._RESIDUE.clear()  # the next scene starts from resetSimulation
    fresh = {rel: bytes_of(rel) for rel in ("duck.obj",)}
    render_bullet._RESIDUE.clear()
    fresh["objects/mug.obj"] = bytes_of("objects/mug.obj")
    seq = ["duck.obj", "objects/mug.obj", "duck.obj", "duck.obj", "objects/mug.obj"]
    for rel in seq:
        assert bytes_of(rel) == fresh[rel], rel
    left = render_bullet._RESIDUE[os.getpid()]
    assert left["texels"] > 0 and len(left["bodies"]) >= 1  # the sequence really ran without resets


def test_grid_mode_spaces_azimuths_evenly():
    rows, _ = render(DATA, "objects/mug.obj", params=RenderParams(num_views=8, view_mode="grid", grid_rings=2))
    az = sorted({round(r["azimuth_deg"], 6) for r in rows})
    assert np.allclose(np.diff(az), 90.0) and len({r["elevation_deg"] for r in rows}) == 2


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_background_colour_fills_outside_mask(renderer):
    """The background asked for, also when it is the renderer's own clear colour (then not composited,
    which CLEAR_RGB must state truly)."""
    from deformgrasp.render.bullet import CLEAR_RGB

    if renderer == "egl":
        _egl_or_skip()
    for bg in [(10, 20, 30), CLEAR_RGB[renderer]]:
        rows, _ = render(DATA, "objects/mug.obj", params=RenderParams(num_views=2, background_rgb=bg,
                                                                        renderer=renderer))
        v = decode_view(rows[0])
        assert (v["rgb"][~v["mask"]] == bg).all()
        assert not (v["rgb"][v["mask"]] == bg).all(-1).any()


def test_duck_texture_is_used():
    textured, _ = render(DATA, "duck.obj", params=RenderParams(num_views=1))
    plain, _ = render(DATA, "duck.obj", params=RenderParams(num_views=1, textures=False))
    t, g = decode_view(textured[0]), decode_view(plain[0])
    rgb = t["rgb"][t["mask"]].astype(float).mean(0)
    assert rgb[0] > rgb[2] + 60  # the duck is yellow
    assert np.ptp(g["rgb"][g["mask"]].astype(float).mean(0)) < 5  # untextured: grey
    assert textured[0]["warnings"] == []


def _duck_copy(root: Path, mtl_text: str, sub: str = "model") -> str:
    d = root / sub
    d.mkdir(parents=True)
    shutil.copy(DATA / "duck.obj", d / "duck.obj")
    (d / "duck.mtl").write_text(mtl_text)
    return f"{sub}/duck.obj"


def _mtl(map_kd: str) -> str:
    return f"newmtl blinn3\nKd 0.64 0.64 0.64\nmap_Kd {map_kd}\n"


def _assert_untextured_with_warning(rows, word):
    assert rows and all(word in " ".join(r["warnings"]) for r in rows), rows[0]["warnings"]
    v = decode_view(rows[0])
    assert np.ptp(v["rgb"][v["mask"]].astype(float).mean(0)) < 8


def test_missing_texture_renders_untextured_with_warning(tmp_path):
    rel = _duck_copy(tmp_path, _mtl("nothere.png"))
    rows, _ = render(tmp_path, rel, params=RenderParams(num_views=2))
    _assert_untextured_with_warning(rows, "not found")


def test_texture_outside_source_root_is_dropped(tmp_path):
    root = tmp_path / "root"
    shutil.copy(DATA / "duckCM.png", tmp_path / "duckCM.png")  # exists, but outside the root
    rel = _duck_copy(root, _mtl("../../duckCM.png"))
    rows, _ = render(root, rel, params=RenderParams(num_views=2))
    _assert_untextured_with_warning(rows, "outside the source root")


def test_texture_inside_root_via_dotdot_is_kept(tmp_path):
    shutil.copy(DATA / "duckCM.png", tmp_path / "duckCM.png")
    rel = _duck_copy(tmp_path, _mtl("../duckCM.png"))
    rows, _ = render(tmp_path, rel, params=RenderParams(num_views=1))
    assert rows[0]["warnings"] == []


@pytest.mark.parametrize("mtl", ["\x00\xff\xfe garbage \x01\nmap_Kd\nKd x y z\nnewmtl\n", "map_Kd duckCM.png\n",
                                 "newmtl blinn3\nmap_Kd -s 1 1 1 -bm 2\n"])
def test_odd_material_file_never_crashes(tmp_path, mtl):
    rel = _duck_copy(tmp_path, mtl)
    rows, mesh = render(tmp_path, rel, params=RenderParams(num_views=2))
    v = decode_view(rows[0])
    assert v["mask"].any() and np.array_equal(v["mask"], v["depth"] > 0)


def test_unreadable_texture_image_warns(tmp_path):
    rel = _duck_copy(tmp_path, _mtl("bad.png"))
    (tmp_path / "model" / "bad.png").write_bytes(b"\x89PNG not really")
    rows, _ = render(tmp_path, rel, params=RenderParams(num_views=1))
    _assert_untextured_with_warning(rows, "texture")


def test_shape_over_pybullet_vertex_cap_is_split(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=7)  # 163842 vertices > 131072 per shape
    sphere.export(tmp_path / "big.obj")
    rows, mesh = render(tmp_path, "big.obj", params=RenderParams(num_views=1))
    v = decode_view(rows[0])
    pts = back_project(v["depth"], v["K"], v["T_world_to_cam"])
    assert np.abs(np.linalg.norm(pts, axis=1) - SIZE / 2).max() < 0.01 * SIZE
    # the silhouette is a full disc: no shape was dropped
    assert v["mask"].sum() > 0.9 * np.pi * (v["mask"].any(0).sum() / 2) ** 2


def test_too_many_vertices_falls_back_to_watertight_mesh(tmp_path):
    trimesh.creation.icosphere(subdivisions=3).export(tmp_path / "s.obj")
    rows, _ = render(tmp_path, "s.obj", params=RenderParams(num_views=1, max_total_vertices=100))
    assert "max_total_vertices" in rows[0]["warnings"][0]
    assert decode_view(rows[0])["mask"].any()


@pytest.mark.parametrize("ext", ["ply", "stl", "glb"])
def test_non_obj_sources_render(tmp_path, ext):
    trimesh.creation.capsule(height=1.0, radius=0.3).export(tmp_path / f"c.{ext}")
    rows, mesh = render(tmp_path, f"c.{ext}", params=RenderParams(num_views=2))
    v = decode_view(rows[0])
    pts = back_project(v["depth"], v["K"], v["T_world_to_cam"])
    assert np.median(trimesh.proximity.closest_point(mesh, pts[::5])[1]) < 0.01 * SIZE


def test_missing_source_falls_back_with_warning(tmp_path):
    trimesh.creation.box().export(tmp_path / "wt.obj")
    rows, _ = render(tmp_path, "gone.obj", params=RenderParams(num_views=1), mesh_source=tmp_path / "wt.obj")
    assert "watertight mesh" in rows[0]["warnings"][0]


def test_bad_meshes_row_is_bad_input(tmp_path):
    table, _ = meshes_table(DATA / "objects/mug.obj", "x")
    table = table.set_column(table.schema.get_field_index("scale"), "scale", pa.array([0.0]))
    with pytest.raises(BadInput, match="scale"):
        run_one(STAGE, dict(object_id="x", source="bundled", source_path="objects/mug.obj"), {"meshes": table},
                params=FEW, source_root=DATA)


def test_contact_sheet_writes_png(rendered, tmp_path):
    from PIL import Image

    rows, _ = rendered["duck.obj"]
    out = contact_sheet(rows, tmp_path / "sheet.png", columns=3)
    img = Image.open(out)
    assert img.size[0] > 3 * 137 and img.size[1] > 2 * 3 * 137


def test_fast_png_encoders_match_the_plain_definition():
    """encode_rgb_png / depth_to_png (the stage's per-view fast paths) give the very bytes of the plain
    numpy definition of each image, and decode back to it."""
    rng = np.random.default_rng(7)
    for h, w in [(137, 137), (31, 57), (1, 9)]:
        rgba = rng.integers(0, 256, (h, w, 4), dtype=np.uint8)
        rgba[: h // 2] = 9  # flat runs as well as noise
        mask = rng.random((h, w)) < 0.4
        bg = np.array([10, 20, 30], np.uint8)
        want = np.where(mask[..., None], rgba[..., :3], bg)
        assert encode_rgb_png(rgba, mask, bg) == encode_png(want)
        assert np.array_equal(decode_png(encode_rgb_png(rgba, mask, bg)), want)
        depth = (rng.random((h, w)) * 8).astype(np.float32)  # up to 8 m: some clip at 6.5535 m
        q = np.where(mask, np.clip(np.rint(depth / 1e-4), 1, 65535), 0).astype(np.uint16)
        png, clipped = depth_to_png(depth, mask)
        assert png == encode_png(q) and np.array_equal(decode_png(png), q)
        assert clipped == bool((np.rint(depth / 1e-4)[mask] > 65535).any())
        # the 1-bit mask: PIL reads it as mode "1", numpy as the very bool mask; no alpha leaks into RGB
        from PIL import Image

        from deformgrasp.render.png import encode_mask_png

        m_png = encode_mask_png(mask)
        assert Image.open(io.BytesIO(m_png)).mode == "1"
        assert np.array_equal(decode_png(m_png), mask)
        assert np.array_equal(decode_png(encode_rgb_png(rgba, None, bg)), rgba[..., :3])


@pytest.mark.parametrize("rel", ["duck.obj", "objects/mug.obj", "table_square/table.obj", "random_urdfs/000/000.obj",
                                 "torus/torus_textured.obj", "urdf/mug.obj"])
def test_fast_obj_reader_matches_trimesh(rel, monkeypatch):
    """tinyobjloader parts (render_obj) against the trimesh path on the same file: the same surface
    (area, bounds, triangle count, vertex positions), the same textured-ness, outward normals."""
    from deformgrasp.meshio import obj as render_obj, visual as render_visual

    warn = []
    fast = render_visual.load_visual(DATA / rel, DATA, 0.01, np.array([0.1, 0.2, 0.3]), warn.append)
    monkeypatch.setattr(render_obj, "load_obj_parts", lambda *a, **k: None)
    slow = render_visual.load_visual(DATA / rel, DATA, 0.01, np.array([0.1, 0.2, 0.3]), warn.append)

    def stats(parts):
        tri = np.concatenate([p.vertices[p.faces] for p in parts])
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        pts = np.concatenate([p.vertices for p in parts])
        return area, pts.min(0), pts.max(0), len(tri), pts

    (af, lof, hif, nf, vf), (a_s, los, his, ns, vs) = stats(fast), stats(slow)
    assert abs(af - a_s) <= 1e-6 * a_s and nf == ns
    assert np.allclose(lof, los, atol=1e-12) and np.allclose(hif, his, atol=1e-12)
    tf, ts = cKDTree(vf), cKDTree(vs)
    assert ts.query(vf)[0].max() < 1e-9 and tf.query(vs)[0].max() < 1e-9  # the same positions
    assert any(p.texture is not None for p in fast) == any(p.texture is not None for p in slow)
    for p in fast:
        assert np.allclose(np.linalg.norm(p.normals, axis=1), 1, atol=1e-6)
        if p.uvs is not None:
            assert p.uvs.shape == (len(p.vertices), 2)
    # vertex normals agree with trimesh's on the same positions (area vs angle weights: close, not equal)
    sn = np.concatenate([p.normals for p in slow])
    fn = np.concatenate([p.normals for p in fast])
    cos = np.einsum("ij,ij->i", fn, sn[ts.query(vf)[1]])
    assert np.median(cos) > 0.9  # hard-edged files (the cube of table_square) differ most


def test_fast_obj_reader_row_keys_equal_packed_keys(monkeypatch):
    """Corners are merged by one packed int64 key while (v, vt, vn) counts allow, else by rows: same parts."""
    from deformgrasp.meshio import obj as render_obj, visual as render_visual

    packed = render_visual.load_visual(DATA / "duck.obj", DATA, 1.0, np.zeros(3), lambda m: None)
    monkeypatch.setattr(render_obj, "PACKED_LIMIT", 0)
    rows = render_visual.load_visual(DATA / "duck.obj", DATA, 1.0, np.zeros(3), lambda m: None)
    for a, b in zip(packed, rows, strict=True):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert np.array_equal(a.uvs, b.uvs) and np.array_equal(a.normals, b.normals)


def test_obj_vertex_colours_are_averaged_with_a_warning(tmp_path):
    verts = "v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 0.5 0 0\nv 0 0 1 1 0 0\n"
    (tmp_path / "c.obj").write_text(verts + "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    rows, _ = render(tmp_path, "c.obj", params=RenderParams(num_views=1))
    assert "averaged" in rows[0]["warnings"][0]
    v = decode_view(rows[0])
    rgb = v["rgb"][v["mask"]].astype(float).mean(0)
    assert rgb[0] > 100 and rgb[1] < 40 and rgb[2] < 40  # red, as its vertices


def test_obj_with_nan_vertices_is_not_collapsed_to_the_origin(tmp_path):
    """tinyobjloader reads 'nan' as 0; such files go to trimesh, which keeps the NaN for the checks to report."""
    from deformgrasp.meshio import visual as render_visual

    (tmp_path / "n.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    parts = render_visual.load_visual(tmp_path / "n.obj", tmp_path, 1.0, np.zeros(3), lambda m: None)
    assert np.isnan(np.concatenate([p.vertices for p in parts])).any()
