"""The parametric families source: watertight labelled meshes, deterministic, sized to grasp."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh

from deformgrasp.sources import SourceError, candidates, parametric as P, resolve
from deformgrasp.meshio.geometry import load_mesh


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEFORMGRASP_CACHE", str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("family", P.FAMILIES)
def test_every_shape_is_one_watertight_volume_with_a_label_per_face(family):
    for i in range(1, 9):
        v, f, part = P.make_shape(family, i)
        m = trimesh.Trimesh(v, f, process=False)
        assert m.is_volume, f"{family} {i} is not a closed, consistently wound volume"
        assert len(m.split(only_watertight=False)) == 1, "parts must be unioned into one body"
        assert part.shape == (len(f),)
        # Every part the family names is present on every shape.
        assert set(np.unique(part)) == set(range(len(P.PART_NAMES[family])))


@pytest.mark.parametrize("family", P.FAMILIES)
def test_longest_side_is_in_the_family_size_range(family):
    lo, hi = P.SIZE_RANGES[family]
    sides = [np.ptp(P.make_shape(family, i)[0], axis=0).max() for i in range(1, 13)]
    assert lo - 1e-6 <= min(sides) and max(sides) <= hi + 1e-6
    assert max(sides) - min(sides) > 0.1 * (hi - lo), "shapes of a family should vary in size"


def test_labels_follow_the_parts_geometry():
    # Mug handle faces sit outside the body's radius on +x; hammer head faces are off the handle axis.
    v, f, part = P.make_shape("mug", 2)
    c = v[f].mean(axis=1)
    body_r = np.hypot(c[part == 0, 0], c[part == 0, 1]).max()
    assert (c[part == 1, 0] > 0).all() and np.hypot(c[part == 1, 0], c[part == 1, 1]).max() > body_r
    v, f, part = P.make_shape("hammer", 2)
    c = v[f].mean(axis=1)
    assert np.abs(c[part == 0, 2]).max() > 2 * np.abs(c[part == 1, 2]).max()


def test_same_seed_same_shapes_other_seed_other_shapes():
    a = P.make_shape("remote", 4, seed=0)
    b = P.make_shape("remote", 4, seed=0)
    c = P.make_shape("remote", 4, seed=1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert a[0].shape != c[0].shape or not np.allclose(a[0], c[0])


def test_source_writes_files_ingest_reads_with_labels_in_face_order(cache):
    src = resolve("parametric:3")
    assert src.kind == "parametric" and src.root == P.cache_root(3, 0) and (src.root / "COMPLETE").is_file()
    found = candidates(src)
    assert len(found) == 3 * len(P.FAMILIES)
    first = {c["object_id"]: c for c in found}["parametric-knife-0002"]
    assert first["category"] == "knife" and first["source"] == "parametric"
    path = src.root / first["source_path"]
    mesh = load_mesh(path)  # exactly as the ingest stage loads it
    labels, names = P.part_labels(path)
    v, f, part = P.make_shape("knife", 2)
    assert names == ["blade", "handle"]
    assert len(labels) == len(mesh.faces) and np.array_equal(labels, part)
    assert np.allclose(mesh.vertices[mesh.faces], v[f], atol=1e-6)
    # A second resolve reuses the folder byte for byte.
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert resolve("parametric:3").root == src.root
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest


def test_bad_parametric_spec_is_one_clear_error(cache):
    with pytest.raises(SourceError, match="parametric"):
        resolve("parametric:lots")
    with pytest.raises(SourceError, match="COUNT"):
        resolve("parametric:0")
