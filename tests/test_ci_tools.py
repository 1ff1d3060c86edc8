"""CI's own checks: the skip list (.ci/check_skips.py) and the benchmarks' ratio line and record (benchmarks/_results.py)."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _module(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _junit(tmp_path: Path, tests: str) -> Path:
    """A pytest run of `tests` (a test module's text) in its own folder; its JUnit XML."""
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_made.py").write_text(tests)
    xml = tmp_path / "junit.xml"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests", f"--junitxml={xml}"],
                   cwd=tmp_path, capture_output=True, check=False)
    return xml


TESTS = '''
import pytest

def test_runs():
    pass

def test_skips():
    pytest.skip("no GPU here")

class TestGroup:
    @pytest.mark.parametrize("k", [1, 2])
    def test_param(self, k):
        if k == 2:
            pytest.skip("two")
'''


def test_check_skips_passes_the_listed_skips_and_fails_a_new_one_or_a_stale_one(tmp_path, capsys):
    check = _module(REPO / ".ci" / "check_skips.py")
    xml = _junit(tmp_path, TESTS)
    assert check.skipped(xml) == {"tests/test_made.py::test_skips": "no GPU here",
                                  "tests/test_made.py::TestGroup::test_param[2]": "two"}
    listing = tmp_path / "expected.txt"
    listing.write_text("# comment\ntests/test_made.py::test_skips  # why\ntests/test_made.py::TestGroup::test_param[2]\n")
    assert check.main(str(xml), str(listing)) == 0
    listing.write_text("tests/test_made.py::test_skips\n")  # test_param[2] is a new skip
    assert check.main(str(xml), str(listing)) == 1
    assert "test_param[2]: two" in capsys.readouterr().out
    listing.write_text("tests/test_made.py::test_skips\ntests/test_made.py::TestGroup::test_param[2]\n"
                       "tests/test_made.py::test_runs\n")  # listed, but it ran
    assert check.main(str(xml), str(listing)) == 1
    assert "test_runs is listed" in capsys.readouterr().out


def test_a_benchmark_ends_on_its_ratio_line_and_records_command_commit_and_output(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import _results
    finally:
        sys.path.pop(0)
    monkeypatch.setattr(_results, "RESULTS", tmp_path / "RESULTS.md")
    monkeypatch.setattr(sys, "argv", [str(REPO / "benchmarks" / "bench_x.py"), "--quick", "--record"])
    args = _results.parser("A benchmark.\n").parse_args(["--quick", "--record"])
    run = _results.Run(args)
    print("figure 12.5 ms")
    line = run.finish(1.834, "the thing a user would pick", "competitor")
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == line == "ratio 1.83x against the thing a user would pick (competitor)"
    text = (tmp_path / "RESULTS.md").read_text()
    assert "### `python benchmarks/bench_x.py --quick --record`" in text
    assert _results.commit().split("+")[0] in text and "figure 12.5 ms" in text and f"**{line}**" in text
    with pytest.raises(ValueError):
        _results.Run(args).finish(1.0, "x", "a guess")


def test_steal_share_is_the_steal_field_over_all_time():
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        from _results import steal_share
    finally:
        sys.path.pop(0)
    # /proc/stat's cpu line: user nice system idle iowait irq softirq steal ...
    assert steal_share([0] * 10, [10, 0, 10, 60, 0, 0, 0, 20, 0, 0]) == pytest.approx(0.2)
    assert steal_share(None, [1] * 10) is None
