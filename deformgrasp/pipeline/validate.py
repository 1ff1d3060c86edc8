"""`deformgrasp validate`: is an output folder complete and intact?

Checks, from the realized manifest: every listed file exists with its sha256 and row
count; each file reads fully and matches its table's schema; no key appears twice;
every object_id is known to `objects`; every object has a row in each one-row-per-object table
or an errors row (a lost row is a problem, not a smaller table); nothing is left unmerged.
"""
from __future__ import annotations

from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from ..core.hashing import file_sha256
from ..schemas import TABLES
from .store import Store


def validate(out: str | Path) -> list[str]:
    """Every problem found, one line each; an empty list means the folder is valid."""
    store = Store(out)
    problems: list[str] = []
    if not store.manifest_path.is_file():
        return [f"{store.manifest_path}: missing (the run has not been finalized: run `deformgrasp finalize --out {out}`)"]
    try:
        manifest = yaml.safe_load(store.manifest_path.read_text())
        tables = manifest["tables"]
    except (yaml.YAMLError, KeyError, TypeError) as e:
        return [f"{store.manifest_path}: unreadable manifest ({e})"]
    object_ids: set[str] | None = None
    if "objects" in tables:
        object_ids = set()
    seen: dict[str, set[str]] = {}  # table -> its object ids
    for name in sorted(tables, key=lambda t: (t != "objects", t == "errors")):
        desc = tables[name]
        schema = TABLES.get(name)
        if schema is None:
            problems.append(f"{name}: no schema of that name in this deformgrasp version")
            continue
        listed = {f["path"] for f in desc["files"]}
        on_disk = {p.relative_to(store.root).as_posix() for p in store.parts(name)}
        for extra in sorted(on_disk - listed):
            problems.append(f"{extra}: file not in the manifest (left by an interrupted merge? rerun finalize)")
        keys: set = set()
        for f in desc["files"]:
            path = store.root / f["path"]
            if not path.is_file():
                problems.append(f"{f['path']}: missing")
                continue
            if path.stat().st_size != f["bytes"]:
                problems.append(f"{f['path']}: size {path.stat().st_size} bytes, manifest says {f['bytes']} (truncated or changed)")
            if file_sha256(path) != f["sha256"]:
                problems.append(f"{f['path']}: sha256 differs from the manifest (the file changed)")
                continue
            try:
                t = pq.read_table(path)
            except Exception as e:
                problems.append(f"{f['path']}: unreadable Parquet ({type(e).__name__}: {e})")
                continue
            if t.num_rows != f["rows"]:
                problems.append(f"{f['path']}: {t.num_rows} rows, manifest says {f['rows']}")
            problems += [f"{f['path']}: {p}" for p in schema.problems(t.schema)]
            if any(k not in t.column_names for k in schema.key):
                continue
            cols = [t.column(k).to_pylist() for k in schema.key]
            for key in zip(*cols):
                if key in keys:
                    problems.append(f"{name}: duplicate row for key {dict(zip(schema.key, key))}")
                    break
                keys.add(key)
            ids = set(pc.unique(t.column("object_id")).to_pylist())
            seen.setdefault(name, set()).update(ids)
            if name == "objects" and object_ids is not None:
                object_ids |= ids
            elif object_ids is not None:
                if name == "errors":  # objects that failed ingest never reach `objects`
                    ids = set(t.filter(pc.field("stage") != "ingest").column("object_id").to_pylist())
                unknown = ids - object_ids
                if unknown:
                    problems.append(f"{f['path']}: object_id {sorted(unknown)[0]!r} is not in objects ({len(unknown)} such)")
        if sum(f["rows"] for f in desc["files"]) != desc["rows"]:
            problems.append(f"{name}: manifest row count {desc['rows']} does not add up over its files")
    problems += _missing_rows(tables, seen, object_ids)
    leftover = list((store.state / "chunks").rglob("chunk-*.parquet")) if (store.state / "chunks").is_dir() else []
    if leftover:
        problems.append(f"{len(leftover)} chunk files not merged yet (a run is in progress or was cut short; "
                        f"rerun it, or run `deformgrasp finalize --out {out}`)")
    return problems


def _missing_rows(tables: dict, seen: dict[str, set[str]], object_ids: set[str] | None) -> list[str]:
    """Objects with neither a row in a one-row-per-object table nor an errors row of any stage."""
    if not object_ids:
        return []
    failed = seen.get("errors", set())
    out = []
    for name in tables:
        schema = TABLES.get(name)
        if name in ("objects", "errors") or schema is None or tuple(schema.key) != ("object_id",):
            continue
        missing = object_ids - failed - seen.get(name, set())
        if missing:
            out.append(f"{name}: {len(missing)} objects of `objects` have neither a row nor an errors row "
                       f"(e.g. {sorted(missing)[0]!r}: a row lost, or the stage ran on a selection)")
    return out
