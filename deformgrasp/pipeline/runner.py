"""Running a job's steps over objects: selection, sharding, chunking, dispatch, resume and crash recovery.

Resume is one rule applied per step: an object is done when its rows or its errors row
are stored under the step's current parameter hash. A rerun of the same command
therefore does only what is missing, and a finished step costs one read of its
`object_id` columns. The runner is handed its job (steps, seed, source) and an executor;
it imports no stage and names no backend.
"""
from __future__ import annotations

import functools
import json
import logging
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from .changed import changed_objects, drop_objects, remember_ingested
from .damage import SetAside, quarantine, remove_stale_temporaries, repairs_done, set_aside_damaged
from .executors import Executor, InProcess, WorkerDied
from .finalize import finalize as do_finalize
from .finalize import mark_shard_done, shard_marker
from .inflight import CRASH_LIMIT, forget_stale_markers, record_deaths
from .job import Job, Selection, check_count
from .locks import Heartbeat, acquire, holder, live_locks, lock_is_stale, release
from .merge import SINGLE
from .plan import RunRefused, StagePlan, check_conflicts, check_unselected, make_plan, plan_of_table, root_plan
from .store import DamagedFile, Store, atomic_write_parquet, atomic_write_text, part_name, reading
from .worker import ChunkResult, ChunkTask, run_chunk

log = logging.getLogger("deformgrasp.runner")

MAX_POOL_RESTARTS = 6
MAX_REPAIRS = 20  # damaged files found mid-run (by a worker's read, by the merge) before giving up

Progress = Callable[[str, int, int], None]
Notice = Callable[[str], None]
SOURCE_CHANGE = ("recompute", "refuse")  # what a run does with an object whose source file changed


class FailFast(RuntimeError):
    pass


@dataclass
class StageSummary:
    stage: str
    target: int = 0
    done: int = 0          # processed now, with rows
    failed: int = 0        # processed now, errors row
    skipped: int = 0       # already done before this run
    upstream_failed: int = 0
    upstream_missing: int = 0
    seconds: float = 0.0
    failures: list[tuple[str, str]] = field(default_factory=list)  # (object id, message) of those failed now


@dataclass
class RunSummary:
    stages: list[StageSummary] = field(default_factory=list)
    finalized: bool = False
    changed: list[str] = field(default_factory=list)       # objects whose source file changed: recomputed
    not_recomputed: list[str] = field(default_factory=list)  # stages --force discarded that were not selected
    lost: list[str] = field(default_factory=list)           # stages whose rows another process discarded meanwhile
    not_finalized_because: str = ""                          # when known: why finalize did not run
    set_aside: list[SetAside] = field(default_factory=list)  # damaged files moved to the quarantine
    temporaries_removed: tuple[int, int] = (0, 0)  # stale temporary files removed: (count, bytes)

    @property
    def failed(self) -> int:
        return sum(s.failed for s in self.stages)


def _drop_merged_errors(store: Store, stage: str) -> int:
    """Remove one stage's rows from the merged errors table; returns how many went.
    The kept rows are written before the old files go, so a kill loses nothing."""
    parts = store.parts("errors")
    if not parts:
        return 0
    pieces = []
    for p in parts:
        with reading(p):
            pieces.append(pads.dataset(str(p), format="parquet").to_table())
    t = pa.concat_tables(pieces)
    kept = t.filter(pads.field("stage") != stage)
    if kept.num_rows == t.num_rows:
        return 0
    target = store.table_dir("errors") / part_name(0, 1, SINGLE)
    if kept.num_rows:
        atomic_write_parquet(target, kept)
    for p in parts:
        if p != target or not kept.num_rows:
            p.unlink(missing_ok=True)
    return t.num_rows - kept.num_rows


def purge_stage(store: Store, plan: StagePlan) -> None:
    """Remove every stored row and error of one stage (used by --force)."""
    for d in (store.table_dir(plan.table), store.state / "chunks" / plan.table, store.state / "errors" / plan.name,
              store.inflight_dir(plan.name), store.deaths_dir(plan.name)):
        if d.exists():
            shutil.rmtree(d)
    _drop_merged_errors(store, plan.name)
    store.stage_file(plan.name).unlink(missing_ok=True)
    log.info("purged stage %s", plan.name)


def drop_failures(store: Store, plan: StagePlan) -> int:
    """Forget the errors rows of a stage so its failed objects are tried again (--retry-failed)."""
    n = 0
    d = store.error_dir(plan.name, plan.param_hash)
    if d.exists():
        n += len(list(d.glob("chunk-*.parquet")))
        shutil.rmtree(d)
    n += _drop_merged_errors(store, plan.name)
    shutil.rmtree(store.inflight_dir(plan.name), ignore_errors=True)
    shutil.rmtree(store.deaths_dir(plan.name), ignore_errors=True)
    return n


def _chunks(ids: list[str], size: int) -> list[tuple[str, ...]]:
    return [tuple(ids[i:i + size]) for i in range(0, len(ids), size)]


def _root_rows(store: Store, plans: dict[str, StagePlan]) -> list[dict]:
    """The root table's rows (object_id, category, synset, num_faces), each object once."""
    root = root_plan(plans)
    rows = []
    for f in store.files(root.table, root.param_hash):
        with reading(f):
            rows += pads.dataset(str(f), format="parquet").to_table(
                columns=["object_id", "category", "synset", "num_faces"]).to_pylist()
    seen, uniq = set(), []
    for r in rows:
        if r["object_id"] not in seen:
            seen.add(r["object_id"])
            uniq.append(r)
    return uniq


def _ready(store: Store, plans: dict[str, StagePlan], plan: StagePlan, target: list[str], summ: StageSummary,
           listed: dict[str, tuple[set[str], set[str]]]) -> list[str]:
    """The targets every table the step reads has rows for; counts the others in `summ`. `listed`
    keeps each upstream stage's done ids, so the stages of one wave list a table once."""
    ready = set(target)
    for t in plan.reads:
        up = plan_of_table(plans, t)
        if up.name not in listed:
            listed[up.name] = store.done_ids(t, up.name, up.param_hash)
        up_have, up_failed = listed[up.name]
        summ.upstream_failed += len(ready & up_failed)
        missing = ready - up_have - up_failed
        if missing:
            summ.upstream_missing += len(missing)
            log.warning("%s: %d objects not yet processed by %s; run that stage first", plan.name, len(missing), up.name)
        ready &= up_have
    return sorted(ready)


def waves(plans: dict[str, StagePlan], selected: list[str]) -> list[list[str]]:
    """The selected stages in waves: a stage joins the wave after the last one holding a stage whose
    table it reads (tables of stages not selected are taken as they are stored), in job order within
    a wave. The stages of one wave read none of each other's tables, so their chunks go to the
    workers as one batch: a worker that finishes one stage's last chunk takes another stage's, where
    a barrier per stage left it idle while the slowest chunk of each stage ran. On the default job
    that is 4 waves (ingest | watertight | the six stages that read only meshes | grasp_parts and
    grasp_sim) instead of 10 barriers."""
    level: dict[str, int] = {}
    writer = {plans[n].table: n for n in selected}
    for name in selected:
        ups = [level[writer[t]] for t in plans[name].reads if t in writer]
        level[name] = 1 + max(ups) if ups else 0
    return [[n for n in selected if level[n] == k] for k in sorted(set(level.values()))]


@dataclass
class _StageWork:
    """One stage's share of a wave: what it has left and how to cut that into chunk tasks."""
    plan: StagePlan
    summ: StageSummary
    pending: list[str]
    tasks_for: Callable[[list[str], int], list[ChunkTask]]
    size: int


def _stage_work(store: Store, job: Job, plans: dict[str, StagePlan], name: str, sel: Selection,
                executor: Executor, chunk_size: int | None, rows: list[dict],
                listed: dict[str, tuple[set[str], set[str]]]) -> _StageWork:
    config, plan = job.get(name), plans[name]
    summ = StageSummary(stage=name)
    input_hashes = {t: plan_of_table(plans, t).param_hash for t in plan.reads}
    candidates: dict[str, dict] = {}
    if config.root:
        candidates = {c["object_id"]: c for c in sel.pick(list(job.candidates()))}
        target = sorted(candidates)
        faces: dict[str, int] = {}
    else:
        target = _ready(store, plans, plan, [r["object_id"] for r in sel.pick(rows)], summ, listed)
        faces = {r["object_id"]: r.get("num_faces") or 0 for r in rows}

    have, failed = store.done_ids(plan.table, name, plan.param_hash)
    done_before = set(target) & (have | failed)
    pending = [i for i in target if i not in done_before]
    if not config.root and executor.parallel:
        # Biggest meshes first (longest-processing-time order), so no worker is left with a
        # slow object at the end of a stage while the others idle. Rows do not depend on it.
        pending.sort(key=lambda i: (-faces.get(i, 0), i))
    summ.target = len(target) + summ.upstream_failed + summ.upstream_missing
    summ.skipped = len(done_before)
    size = chunk_size or job.settings.chunk_size
    # Per-object times are heavy-tailed (an open mesh takes 100x a closed one), so several
    # workers need many more chunks than workers to stay balanced: at least 8 each.
    if executor.parallel and pending:
        size = max(1, min(size, len(pending) // (executor.slots * 8)))

    def tasks_for(ids: list[str], per: int) -> list[ChunkTask]:
        return [ChunkTask(out=str(store.root), step=config.step, params=config.params, param_hash=plan.param_hash,
                          ids=c, seed=job.seed, source_root=str(job.source_root), root_table=root_plan(plans).table,
                          input_hashes=input_hashes, candidates=tuple(candidates[i] for i in c) if candidates else (),
                          timeout_s=job.settings.timeout_s) for c in _chunks(ids, per)]

    return _StageWork(plan, summ, pending, tasks_for, size)


def run_wave(store: Store, job: Job, plans: dict[str, StagePlan], names: list[str], sel: Selection, *,
             executor: Executor = InProcess(), fail_fast: bool = False, on_progress: Progress | None = None,
             chunk_size: int | None = None) -> list[StageSummary]:
    """Run stages that read none of each other's tables (see `waves`) as one batch of chunks. A
    stage's `seconds` run from the wave's start to its last chunk, so those of one wave overlap."""
    t0 = time.perf_counter()
    # The stages of a wave read the same upstream tables (six of them read `meshes`): read those and
    # the root table once, not once per stage, while the workers wait for the first chunk.
    rows = [] if all(job.get(n).root for n in names) else _root_rows(store, plans)
    listed: dict[str, tuple[set[str], set[str]]] = {}
    works = [_stage_work(store, job, plans, n, sel, executor, chunk_size, rows, listed) for n in names]
    if on_progress:
        for w in works:
            on_progress(w.plan.name, 0, len(w.pending))
    _dispatch(store, [w for w in works if w.pending], executor, fail_fast, on_progress, job.settings.timeout_s, t0)
    for w in works:
        if not w.pending:
            w.summ.seconds = time.perf_counter() - t0
    return [w.summ for w in works]


def _dispatch(store: Store, works: list[_StageWork], executor: Executor, fail_fast: bool,
              on_progress: Progress | None, timeout_s: float, t0: float) -> None:
    """Run the pending objects' chunks of a wave's stages; after a worker death, what is left goes on,
    and the objects that were in flight are retried alone, so a second death names its object."""
    by_stage = {w.plan.name: w for w in works}
    restarts = 0
    todo = {w.plan.name: w.pending for w in works}

    def account(res: ChunkResult) -> None:
        w = by_stage[res.stage]
        _account(w.summ, res, on_progress)
        w.summ.seconds = time.perf_counter() - t0

    while any(todo.values()):
        try:
            tasks = [t for w in works for t in w.tasks_for(todo[w.plan.name], w.size)]
            for res in executor.map_unordered(run_chunk, tasks):
                account(res)
                if fail_fast and res.failed:
                    oid, err, msg = res.failed[0]
                    raise FailFast(f"{res.stage} failed on {oid}: {err}: {msg}")
            break
        except WorkerDied as e:  # a native crash or an OOM kill: find what is left and go on
            if restarts >= MAX_POOL_RESTARTS:
                raise
            restarts += 1
            log.warning("a worker died (%s) in the wave of %s", e, ", ".join(by_stage))
            alone = executor.isolated()
            for w in works:
                # This process is alive and saw the death: the objects whose workers are gone are suspects.
                suspects = sorted(set(record_deaths(store, w.plan.name, timeout_s)) & set(_left(store, w.plan, w.pending)))
                if suspects:
                    log.warning("%s: suspects %s", w.plan.name, ", ".join(suspects))
                # Run each suspect alone, so a second death names its object and no innocent neighbour
                # is blamed; the worker records an object as a crash once it has CRASH_LIMIT deaths.
                for oid in suspects:
                    for _ in range(CRASH_LIMIT):
                        try:
                            for res in alone.map_unordered(run_chunk, w.tasks_for([oid], 1)):
                                account(res)
                            break
                        except WorkerDied:
                            record_deaths(store, w.plan.name, timeout_s)
            todo = {w.plan.name: _left(store, w.plan, w.pending) for w in works}


def _left(store: Store, plan: StagePlan, pending: list[str]) -> list[str]:
    have, failed = store.done_ids(plan.table, plan.name, plan.param_hash)
    return [i for i in pending if i not in have | failed]


def _account(summ: StageSummary, res: ChunkResult, on_progress) -> None:
    summ.done += len(res.done)
    summ.failed += len(res.failed)
    for oid, _, message in res.failed:  # in this process's log too: a worker's own log may go nowhere
        summ.failures.append((oid, message))
        log.warning("%s: %s failed: %s", summ.stage, oid, message)
    if on_progress:
        on_progress(summ.stage, len(res.done) + len(res.failed), -1)


def _stored_rows(store: Store, plan: StagePlan) -> tuple[int, int]:
    """(rows, errors rows) stored for a stage under any parameter hash: what --force would discard."""
    files = store.parts(plan.table) + sorted((store.state / "chunks" / plan.table).glob("*/chunk-*.parquet"))
    errs = sorted((store.state / "errors" / plan.name).glob("*/chunk-*.parquet"))
    merged = store.merged_errors(plan.name)
    return (sum(pq.read_metadata(f).num_rows for f in files),
            sum(pq.read_metadata(f).num_rows for f in errs) + (merged.num_rows if merged is not None else 0))


def _missing_inputs(store: Store, plans: dict[str, StagePlan], selected: list[str]) -> None:
    """Refuse a stage whose input tables are neither stored (rows or errors rows, under this recipe's
    hashes) nor written by a stage of this run, naming each table and the stage that writes it."""
    written = {plans[n].table for n in selected}
    for name in selected:
        missing = []
        for t in plans[name].reads:
            up = plan_of_table(plans, t)
            if t in written or store.files(t, up.param_hash) or store.error_chunks(up.name, up.param_hash):
                continue
            merged = store.merged_errors(up.name, up.param_hash)
            if merged is None or not merged.num_rows:
                missing.append((t, up.name))
        if missing:
            need = [m for _, m in missing]
            raise RunRefused(
                f"stage {name} reads tables that {store.root} does not hold for this recipe: "
                + ", ".join(f"{t} (written by stage {w})" for t, w in missing)
                + f"; run those stages first: deformgrasp run --stages {','.join(need + [name])} --out {store.root}")


def _run_lock(store: Store, sel: Selection) -> Path:
    return store.state / "locks" / f"run-{sel.shard_index:05d}-of-{sel.num_shards:05d}.lock"


def _prepare(store: Store, job: Job, plans: dict[str, StagePlan], selected: list[str], sel: Selection,
             force: set[str], retry_failed: bool, on_source_change: str, notice: Notice,
             summary: RunSummary) -> tuple[list[str], list[str]]:
    """Before any step runs: set damaged files aside and remove stale temporaries, purge what --force
    recomputes (saying what that discards), refuse mixed parameters, drop the objects whose source file
    changed, record the run. Returns (the changed objects, the purged stages this run will not recompute)."""
    summary.temporaries_removed = remove_stale_temporaries(store)
    # Before anything reads a file's footer: a damaged file is moved to the quarantine and its objects redone.
    summary.set_aside += set_aside_damaged(store, [p.table for p in plans.values()], list(plans))
    purge = check_conflicts(store, plans, selected, force)
    # Stages neither run nor purged must match the recipe; refused before anything is discarded.
    check_unselected(store, plans, selected + [n for n in purge if n not in selected])
    root = root_plan(plans)
    # Refuses before anything is discarded; a forced root stage recomputes every object anyway.
    changed = [] if root.name in purge else _changed_sources(store, job, plans, selected, sel, on_source_change)
    skipped = _announce_purge(store, plans, selected, sel, purge, notice) if purge else []
    # This task's completion marker from an earlier attempt no longer holds.
    shard_marker(store, plans, selected, sel).unlink(missing_ok=True)
    for name in purge:
        purge_stage(store, plans[name])
    if changed:
        _drop_changed(store, plans, changed, notice)
    _record_run(store, job, plans, selected, sel, retry_failed)
    return [oid for oid, _ in changed], skipped


def _announce_purge(store: Store, plans: dict[str, StagePlan], selected: list[str], sel: Selection,
                    purge: list[str], notice: Notice) -> list[str]:
    """Refuse --force while another run writes the folder, else say what it discards. Returns the
    purged stages that are not among --stages (left empty)."""
    # Another run writing this folder would lose rows it goes on to report: refuse while one lives.
    others = live_locks(store.state / "locks", but=_run_lock(store, sel)) + live_locks(store.state, None)
    if others:
        raise RunRefused(f"--force would discard rows that another process is writing into {store.root} "
                         f"({others[0].stem}: {holder(others[0])}); wait for it to end, or stop it")
    counts = {n: _stored_rows(store, plans[n]) for n in purge}
    skipped = [n for n in purge if n not in selected]
    notice("--force discards " + ", ".join(
        f"{n} ({r} rows" + (f", {e} errors rows)" if e else ")") for n, (r, e) in counts.items())
        + (f"; not among --stages, so left empty: {', '.join(skipped)}" if skipped else ""))
    return skipped


def _drop_changed(store: Store, plans: dict[str, StagePlan], changed: list[tuple[str, str]], notice: Notice) -> None:
    """Drop the objects whose source file changed from every stage, and say so."""
    # Merged shards are rewritten here: not while another shard's task merges them (it would write
    # the dropped rows back). Its finalize is short; wait for it.
    merge_lock = store.state / "finalize.lock"
    while not acquire(merge_lock):
        time.sleep(1)
    try:
        dropped = drop_objects(store, plans, {oid for oid, _ in changed})
    finally:
        release(merge_lock)
    log.info("source files changed since ingest, their objects recomputed: %s",
             ", ".join(f"{o} ({p})" for o, p in changed))
    notice(f"{_files(len(changed))} changed since ingest ({_some(changed)}): their objects are dropped "
           f"from every stage and recomputed in those this run selects (rows dropped: "
           f"{', '.join(f'{t} {n}' for t, n in dropped.items())})")


def _record_run(store: Store, job: Job, plans: dict[str, StagePlan], selected: list[str], sel: Selection,
                retry_failed: bool) -> None:
    """Each selected stage's state (and, with --retry-failed, its failures dropped), then the run's
    recipe, source and selection."""
    store.root.mkdir(parents=True, exist_ok=True)
    for name in selected:
        p = plans[name]
        forget_stale_markers(store, name, job.settings.timeout_s)  # a killed job's: redo, not died
        store.write_stage_state(name, {"param_hash": p.param_hash, "params": p.params, "version": p.version,
                                       "table": p.table, "shaping": p.shaping})
        if retry_failed:
            n = drop_failures(store, p)
            if n:
                log.info("%s: retrying failed objects (%d error files/rows dropped)", name, n)
    # The recipe `status` and `finalize` use by default: written only once the run is accepted, so a
    # refused run does not make the folder's recipe another than the one its rows were made with.
    atomic_write_text(store.state / "recipe.json", json.dumps(job.recipe, indent=2))
    atomic_write_text(store.state / "source.txt", job.source_spec + "\n")
    atomic_write_text(store.state / "selection.json", json.dumps(
        {"categories": list(sel.categories), "limit": sel.limit, "num_shards": sel.num_shards, "stages": selected}))


def _files(n: int) -> str:
    return f"{n} source file" + ("s" if n != 1 else "")


def _some(changed: list[tuple[str, str]]) -> str:
    return ", ".join(p for _, p in changed[:3]) + (" …" if len(changed) > 3 else "")


def _selected_ids(job: Job, sel: Selection) -> set[str]:
    return {c["object_id"] for c in sel.pick(list(job.candidates()))} if job.candidates else set()


def _changed_sources(store: Store, job: Job, plans: dict[str, StagePlan], selected: list[str], sel: Selection,
                     on_source_change: str) -> list[tuple[str, str]]:
    """(object id, source path) of the selected objects whose source file is not the one ingested;
    RunRefused with on_source_change="refuse", or when the run cannot recompute them (no root stage)."""
    root = root_plan(plans)
    if not store.files(root.table, root.param_hash):
        return []
    changed = changed_objects(store, plans, job.source_root, _selected_ids(job, sel), sel)
    if not changed:
        return []
    lead = f"{_files(len(changed))} changed since they were ingested into {store.root} ({_some(changed)})"
    if on_source_change == "refuse":
        raise RunRefused(f"{lead}; rerun without --on-source-change refuse to recompute those objects")
    if root.name not in selected:
        raise RunRefused(f"{lead}; add {root.name} to --stages to recompute those objects")
    return changed


def _lost_stages(store: Store, plans: dict[str, StagePlan], selected: list[str]) -> list[str]:
    """Stages whose recorded parameter hash is no longer this run's: another process's --force
    discarded their rows while this run was writing them."""
    lost = []
    for name in selected:
        st = store.read_stage_state(name)
        if not st or st.get("param_hash") != plans[name].param_hash:
            lost.append(name)
    return lost


def run(out, job: Job, *, stages: list[str] | None = None, sel: Selection = Selection(),
        executor: Executor = InProcess(), force: set[str] = frozenset(), retry_failed: bool = False,
        fail_fast: bool = False, finalize: bool = True, on_progress: Progress | None = None,
        chunk_size: int | None = None, on_source_change: str = "recompute",
        on_notice: Notice | None = None) -> RunSummary:
    """Run `stages` (all by default, in the job's order) over the selected objects.

    on_source_change : "recompute" (objects whose source file changed are dropped from every stage
        and made again) or "refuse" (RunRefused).
    on_notice : told, before it happens, what the run discards (--force, changed sources); logged too.
    """
    check_count("chunk_size", chunk_size)
    store = Store(out)
    if job.candidates is not None:  # listed once: the source check and the root stage both need it
        job = replace(job, candidates=functools.cache(job.candidates))
    plans = make_plan(job)
    order = [s.name for s in job.steps]
    selected = order if not stages else [s for s in order if s in set(stages)]
    unknown = set(stages or ()) - set(order)
    if unknown:
        raise KeyError(f"unknown stage {sorted(unknown)[0]!r}; stages are: {', '.join(order)}")
    bad_force = set(force) - set(order) - {"all"}
    if bad_force:
        raise KeyError(f"--force names unknown stage {sorted(bad_force)[0]!r}; stages are: {', '.join(order)}")
    if on_source_change not in SOURCE_CHANGE:
        raise KeyError(f"--on-source-change must be one of {', '.join(SOURCE_CHANGE)}, not {on_source_change!r}")

    def notice(msg: str) -> None:
        log.warning("%s", msg)
        if on_notice:
            on_notice(msg)

    _missing_inputs(store, plans, selected)
    # One run per shard at a time: a second run of the same objects would redo them all beside the first.
    lock = _run_lock(store, sel)
    if lock.exists() and lock_is_stale(lock):
        log.warning("taking over the run lock of shard %d of %d left by %s (that process is gone)",
                    sel.shard_index, sel.num_shards, holder(lock))
    if not acquire(lock, {"shard": sel.shard_index, "num_shards": sel.num_shards}):
        raise RunRefused(f"another run of shard {sel.shard_index} of {sel.num_shards} is writing {store.root} "
                         f"({holder(lock)}); wait for it to end, or stop it")
    try:
        with Heartbeat(lock):
            return _run_locked(store, job, plans, selected, sel, executor, force, retry_failed, fail_fast, finalize,
                               on_progress, chunk_size, on_source_change, notice)
    finally:
        release(lock)


def _run_locked(store: Store, job: Job, plans: dict[str, StagePlan], selected: list[str], sel: Selection,
                executor: Executor, force: set[str], retry_failed: bool, fail_fast: bool, finalize: bool,
                on_progress: Progress | None, chunk_size: int | None, on_source_change: str,
                notice: Notice) -> RunSummary:
    summary = RunSummary()
    summary.changed, summary.not_recomputed = _prepare(store, job, plans, selected, sel, set(force), retry_failed,
                                                       on_source_change, notice, summary)
    # A file found damaged later (by a worker reading its inputs, by the merge reading every column)
    # is set aside like those found above, and the stages run again: only its objects are missing.
    earlier: list[list[StageSummary]] = []
    for attempt in range(MAX_REPAIRS + 1):
        summary.stages = []
        try:
            for wave in waves(plans, selected):
                done = run_wave(store, job, plans, wave, sel, executor=executor, fail_fast=fail_fast,
                                on_progress=on_progress, chunk_size=chunk_size)
                summary.stages += done
                if any(plans[s.stage].root and s.done for s in done):
                    remember_ingested(store, plans, job.source_root, _selected_ids(job, sel), sel)
            summary.lost = _lost_stages(store, plans, selected)
            if summary.lost:
                notice(f"the rows of {', '.join(summary.lost)} were discarded by another process during this run "
                       f"(a --force?); not finalized: rerun this command")
                summary.not_finalized_because = f"rows of {', '.join(summary.lost)} were discarded by another process"
            elif finalize and mark_shard_done(store, plans, selected, sel):
                summary.finalized = do_finalize(store, job, plans)
                if not summary.finalized:
                    lock = store.state / "finalize.lock"
                    who = holder(lock) if lock.exists() else ""
                    summary.not_finalized_because = (f"another process is finalizing {store.root}"
                                                     + (f" ({who})" if who else ""))
            break
        except DamagedFile as e:
            if attempt == MAX_REPAIRS:
                raise
            moved = quarantine(store, e)
            if moved is not None:
                summary.set_aside.append(moved)
            earlier.append(summary.stages)
    _add_earlier(summary, earlier)
    if summary.finalized:  # every shard of the run is done: the rows of files set aside are back
        recomputed = {plans[n].table for n in selected}
        if all(n in selected for n in plans if store.read_stage_state(n)):
            recomputed.add("errors")
        repairs_done(store, recomputed)
    order_of = {n: i for i, n in enumerate(selected)}
    summary.stages.sort(key=lambda s: order_of[s.stage])
    return summary


def _add_earlier(summary: RunSummary, earlier: list[list[StageSummary]]) -> None:
    """Count the work of attempts cut short by a damaged file in the final summary: their objects
    were done then, not skipped now."""
    by_stage = {s.stage: s for s in summary.stages}
    for attempt in earlier:
        for e in attempt:
            s = by_stage.get(e.stage)
            if s is None:
                continue
            s.done += e.done
            s.failed += e.failed
            s.skipped = max(0, s.skipped - e.done - e.failed)
            s.seconds += e.seconds
