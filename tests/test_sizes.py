"""Sizes a robot meets: the 55 ShapeNetCore synsets at their real-world size, documented; the default rule bounded."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from deformgrasp.sources.shapenet_sizes import SHAPENET_SIZES
from deformgrasp.stages.watertight import WatertightParams, metric_scale

DOC = Path(__file__).resolve().parent.parent / "docs" / "sizes.md"


def test_every_shapenetcore_synset_has_a_documented_real_size():
    assert len(SHAPENET_SIZES) == 55
    rows = dict(re.findall(r"^\| (\d{8}) \| \S+ \| ([0-9.]+) \|", DOC.read_text(), re.M))
    assert set(rows) == set(SHAPENET_SIZES)
    for synset, (_, metres, why) in SHAPENET_SIZES.items():
        assert float(rows[synset]) == pytest.approx(metres), synset
        assert 0.05 <= metres <= 2.5 and why  # something a robot meets, with its reason


def test_a_shapenet_chair_is_chair_sized_and_a_rule_still_wins():
    p = WatertightParams()
    unit = np.array([0.5, 0.7, 0.5]) / np.linalg.norm([0.5, 0.7, 0.5])  # ShapeNet: unit diagonal
    chair = metric_scale(unit, "chair", "shapenet", 1.0, p, "03001627") * unit.max()
    assert chair == pytest.approx(0.90)  # Dex-Net's 4 cm smallest side made it 5.6 cm
    assert metric_scale(unit, "mug", "shapenet", 1.0, p, "03797390") * unit.max() == pytest.approx(0.12)
    gripper = WatertightParams(synset_sizes={})  # Dex-Net's choice, on request
    assert metric_scale(unit, "chair", "shapenet", 1.0, gripper, "03001627") * unit.min() == pytest.approx(0.04)


@pytest.mark.parametrize("thin", [0.5, 0.1, 0.02])
def test_the_min_side_rule_never_makes_a_thin_object_longer_than_its_bound(thin):
    p = WatertightParams()
    ext = np.array([1.0, 0.6, thin])
    longest = metric_scale(ext, "", "dir", 1.0, p) * ext.max()
    assert longest <= p.max_longest_side + 1e-12
