"""The render stage's camera distance: relative (3D-R2N2, carries the object's size) or metric (does not)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pybullet_data
import pytest
import trimesh

from deformgrasp.stages import run_one
from deformgrasp.stages.render import STAGE, RenderParams

DATA = Path(pybullet_data.getDataPath())
REL = "duck.obj"


def _meshes(longest_side: float) -> pa.Table:
    m = trimesh.load(str(DATA / REL), force="mesh", process=False)
    lo, hi = m.bounds
    scale = longest_side / float((hi - lo).max())
    offset = -(lo + hi) / 2 * scale
    v = (m.vertices * scale + offset).astype(np.float32)
    return pa.table(dict(object_id=pa.array(["bundled-duck"]),
                         vertices=pa.array([v.tolist()], pa.list_(pa.list_(pa.float32(), 3))),
                         faces=pa.array([m.faces.astype(np.int32).tolist()], pa.list_(pa.list_(pa.int32(), 3))),
                         scale=pa.array([scale]), offset=pa.array([offset.tolist()], pa.list_(pa.float64(), 3))))


def _render(longest_side: float, params: RenderParams) -> list[dict]:
    return run_one(STAGE, dict(object_id="bundled-duck", source="bundled", source_path=REL),
                   {"meshes": _meshes(longest_side)}, params=params, seed=0, source_root=DATA)


def _mask_area(row) -> int:
    from deformgrasp.render.decode import png_bytes
    from deformgrasp.render.png import decode_png

    return int((decode_png(png_bytes(row["mask"])) > 0).sum())


def test_metric_distance_is_the_same_for_a_small_and_a_large_object_and_the_image_shows_the_size():
    p = RenderParams(num_views=3, width=64, height=64, camera_distance="metric", distance_m=(0.5, 0.7))
    small, large = _render(0.08, p), _render(0.16, p)
    d_small = [r["distance"] for r in small]
    assert d_small == [r["distance"] for r in large]  # the camera knows nothing of the object's size
    assert all(0.5 <= d < 0.7 for d in d_small)
    # ... so the size is in the image: twice the size, about four times the silhouette area
    ratio = np.mean([_mask_area(b) / _mask_area(a) for a, b in zip(small, large)])
    assert 3.0 < ratio < 5.0, ratio


def test_relative_distance_default_scales_with_the_object():
    p = RenderParams(num_views=3, width=64, height=64)
    assert p.camera_distance == "relative"
    small, large = _render(0.08, p), _render(0.16, p)
    for a, b in zip(small, large):
        assert b["distance"] == pytest.approx(2 * a["distance"], rel=1e-6)
        assert b["azimuth_deg"] == a["azimuth_deg"]


def test_metric_mode_warns_when_the_object_does_not_fit_the_view():
    p = RenderParams(num_views=2, width=32, height=32, camera_distance="metric", distance_m=(0.1, 0.11))
    rows = _render(0.3, p)
    assert any("cut off at the image border" in w for w in rows[0]["warnings"])


def test_bad_metric_range_is_one_clear_error():
    with pytest.raises(ValueError, match="distance_m"):
        RenderParams(camera_distance="metric", distance_m=(0.7, 0.5))
