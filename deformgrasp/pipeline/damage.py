"""Damaged and stale files of an output folder: finding them, setting them aside, saying so.

A Parquet file that no longer reads (truncated by a full disk, overwritten by hand, a bad block)
is moved, never deleted, to `OUT/.deformgrasp/quarantine/<when>/<its path under OUT>`. The
objects whose rows it held are then simply not done, so the run that set it aside recomputes
exactly them; this holds for a merged shard (which we may be unable to read to say which objects
it held), a chunk, a shard of the root table (ingest lists its objects again) and an errors shard
(its failed objects are tried again and fail again).

Temporaries: every write goes to `.<name>.<host>.<pid>.<8 hex>.tmp` and is renamed into place; a
write that fails removes its own, but a killed process or a full disk at the wrong moment leaves
one behind. One is stale when its writer is gone: this host's with a pid that no longer runs, or
another host's older than OTHER_HOST_AGE_S (a cluster shares the folder, and a live writer's file
must never go).
"""
from __future__ import annotations

import json
import logging
import os
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import pyarrow.parquet as pq

from .store import STATE, TMP_SUFFIX, DamagedFile, Store, atomic_write_text, file_param_hash, object_ids_of, reading

log = logging.getLogger("deformgrasp.damage")

QUARANTINE = "quarantine"
OTHER_HOST_AGE_S = 24 * 3600.0  # a write from another node that is older than this has no writer left

_STAMP: list[str] = []  # one quarantine folder per process: the files one run set aside lie together


@dataclass(frozen=True)
class SetAside:
    """A damaged file moved out of the way: where it was (relative to OUT), where it is now, why."""

    path: str
    moved_to: str
    reason: str

    def sentence(self) -> str:
        return (f"{self.path} was damaged ({self.reason}): moved to {self.moved_to}; "
                f"the objects whose rows it held are recomputed")


def check(path: Path) -> None:
    """Raise DamagedFile unless `path` opens as Parquet and its object ids read: what every run
    reads of every file anyway (cached), so a rerun that finds nothing wrong costs no extra reads."""
    file_param_hash(path)
    object_ids_of(path)


def read_fully(path: Path) -> None:
    """Raise DamagedFile unless every column of every row group of `path` decodes (for a file whose
    checksum no longer matches the manifest: changed bytes deep inside still read as a footer)."""
    with reading(path):
        pq.read_table(path)


def find_damaged(files: Iterable[Path]) -> list[DamagedFile]:
    found = []
    for f in files:
        try:
            check(f)
        except FileNotFoundError:  # merged or removed by another task meanwhile
            continue
        except DamagedFile as e:
            found.append(e)
    return found


def quarantine(store: Store, damaged: DamagedFile) -> SetAside | None:
    """Move a damaged file under OUT/.deformgrasp/quarantine/<when>/, keeping its path below OUT;
    None when another task moved it first."""
    if not _STAMP:
        _STAMP.append(time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-{socket.gethostname()}-{os.getpid()}")
    src = damaged.path
    try:
        rel = src.resolve().relative_to(store.root.resolve())
    except ValueError:
        rel = Path(src.name)
    dest = store.state / QUARANTINE / _STAMP[0] / rel
    n = 0
    while dest.exists():
        n += 1
        dest = dest.with_name(f"{rel.name}.{n}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(src, dest)
    except FileNotFoundError:
        return None
    moved = SetAside(rel.as_posix(), dest.relative_to(store.root).as_posix(), damaged.reason)
    log.warning("%s", moved.sentence())
    _note_repair(store, moved)
    return moved


# -- repairs not finished yet ----------------------------------------------------------------------
# Until a run has recomputed the rows of a file it set aside, `OUT/.deformgrasp/repair/<table>.json`
# lists it, so `validate` and `status` say so (a finalize alone sets a file aside and merges without it,
# and a table of many rows per object cannot tell its lost rows from objects that have none).
def _repair_file(store: Store, table: str) -> Path:
    return store.state / "repair" / f"{table}.json"


def table_of(rel: Path) -> str:
    """The table whose rows a file under OUT holds (errors for the errors chunks of any stage)."""
    parts = rel.parts
    if parts[0] == STATE and len(parts) > 2:
        return parts[2] if parts[1] == "chunks" else "errors"
    return parts[0]


def _note_repair(store: Store, moved: SetAside) -> None:
    f = _repair_file(store, table_of(Path(moved.path)))
    entries = pending_repairs(store).get(f.stem, [])
    atomic_write_text(f, json.dumps(entries + [moved.__dict__], indent=1))


def pending_repairs(store: Store) -> dict[str, list[dict]]:
    """table -> the files set aside whose rows no run has recomputed yet."""
    d = store.state / "repair"
    out = {}
    for f in sorted(d.glob("*.json")) if d.is_dir() else []:
        try:
            out[f.stem] = list(json.loads(f.read_text()))
        except (OSError, ValueError, TypeError):
            out[f.stem] = [{"path": f"(unreadable {f.name})", "moved_to": "?", "reason": "?"}]
    return out


def repairs_done(store: Store, tables) -> None:
    """A finished, finalized run recomputed every missing row of `tables`."""
    for t in tables:
        _repair_file(store, t).unlink(missing_ok=True)


def repair_sentences(store: Store) -> list[str]:
    return [f"{len(e)} file(s) of {t} were set aside as damaged (e.g. {e[0]['path']}, now {e[0]['moved_to']}) and "
            f"their rows are not recomputed yet; rerun the run command" for t, e in pending_repairs(store).items()]


def set_aside_damaged(store: Store, tables: Iterable[str], stages: Iterable[str]) -> list[SetAside]:
    """Quarantine every damaged file of `tables` (shards and chunks) and of `stages`' errors."""
    moved = [quarantine(store, d) for d in find_damaged(store.row_files(tables, stages))]
    return [m for m in moved if m is not None]


# -- temporaries -------------------------------------------------------------------------------
_TMP = re.compile(r"^\.(?P<rest>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}" + re.escape(TMP_SUFFIX) + "$")


def temporaries(store: Store) -> list[Path]:
    """Every write's temporary file under OUT (the quarantine aside)."""
    if not store.root.is_dir():
        return []
    quarantined = store.state / QUARANTINE
    return sorted(p for p in store.root.rglob(f".*{TMP_SUFFIX}")
                  if _TMP.match(p.name) and quarantined not in p.parents and p.is_file())


def _pid_runs(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def is_stale(path: Path, now: float | None = None) -> bool:
    """Whether the writer of a temporary is gone (see the module's docstring)."""
    m = _TMP.match(path.name)
    if not m:
        return False
    try:
        age = (now or time.time()) - path.stat().st_mtime
    except FileNotFoundError:
        return False
    if m["rest"].endswith("." + socket.gethostname()):
        pid = int(m["pid"])
        return pid != os.getpid() and not _pid_runs(pid)
    return age > OTHER_HOST_AGE_S


def stale_temporaries(store: Store) -> list[Path]:
    now = time.time()
    return [p for p in temporaries(store) if is_stale(p, now)]


def size_of(paths: Iterable[Path]) -> int:
    total = 0
    for p in paths:
        try:
            total += p.stat().st_size
        except FileNotFoundError:
            pass
    return total


def remove_stale_temporaries(store: Store) -> tuple[int, int]:
    """Remove the temporaries whose writers are gone; (how many, bytes)."""
    stale = stale_temporaries(store)
    nbytes = size_of(stale)
    for p in stale:
        p.unlink(missing_ok=True)
    if stale:
        log.info("removed %d stale temporary file(s) (%d bytes) left by interrupted writes", len(stale), nbytes)
    return len(stale), nbytes


def temporaries_sentence(paths: list[Path], store: Store) -> str | None:
    """One sentence on `paths` (temporaries): how many, how large, how many the next run removes."""
    if not paths:
        return None
    now = time.time()
    stale = sum(is_stale(p, now) for p in paths)
    return (f"{len(paths)} temporary file(s) ({size_of(paths)} bytes) left by interrupted writes or being written "
            f"now, e.g. {paths[0].relative_to(store.root).as_posix()}; {stale} of them have no live writer, "
            f"and the next run removes those")
