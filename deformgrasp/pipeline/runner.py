"""Running stages over objects: selection, sharding, chunking, dispatch, resume and crash recovery.

Resume is one rule applied per stage: an object is done when its rows or its errors row
are stored under the stage's current parameter hash. A rerun of the same command
therefore does only what is missing, and a finished stage costs one read of its
`object_id` columns.
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .executors import map_unordered
from .hashing import shard_of
from .plan import StagePlan, check_conflicts, make_plan
from .store import Store, atomic_write_text
from .worker import CRASH_LIMIT, ChunkResult, ChunkTask, earlier_deaths, run_chunk

log = logging.getLogger("deformgrasp.runner")

MAX_POOL_RESTARTS = 6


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


@dataclass
class RunSummary:
    stages: list[StageSummary] = field(default_factory=list)
    finalized: bool = False

    @property
    def failed(self) -> int:
        return sum(s.failed for s in self.stages)


@dataclass(frozen=True)
class Selection:
    """Which objects a command covers: categories, a limit, and this task's shard."""
    categories: tuple[str, ...] = ()
    limit: int | None = None
    shard_index: int = 0
    num_shards: int = 1

    def pick(self, rows: list[dict]) -> list[dict]:
        if self.categories:
            keep = set(self.categories)
            rows = [r for r in rows if r.get("category") in keep or r.get("synset") in keep]
        rows = sorted(rows, key=lambda r: r["object_id"])
        if self.limit is not None:
            rows = rows[: self.limit]
        if self.num_shards > 1:
            rows = [r for r in rows if shard_of(r["object_id"], self.num_shards) == self.shard_index]
        return rows


def _drop_merged_errors(store: Store, stage: str) -> int:
    """Remove one stage's rows from the merged errors table; returns how many went.
    The kept rows are written before the old files go, so a kill loses nothing."""
    import pyarrow.dataset as pads

    from .store import atomic_write_parquet, part_name

    parts = store.parts("errors")
    if not parts:
        return 0
    t = pads.dataset([str(p) for p in parts], format="parquet").to_table()
    kept = t.filter(pads.field("stage") != stage)
    if kept.num_rows == t.num_rows:
        return 0
    target = store.table_dir("errors") / part_name(0, 1)
    if kept.num_rows:
        atomic_write_parquet(target, kept)
    for p in parts:
        if p != target or not kept.num_rows:
            p.unlink(missing_ok=True)
    return t.num_rows - kept.num_rows


def purge_stage(store: Store, plan: StagePlan) -> None:
    """Remove every stored row and error of one stage (used by --force)."""
    for d in (store.table_dir(plan.table), store.state / "chunks" / plan.table, store.state / "errors" / plan.name,
              store.inflight_dir(plan.name)):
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
    return n


def _chunks(ids: list[str], size: int) -> list[tuple[str, ...]]:
    return [tuple(ids[i:i + size]) for i in range(0, len(ids), size)]


def run_stage(store: Store, recipe, plans: dict[str, StagePlan], name: str, sel: Selection, *,
              source_root: Path, workers: int = 1, backend: str = "loky", scheduler: str | None = None,
              fail_fast: bool = False, on_progress: Callable[[str, int, int], None] | None = None,
              chunk_size: int | None = None) -> StageSummary:
    from ..stages import get as get_stage

    stage = get_stage(name)
    plan = plans[name]
    summ = StageSummary(stage=name)
    t0 = time.perf_counter()
    recipe_json = recipe.model_dump(mode="json")
    input_hashes = {t: next(p.param_hash for p in plans.values() if p.table == t) for t in plan.reads}

    if stage.enumerate is not None:
        candidates = {c["object_id"]: c for c in sel.pick(list(stage.enumerate(recipe)))}
        target = sorted(candidates)
    else:
        candidates = {}
        objects_plan = next(p for p in plans.values() if p.table == "objects")
        have, _ = store.done_ids("objects", objects_plan.name, objects_plan.param_hash)
        import pyarrow.dataset as pads
        files = store.files("objects", objects_plan.param_hash)
        rows = pads.dataset([str(f) for f in files], format="parquet").to_table(
            columns=["object_id", "category", "synset", "num_faces"]).to_pylist() if files else []
        seen, uniq = set(), []
        for r in rows:
            if r["object_id"] not in seen:
                seen.add(r["object_id"])
                uniq.append(r)
        target = [r["object_id"] for r in sel.pick(uniq)]
        # Objects an upstream stage failed on (or has not reached) cannot be processed here.
        ready = set(target)
        for t in stage.reads:
            up = next(p for p in plans.values() if p.table == t)
            up_have, up_failed = store.done_ids(t, up.name, up.param_hash)
            summ.upstream_failed += len(ready & up_failed)
            missing = ready - up_have - up_failed
            if missing:
                summ.upstream_missing += len(missing)
                log.warning("%s: %d objects not yet processed by %s; run that stage first", name, len(missing), up.name)
            ready &= up_have
        target = sorted(ready)

    have, failed = store.done_ids(plan.table, name, plan.param_hash)
    done_before = set(target) & (have | failed)
    pending = [i for i in target if i not in done_before]
    if stage.enumerate is None and (workers > 1 or backend == "dask"):
        # Biggest meshes first (longest-processing-time order), so no worker is left with a
        # slow object at the end of a stage while the others idle. Rows do not depend on it.
        faces = {r["object_id"]: r.get("num_faces") or 0 for r in uniq}
        pending.sort(key=lambda i: (-faces.get(i, 0), i))
    summ.target = len(target) + summ.upstream_failed + summ.upstream_missing
    summ.skipped = len(done_before)
    if on_progress:
        on_progress(name, 0, len(pending))
    if not pending:
        summ.seconds = time.perf_counter() - t0
        return summ

    size = chunk_size or recipe.run.chunk_size
    # Per-object times are heavy-tailed (an open mesh takes 100x a closed one), so several
    # workers need many more chunks than workers to stay balanced: at least 8 each.
    if workers > 1 or backend == "dask":
        size = max(1, min(size, len(pending) // (max(workers, 2) * 8)))

    def tasks_for(ids: list[str], per: int) -> list[ChunkTask]:
        return [ChunkTask(out=str(store.root), stage=name, param_hash=plan.param_hash, ids=c, recipe=recipe_json,
                          source_root=str(source_root), input_hashes=input_hashes,
                          candidates=tuple(candidates[i] for i in c) if candidates else (),
                          timeout_s=recipe.run.timeout_s) for c in _chunks(ids, per)]

    restarts = 0
    todo = pending
    while todo:
        try:
            for res in map_unordered(run_chunk, tasks_for(todo, size), backend=backend, workers=workers,
                                     scheduler=scheduler):
                _account(summ, res, on_progress)
                if fail_fast and res.failed:
                    oid, err, msg = res.failed[0]
                    raise FailFast(f"{name} failed on {oid}: {err}: {msg}")
            break
        except FailFast:
            raise
        except Exception as e:  # a worker died (native crash, OOM kill): find what is left and go on
            if not _is_worker_death(e) or restarts >= MAX_POOL_RESTARTS:
                raise
            restarts += 1
            todo = _left(store, plan, pending)
            log.warning("%s: a worker died (%s); %d objects left", name, type(e).__name__, len(todo))
            # The objects that were in flight are suspects: run each alone, so a second death
            # names its object and no innocent neighbour is blamed. The worker records an
            # object as a crash once its process has died on it twice.
            suspects = [i for i in todo if earlier_deaths(store, name, i, recipe.run.timeout_s) > 0]
            for oid in suspects:
                for _ in range(CRASH_LIMIT):
                    try:
                        for res in map_unordered(run_chunk, tasks_for([oid], 1), backend=backend,
                                                 workers=max(2, workers) if backend == "loky" else workers,
                                                 scheduler=scheduler):
                            _account(summ, res, on_progress)
                        break
                    except Exception as e2:
                        if not _is_worker_death(e2):
                            raise
            todo = _left(store, plan, pending)
    summ.seconds = time.perf_counter() - t0
    return summ


def _left(store: Store, plan: StagePlan, pending: list[str]) -> list[str]:
    have, failed = store.done_ids(plan.table, plan.name, plan.param_hash)
    return [i for i in pending if i not in have | failed]


def _is_worker_death(e: Exception) -> bool:
    names = {type(e).__name__} | {c.__name__ for c in type(e).__mro__}
    return bool(names & {"TerminatedWorkerError", "BrokenProcessPool", "KilledWorker", "CommClosedError"})


def _account(summ: StageSummary, res: ChunkResult, on_progress) -> None:
    summ.done += len(res.done)
    summ.failed += len(res.failed)
    if on_progress:
        on_progress(summ.stage, len(res.done) + len(res.failed), -1)


def run(out: str | Path, recipe, *, stages: list[str] | None = None, sel: Selection = Selection(),
        workers: int = 1, backend: str = "loky", scheduler: str | None = None, force: set[str] = frozenset(),
        retry_failed: bool = False, fail_fast: bool = False, finalize: bool = True,
        on_progress: Callable[[str, int, int], None] | None = None, chunk_size: int | None = None) -> RunSummary:
    """Run `stages` (all by default, in registry order) over the selected objects."""
    from ..sources import resolve
    from ..stages import REGISTRY
    from .finalize import finalize as do_finalize
    from .finalize import mark_shard_done

    store = Store(out)
    plans = make_plan(recipe)
    order = [s.name for s in REGISTRY]
    selected = order if not stages else [s for s in order if s in set(stages)]
    unknown = set(stages or ()) - set(order)
    if unknown:
        raise KeyError(f"unknown stage {sorted(unknown)[0]!r}; stages are: {', '.join(order)}")
    bad_force = set(force) - set(order) - {"all"}
    if bad_force:
        raise KeyError(f"--force names unknown stage {sorted(bad_force)[0]!r}; stages are: {', '.join(order)}")
    source = resolve(recipe.source)
    if sel.categories:  # names, aliases or synset ids -> the category names stored in `objects`
        from dataclasses import replace

        from ..sources import candidates, canonical_categories

        sel = replace(sel, categories=tuple(canonical_categories(candidates(source), list(sel.categories))))

    # This task's completion marker from an earlier attempt no longer holds.
    from .finalize import shard_marker

    shard_marker(store, plans, selected, sel).unlink(missing_ok=True)
    for name in check_conflicts(store, plans, selected, set(force)):
        purge_stage(store, plans[name])
    store.root.mkdir(parents=True, exist_ok=True)
    for name in selected:
        p = plans[name]
        store.write_stage_state(name, {"param_hash": p.param_hash, "params": p.params, "version": p.version,
                                       "table": p.table, "shaping": p.shaping})
        if retry_failed:
            n = drop_failures(store, p)
            if n:
                log.info("%s: retrying failed objects (%d error files/rows dropped)", name, n)
    atomic_write_text(store.state / "source.txt", source.spec + "\n")
    import json

    atomic_write_text(store.state / "selection.json", json.dumps(
        {"categories": list(sel.categories), "limit": sel.limit, "num_shards": sel.num_shards, "stages": selected}))

    summary = RunSummary()
    for name in selected:
        summary.stages.append(run_stage(store, recipe, plans, name, sel, source_root=source.root, workers=workers,
                                        backend=backend, scheduler=scheduler, fail_fast=fail_fast,
                                        on_progress=on_progress, chunk_size=chunk_size))
    if finalize:
        all_in = mark_shard_done(store, plans, selected, sel)
        if all_in:
            summary.finalized = do_finalize(store, recipe, plans, source)
    return summary
