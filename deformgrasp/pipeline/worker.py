"""One work unit: a chunk of objects through one stage, written as one chunk file.

Runs wherever the executor puts it (this process, a loky worker, a Dask worker). It
reads its inputs by path from the output folder, so nothing large travels through the
scheduler, and it writes its own results before returning, so a parent killed at any
moment loses at most the chunks still in flight.

Failure handling per object:
- an exception becomes an errors row (error = the exception class, message = one line);
- over the per-object time limit becomes `Timeout` (enforced with SIGALRM where the
  worker runs tasks on its main thread: this process and loky workers);
- a process that dies mid-object (a native abort) leaves its in-flight marker behind
  (`inflight`); when the live parent saw the death it is recorded against the object, the
  object is retried alone, and after CRASH_LIMIT deaths it is recorded as `Crash` instead
  of being tried again. A marker left by a job killed as a whole only means "redo".
"""
from __future__ import annotations

import logging
import signal
import tempfile
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..core.hashing import object_seed
from ..core.version import __version__
from ..schemas import errors as errors_schema
from ..schemas import get as get_schema
from ..schemas.rows import rows_to_table
from .inflight import CRASH_LIMIT, clear_marker, deaths, marker
from .job import Step
from .store import Store, atomic_write_parquet, chunk_name

log = logging.getLogger("deformgrasp.worker")

@dataclass(frozen=True)
class ChunkTask:
    """One chunk of objects through one step. Everything is small and picklable: the step travels
    by reference (its module is imported where the task runs), rows by path in the output folder."""

    out: str
    step: Step
    params: dict
    param_hash: str
    ids: tuple[str, ...]
    seed: int  # the recipe seed; each object's seed is object_seed(seed, step name, object id)
    source_root: str
    root_table: str
    input_hashes: dict = field(default_factory=dict)  # table -> parameter hash of its rows
    candidates: tuple = ()  # root step only: the candidate dicts of `ids`
    timeout_s: float = 600.0


@dataclass
class ChunkResult:
    stage: str
    done: list[str] = field(default_factory=list)
    failed: list[tuple[str, str, str]] = field(default_factory=list)  # (object_id, error, message)
    rows: int = 0
    seconds: float = 0.0


class ObjectTimeout(BaseException):
    """The per-object time limit ran out.

    A BaseException, like KeyboardInterrupt: stage and library code is full of `except Exception:`
    fallbacks (a repair method that failed, a file reader that gave up), and one of them caught
    the timeout whenever the alarm landed inside it, so the object went on and was done.
    """


@contextmanager
def time_limit(seconds: float):
    """Raise ObjectTimeout after `seconds`, where signals can be used (main thread, Unix)."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable or seconds <= 0:
        yield
        return

    def _raise(signum, frame):
        raise ObjectTimeout(f"over the per-object limit of {seconds:g} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:500]


# -- the work unit -----------------------------------------------------------------
def _group(table: pa.Table, ids) -> dict[str, pa.Table]:
    if table.num_rows == 0:
        return {i: table for i in ids}
    col = table.column("object_id").to_numpy(zero_copy_only=False)
    out = {}
    for i in ids:
        idx = np.flatnonzero(col == i)
        out[i] = table.take(pa.array(idx, pa.int64()))
    return out


def _inputs(store: Store, task: ChunkTask, ids: list[str]) -> tuple[dict, dict]:
    """(object rows by id, {id: {table: its rows}}) for the chunk: the candidates for the root
    step, else the root table's rows and each read table's rows of these objects."""
    if not task.input_hashes:
        return {c["object_id"]: c for c in task.candidates}, {i: {} for i in ids}
    objs = store.read_rows(task.root_table, task.input_hashes[task.root_table], ids)
    object_rows = {r["object_id"]: r for r in objs.to_pylist()}
    per_table = {t: _group(store.read_rows(t, task.input_hashes[t], ids), ids) for t in task.step.reads}
    return object_rows, {i: {t: per_table[t][i] for t in task.step.reads} for i in ids}


def run_chunk(task: ChunkTask) -> ChunkResult:
    t0 = time.perf_counter()
    store = Store(task.out)
    stage = task.step
    params = stage.params.model_validate(task.params)
    schema = get_schema(stage.table)
    result = ChunkResult(stage=stage.name)
    ids = sorted(task.ids)
    object_rows, inputs = _inputs(store, task, ids)

    tables, err_rows = [], []
    store.inflight_dir(stage.name).mkdir(parents=True, exist_ok=True)
    for oid in ids:
        died = deaths(store, stage.name, oid)
        mark = None
        if died >= CRASH_LIMIT:
            err = ("Crash", f"the worker process died {died} times while processing this object "
                            f"(a native crash, or the process was killed); rerun with --retry-failed to try again")
        else:
            mark = marker(store, stage.name, oid)
            mark.touch()
            err = None
            try:
                seed = object_seed(task.seed, stage.name, oid)
                with tempfile.TemporaryDirectory(prefix="dg-") as scratch:
                    with time_limit(task.timeout_s):
                        rows = stage.run_object(object_rows[oid], inputs[oid], params, seed,
                                                Path(task.source_root), Path(scratch))
                if not rows:
                    raise RuntimeError(f"stage {stage.name} produced no rows and gave no reason")
                for r in rows:
                    r.setdefault("object_id", oid)
                tables.append(rows_to_table(schema, rows))
                result.rows += len(rows)
            except ObjectTimeout as e:
                err = ("Timeout", one_line(e))
            except MemoryError:
                err = ("MemoryError", "ran out of memory on this object")
            except Exception as e:  # one object's failure never stops the batch
                err = (type(e).__name__, one_line(e))
                log.debug("%s failed on %s:\n%s", stage.name, oid, traceback.format_exc())
        if err is None:
            result.done.append(oid)
        else:
            result.failed.append((oid, *err))
            err_rows.append(dict(object_id=oid, stage=stage.name, error=err[0], message=err[1],
                                 param_hash=task.param_hash))
            log.warning("%s: %s failed: %s: %s", stage.name, oid, err[0], err[1])
        # The object is over (its rows are in memory): a later death in this chunk is not its fault.
        if mark is not None:
            clear_marker(mark)

    meta = {"deformgrasp.param_hash": task.param_hash, "deformgrasp.stage": stage.name,
            "deformgrasp.version": __version__}
    name = chunk_name(stage.name, task.param_hash, ids)
    # Errors first: if a kill lands between the two writes, the succeeded objects are
    # simply redone, and the errors file is replaced by an identical one.
    if err_rows:
        atomic_write_parquet(store.error_dir(stage.name, task.param_hash) / name,
                             rows_to_table(errors_schema.SCHEMA, err_rows), meta)
    if tables:
        atomic_write_parquet(store.chunk_dir(stage.table, task.param_hash) / name,
                             pa.concat_tables(tables), meta, group_rows=[t.num_rows for t in tables])
    result.seconds = time.perf_counter() - t0
    return result
