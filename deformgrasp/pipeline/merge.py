"""Merging a table's chunk files into its shards: sorted, contiguous, and per split of the objects.

Shards are named as the Hugging Face Hub names them, `TABLE/{split}-{i:05d}-of-{n:05d}.parquet`
with split train, validation or test: the split of each row's object in the root table. A table
that is not about objects (errors) is one split, train. Deterministic: rows are sorted by the
table's key, each split's sorted objects are cut into contiguous ranges of about the target
size, and merging twice gives the same files.

Crash-safe and loss-free: the new shards are written beside the table (`.merge-new/`) while the
old ones are still read, because a new shard may have the name of an old one whose rows belong
to the next new shard (an object added early in the order shifts every cut). Only when the
whole new set is there (a COMPLETE marker) do they move into place, by renames; a merge killed
before the marker leaves the old shards as they were, one killed after it is finished by the
next merge (`finish_interrupted_merge`).
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads

from ..schemas import get as get_schema
from .store import HUB_SPLITS, Store, atomic_write_parquet, part_name, part_split, reading

SINGLE = "train"  # the one split of a table that is not about objects


def object_splits(store: Store, table: str, param_hash: str) -> dict[str, str]:
    """object id -> Hub split name, from the root table's rows (its `split` column says train/val/test)."""
    out: dict[str, str] = {}
    for f in store.files(table, param_hash):
        with reading(f):
            t = pads.dataset(str(f), format="parquet").to_table(columns=["object_id", "split"])
        for o, s in zip(t.column("object_id").to_pylist(), t.column("split").to_pylist()):
            out.setdefault(o, HUB_SPLITS.get(s, s))
    return out


def _first_file_owner(store: Store, files: list[Path]) -> dict[str, int]:
    owner: dict[str, int] = {}
    for i, ids in enumerate(store.ids_in(files)):
        for oid in ids:
            owner.setdefault(oid, i)
    return owner


def already_merged(parts: list[Path]) -> bool:
    """Whether `parts` is, for each split, exactly one complete set 0..n-1-of-n of Hub split names
    (shards of the older `part-*` names, or a set cut short by a kill, are merged again)."""
    by_split: dict[str, list[str]] = {}
    for p in parts:
        by_split.setdefault(part_split(p) or "", []).append(p.name)
    if not by_split or not set(by_split) <= set(HUB_SPLITS.values()):
        return False
    return all(sorted(names) == [part_name(i, len(names), s) for i in range(len(names))]
               for s, names in by_split.items())


STAGING = ".merge-new"
COMPLETE = "COMPLETE"


def finish_interrupted_merge(store: Store, table: str) -> None:
    """Complete a merge that wrote its whole new set (moves it into place, removes the old shards
    it replaces), or drop one that did not (the old shards are untouched)."""
    staging = store.table_dir(table) / STAGING
    if not staging.is_dir():
        return
    if (staging / COMPLETE).is_file():
        _swap_in(store, table, staging)
    shutil.rmtree(staging, ignore_errors=True)


def _swap_in(store: Store, table: str, staging: Path) -> list[Path]:
    names = set((staging / COMPLETE).read_text().split())
    for name in sorted(names):
        if (staging / name).is_file():
            os.replace(staging / name, store.table_dir(table) / name)
    for p in store.parts(table):
        if p.name not in names:
            p.unlink(missing_ok=True)
    return [store.table_dir(table) / n for n in sorted(names)]


def merge_table(store: Store, table: str, files: list[Path], target_bytes: float, metadata: dict[str, str],
                splits: dict[str, str] | None) -> list[Path]:
    """Rewrite `files` as sorted shards per split (splits: object id -> split, None for one split); return them.

    `files` must not hold a shard of an interrupted merge: call finish_interrupted_merge first."""
    schema = get_schema(table)
    owner = _first_file_owner(store, files)
    ids = sorted(owner)
    staging = store.table_dir(table) / STAGING
    shutil.rmtree(staging, ignore_errors=True)
    groups: dict[str, list[str]] = {}
    for oid in ids:
        groups.setdefault(splits.get(oid, SINGLE) if splits is not None else SINGLE, []).append(oid)
    per_object = sum(f.stat().st_size for f in files) / max(len(ids), 1)
    names = []
    for split in sorted(groups):
        group = groups[split]
        n = max(1, min(len(group), math.ceil(len(group) * per_object / target_bytes)))
        bounds = [round(i * len(group) / n) for i in range(n + 1)]
        for i in range(n):
            names.append(part_name(i, n, split))
            atomic_write_parquet(staging / names[-1], _rows(files, owner, group[bounds[i]:bounds[i + 1]], schema),
                                 metadata)
    staging.mkdir(parents=True, exist_ok=True)
    tmp = staging / (COMPLETE + ".tmp")
    tmp.write_text("\n".join(names) + "\n")
    os.replace(tmp, staging / COMPLETE)  # from here the new set is the table: a kill is finished later
    new_parts = _swap_in(store, table, staging)
    shutil.rmtree(staging, ignore_errors=True)
    return new_parts


def _rows(files: list[Path], owner: dict[str, int], group: list[str], schema) -> pa.Table:
    """The rows of `group`'s objects, each from the file that owns it, cast and sorted by key."""
    pieces = []
    for fi, f in enumerate(files):
        mine = [o for o in group if owner[o] == fi]
        if mine:
            with reading(f):
                pieces.append(pads.dataset(str(f), format="parquet").to_table(filter=pads.field("object_id").isin(mine)))
    t = pa.concat_tables(pieces).cast(schema.arrow_schema) if pieces else schema.arrow_schema.empty_table()
    return sorted_by_key(t, schema.key)


def sorted_by_key(t: pa.Table, key) -> pa.Table:
    """`t` sorted by the columns `key` (stable), as `Table.sort_by` sorts it.

    Rows come in runs already in order (one object's rows, as its worker wrote them), so the runs
    are put in order by zero-copy slices and copied once into contiguous arrays: `take` gathers
    list columns element by element and took 3x as long on the points table. Contiguous either
    way, so the shard's bytes do not depend on how the rows were chunked."""
    idx = pc.sort_indices(t, sort_keys=[(k, "ascending") for k in key]).to_numpy()
    starts = np.flatnonzero(np.r_[True, np.diff(idx) != 1])
    if len(starts) > 4096:  # rows that arrive out of order one by one: a gather is cheaper than slices
        return t.take(idx)
    ends = np.r_[starts[1:], len(idx)]
    runs = [t.slice(int(idx[a]), int(b - a)) for a, b in zip(starts, ends)]
    return pa.concat_tables(runs).combine_chunks() if runs else t
