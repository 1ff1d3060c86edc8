"""`deformgrasp report`: rfc calibration against grasp_sim trials, on a dataset made here."""
from __future__ import annotations

import itertools

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from deformgrasp.app.cli import app
from deformgrasp.viz import calibration as C


def test_roc_auc_is_the_pairwise_probability_with_ties_counted_half():
    rng = np.random.default_rng(0)
    score = np.round(rng.random(60), 1)  # many ties
    label = rng.random(60) < 0.4
    pos, neg = score[label], score[~label]
    pairs = [(p > q) + 0.5 * (p == q) for p, q in itertools.product(pos, neg)]
    assert C.roc_auc(score, label) == pytest.approx(np.mean(pairs))
    assert C.roc_auc([0.1, 0.2, 0.8, 0.9], [False, False, True, True]) == 1.0
    assert C.roc_auc([0.1, 0.2, 0.8, 0.9], [True, True, False, False]) == 0.0
    assert C.roc_auc([0.5] * 4, [True, False, True, False]) == 0.5
    assert np.isnan(C.roc_auc([0.1, 0.2], [True, True]))


def _tiny_dataset(out, ferrari=False):
    """Two objects, 12 tried grasps each. Object a: collision-free, success iff rfc >= 0.5;
    object b: not collision-free, every trial an initial collision."""
    g, s = [], []
    for oid, free in (("a", True), ("b", False)):
        for i in range(12):
            rfc = round(0.05 + 0.08 * i, 2)  # 0.05 .. 0.93
            ok = free and rfc >= 0.5
            g.append(dict(object_id=oid, grasp_id=i, rfc=rfc, collision_free=free,
                          ferrari_canny=(rfc if ferrari else float("nan"))))
            s.append(dict(object_id=oid, grasp_id=i, success=ok,
                          outcome="held" if ok else ("slipped" if free else "initial_collision"),
                          selected_by="spread" if i % 2 else "top_k"))
    from deformgrasp.pipeline.store import part_name

    for name, rows in (("grasps", g), ("grasp_sim", s)):  # split in two shards, named as finalize names them
        (out / name).mkdir(parents=True)
        half = len(rows) // 2
        pq.write_table(pa.Table.from_pylist(rows[:half]), out / name / part_name(0, 1, "train"))
        pq.write_table(pa.Table.from_pylist(rows[half:]), out / name / part_name(0, 1, "test"))
    return out


def test_report_statistics_are_exact_on_a_made_dataset(tmp_path):
    rep = C.calibration_report(C.load(_tiny_dataset(tmp_path)))
    free, blocked, every = (rep["groups"][k] for k in ("collision_free", "not collision_free", "all"))
    assert (free["trials"], blocked["trials"], every["trials"]) == (12, 12, 24)
    # object a succeeds exactly from rfc 0.5 up: bins below 0.5 at 0%, above at 100%
    for lo, hi, n, rate in free["bins"]:
        if n:
            assert rate == (1.0 if lo >= 0.5 else 0.0), (lo, rate)
    assert sum(n for *_, n, _ in free["bins"]) == 12
    assert free["auc_rfc"] == 1.0 and np.isnan(blocked["auc_rfc"])
    assert free["top"][1] == (1, 1.0) and free["top"][5] == (1, 1.0)
    assert free["top"][10] == (1, 0.6)  # rfc 0.93..0.21: 6 of the 10 are >= 0.5
    assert every["top"][1] == (2, 0.5)  # a's best holds, b's does not
    assert blocked["outcomes"]["initial_collision"] == 12 and free["outcomes"]["held"] == 6
    assert not rep["ferrari_canny"] and np.isnan(free["auc_ferrari_canny"])
    text = C.format_report(rep)
    assert "AUC ferrari" not in text and "top 10 by rfc" in text
    rep = C.calibration_report(C.load(_tiny_dataset(tmp_path / "fc", ferrari=True)))
    assert rep["ferrari_canny"] and rep["groups"]["collision_free"]["auc_ferrari_canny"] == 1.0


def test_report_command_prints_the_tables_and_writes_the_pngs(tmp_path):
    out = _tiny_dataset(tmp_path / "ds")
    res = CliRunner().invoke(app, ["report", "--out", str(out), "--to", str(tmp_path / "pics")])
    assert res.exit_code == 0, res.output
    assert "sim success rate per rfc bin" in res.output and "initial_collision" in res.output
    _assert_calibration_picture(tmp_path / "pics" / "calibration.png")
    _assert_outcomes_picture(tmp_path / "pics" / "outcomes.png")
    res = CliRunner().invoke(app, ["report", "--out", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "grasp_sim" in res.output


# matplotlib's default colour cycle: the groups are drawn in this order (calibration.GROUPS)
C0, C1, C2 = (31, 119, 180), (255, 127, 14), (44, 160, 44)


def _pixels_of(path, rgb, tol: int = 12) -> np.ndarray:
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return (np.abs(img - np.array(rgb)).max(axis=-1) <= tol)


def _assert_calibration_picture(path):
    """The made dataset's three lines end at the last rfc bin at the heights its rates give: collision_free
    at 1.0 (C1), all at 0.5 (C0: a holds, b does not), not collision_free at 0 (C2); the y axis points
    down in pixels, so the last point of C1 is highest, then C0, then C2, and the middle one halfway."""
    ends = {}
    for name, rgb in (("all", C0), ("free", C1), ("blocked", C2)):
        m = _pixels_of(path, rgb)
        cols = np.flatnonzero(m.any(axis=0))
        assert len(cols) > 100, f"no {name} line in the picture"
        last = m[:, cols[-1] - 3:cols[-1] + 1]  # the last marker: the legend's samples end further left
        ends[name] = float(np.flatnonzero(last.any(axis=1)).mean())
    assert ends["free"] < ends["all"] < ends["blocked"], ends
    half = (ends["free"] + ends["blocked"]) / 2
    assert abs(ends["all"] - half) < 0.05 * (ends["blocked"] - ends["free"]), ends


def _assert_outcomes_picture(path):
    """The bars: collision_free (C0) held 6 and slipped 6, not collision_free (C1) initial_collision 12,
    so C1's bar is twice as tall as each C0 bar and C0 has two bars of one height."""
    heights = {}
    for name, rgb in (("free", C0), ("blocked", C1)):
        per_col = _pixels_of(path, rgb, tol=2).sum(axis=0)
        tall = per_col[per_col > 0.5 * per_col.max()]
        heights[name] = float(np.median(tall))
        runs = np.flatnonzero(np.diff((per_col > 0.5 * per_col.max()).astype(int)) == 1)
        heights[name + " bars"] = len(runs)
    assert heights["blocked"] / heights["free"] == pytest.approx(2.0, rel=0.05), heights
    assert (heights["free bars"], heights["blocked bars"]) == (2, 1), heights
