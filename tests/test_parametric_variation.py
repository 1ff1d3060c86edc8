"""Parametric families v3 vary by more than a scale: independent aspects, moving parts, tapers, widths
on either side of the gripper opening (so rigid transfer from a few templates is not lossless)."""
from __future__ import annotations

import numpy as np
import pytest

from deformgrasp.sources import parametric as P

N = 40
OPENING = 0.05


@pytest.fixture(scope="module")
def shapes():
    return {f: [P.make_shape(f, i) for i in range(1, N + 1)] for f in P.FAMILIES}


@pytest.mark.parametrize("family", P.FAMILIES)
def test_aspect_ratios_vary_at_least_twofold_and_independently(shapes, family):
    ext = np.array([np.ptp(v, 0) for v, _, _ in shapes[family]])
    longest = ext.max(1)
    ratios = ext / longest[:, None]  # each axis relative to the longest side
    spread = ratios.max(0) / ratios.min(0)
    assert (spread[np.argsort(spread)[-2:]] >= 2.0).all(), spread  # two axes' aspects vary x2 or more
    corr = np.abs(np.corrcoef(ext.T))
    if family == "mug":  # x is the diameter plus the handle's reach: only height vs diameter are separate
        corr[0, 1] = 0.0
    assert corr[np.triu_indices(3, 1)].max() < 0.8, corr  # not one size parameter in disguise


def _narrowest_y(v, along: int, bins: int = 8) -> float:
    """The smallest y extent over slices of the solid along axis `along` (its narrowest cross-section)."""
    edges = np.linspace(v[:, along].min(), v[:, along].max(), bins + 1)
    ys = [np.ptp(s[:, 1]) for a, b in zip(edges[:-1], edges[1:])
          if len(s := v[(v[:, along] >= a) & (v[:, along] <= b)])]
    return float(min(y for y in ys if y > 0))


@pytest.mark.parametrize("family,along", [("mug", 2), ("remote", 0)])
def test_widths_lie_on_both_sides_of_the_opening(shapes, family, along):
    widest = np.array([np.ptp(v, 0)[1] for v, _, _ in shapes[family]])
    narrowest = np.array([_narrowest_y(v[np.unique(f[p == 0])], along) for v, f, p in shapes[family]])
    assert (narrowest < OPENING).mean() > 0.15 and (widest > OPENING).mean() > 0.15, (narrowest, widest)


def test_hammer_heads_fit_the_opening_across_for_some_and_not_others(shapes):
    across = np.array([np.ptp(v[np.unique(f[p == 0])], 0)[0] for v, f, p in shapes["hammer"]])
    assert (across < OPENING).mean() > 0.15 and (across > OPENING * 0.9).mean() > 0.1, np.sort(across)


def _part_centre(v, f, p, k):
    return v[np.unique(f[p == k])].mean(0)


def test_parts_move_relative_to_each_other(shapes):
    # mug handle height as a share of the mug's height; hammer head height relative to the handle axis
    mug = np.array([(_part_centre(v, f, p, 1)[2] - v[:, 2].min()) / np.ptp(v[:, 2]) for v, f, p in shapes["mug"]])
    assert np.ptp(mug) > 0.3, mug
    head = []
    for v, f, p in shapes["hammer"]:
        hv = v[np.unique(f[p == 0])]
        head.append((hv[:, 2].max() - _part_centre(v, f, p, 1)[2]) / np.ptp(hv[:, 2]))
    assert np.ptp(head) > 0.35, head  # share of the head above the handle
    knife = np.array([(_part_centre(v, f, p, 1)[0] - v[:, 0].min()) / np.ptp(v[:, 0]) for v, f, p in shapes["knife"]])
    assert np.ptp(knife) > 0.15, knife  # where the handle ends and the blade begins


def test_remotes_taper_and_bow(shapes):
    taper, bow = [], []
    for v, _, p in shapes["remote"]:
        x = v[:, 0]
        lo, hi = v[x < x.min() + 0.005], v[x > x.max() - 0.005]
        taper.append(np.ptp(hi[:, 1]) / np.ptp(lo[:, 1]))
        mid = v[np.abs(x - (x.min() + x.max()) / 2) < np.ptp(x) / 12]
        bow.append(abs(mid[:, 2].mean() - 0.5 * (lo[:, 2].mean() + hi[:, 2].mean())) / np.ptp(x))
    assert min(taper) < 0.7 and max(taper) > 0.9, taper  # the +x end is narrower, by varying amounts
    assert max(bow) > 0.04 and min(bow) < 0.01, bow
