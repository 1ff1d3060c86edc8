"""Output that survives damage and mistakes: damaged files are set aside and their rows recomputed
by rerunning the same command, temporaries of dead writers go, a broken manifest is named and
rebuilt, and finalize and validate never hide a table.

Each test copies one small finished folder (2 objects, the cheap stages) and damages the copy as
a bad disk or a hand edit would, then runs the CLI as a user does.
"""
from __future__ import annotations

import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
import traceback
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from deformgrasp.app.cli import app
from helpers import assert_same_tables, make_mesh_folder

CLI = [sys.executable, "-m", "deformgrasp.app.cli"]
RUN = ["run", "--limit", "2", "--stages", "ingest,watertight,voxels,points", "--no-progress"]


def cli(*args, check=True) -> subprocess.CompletedProcess:
    """`deformgrasp ARGS`: `run` in a child process as a user starts it; the commands that only read
    or merge a folder in this process (typer's runner), which saves a start-up each. An exception
    that escapes the command shows as a Traceback in stderr, as it would in a terminal."""
    args = [str(a) for a in args]
    if args[0] == "run":
        p = subprocess.run([*CLI, *args], capture_output=True, text=True)
    else:
        r = CliRunner().invoke(app, args)
        escaped = r.exception if r.exception is not None and not isinstance(r.exception, SystemExit) else None
        tb = "Traceback (most recent call last):\n" + "".join(traceback.format_exception(escaped)) if escaped else ""
        p = subprocess.CompletedProcess(args, r.exit_code, r.stdout, r.stderr + tb)
    if check and p.returncode != 0:
        raise AssertionError(f"deformgrasp {' '.join(args)} exited {p.returncode}:\n{p.stdout}\n{p.stderr}")
    return p


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("damage") / "clean"
    cli(*RUN, "--out", out)
    return out


def copy_of(clean: Path, tmp_path: Path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(clean, out)
    return out


def problems(p: subprocess.CompletedProcess) -> list[str]:
    """validate's problem lines, each joined back into one line (rich wraps long ones)."""
    assert "Traceback" not in p.stdout + p.stderr
    return [" ".join(block.split()) for block in p.stdout.rsplit("problem(s) in", 1)[0].split("✗")[1:]]


def notes(p: subprocess.CompletedProcess) -> list[str]:
    """status's notes under its table, one per `!` line."""
    assert "Traceback" not in p.stdout + p.stderr
    return [" ".join(block.split()) for block in p.stdout.split("\n! ")[1:]]


def truncate(path: Path) -> None:
    os.truncate(path, path.stat().st_size // 2)


def overwrite_middle(path: Path) -> None:
    """Garbage over the middle of the file, its size and footer unchanged (a bad block)."""
    b = bytearray(path.read_bytes())
    n = len(b) // 2
    b[n - len(b) // 4:n + len(b) // 4] = b"\xa5" * (2 * (len(b) // 4))
    path.write_bytes(bytes(b))


def quarantined(out: Path, rel: str) -> list[Path]:
    return sorted((out / ".deformgrasp" / "quarantine").glob(f"*/{rel}"))


def assert_set_aside_and_recomputed(out: Path, clean: Path, rel: str, damaged: bytes, run_stderr: str) -> None:
    moved = quarantined(out, rel)
    assert len(moved) == 1 and moved[0].read_bytes() == damaged, "the damaged bytes are kept in the quarantine"
    assert f"set aside: {rel} was damaged" in " ".join(run_stderr.split())
    assert any(rel in f.read_text() for f in (out / "logs").glob("run-*")), "the log says what was set aside"
    assert_same_tables(clean, out)
    assert cli("validate", "--out", out).returncode == 0


@pytest.mark.parametrize("rel,damage", [
    ("meshes/train-00000-of-00001.parquet", truncate),      # a table others read
    ("objects/train-00000-of-00001.parquet", truncate),     # the root table: ingest lists its objects again
    ("points/train-00000-of-00001.parquet", overwrite_middle),  # footer intact: found by its checksum
])
def test_damaged_shard_is_set_aside_and_its_rows_recomputed_by_the_same_command(clean, tmp_path, rel, damage):
    out = copy_of(clean, tmp_path)
    damage(out / rel)
    damaged = (out / rel).read_bytes()
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1
    assert [p for p in problems(v)] and all(rel in p and "damaged" in p for p in problems(v)), v.stdout
    s = cli("status", "--out", out)
    if damage is truncate:  # a footer that does not read; garbage deep inside shows only to a full read
        assert [n for n in notes(s) if rel in n and "damaged" in n], s.stdout
    r = cli(*RUN, "--out", out)
    assert_set_aside_and_recomputed(out, clean, rel, damaged, r.stderr)


def test_damaged_chunk_is_set_aside_and_recomputed(clean, tmp_path):
    out = tmp_path / "ds"
    cli(*RUN, "--out", out, "--no-finalize")
    chunk = next((out / ".deformgrasp" / "chunks" / "meshes").glob("*/chunk-*.parquet"))
    rel = chunk.relative_to(out).as_posix()
    chunk.write_bytes(b"not parquet at all " * 100)
    s = cli("status", "--out", out)
    assert [n for n in notes(s) if rel in n and "damaged" in n], s.stdout
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any(rel in p and "damaged" in p for p in problems(v)), v.stdout
    r = cli(*RUN, "--out", out)
    assert_set_aside_and_recomputed(out, clean, rel, b"not parquet at all " * 100, r.stderr)


def test_damaged_errors_shard_tries_its_failed_objects_again(tmp_path):
    src = make_mesh_folder(tmp_path / "meshes", n=2)  # and one corrupt file: an errors row
    args = ["run", "--source", f"dir:{src}", "--stages", "ingest,watertight", "--no-progress"]
    a, b = tmp_path / "a", tmp_path / "b"
    cli(*args, "--out", a)
    shutil.copytree(a, b)
    rel = "errors/train-00000-of-00001.parquet"
    truncate(b / rel)
    damaged = (b / rel).read_bytes()
    v = cli("validate", "--out", b, check=False)
    assert v.returncode == 1 and len(problems(v)) == 1 and rel in problems(v)[0], v.stdout
    assert [n for n in notes(cli("status", "--out", b)) if rel in n]
    e = cli("errors", "--out", b, check=False)
    assert e.returncode == 1 and "Traceback" not in e.stderr and rel in " ".join(e.stderr.split())
    r = cli(*args, "--out", b)
    assert_set_aside_and_recomputed(b, a, rel, damaged, r.stderr)


# -- temporaries ----------------------------------------------------------------------------------
def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_stale_temporaries_are_reported_then_removed_and_live_writers_kept(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    host = socket.gethostname()
    d = out / ".deformgrasp" / "chunks" / "meshes"
    d.mkdir(parents=True, exist_ok=True)
    dead = d / f".chunk-aaaa.parquet.{host}.{_dead_pid()}.0badf00d.tmp"
    old_other = out / "meshes" / ".train-00000-of-00001.parquet.node-17.cluster.4242.deadbeef.tmp"
    live_mine = d / f".chunk-bbbb.parquet.{host}.{os.getpid()}.12345678.tmp"
    fresh_other = d / ".chunk-cccc.parquet.node-18.cluster.4242.87654321.tmp"
    for f in (dead, old_other, live_mine, fresh_other):
        f.write_bytes(b"\0" * 1000)
    two_days = time.time() - 2 * 86400
    os.utime(old_other, (two_days, two_days))
    s = notes(cli("status", "--out", out))
    assert any("4 temporary file(s) (4000 bytes)" in n and "2 of them have no live writer" in n for n in s), s
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any("temporary file(s) (2000 bytes)" in p for p in problems(v)), v.stdout
    r = cli(*RUN, "--out", out)
    assert "removed 2 stale temporary file(s) (2000 bytes)" in r.stderr
    assert not dead.exists() and not old_other.exists()
    assert live_mine.exists() and fresh_other.exists(), "a live writer's temporary is never removed"
    assert cli("validate", "--out", out).returncode == 0


def test_a_write_that_fails_for_lack_of_space_removes_its_temporary(tmp_path):
    """A file size limit makes the write fail with a real OSError (EFBIG), as a full disk does (ENOSPC)."""
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    code = ("import os, pyarrow as pa; from pathlib import Path\n"
            "from deformgrasp.pipeline.store import atomic_write_bytes, atomic_write_parquet\n"
            "for write in (lambda p: atomic_write_bytes(p, os.urandom(100_000)),\n"
            "              lambda p: atomic_write_parquet(p, pa.table({'object_id': [os.urandom(64).hex() for _ in range(5000)]}))):\n"
            "    try:\n        write(Path(os.environ['TARGET']))\n    except OSError as e:\n        print('OSError', e.errno)\n")
    p = subprocess.run([sys.executable, "-c", code], preexec_fn=limit, capture_output=True, text=True,
                       env={**os.environ, "TARGET": str(tmp_path / "x" / "f.parquet")})
    assert p.stdout.count("OSError") == 2, p.stdout + p.stderr
    assert list((tmp_path / "x").iterdir()) == []


# -- the manifest -----------------------------------------------------------------------------------
def _edit(out: Path, change) -> None:
    m = yaml.safe_load((out / "data_manifest.yaml").read_text())
    change(m)
    (out / "data_manifest.yaml").write_text(yaml.safe_dump(m, sort_keys=False))


def _drop_sha(m):
    del m["tables"]["meshes"]["files"][0]["sha256"]


@pytest.mark.parametrize("change,expect", [
    ("garbage", "data_manifest.yaml is not valid YAML"),
    (lambda m: m.update(tables=None), "`tables`: expected a mapping of table name to its files, found null"),
    (lambda m: m.update(tables=[1, 2]), "`tables`: expected a mapping of table name to its files, found a list"),
    (lambda m: m["tables"]["voxels"].pop("files"), "`tables.voxels.files`: missing (expected a list of files)"),
    (_drop_sha, "`tables.meshes.files[0].sha256`: missing"),
])
def test_broken_manifest_is_named_in_one_sentence_and_rebuilt(clean, tmp_path, change, expect):
    out = copy_of(clean, tmp_path)
    if change == "garbage":
        (out / "data_manifest.yaml").write_text("tables: {objects: [unclosed\n")
    else:
        _edit(out, change)
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and len(problems(v)) == 1 and expect in problems(v)[0], v.stdout
    r = cli(*RUN, "--out", out)  # an unreadable manifest is taken as absent and written afresh
    assert "Traceback" not in r.stderr
    assert cli("validate", "--out", out).returncode == 0
    assert_same_tables(clean, out)


def test_finalize_rewrites_a_broken_manifest(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    for change in (lambda m: m.update(tables=None), lambda m: m.update(tables=[1, 2]), _drop_sha,
                   lambda m: m["tables"]["voxels"].pop("files")):
        _edit(out, change)
        f = cli("finalize", "--out", out)
        assert "Traceback" not in f.stderr and "writing a fresh one" in (out / "logs").joinpath(
            sorted(p.name for p in (out / "logs").glob("finalize-*"))[-1]).read_text()
        assert cli("validate", "--out", out).returncode == 0


@pytest.mark.parametrize("change,expect", [
    (lambda m: m["stages"]["voxels"].update(param_hash="0123456789abcdef"), "stage 'voxels': the manifest says param_hash 0123456789abcdef"),
    (lambda m: m["recipe"]["stages"]["voxels"].update(padding=0.1), "padding: 0.05 -> 0.1"),
])
def test_an_edited_recipe_or_stage_hash_in_the_manifest_fails_validate(clean, tmp_path, change, expect):
    out = copy_of(clean, tmp_path)
    _edit(out, change)
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any(expect in p for p in problems(v)), v.stdout


# -- another recipe -----------------------------------------------------------------------------------
def test_finalize_with_another_recipe_is_refused_and_drops_nothing(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    before = (out / "data_manifest.yaml").read_bytes()
    p = cli("finalize", "--out", out, "--set", "voxels.resolutions=[16]", check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "stage 'voxels'" in p.stderr and "stages.voxels.resolutions: [32] -> [16]" in " ".join(p.stderr.split())
    assert (out / "data_manifest.yaml").read_bytes() == before
    assert cli("validate", "--out", out).returncode == 0


def test_a_run_that_does_not_select_a_stage_made_another_way_is_refused_and_keeps_the_folders_recipe(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    p = cli("run", "--limit", "3", "--stages", "ingest", "--set", "voxels.resolutions=[16]", "--out", out,
            check=False)
    assert p.returncode == 2 and "stage 'voxels'" in p.stderr and "does not select it" in " ".join(p.stderr.split())
    cli("finalize", "--out", out)  # with the recipe the folder was made with, not the refused one
    assert cli("validate", "--out", out).returncode == 0
    assert_same_tables(clean, out)


def test_validate_fails_on_a_table_folder_or_shard_the_manifest_does_not_list(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    (out / "grasps").mkdir()
    shutil.copy(out / "points" / "train-00000-of-00001.parquet", out / "grasps" / "train-00000-of-00001.parquet")
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any(p.startswith("grasps/: a table folder the manifest does not list") for p in problems(v))
    shutil.rmtree(out / "grasps")
    shutil.copy(out / "meshes" / "train-00000-of-00001.parquet", out / "meshes" / "extra.parquet")
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any("meshes/extra.parquet: a file the manifest does not list" in p
                                     for p in problems(v)), v.stdout


def test_broken_run_state_files_are_no_dead_end(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    (out / ".deformgrasp" / "recipe.json").write_text("{garbage")
    (out / ".deformgrasp" / "stages" / "voxels.json").write_text("[[")
    for command in ("status", "finalize"):
        p = cli(command, "--out", out)
        assert "Traceback" not in p.stdout + p.stderr
    assert cli("validate", "--out", out).returncode == 0  # voxels is still in the manifest
    assert_same_tables(clean, out)


def test_finalize_sets_a_damaged_shard_aside_and_validate_says_its_rows_are_not_back_until_a_run(clean, tmp_path):
    out = copy_of(clean, tmp_path)
    rel = "voxels/train-00000-of-00001.parquet"
    truncate(out / rel)
    f = cli("finalize", "--out", out)
    assert f"set aside: {rel} was damaged" in " ".join(f.stderr.split()) and quarantined(out, rel)
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and any("voxels were set aside as damaged" in p and "not recomputed yet" in p
                                     for p in problems(v)), v.stdout
    cli(*RUN, "--out", out)
    assert cli("validate", "--out", out).returncode == 0
    assert_same_tables(clean, out)


def test_validate_names_a_folder_with_brackets_whole(clean, tmp_path):
    # rich reads `[old]` as a markup tag: printed as markup, the folder's name lost its brackets' text
    out = tmp_path / "ds[old]"
    shutil.copytree(clean, out)
    v = cli("validate", "--out", out)
    assert f"{out} is valid" in " ".join(v.stdout.split()), v.stdout
    rel = "points/train-00000-of-00001.parquet"
    truncate(out / rel)
    v = cli("validate", "--out", out, check=False)
    assert v.returncode == 1 and f"problem(s) in {out}" in " ".join(v.stdout.split()), v.stdout
