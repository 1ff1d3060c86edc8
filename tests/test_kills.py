"""A job killed as a whole, again and again, then resumed: the same rows as a clean run, and no object
blamed for deaths that were the job's, not its own."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest

from deformgrasp.pipeline.validate import validate

from helpers import assert_same_tables, read_tables

CLI = [sys.executable, "-m", "deformgrasp.app.cli"]
ARGS = ["run", "--limit", "16", "--stages", "ingest,watertight,voxels,points", "--workers", "2", "--chunk-size", "2",
        "--no-progress"]


def _run(out, timeout=600):
    p = subprocess.run([*CLI, *ARGS, "--out", str(out)], capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return p


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "ds"
    _run(out)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ten_sigkills_of_the_whole_job_then_resume_equals_a_clean_run_with_no_errors(tmp_path, clean, seed):
    """SIGKILL to the job's process group (the CLI and its workers, as a preemption or a lost node
    does it) at 10 random moments; the in-flight markers it leaves must mean "redo", never "died"."""
    rng = random.Random(seed)
    out = tmp_path / "ds"
    killed_in_flight = 0
    for _ in range(10):
        p = subprocess.Popen([*CLI, *ARGS, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        inflight = out / ".deformgrasp" / "inflight"
        # start-up (imports, the pool) takes seconds on a loaded machine: wait until objects are being
        # processed, then kill at a random moment of the work (or of the merge, when it is over)
        deadline = time.time() + 120
        while time.time() < deadline and p.poll() is None and not (inflight.is_dir() and any(inflight.rglob("*@*@*"))):
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 3.0))
        killed_in_flight += sum(1 for _ in inflight.rglob("*@*@*")) if inflight.is_dir() else 0
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    _run(out)
    tables = read_tables(out)
    assert "errors" not in tables or tables["errors"].num_rows == 0, tables["errors"].to_pylist()
    assert_same_tables(clean, out)
    assert validate(out) == []
    assert not list((out / ".deformgrasp").glob("deaths/*/*"))
    # the kills did land while objects were being processed (else this test would prove nothing)
    assert killed_in_flight > 0
    assert pq.read_table(out / "meshes").num_rows == pq.read_table(clean / "meshes").num_rows
