"""voxels and points stages, the voxelizer, the inside test and binvox, on closed meshes built in code.

`meshes` rows are made here from watertight trimesh primitives and pybullet_data
random_urdfs (bodies unioned with manifold3d, as the watertight stage would), centred
at the bbox centre and about 0.1 m long.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import trimesh

from deformgrasp.geometry import binvox, voxelize as vx
from deformgrasp.geometry.inside import contains
from deformgrasp.schemas.arrow import f32, f64, i32, ragged, string, to_arrow, fixed
from deformgrasp.stages import run_one
from deformgrasp.stages import points as points_stage
from deformgrasp.stages import voxels as voxels_stage


# ---------------------------------------------------------------- meshes rows, built here

def centred(mesh: trimesh.Trimesh, longest: float = 0.1) -> trimesh.Trimesh:
    """Scale to `longest` metres along the longest bbox side, origin at the bbox centre."""
    m = mesh.copy()
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(longest / m.extents.max())
    return m


def random_urdf(i: int, longest: float = 0.1) -> trimesh.Trimesh:
    """pybullet_data random_urdfs/<i>: its bodies unioned into one clean closed surface."""
    import manifold3d as m3
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{i:03d}" / f"{i:03d}.obj"
    src = trimesh.load(str(path), force="mesh")
    parts = [m3.Manifold(m3.Mesh(vert_properties=np.asarray(b.vertices, np.float32),
                                 tri_verts=np.asarray(b.faces, np.uint32))) for b in src.split(only_watertight=False)]
    out = m3.Manifold.batch_boolean(parts, m3.OpType.Add).to_mesh()
    return centred(trimesh.Trimesh(out.vert_properties[:, :3], out.tri_verts), longest)


def primitives() -> dict[str, trimesh.Trimesh]:
    return {
        "box": centred(trimesh.creation.box((0.1, 0.06, 0.04))),
        "sphere": centred(trimesh.creation.icosphere(3, 1.0), 0.08),
        "torus": centred(trimesh.creation.torus(0.05, 0.012)),
        "annulus": centred(trimesh.creation.annulus(0.02, 0.05, 0.03)),
        "thin_plate": centred(trimesh.creation.box((0.15, 0.1, 0.002))),  # thinner than a 32^3 voxel
        "urdf3": random_urdf(3),
    }


MESH_COLUMNS = {"object_id": string, "vertices": ragged(f32, 3), "faces": ragged(i32, 3), "volume": f64,
                "area": f64, "scale": f64, "offset": fixed(f64, 3), "method": string, "fidelity": f64}


def meshes_table(object_id: str, mesh: trimesh.Trimesh) -> pa.Table:
    """A one-row `meshes` table as the watertight stage writes it."""
    assert mesh.is_volume, object_id
    row = dict(object_id=object_id, vertices=np.asarray(mesh.vertices, np.float32),
               faces=np.asarray(mesh.faces, np.int32), volume=float(mesh.volume), area=float(mesh.area),
               scale=1.0, offset=np.zeros(3), method="test", fidelity=0.0)
    return pa.table({k: to_arrow([row[k]], t) for k, t in MESH_COLUMNS.items()})


def run(stage, name, mesh, params=None, seed=0):
    return run_one(stage.STAGE, {"object_id": name}, tables={"meshes": meshes_table(name, mesh)},
                   params=params, seed=seed)


def stored(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh as a stage sees it after the float32 round trip of the meshes table."""
    return trimesh.Trimesh(np.asarray(mesh.vertices, np.float32).astype(np.float64), mesh.faces, process=False)


@pytest.fixture(scope="module")
def shapes():
    return primitives()


# ---------------------------------------------------------------- inside test

def test_contains_matches_analytic_box_and_sphere():
    rng = np.random.default_rng(1)
    box = trimesh.creation.box((0.1, 0.06, 0.04))
    p = rng.uniform(-0.06, 0.06, (20000, 3))
    truth = np.all(np.abs(p) < [0.05, 0.03, 0.02], axis=1)
    assert np.array_equal(contains(box, p), truth)
    sph = trimesh.creation.icosphere(4, 0.05)
    p = rng.uniform(-0.06, 0.06, (20000, 3))
    r = np.linalg.norm(p, axis=1)
    clear = np.abs(r - 0.05) > 2e-4  # the icosphere's faces sit up to ~1e-4 m inside the sphere
    assert np.array_equal(contains(sph, p)[clear], (r < 0.05)[clear])


def test_contains_uses_embree():
    from trimesh.ray import ray_pyembree
    from deformgrasp.geometry.inside import intersector

    assert isinstance(intersector(trimesh.creation.box()), ray_pyembree.RayMeshIntersector)


# ---------------------------------------------------------------- voxels

def test_voxel_cube_is_centred_and_padded(shapes):
    m = stored(shapes["box"])
    (row,) = run(voxels_stage, "box", shapes["box"])
    occ, origin, pitch = vx.unpack(row)
    side = pitch * row["resolution"]
    assert row["resolution"] == 32 and occ.shape == (32, 32, 32)
    assert side == pytest.approx(0.1 * 1.05, rel=1e-6)
    assert origin + side / 2 == pytest.approx(m.bounds.mean(axis=0), abs=1e-9)
    assert row["filled"] == occ.sum()
    # an axis-aligned box: occupied voxels are exactly those whose closed cube meets it
    c = [vx.centres(32, origin[a], pitch) for a in range(3)]
    meets = [np.abs(c[a]) <= m.extents[a] / 2 + pitch / 2 + 1e-9 for a in range(3)]
    expected = meets[0][:, None, None] & meets[1][None, :, None] & meets[2][None, None, :]
    assert np.array_equal(occ, expected)


def test_voxels_are_conservative_and_solid(shapes):
    """Every point of the solid lies in an occupied voxel; every occupied voxel touches the solid."""
    rng = np.random.default_rng(2)
    for name, mesh in shapes.items():
        m = stored(mesh)
        occ, origin, pitch = vx.voxelize(m, 32)
        n = 32
        # (a) points inside the mesh (labelled by the independent oblique-ray test) are in occupied voxels
        p = rng.uniform(*m.bounds, (30000, 3))
        ins = p[contains(m, p)]
        ijk, ok = vx.voxel_of(ins, origin, pitch, n)
        assert ok.all()
        assert occ[tuple(ijk.T)].all(), name
        # surface samples too (thin parts: the plate is thinner than a voxel)
        s, _ = trimesh.sample.sample_surface(m, 20000, seed=3)
        ijk, _ = vx.voxel_of(s, origin, pitch, n)
        assert occ[tuple(ijk.T)].all(), name
        # (b) every occupied voxel has its centre inside or the surface within half a diagonal
        idx = np.argwhere(occ)
        cen = origin + pitch * (idx + 0.5)
        out = ~contains(m, cen)
        if out.any():
            _, dist, _ = trimesh.proximity.closest_point(m, cen[out])
            assert (dist <= pitch * np.sqrt(3) / 2 * (1 + 1e-6)).all(), name
        # the solid part alone approximates the volume
        solid = vx.solid_voxels(m, origin, pitch, n)
        if name != "thin_plate":
            assert solid.sum() * pitch ** 3 == pytest.approx(m.volume, rel=0.12), name


def test_voxels_rows_per_resolution_and_deterministic(shapes):
    p = voxels_stage.VoxelsParams(resolutions=[16, 32, 64])
    a = run(voxels_stage, "torus", shapes["torus"], p)
    b = run(voxels_stage, "torus", shapes["torus"], p, seed=5)
    assert [r["resolution"] for r in a] == [16, 32, 64]
    for r, s in zip(a, b):
        assert r["occupancy"] == s["occupancy"] and len(r["occupancy"]) == r["resolution"] ** 3 // 8
    # a finer grid hugs the solid closer: occupied volume shrinks toward the mesh volume
    vols = [r["filled"] * r["pitch"] ** 3 for r in a]
    assert vols[0] > vols[1] > vols[2] > shapes["torus"].volume


def test_bit_order_is_x_major():
    occ = np.zeros((8, 8, 8), bool)
    occ[0, 0, 0] = occ[0, 0, 7] = occ[1, 0, 0] = True
    data = vx.pack(occ)
    assert data[0] == 0b1000_0001  # (0,0,0) is the MSB of byte 0, (0,0,7) its LSB: z fastest
    assert data[8] == 0b1000_0000  # x = 1 starts at flat index 64 = byte 8
    assert np.array_equal(vx.unpack_bits(data, 8), occ)


def test_voxel_iou():
    a = np.zeros((4, 4, 4), bool)
    b = a.copy()
    a[:2] = True
    b[1:3] = True
    assert vx.voxel_iou(a, b) == pytest.approx(1 / 3)
    assert vx.voxel_iou(a, a) == 1.0


SHAPENET = Path(__file__).resolve().parent.parent.parent / "shared" / "fixtures" / "shapenet"


@pytest.mark.parametrize("model", ["03797390/1ea9ea99ac8ed233bf355ac8109b9988", "02876657", "03593526"])
def test_solid_voxels_of_real_shapenet_models_match_a_winding_number_inside_test(model):
    """Our 32^3 solid voxels (ray parity along z) of a real ShapeNet model, made watertight as the
    watertight stage does, against libigl's generalized winding number at the same centres: for a
    closed mesh the winding number is 1 inside and 0 outside, a different algorithm (no rays), so
    the two must agree on every centre but those within float noise of the surface. The fixture
    has no binvox files (ShapeNetCore v2, README there), so this replaces a comparison with them."""
    import igl

    from deformgrasp.geometry.watertight import make_watertight

    if not SHAPENET.is_dir():
        pytest.skip(f"ShapeNet fixtures not found at {SHAPENET} (they sit beside the clone in CI)")
    obj = sorted((SHAPENET / model).glob("**/model_normalized.obj"))[0]  # a synset alone: its first model
    src = trimesh.load(str(obj), force="mesh")
    v, f, _ = make_watertight(src.vertices, src.faces)
    mesh = trimesh.Trimesh(v, f, process=False)
    n = 32
    lo, hi = mesh.bounds
    pitch = float((hi - lo).max()) * 1.05 / n
    origin = (lo + hi) / 2 - pitch * n / 2
    ours = vx.solid_voxels(mesh, origin, pitch, n)
    # the centres solid_voxels tests: its columns sit a hair off the grid (_COLUMN_JITTER) so no ray grazes an edge
    x = vx.centres(n, origin[0], pitch) + vx._COLUMN_JITTER[0] * pitch
    y = vx.centres(n, origin[1], pitch) + vx._COLUMN_JITTER[1] * pitch
    z = vx.centres(n, origin[2], pitch)
    q = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).reshape(-1, 3)
    theirs = (igl.fast_winding_number(v.astype(np.float64), f.astype(np.int64), q) > 0.5).reshape(n, n, n)
    assert theirs.sum() > 50  # a real solid, not an empty grid agreeing with an empty grid
    assert (ours != theirs).sum() <= 2, (obj, int((ours != theirs).sum()), int(theirs.sum()))


# ---------------------------------------------------------------- binvox

def independent_binvox_reader(data: bytes):
    """The published binvox-rw-py reading logic, re-stated: runs expand to dims in C order,
    which indexes [x, z, y]; swapping the last two axes gives [x, y, z]."""
    lines = data.split(b"\n", 5)
    assert lines[0] == b"#binvox 1" and lines[4] == b"data"
    dims = [int(x) for x in lines[1].split()[1:]]
    translate = [float(x) for x in lines[2].split()[1:]]
    scale = float(lines[3].split()[1])
    raw = np.frombuffer(lines[5], np.uint8)
    grid = np.repeat(raw[::2], raw[1::2]).astype(bool).reshape(dims)
    return np.transpose(grid, (0, 2, 1)), translate, scale


def test_binvox_round_trip_and_independent_reader(shapes):
    occ, origin, pitch = vx.voxelize(stored(shapes["torus"]), 32)
    buf = io.BytesIO()
    binvox.write_binvox(buf, occ, origin, pitch * 32)
    back, t, s = binvox.read_binvox(io.BytesIO(buf.getvalue()))
    assert np.array_equal(back, occ) and np.allclose(t, origin) and s == pytest.approx(pitch * 32)
    other, t2, s2 = independent_binvox_reader(buf.getvalue())
    assert np.array_equal(other, occ) and np.allclose(t2, origin) and s2 == pytest.approx(pitch * 32)
    # voxel centres agree with the binvox convention translate + scale * (idx + 0.5) / dim
    i, j, k = np.argwhere(occ)[0]
    assert np.allclose(np.array(t2) + s2 * (np.array([i, j, k]) + 0.5) / 32, origin + pitch * (np.array([i, j, k]) + 0.5))


def test_binvox_bytes_of_a_known_grid(tmp_path):
    occ = np.zeros((2, 2, 2), bool)
    occ[0, 1, 0] = True  # x=0, y=1, z=0 -> index x*4 + z*2 + y = 1
    occ[1, 0, 1] = True  # x=1, y=0, z=1 -> index 4 + 2 + 0 = 6
    f = tmp_path / "g.binvox"
    binvox.write_binvox(f, occ, [0.0, -1.0, 0.5], 2.0)
    head, body = f.read_bytes().split(b"data\n")
    assert head == b"#binvox 1\ndim 2 2 2\ntranslate 0.0 -1.0 0.5\nscale 2.0\n"
    # flat x-z-y order: 0 1 0 0 0 0 1 0 -> runs (0,1) (1,1) (0,4) (1,1) (0,1)
    assert body == bytes([0, 1, 1, 1, 0, 4, 1, 1, 0, 1])
    assert np.array_equal(binvox.read_binvox(f)[0], occ)


def test_binvox_splits_runs_over_255():
    occ = np.ones((8, 8, 8), bool)  # 512 ones -> (1,255) (1,255) (1,2)
    buf = io.BytesIO()
    binvox.write_binvox(buf, occ, [0, 0, 0], 1.0)
    assert buf.getvalue().split(b"data\n")[1] == bytes([1, 255, 1, 255, 1, 2])


# ---------------------------------------------------------------- points

@pytest.fixture(scope="module")
def point_rows(shapes):
    p = points_stage.PointsParams(surface_points=4096, uniform_points=20000, near_surface_points=20000)
    return {name: run(points_stage, name, mesh, p)[0] for name, mesh in shapes.items()}


def test_surface_points_lie_on_mesh_with_outward_unit_normals(shapes, point_rows):
    for name, row in point_rows.items():
        m = stored(shapes[name])
        s, n = row["surface"].astype(np.float64), row["normals"].astype(np.float64)
        assert s.shape == (4096, 3) and n.shape == (4096, 3)
        _, dist, tri = trimesh.proximity.closest_point(m, s)
        assert dist.max() < 1e-6, name
        assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-6, name
        # outward: a small step against the normal enters the solid; a step along it
        # leaves it, unless the ray along the normal meets another face within the step
        # (random_urdfs are stacked parts with micrometre gaps between them)
        step = 5e-4
        assert contains(m, s - step * n).mean() > 0.98, name
        loc, idx, _ = m.ray.intersects_location(s + 1e-7 * n, n, multiple_hits=False)
        gap = np.full(len(s), np.inf)
        gap[idx] = np.linalg.norm(loc - s[idx], axis=1)
        free = gap > 2 * step
        assert free.mean() > 0.5 and not contains(m, s[free] + step * n[free]).any(), name


def test_query_points_follow_occupancy_network_layout(shapes, point_rows):
    for name, row in point_rows.items():
        m = stored(shapes[name])
        q = row["query"].astype(np.float64)
        assert len(q) == row["num_uniform"] + row["num_near"] == len(row["occupancy"]) == 40000
        longest = m.extents.max()
        lo, hi = row["query_box"]
        assert hi - lo == pytest.approx(np.full(3, longest * 1.1), rel=1e-6)
        uni = q[:row["num_uniform"]]
        assert (uni >= lo - 1e-7).all() and (uni <= hi + 1e-7).all()
        assert row["sigma"] == pytest.approx(0.01 * longest)
        near = q[row["num_uniform"]:]
        _, d, _ = trimesh.proximity.closest_point(m, near[:2000])
        # |offset| of a 3-d gaussian has mean sigma*sqrt(8/pi); the distance to the surface is at most that
        assert d.mean() < row["sigma"] * 1.6 and d.mean() > row["sigma"] * 0.3, name
        # labels agree with trimesh's own (embree) contains away from the surface
        occ = np.asarray(row["occupancy"], bool)
        _, dq, _ = trimesh.proximity.closest_point(m, q[:3000])
        clear = dq > 1e-5
        assert np.array_equal(occ[:3000][clear], m.contains(q[:3000])[clear]), name


def test_inside_query_points_lie_in_occupied_voxels(shapes, point_rows):
    """Sound by construction: occupied = the voxel meets the solid, so every inside point
    is in an occupied voxel (100%, not 99%); a few inside points could only fail by a
    wrong inside label within float error of the surface."""
    for name, row in point_rows.items():
        occ, origin, pitch = vx.unpack(run(voxels_stage, name, shapes[name])[0])
        q = row["query"].astype(np.float64)[np.asarray(row["occupancy"], bool)]
        assert len(q) > 100, name
        ijk, ok = vx.voxel_of(q, origin, pitch, 32)
        assert ok.all() and occ[tuple(ijk.T)].all(), name


def test_points_same_seed_same_rows_other_seed_differs(shapes):
    p = points_stage.PointsParams(surface_points=512, uniform_points=1000, near_surface_points=1000)
    a = run(points_stage, "urdf3", shapes["urdf3"], p, seed=7)[0]
    b = run(points_stage, "urdf3", shapes["urdf3"], p, seed=7)[0]
    c = run(points_stage, "urdf3", shapes["urdf3"], p, seed=8)[0]
    for k in ("surface", "normals", "query", "occupancy"):
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["surface"], c["surface"])


def test_points_row_fits_schema(shapes, point_rows):
    from deformgrasp.schemas.rows import rows_to_table, table_to_rows
    from deformgrasp.schemas import get

    t = rows_to_table(get("points"), [point_rows["box"]])
    back = table_to_rows(t)[0]
    assert np.array_equal(back["occupancy"], point_rows["box"]["occupancy"])
    assert back["query"].shape == (40000, 3)
    v = rows_to_table(get("voxels"), run(voxels_stage, "box", shapes["box"]))
    assert v.column("occupancy").type == pa.binary()
    assert t.to_pandas()["occupancy"][0].dtype == bool


def test_inward_wound_mesh_is_bad_input(shapes):
    from deformgrasp.stages import BadInput

    m = shapes["box"].copy()
    m.invert()
    row = dict(object_id="flipped", vertices=np.asarray(m.vertices, np.float32), faces=np.asarray(m.faces, np.int32),
               volume=0.0, area=0.0, scale=1.0, offset=np.zeros(3), method="test", fidelity=0.0)
    table = pa.table({k: to_arrow([row[k]], t) for k, t in MESH_COLUMNS.items()})
    with pytest.raises(BadInput, match="non-positive volume"):
        run_one(points_stage.STAGE, {"object_id": "flipped"}, tables={"meshes": table})
