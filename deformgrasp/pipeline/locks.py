"""Lock files in the output folder: who holds one (host, pid, start time), and when a holder is gone.

One rule for every lock of the folder (finalize's, and each shard's run lock): a lock is a JSON
file created with O_EXCL; a lock of this host whose pid no longer runs is stale, and so is one of
another host whose last heartbeat (`time`) is older than STALE_AFTER_S, since a pid of another
machine cannot be asked. A stale lock is taken over.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path

STALE_AFTER_S = 3600  # another host's lock older than this is taken over; holders beat every BEAT_S
BEAT_S = 60.0


def lock_is_stale(path: Path) -> bool:
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return True
    if info.get("host") == socket.gethostname():
        try:
            os.kill(int(info["pid"]), 0)
            return False
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
    return time.time() - float(info.get("time", 0)) > STALE_AFTER_S


def _info(extra: dict | None = None) -> dict:
    now = time.time()
    return {"host": socket.gethostname(), "pid": os.getpid(), "time": now, "started": now, **(extra or {})}


def acquire(path: Path, extra: dict | None = None) -> bool:
    """Create the lock (taking over a stale one); False while a live process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if lock_is_stale(path):
                path.unlink(missing_ok=True)
                continue
            return False
        with os.fdopen(fd, "w") as f:
            json.dump(_info(extra), f)
        return True
    return False


def holder(path: Path) -> str:
    """Who holds a lock, in words: 'host H, pid P, since 2026-12-22 04:31:07 UTC'."""
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return "a process that left no record"
    since = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(float(info.get("started", info.get("time", 0)))))
    return f"host {info.get('host', '?')}, pid {info.get('pid', '?')}, since {since}"


class Heartbeat:
    """Keeps a held lock's `time` fresh while a long run holds it, so another host never takes it over."""

    def __init__(self, path: Path):
        self.path = path
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True, name="deformgrasp-lock-beat")

    def _beat(self) -> None:
        while not self._stop.wait(BEAT_S):
            try:
                info = json.loads(self.path.read_text())
                if info.get("pid") != os.getpid() or info.get("host") != socket.gethostname():
                    return  # taken over: it is not ours to refresh
                info["time"] = time.time()
                tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
                tmp.write_text(json.dumps(info))
                os.replace(tmp, self.path)
            except (OSError, ValueError):
                return

    def __enter__(self) -> "Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()  # a beat cut short would write the lock back after its release


def release(path: Path) -> None:
    """Remove a lock this process holds (one taken over by another process is left to it)."""
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
        path.unlink(missing_ok=True)


def live_locks(folder: Path, but: Path | None = None) -> list[Path]:
    """The locks in `folder` held by live processes, except `but`."""
    return [p for p in sorted(folder.glob("*.lock")) if p != but and not lock_is_stale(p)] if folder.is_dir() else []
