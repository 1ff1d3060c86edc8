"""Logging to a file in the output folder, one file per command, so a cluster job leaves its record."""
from __future__ import annotations

import logging
import os
import socket
import time
from pathlib import Path


def log_to(out: str | Path, command: str, verbose: bool = False) -> Path:
    d = Path(out) / "logs"
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}-{socket.gethostname()}-{os.getpid()}.log"
    root = logging.getLogger("deformgrasp")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    for h in list(root.handlers):
        if getattr(h, "_deformgrasp", False):
            root.removeHandler(h)
    fh = logging.FileHandler(path)
    fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    fh._deformgrasp = True  # type: ignore[attr-defined]
    root.addHandler(fh)
    return path
