"""docs/grasp-transfer.md's and README.md's grid tables are generated (docs/grasp-transfer-tables.py), never hand-written."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers import fake_evaluation

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "grasp-transfer-tables.py"


def _tables():
    spec = importlib.util.spec_from_file_location("grasp_transfer_tables", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_grid_tables_are_what_the_committed_data_gives():
    """Fails when someone edits the tables between the markers by hand, or commits data without regenerating."""
    r = subprocess.run([sys.executable, str(SCRIPT), "--check"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    data = ROOT / "docs" / "data" / "grasp-transfer-grid"
    assert sum(f.stat().st_size for f in data.rglob("*") if f.is_file()) < 1 << 20  # the stored inputs stay small


SOURCES = ("generated", "deformed", "rigid", "rigid_scale", "oracle_scale", "oracle_ffd")
DIAG = np.linspace(0.1, 0.3, 8)


def _eval_dir(path: Path, seed: int, templates: int, top5: dict, cham: dict, overrides: dict, sim: bool):
    """An evaluate folder of 8 objects (4 mugs, 4 knives): given template-ranked top-5 per source (the oracle
    ranking gets it + 0.1), Chamfer per source, sim_first5 = top-5 when sim; target_diag = DIAG."""
    objects = [(f"o{i}", "mug" if i < 4 else "knife", DIAG[i]) for i in range(8)]
    cfg = dict(seed=seed, templates_per_family=templates, head="modes", variants=list(SOURCES[1:]))
    return fake_evaluation(path, objects, SOURCES, top5, cham, 0.1, sim, cfg, overrides=overrides,
                           library_counts=dict(knife=templates, mug=min(templates, 13)))


def test_tables_are_the_aggregates_and_a_hand_edit_fails_the_check(tmp_path):
    pytest.importorskip("torch")  # deformgrasp.train (aggregate) imports it; the generator itself does not
    from scipy import stats

    from deformgrasp.train.aggregate import aggregate_runs

    rng = np.random.default_rng(3)
    base = rng.uniform(0.3, 0.6, 8)
    gain, noise, mug_ratio = [], [], [0.50, 0.55, 0.60]
    evals, poses, chams = [], [], []
    for s in range(3):
        # deformed - rigid_scale: +0.05 in every seed (an interval above 0); deformed - rigid: seed noise around 0
        g, e = 0.05 + rng.normal(0, 0.002, 8), rng.normal(0, 0.03) + rng.normal(0, 0.01, 8)
        top5 = dict(generated=base + 0.2, rigid_scale=base, deformed=base + g, rigid=base + g - e,
                    oracle_scale=base + 0.01, oracle_ffd=base + 0.02)
        rs = rng.uniform(1, 2, 8) * 1e-4
        d = rs.copy()
        d[:4] *= mug_ratio[s]  # the mugs' deformed Chamfer: an exact fraction of rigid_scale's, per seed
        d[4:] *= 0.9 + 0.3 * s
        cham = dict(deformed=d, rigid=rs * 3, rigid_scale=rs, oracle_scale=rs * 0.8, oracle_ffd=rs * 0.1)
        gain.append(g.mean())
        chams.append(cham)
        noise.append(e.mean())
        for n in (4, 16):
            evals.append(_eval_dir(tmp_path / "eval" / f"n{n}-s{s}", s, n, top5, cham, dict(threads=1), sim=True))
        shifted = {k: v - 0.1 for k, v in top5.items()}
        poses.append(_eval_dir(tmp_path / "pose" / f"yaw15-s{s}", s, 4, shifted, cham,
                               dict(threads=1, variants=list(SOURCES[1:]), pose_yaw_deg=15), sim=False))
    aggregate_runs(evals, tmp_path / "agg")
    aggregate_runs(poses, tmp_path / "agg-pose")
    (tmp_path / "times.tsv").write_text("train-modes-n4-s0\t100\ntrain-modes-n16-s0\t300\neval-modes-n4-s0\t50\n")
    doc, readme = tmp_path / "doc.md", tmp_path / "README.md"
    doc.write_text((ROOT / "docs" / "grasp-transfer.md").read_text())
    readme.write_text((ROOT / "README.md").read_text())
    gen = _tables()
    paths = ["--data", str(tmp_path / "data"), "--doc", str(doc), "--readme", str(readme)]
    assert gen.main([str(tmp_path / "agg"), str(tmp_path / "agg-pose"), "--times", str(tmp_path / "times.tsv"),
                     "--commit", "abc1234", *paths]) == 0
    text, rtext = doc.read_text(), readme.read_text()
    body = text[text.index("<!-- grid:begin -->"):text.index("<!-- grid:end -->")]

    # the paired cells and their claims: t intervals from scipy's one-sample t-test on the seed means
    lo, hi = stats.ttest_1samp(gain, 0.0).confidence_interval(0.95)
    assert lo > 0
    assert f"| deformed - rigid_scale | 4 | 3 | +{np.mean(gain):.3f} ± " in body
    assert f"[{lo:+.3f}, {hi:+.3f}] †" in body
    assert (f"- deformed - rigid_scale, 4 templates, top-5 rfc, template ranking: {np.mean(gain):+.3f}, t95 "
            f"[{lo:+.3f}, {hi:+.3f}]: a gain; a lower bound at or below 0 would have shown none.") in body
    lo2, hi2 = stats.ttest_1samp(noise, 0.0).confidence_interval(0.95)
    assert lo2 < 0 < hi2
    assert (f"- deformed - rigid, 16 templates, top-5 rfc, template ranking: {np.mean(noise):+.3f}, t95 "
            f"[{lo2:+.3f}, {hi2:+.3f}]: no difference shown;") in body
    assert "deformed - rigid_scale, 4 templates, physical, first 5 (robot order)" in body
    # Chamfer ratio, mugs: per-seed 0.50 / 0.55 / 0.60; t interval (4.303 x 0.05 / sqrt 3 = 0.124) below 0.7
    qlo, qhi = stats.ttest_1samp(mug_ratio, 0.0).confidence_interval(0.95)
    assert qhi < 0.7 and f"0.55 [{qlo:.2f}, {qhi:.2f}] ‡" in body
    assert f"Chamfer deformed / rigid_scale, 4 templates, mug: 0.55, t95 [{qlo:.2f}, {qhi:.2f}]: the goal ≤ 0.7 is met" in body
    assert "Chamfer deformed / rigid_scale, 4 templates, knife" in body and "knife: 1.20" in body
    # the pose row: its template-ranked top-5 is the true pose's minus 0.1
    assert f"| 4 | yaw 15° | 3 | {base.mean() + np.mean(gain) - 0.1:.3f} ± " in body
    assert f"| 4 | true pose | 3 | {base.mean() + np.mean(gain):.3f} ± " in body
    assert "Seeds per cell: 3." in body and "100 / 100" in body and "mug 13" in body
    assert "2 trainings, 400 s in all (100–300 s each)" in body and "commit abc1234" in body
    assert f"+{np.mean(gain):.3f}" in rtext[rtext.index("<!-- grid-readme:begin -->"):]

    # between the bounds: terciles of the seed-mean oracle_scale Chamfer / diag^2; for 8 objects np.quantile's
    # linear cuts at ranks 7/3 and 14/3 put ranks 0-2, 3-4, 5-7 in the three terciles
    rank = stats.rankdata(np.mean([c["oracle_scale"] / DIAG ** 2 for c in chams], 0)) - 1
    top = rank >= 5
    resid = np.sort(np.mean([c["oracle_scale"] / DIAG ** 2 for c in chams], 0))
    assert f"| 4 | scale residual 2/3, {resid[3]:.1e}–{resid[4]:.1e} | 2 | 3 |" in body
    top3 = f"scale residual 3/3 (most), {resid[5]:.1e}–{resid[7]:.1e}"
    assert f"| 16 | {top3} | 3 | 3 |" in body
    cells = {}
    for grp, idx in ((top3, top), ("all", np.ones(8, bool))):
        m = {s: np.array([c[s][idx].mean() for c in chams]) for s in ("deformed", "oracle_scale", "oracle_ffd")}
        pos = (m["deformed"] - m["oracle_scale"]) / (m["oracle_ffd"] - m["oracle_scale"])
        plo, phi = stats.ttest_1samp(pos, 0.0).confidence_interval(0.95)
        cells[grp] = f"{pos.mean():+.2f} [{plo:+.2f}, {phi:+.2f}]"
        row = next(x for x in body[body.index("*Chamfer*:"):].splitlines() if x.startswith(f"| 4 | {grp} |"))
        assert row.endswith(f"| {cells[grp]} |"), row
    # deformed's Chamfer is 0.5-1.5 x rigid_scale's = 0.6-1.9 x oracle_scale's: not beyond the best scale
    assert (f"- deformed between the bounds, Chamfer, 4 templates, all: position {cells['all']}: not shown beyond "
            "the best scale; a lower bound above 0 would have shown it.") in body
    assert (tmp_path / "data" / "aggregate" / "bounds.parquet").exists()
    assert not (tmp_path / "data" / "aggregate-pose" / "bounds.parquet").exists()  # not shown: not stored

    assert gen.main(["--check", *paths]) == 0
    doc.write_text(text.replace("Out of scope", "out of scope") + "\nan edit outside the markers\n")
    assert gen.main(["--check", *paths]) == 0  # only the generated text is checked
    doc.write_text(text.replace(f"{lo:+.3f}, {hi:+.3f}] †", f"{lo:+.3f}, {hi + 0.001:+.3f}] †", 1))
    assert gen.main(["--check", *paths]) == 1  # a hand-edited interval
    doc.write_text(text)
    readme.write_text(rtext.replace("| 16 | 3 |", "| 16 | 5 |"))
    assert gen.main(["--check", *paths]) == 1


def test_grid_script_runs_every_cell_once_with_sim_and_skips_a_library_larger_than_a_family(tmp_path):
    """A dry run (DG=echo prints each command into its log): the default sizes skip 64 (the smallest family has
    20 train shapes here), every true-pose evaluation has --sim and every variant, the pose rows run at the
    smallest size without --sim and the seed's largest size trains the retrieval that its other sizes reuse."""
    ds = tmp_path / "ds"
    (ds / "objects").mkdir(parents=True)
    rows = [dict(category=c, split="train" if i < k else "test") for c, k in (("mug", 20), ("knife", 30)) for i in range(k + 5)]
    pq.write_table(pa.Table.from_pylist(rows), ds / "objects" / "train-00000-of-00001.parquet")
    runs = tmp_path / "runs"
    env = dict(os.environ, DG="echo", JOBS="2")
    r = subprocess.run(["bash", str(ROOT / "docs" / "grasp-transfer-grid.sh"), str(ds), str(runs), "0 1"],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "skipping templates_per_family=64: the smallest family's train split has 20 shapes" in r.stdout
    logs = {p.stem: p.read_text() for p in (runs / "logs").glob("*.log")}
    names = [line.split("\t")[0] for line in (runs / "times.tsv").read_text().splitlines()]
    poses = [f"pose-{p}-modes-n4-s{s}" for s in (0, 1) for p in ("yaw5", "yaw15", "yaw30", "ctr5", "ctr10")]
    assert sorted(names) == sorted([f"{k}-modes-n{n}-s{s}" for k in ("train", "eval") for n in (4, 16) for s in (0, 1)]
                                   + poses)
    # the largest library's training (first) learns the retrieval; the smaller ones reuse it
    assert "--retrieval" not in logs["train-modes-n16-s1"] and f"{runs}/modes-n16-s1/checkpoint.pt" in logs["train-modes-n4-s1"]
    assert names.index("train-modes-n16-s0") < names.index("train-modes-n4-s0")
    for n in (4, 16):
        ev = logs[f"eval-modes-n{n}-s0"]
        assert ev.rstrip().endswith("--sim") and "oracle_scale,oracle_ffd]" in ev and "pose_" not in ev
    assert "--sim" not in logs["pose-yaw15-modes-n4-s1"] and "pose_yaw_deg=15" in logs["pose-yaw15-modes-n4-s1"]
    assert "rigid_scale,oracle_scale,oracle_ffd]" in logs["pose-yaw15-modes-n4-s1"]
    assert "pose_center_mm=10" in logs["pose-ctr10-modes-n4-s0"]


def test_grid_script_names_a_failed_step_and_records_no_time_for_it(tmp_path):
    """A step that fails (DG=false: every command exits 1) stops the grid with a line naming it and its log (the
    command's own output goes to the log only, so without it the script ended without a word); it gets no
    times.tsv line, and its output is absent, so a rerun redoes it."""
    ds = tmp_path / "ds"
    (ds / "objects").mkdir(parents=True)
    rows = [dict(category=c, split="train") for c in ("mug", "knife") for _ in range(20)]
    pq.write_table(pa.Table.from_pylist(rows), ds / "objects" / "train-00000-of-00001.parquet")
    runs = tmp_path / "runs"
    for jobs in ("1", "2"):
        r = subprocess.run(["bash", str(ROOT / "docs" / "grasp-transfer-grid.sh"), str(ds), str(runs), "0", "4"],
                           capture_output=True, text=True, env=dict(os.environ, DG="false", JOBS=jobs), cwd=ROOT)
        assert r.returncode != 0, r.stdout + r.stderr
        assert f"train-modes-n4-s0 failed (exit 1): see {runs}/logs/train-modes-n4-s0.log" in r.stderr, r.stderr
        assert not (runs / "times.tsv").exists() and not (runs / "modes-n4-s0" / "checkpoint.pt").exists()


def test_the_grid_runs_and_the_tables_name_every_variant():
    """The grid script evaluates every variant evaluate knows (config.VARIANTS), and the tables have a name for each:
    a variant added to the code cannot be left out of the grid or shown nameless."""
    import re

    from deformgrasp.train.config import VARIANTS

    text = (ROOT / "docs" / "grasp-transfer-grid.sh").read_text()
    listed = re.search(r'^VARIANTS="\[([^\]]*)\]"', text, re.M).group(1).split(",")
    assert listed == list(VARIANTS)
    mod = _tables()
    assert set(mod.NAMES) == set(mod.SOURCES) == {"generated", *VARIANTS}
