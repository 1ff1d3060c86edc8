"""`deformgrasp status`: per stage, how many objects are done, failed and pending; and what is
wrong on disk (damaged files, temporaries left by interrupted writes), one sentence each."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .damage import find_damaged, repair_sentences, temporaries, temporaries_sentence
from .job import Job
from .plan import make_plan, root_plan
from .store import Store


@dataclass
class StageStatus:
    stage: str
    table: str
    done: int
    failed: int
    pending: int
    unmerged_chunks: int
    param_hash: str | None
    stale: bool  # stored rows were made with parameters other than the recipe's


def folder_notes(out: str | Path, job: Job) -> tuple[list[str], list[Path]]:
    """(one sentence per thing wrong on disk, the damaged files): a damaged file is named with what
    the next run does with it, and counted by `status` as the next run will count it (not done)."""
    store = Store(out)
    plans = make_plan(job)
    damaged = find_damaged(store.row_files([p.table for p in plans.values()], list(plans)))
    notes = [f"{d.path.relative_to(store.root).as_posix()} is damaged ({d.reason}); the next run moves it to "
             f".deformgrasp/quarantine and recomputes the rows it held (counted here as not done)" for d in damaged]
    tmp = temporaries_sentence(temporaries(store), store)
    return notes + repair_sentences(store) + ([tmp] if tmp else []), [d.path for d in damaged]


def status(out: str | Path, job: Job, ignored: list[Path] | tuple = ()) -> list[StageStatus]:
    """ignored: damaged files to count as absent (`folder_notes`)."""
    store = Store(out, ignored)
    plans = make_plan(job)
    objects_plan = root_plan(plans)
    st0 = store.read_stage_state(objects_plan.name)
    obj_hash = st0["param_hash"] if st0 else objects_plan.param_hash
    n_objects = len(store.done_ids(objects_plan.table, objects_plan.name, obj_hash)[0])
    out_rows = []
    for s in plans.values():
        st = store.read_stage_state(s.name)
        h = st["param_hash"] if st else plans[s.name].param_hash
        have, failed = store.done_ids(s.table, s.name, h)
        if s.root:
            pending = 0
        else:
            pending = max(0, n_objects - len(have) - len(failed))
        out_rows.append(StageStatus(s.name, s.table, len(have), len(failed), pending, len(store.chunks(s.table, h)),
                                    h if st else None, bool(st) and st["param_hash"] != plans[s.name].param_hash))
    return out_rows
