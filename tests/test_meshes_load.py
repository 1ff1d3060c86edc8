"""Every `meshes` row stays a closed volume however a consumer loads it: with trimesh's default
processing (which merges vertices), without it, and in manifold3d after merging."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from deformgrasp.geometry.solid import check_volume
from deformgrasp.stages import run_one
from deformgrasp.stages.watertight import LOAD_TOL_M, STAGE, WatertightParams


def assert_loads_closed(row: dict, name: str) -> None:
    v = np.asarray(row["vertices"], np.float32)
    f = np.asarray(row["faces"], np.int64)
    assert len(np.unique(v, axis=0)) == len(v), f"{name}: distinct vertices at one position"
    t = v.astype(np.float64)[f]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    assert area.min() > 0.5 * LOAD_TOL_M**2, f"{name}: a face of area {area.min():.3g} m^2"
    assert trimesh.Trimesh(v, f, process=False).is_volume, f"{name}: not a volume as stored"
    merged = trimesh.Trimesh(v, f)  # the ordinary load: merges vertices
    assert len(merged.vertices) == len(v), f"{name}: trimesh merged {len(v) - len(merged.vertices)} vertices"
    assert merged.is_volume, f"{name}: not a volume under trimesh's default load"
    assert not check_volume(merged.vertices, merged.faces), f"{name}: {check_volume(merged.vertices, merged.faces)}"


def watertight_row(tmp_path, mesh: trimesh.Trimesh, name: str, category: str = "thing", **params) -> dict:
    mesh.export(tmp_path / f"{name}.obj")
    (row,) = run_one(STAGE, dict(object_id=name, category=category, source="dir", source_path=f"{name}.obj",
                                 source_scale=1.0), source_root=tmp_path, params=WatertightParams(**params))
    return row


def _boxes(centres, size) -> trimesh.Trimesh:
    return trimesh.util.concatenate([trimesh.creation.box(extents=size, transform=trimesh.transformations.
                                                          translation_matrix(c)) for c in centres])


STRESS = {
    # thousands of closed boxes, each touching its neighbours face to face (a voxel-like soup)
    "touching_boxes": lambda: _boxes([(i, j, k) for i in range(12) for j in range(12) for k in range(14)], (1, 1, 1)),
    # two cubes that share one corner, and two that share one edge
    "corner_touch": lambda: _boxes([(0, 0, 0), (1, 1, 1)], (1, 1, 1)),
    "edge_touch": lambda: _boxes([(0, 0, 0), (1, 1, 0)], (1, 1, 1)),
    # a sphere with a hole, and a single thin sheet
    "holed_sphere": lambda: trimesh.Trimesh(*(lambda s: (s.vertices, s.faces[s.triangles_center[:, 2] < 0.8]))(
        trimesh.creation.icosphere(3)), process=False),
    "sheet": lambda: trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]]),
    "stacked_gap": lambda: _boxes([(0, 0, 0), (0, 0, 1.0000004)], (1, 1, 1)),  # a hair apart, not touching
}


@pytest.mark.parametrize("name", sorted(STRESS))
def test_stress_shapes_stay_closed_when_loaded(tmp_path, name):
    # min_thickness 0: the sheet, refused by default as flat, is closed here to test that path
    assert_loads_closed(watertight_row(tmp_path, STRESS[name](), name, min_thickness=0), name)


def test_every_usable_fixture_stays_closed_when_loaded(tmp_path, fixtures_dir):
    from deformgrasp.core.errors import BadInput

    # Refused, with their reason: a file with no mesh, a soup of 100 loose triangles whose flood
    # fill at the lowest resolution is closed only as stored (two vertices at one point once merged);
    # and two flat ones, which have no volume (watertight.min_thickness)
    refused = {"empty.obj": "no triangle mesh", "soup.stl": "would not stay closed",
               "plane.ply": "no volume to speak of", "notenoughindices.obj": "no volume to speak of"}
    done = 0
    for path in sorted(fixtures_dir.iterdir()):
        if path.suffix.lower() not in (".obj", ".stl", ".ply", ".glb"):
            continue
        try:
            (row,) = run_one(STAGE, dict(object_id=path.stem, category="fixture", source="dir",
                                         source_path=path.name, source_scale=1.0), source_root=fixtures_dir)
        except BadInput as e:  # an errors row, not a mesh: only the expected ones
            assert path.name in refused and refused[path.name] in str(e), f"{path.name}: {e}"
            continue
        assert_loads_closed(row, path.name)
        done += 1
    assert done >= 10


def test_parametric_families_stay_closed_when_loaded(tmp_path):
    from deformgrasp.sources import parametric as P

    for family in P.FAMILIES:
        for i in range(3):
            v, f, _ = P.make_shape(family, i)
            name = f"{family}-{i}"
            row = watertight_row(tmp_path, trimesh.Trimesh(v, f, process=False), name, family)
            assert_loads_closed(row, name)


@pytest.mark.slow
def test_two_hundred_bundled_objects_are_volumes_under_the_default_load(tmp_path):
    """The main job's input: one of five shards of the bundled objects (about 200, fixed by a hash of
    each id), through ingest and watertight as the pipeline runs them."""
    import pyarrow.parquet as pq

    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.app.wiring import run_recipe
    from deformgrasp.pipeline.job import Selection

    import subprocess
    import sys

    out = tmp_path / "ds"
    run_recipe(out, load_recipe(), stages=["ingest", "watertight"], sel=Selection(shard_index=0, num_shards=5),
               workers=2)
    # one shard of five is not the last to finish, so it leaves merging to `finalize`
    subprocess.run([sys.executable, "-m", "deformgrasp.app.cli", "finalize", "--out", str(out)], check=True,
                   capture_output=True)
    rows = pq.read_table(out / "meshes", columns=["object_id", "vertices", "faces"]).to_pylist()
    assert len(rows) >= 180
    for r in rows:
        assert_loads_closed(r, r["object_id"])


def test_a_needle_face_is_collapsed_and_the_solid_stays_closed():
    """A vertex moved to 3 micrometres from a neighbour, on the line to a third: the face of the
    three is a needle (height ~0, short edge 30x the weld distance), the kind the flood fill's
    decimation leaves (bundled-random-103 and -517 had one). Welding alone keeps it; the repair
    collapses its short edge and the sphere loads closed."""
    from deformgrasp.geometry.load_safe import load_problems, weld_and_split

    s = trimesh.creation.icosphere(2, radius=0.05)
    v, f = np.array(s.vertices), np.array(s.faces)
    a, c, x = f[0]
    v[c] = v[a] + 3e-6 * (v[x] - v[a]) / np.linalg.norm(v[x] - v[a])
    assert any("thinner" in p for p in load_problems(v, f, LOAD_TOL_M))
    v2, f2 = weld_and_split(v, f, LOAD_TOL_M)
    assert not load_problems(v2.astype(np.float32), f2, LOAD_TOL_M)
    assert len(f2) == len(f) - 2  # one edge collapsed: its two faces gone, nothing else
    assert trimesh.Trimesh(v2, f2).volume == pytest.approx(s.volume, rel=0.02)


def test_a_cap_face_is_flipped_and_the_solid_stays_closed():
    """A vertex moved onto the middle of the opposite edge of one of its faces: that face is a cap
    (height 0 with no short edge: collapsing an edge would not remove it), the kind the flood
    fill left on the 975-face open cup. The repair flips the cap's long edge with the face across
    it, and the sphere loads closed with its faces' count and volume kept."""
    from deformgrasp.geometry.load_safe import load_problems, weld_and_split

    s = trimesh.creation.icosphere(2, radius=0.05)
    v, f = np.array(s.vertices), np.array(s.faces)
    a, b, c = f[0]
    v[c] = 0.5 * (v[a] + v[b])
    assert any("thinner" in p for p in load_problems(v, f, LOAD_TOL_M))
    v2, f2 = weld_and_split(v, f, LOAD_TOL_M)
    assert not load_problems(v2.astype(np.float32), f2, LOAD_TOL_M)
    assert len(f2) == len(f)
    assert trimesh.Trimesh(v2, f2).volume == pytest.approx(trimesh.Trimesh(v, f, process=False).volume, rel=1e-9)


@pytest.mark.parametrize("faces", [1000, 4000])
def test_thin_walled_open_cups_become_rows_that_load_closed(tmp_path, faces):
    from shapes import open_cup_of_faces

    v, f = open_cup_of_faces(faces)  # the 1000-face one was refused: a cap face after the flood fill
    row = watertight_row(tmp_path, trimesh.Trimesh(v, f, process=False), f"cup{faces}", category="mug")
    assert_loads_closed(row, f"cup{faces}")


def test_two_lobes_meeting_at_an_edge_are_parted_so_merging_cannot_glue_them():
    # What real ShapeNet chairs and rifles gave the flood fill: after decimation two lobes of the solid
    # met along an edge with distinct but coincident vertices; welding them made an edge of four faces
    # (weld_and_split cannot mend that) and the stage refused the object.
    from deformgrasp.geometry.load_safe import load_problems, weld_and_split
    from deformgrasp.geometry.watertight import separate

    a = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    b = trimesh.creation.box(bounds=[[1, 1, 0], [2, 2, 1]])  # shares the edge x = y = 1 with a
    v = np.concatenate([a.vertices, b.vertices])
    f = np.concatenate([a.faces, b.faces + len(a.vertices)])
    assert not check_volume(v, f) and load_problems(v, f, 1e-3)
    assert load_problems(*weld_and_split(v, f, 1e-3), 1e-3)  # the old repair: still not a volume on load
    parted = separate(v, v, f, 1e-3)
    assert not load_problems(parted, f, 1e-3) and not check_volume(parted, f)
    assert np.abs(parted - v).max() <= 2e-3  # a step of two gaps at most
