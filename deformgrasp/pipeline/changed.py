"""Source files that changed since their objects were ingested, and dropping those objects' rows.

The root table records each object's source file by its bytes and sha256. A rerun stats every
selected object's file (cheap) and compares: another size is a change; the same size with an
(size, mtime) this folder has seen before is taken as the content it had then; anything else is
hashed once. What a run learns, (size, mtime_ns, sha256) per object, is kept in
`.deformgrasp/sources/seen-<shard>-of-<n>.json` (run state, not rows, so mtimes never enter the
dataset and two copies of one source give the same rows), one file per shard so the tasks of an
array job never write one file.

A changed object is dropped from every stage, the root table last: a kill midway leaves its root
row, so the next run notices the change again and finishes the drop.
"""
from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from ..core.hashing import file_sha256
from .job import Selection
from .plan import StagePlan, root_plan
from .store import Store, atomic_write_parquet, atomic_write_text, object_ids_of

# The root table's columns that identify an object's source file (older root tables lack source_bytes:
# their stage version differs, so such a folder is refused before this check runs).
SOURCE_COLUMNS = ["object_id", "source_path", "source_sha256", "source_bytes"]


def _seen(store: Store) -> dict[str, list[tuple[int, int, str]]]:
    d = store.state / "sources"
    out: dict[str, list[tuple[int, int, str]]] = {}
    for f in sorted(d.glob("seen-*.json")) if d.is_dir() else []:
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            continue  # only a cache: without it a file is hashed again
        for oid, (size, mtime, sha) in data.items():
            out.setdefault(oid, []).append((int(size), int(mtime), str(sha)))
    return out


def _remember(store: Store, sel: Selection, learned: dict[str, tuple[int, int, str]]) -> None:
    if not learned:
        return
    f = store.state / "sources" / f"seen-{sel.shard_index:05d}-of-{sel.num_shards:05d}.json"
    try:
        data = json.loads(f.read_text())
    except (OSError, ValueError):
        data = {}
    data.update({k: list(v) for k, v in learned.items()})
    atomic_write_text(f, json.dumps(data, sort_keys=True))


def _source_rows(store: Store, root: StagePlan, ids: set[str]) -> list[dict]:
    files = store.files(root.table, root.param_hash)
    if not files or not ids:
        return []
    ds = pads.dataset([str(f) for f in files], format="parquet")
    if not set(SOURCE_COLUMNS) <= set(ds.schema.names):
        return []
    rows = ds.to_table(columns=SOURCE_COLUMNS, filter=pads.field("object_id").isin(sorted(ids))).to_pylist()
    return list({r["object_id"]: r for r in rows}.values())


def changed_objects(store: Store, plans: dict[str, StagePlan], source_root: Path | None, ids: set[str],
                    sel: Selection) -> list[tuple[str, str]]:
    """(object id, source path) of the objects among `ids` whose source file is not the one ingested."""
    if source_root is None:
        return []
    seen = _seen(store)
    changed, learned = [], {}
    for r in _source_rows(store, root_plan(plans), ids):
        oid, path = r["object_id"], Path(source_root) / r["source_path"]
        try:
            st = path.stat()
        except OSError:
            continue  # a file that is gone is no candidate any more; its rows stay as they are
        if st.st_size != r["source_bytes"]:
            changed.append((oid, r["source_path"]))
            continue
        sha = next((h for size, mtime, h in seen.get(oid, ()) if (size, mtime) == (st.st_size, st.st_mtime_ns)), None)
        if sha is None:  # touched, copied or rewritten: only the bytes can tell
            sha = file_sha256(path)
            learned[oid] = (st.st_size, st.st_mtime_ns, sha)
        if sha != r["source_sha256"]:
            changed.append((oid, r["source_path"]))
    _remember(store, sel, learned)
    return sorted(changed)


def remember_ingested(store: Store, plans: dict[str, StagePlan], source_root: Path | None, ids: set[str],
                      sel: Selection) -> None:
    """After the root stage ran: record (size, mtime) of the files it read, so the next run's check is
    a stat per file. A file whose size is no longer the ingested one is left for that check to find."""
    if source_root is None:
        return
    seen = _seen(store)
    learned = {}
    for r in _source_rows(store, root_plan(plans), ids):
        try:
            st = (Path(source_root) / r["source_path"]).stat()
        except OSError:
            continue
        known = any((size, mtime) == (st.st_size, st.st_mtime_ns) for size, mtime, _ in seen.get(r["object_id"], ()))
        if not known and st.st_size == r["source_bytes"]:
            learned[r["object_id"]] = (st.st_size, st.st_mtime_ns, r["source_sha256"])
    _remember(store, sel, learned)


def _drop_from(path: Path, ids: set[str]) -> int:
    """Rewrite one Parquet file without the rows of `ids` (removed when nothing is left); rows dropped."""
    if not ids & object_ids_of(path):
        return 0
    t = pq.read_table(path)
    kept = t.filter(pc.invert(pc.is_in(t.column("object_id"), pa.array(sorted(ids)))))
    if kept.num_rows:
        atomic_write_parquet(path, kept)  # the schema's metadata (param hash, stage) comes along
    else:
        path.unlink(missing_ok=True)
    return t.num_rows - kept.num_rows


def drop_objects(store: Store, plans: dict[str, StagePlan], ids: set[str]) -> dict[str, int]:
    """Remove every row, errors row and death record of `ids` from every stage, the root table last.
    Returns rows dropped per table."""
    dropped: dict[str, int] = {}
    root = root_plan(plans)
    for p in [p for p in reversed(list(plans.values())) if not p.root] + [None, root]:
        if p is None:  # the merged errors table, of every stage, before the root table
            files, table = store.parts("errors"), "errors"
        else:
            files, table = store.parts(p.table) + sorted((store.state / "chunks" / p.table).glob("*/chunk-*.parquet")) \
                + sorted((store.state / "errors" / p.name).glob("*/chunk-*.parquet")), p.table
            for oid in ids:
                for d in store.deaths_dir(p.name).glob(f"{oid}@*"):
                    d.unlink(missing_ok=True)
        n = sum(_drop_from(f, ids) for f in files)
        if n:
            dropped[table] = dropped.get(table, 0) + n
    return dropped
