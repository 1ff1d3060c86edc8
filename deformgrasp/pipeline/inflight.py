"""Which objects are being processed now, and which ones a worker process died on.

A worker touches a marker `inflight/<stage>/<object>@<host>@<pid>` before it starts an object and
removes it when the object is over. A marker whose process no longer runs is stale. What a stale
marker means depends on who saw the process end:
- the live parent saw a worker die (the executor raised WorkerDied): the objects of the stale
  markers are turned into death records, `deaths/<stage>/<object>@<n>`, one per death; an object
  with CRASH_LIMIT of them becomes a `Crash` errors row instead of being tried again;
- nobody saw it (the whole job was killed: a user's Ctrl-\\, a preemption, a lost node): a later
  run finds the marker stale when it starts and removes it, so the object is simply redone, never
  blamed.
"""
from __future__ import annotations

import os
import socket
import time
import uuid
from pathlib import Path

from .store import Store

CRASH_LIMIT = 2  # deaths on one object before it is recorded as a crash
_HOST = socket.gethostname()


def marker(store: Store, stage: str, object_id: str) -> Path:
    return store.inflight_dir(stage) / f"{object_id}@{_HOST}@{os.getpid()}"


def _alive(pid: int) -> bool:
    """Whether a process of this host runs: it exists and is not a zombie (a dead worker its pool
    has not reaped yet still has a pid)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc (not Linux): existing is alive


def is_stale(path: Path, timeout_s: float) -> bool:
    """A marker whose process is gone: on this host its pid does not run; on another host it is older
    than any object may take (the process would have timed out by now)."""
    try:
        _, host, pid = path.name.rsplit("@", 2)
    except ValueError:
        return True
    if host == _HOST:
        return not _alive(int(pid))
    try:
        return time.time() - path.stat().st_mtime > timeout_s * 1.5 + 60
    except FileNotFoundError:
        return False


def _stale_markers(store: Store, stage: str, timeout_s: float) -> list[Path]:
    d = store.inflight_dir(stage)
    return [p for p in sorted(d.glob("*@*@*")) if is_stale(p, timeout_s)] if d.is_dir() else []


def record_deaths(store: Store, stage: str, timeout_s: float) -> list[str]:
    """After the live parent saw a worker die: each stale marker becomes a death record of its
    object. Returns those objects."""
    died = []
    for p in _stale_markers(store, stage, timeout_s):
        object_id = p.name.rsplit("@", 2)[0]
        record = store.deaths_dir(stage) / f"{object_id}@{uuid.uuid4().hex[:12]}"
        record.parent.mkdir(parents=True, exist_ok=True)
        record.touch()
        p.unlink(missing_ok=True)
        died.append(object_id)
    return died


def forget_stale_markers(store: Store, stage: str, timeout_s: float) -> int:
    """Before a stage runs: markers left by a job killed as a whole mean "redo", not "died"."""
    stale = _stale_markers(store, stage, timeout_s)
    for p in stale:
        p.unlink(missing_ok=True)
    return len(stale)


def deaths(store: Store, stage: str, object_id: str) -> int:
    """How many times a worker process was seen to die while it held this object."""
    d = store.deaths_dir(stage)
    return sum(1 for _ in d.glob(f"{object_id}@*")) if d.is_dir() else 0


def clear_marker(path: Path) -> None:
    path.unlink(missing_ok=True)
