"""Stable hashes: per-object seeds (the one seeding rule), shard assignment, splits and parameter hashes.

Everything here depends only on its arguments (never on order, process or machine), which
is what makes a sharded, multi-worker or Dask run equal a single-process one.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any


def digest(*parts: Any, n: int = 16) -> str:
    """Hex digest of the parts' canonical JSON; `n` hex characters."""
    blob = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def unit_interval(*parts: Any) -> float:
    """A number in [0, 1) fixed by the parts: used for splits."""
    return int(digest(*parts, n=15), 16) / 16**15


def object_seed(recipe_seed: int, stage: str, object_id: str) -> int:
    """The seed of every random choice a stage makes for one object."""
    return int(digest("seed", int(recipe_seed), stage, object_id, n=15), 16)


def shard_of(object_id: str, num_shards: int) -> int:
    """Shard index of an object: a hash of its id alone, so any listing order gives the same split."""
    return int(digest("shard", object_id, n=15), 16) % num_shards


def file_sha256(path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()
