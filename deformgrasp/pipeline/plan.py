"""What a run will do: each stage's parameter hash, and the checks against what is stored.

A stage's hash covers everything that shapes its rows: its name, code version and
parameters, the recipe seed, the recipe keys it names, and the hashes of the stages it
reads. So a changed upstream parameter changes every dependent hash too, and stored
rows are never mixed with rows made another way.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..core.hashing import digest
from .job import Job
from .store import Store, file_param_hash


class RunRefused(RuntimeError):
    """The output folder holds rows made another way; the message says how to proceed."""


@dataclass(frozen=True)
class StagePlan:
    name: str
    table: str
    reads: tuple[str, ...]   # tables it reads, `objects` included for non-root stages
    param_hash: str
    params: dict
    version: int
    shaping: dict  # everything besides upstream hashes that entered the hash, for messages
    root: bool = False  # lists the objects; its table is the one every other stage reads


def make_plan(job: Job) -> dict[str, StagePlan]:
    """Each step's plan, in run order: its parameter hash and what entered it."""
    root_table = job.root.step.table
    by_table: dict[str, StagePlan] = {}
    plans: dict[str, StagePlan] = {}
    for c in job.steps:
        s = c.step
        reads = tuple(s.reads) if c.root else (root_table, *s.reads)
        h = digest(s.name, s.version, c.params, job.seed, c.shaping, [by_table[t].param_hash for t in reads])
        shaping = {"stages": {s.name: c.params}, "seed": job.seed, "version": s.version, **c.shaping}
        p = StagePlan(s.name, s.table, reads, h, c.params, s.version, shaping, c.root)
        plans[s.name] = p
        by_table[s.table] = p
    return plans


def root_plan(plans: dict[str, StagePlan]) -> StagePlan:
    return next(p for p in plans.values() if p.root)


def plan_of_table(plans: dict[str, StagePlan], table: str) -> StagePlan:
    return next(p for p in plans.values() if p.table == table)


def dependents(plans: dict[str, StagePlan], name: str) -> list[str]:
    """`name` and every stage that reads, directly or not, what it writes."""
    out = [name]
    tables = {plans[name].table}
    for p in plans.values():
        if p.name not in out and tables & set(p.reads):
            out.append(p.name)
            tables.add(p.table)
    return out


def stored_hashes(store: Store, plan: StagePlan) -> set[str]:
    """Parameter hashes of rows already stored for this stage (merged or not)."""
    found = set(store.chunk_hashes(plan.table))
    found |= {h for h in (file_param_hash(p) for p in store.parts(plan.table)) if h}
    st = store.read_stage_state(plan.name)
    if st:
        found.add(st["param_hash"])
    return found


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


def _why(store: Store, name: str, p: StagePlan) -> str:
    st = store.read_stage_state(name) or {}
    diff = _differences(st.get("shaping", {}), p.shaping) if st.get("shaping") is not None else []
    return ("; ".join(diff[:4]) + (" …" if len(diff) > 4 else "")) if diff else \
        "an upstream stage, the seed, the source or the stage's code version changed"


def stored_mismatches(store: Store, plans: dict[str, StagePlan], among) -> list[str]:
    """Stages of `among` whose recorded rows (run state) were made with a hash other than the plan's."""
    out = []
    for name in among:
        st = store.read_stage_state(name)
        if st and st["param_hash"] != plans[name].param_hash:
            out.append(name)
    return out


def check_unselected(store: Store, plans: dict[str, StagePlan], selected: list[str]) -> None:
    """Refuse a run whose recipe differs from the rows of a stage it does not run: the manifest
    records one recipe, and finalize would have to drop that stage's table or misdescribe it."""
    for name in stored_mismatches(store, plans, [n for n in plans if n not in selected]):
        raise RunRefused(f"stage {name!r} in {store.root} holds rows made with other parameters "
                         f"({_why(store, name, plans[name])}) and this run does not select it; add it to --stages "
                         f"with --force {name} to recompute it, or run with the recipe it was made with")


def check_finalize(store: Store, plans: dict[str, StagePlan]) -> None:
    """Refuse to finalize with a recipe that does not match the stored rows (it would drop their
    tables from the manifest, or record parameters they were not made with)."""
    for name in stored_mismatches(store, plans, plans):
        raise RunRefused(f"stage {name!r} in {store.root} holds rows made with other parameters "
                         f"({_why(store, name, plans[name])}); finalize without --config and --set to use the "
                         f"recipe the folder was made with, or rerun the stage with --force {name}")


def check_conflicts(store: Store, plans: dict[str, StagePlan], selected: list[str], force: set[str]) -> list[str]:
    """Stages whose stored rows differ from the plan. Returns the stages to purge (forced);
    raises RunRefused for the others, naming the flag that forces them."""
    purge: list[str] = []
    for name in selected:
        p = plans[name]
        if name in purge:  # a dependent of a forced stage: purged with it, whatever its rows were made with
            continue
        other = stored_hashes(store, p) - {p.param_hash}
        if not other:
            continue
        if name in force or "all" in force:
            purge += [d for d in dependents(plans, name) if d not in purge]
            continue
        why = _why(store, name, p)
        if p.root:
            lead = f"{store.root} was made by another recipe ({name}: {why})"
        else:
            lead = f"stage {name!r} in {store.root} holds rows made with other parameters ({why})"
        raise RunRefused(f"{lead}; rerun with --force {name} to recompute it and the stages after it "
                         f"({', '.join(dependents(plans, name)[1:]) or 'none'}), or use another --out")
    return purge
