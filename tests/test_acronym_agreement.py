"""benchmarks/acronym_agreement.py: Cohen's kappa, ACRONYM's hand frame, and bad input."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "fixtures" / "acronym"


def _script():
    spec = importlib.util.spec_from_file_location("acronym_agreement",
                                                  ROOT / "benchmarks" / "acronym_agreement.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cohen_kappa_against_its_definition():
    A = _script()
    a = np.array([1, 1, 1, 0, 0, 0, 1, 0], bool)
    b = np.array([1, 1, 0, 0, 0, 1, 1, 0], bool)
    po, pe = 6 / 8, 0.5 * 0.5 + 0.5 * 0.5
    assert A.cohen_kappa(a, b) == pytest.approx((po - pe) / (1 - pe))
    assert A.cohen_kappa(a, a) == 1.0 and A.cohen_kappa(a, ~a) == pytest.approx(-1.0)


def test_a_missing_file_is_one_sentence_and_exit_2(tmp_path, capsys):
    assert _script().main([str(tmp_path / "no.h5"), str(tmp_path / "no.obj")]) == 2
    assert "is not a file" in capsys.readouterr().err


def test_without_files_or_the_example_beside_the_clone_it_says_so_and_ends_on_kappa_na(tmp_path, capsys, monkeypatch):
    A = _script()
    monkeypatch.setattr(A, "EXAMPLE", tmp_path / "acronym")  # as in a user's clone: no ../shared
    assert A.main(["--quick"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "pass GRASPS.h5 MESH.obj" in out[0] and out[-1] == "kappa n/a"


@pytest.mark.skipif(not (SHARED / "mug.h5").exists(), reason="../shared/fixtures/acronym is missing")
def test_acronyms_hand_poses_put_our_panda_fingers_on_its_closing_axis():
    from deformgrasp.physics.grippers import base_pose, panda, translate

    T = _script().read_acronym(SHARED / "mug.h5")["transforms"][:20]
    model = panda()
    base = base_pose(T @ translate(0, 0, _script().ACRONYM_TCP), model)
    # the same hand origin and approach; our fingers slide along the hand's y, ACRONYM's x
    assert np.allclose(base[:, :3, 3], T[:, :3, 3], atol=1e-9)
    assert np.allclose(base[:, :3, 2], T[:, :3, 2], atol=1e-9)
    assert np.allclose(np.abs(np.einsum("kij,kj->ki", base[:, :3, :3], [0, 1, 0] * np.ones((20, 3)))
                              * T[:, :3, 0]).sum(axis=1), 1.0, atol=1e-9)
