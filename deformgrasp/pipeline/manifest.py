"""Reading the realized manifest (`OUT/data_manifest.yaml`) back, and saying in one sentence what is
wrong with one that was edited or broken by hand.

`finalize` writes it from the run state, so a broken one is never a dead end: finalize and run
treat it as absent (with a warning) and write a fresh one; `validate` reports it.
"""
from __future__ import annotations

from pathlib import Path

import yaml


class ManifestError(ValueError):
    """The manifest does not parse or lacks what it must hold; the message names the key."""


def _kind(v) -> str:
    return {type(None): "null", dict: "a mapping", list: "a list", str: "a string", bool: "a boolean",
            int: "a number", float: "a number"}.get(type(v), type(v).__name__)


def _need(v, kind: type | tuple, where: str, what: str) -> None:
    if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
        raise ManifestError(f"`{where}`: expected {what}, found {_kind(v)}")


def read_manifest(path: Path) -> dict:
    """The manifest at `path`, its shape checked (top level, `tables` with each file's path, rows,
    bytes and sha256, `stages`, `recipe`); ManifestError naming the first thing wrong."""
    name = path.name
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ManifestError(f"{name} is not valid YAML{where} ({getattr(e, 'problem', None) or e})") from None
    except UnicodeDecodeError:
        raise ManifestError(f"{name} is not text") from None
    try:
        _check(data)
    except ManifestError as e:
        raise ManifestError(f"{name}: {e}") from None
    return data


def _check(data) -> None:
    _need(data, dict, "(top level)", "a mapping of keys")
    if "tables" not in data:
        raise ManifestError("`tables`: missing (expected a mapping of table name to its files)")
    _need(data["tables"], dict, "tables", "a mapping of table name to its files")
    for t, desc in data["tables"].items():
        _need(desc, dict, f"tables.{t}", "a mapping with files and rows")
        for key, kind, what in (("files", list, "a list of files"), ("rows", int, "a row count")):
            if key not in desc:
                raise ManifestError(f"`tables.{t}.{key}`: missing (expected {what})")
            _need(desc[key], kind, f"tables.{t}.{key}", what)
        for i, f in enumerate(desc["files"]):
            where = f"tables.{t}.files[{i}]"
            _need(f, dict, where, "a mapping with path, rows, bytes and sha256")
            for key, kind, what in (("path", str, "the file's path under the folder"), ("rows", int, "a row count"),
                                    ("bytes", int, "the file's size in bytes"),
                                    ("sha256", str, "the file's sha256, 64 hex digits")):
                if key not in f:
                    raise ManifestError(f"`{where}.{key}`: missing (expected {what})")
                _need(f[key], kind, f"{where}.{key}", what)
    for key in ("stages", "recipe"):
        if key in data:
            _need(data[key], dict, key, "a mapping")
    for s, st in (data.get("stages") or {}).items():
        _need(st, dict, f"stages.{s}", "a mapping with param_hash and params")
        if "param_hash" in st:
            _need(st["param_hash"], str, f"stages.{s}.param_hash", "a parameter hash")
        if "params" in st:
            _need(st["params"], dict, f"stages.{s}.params", "a mapping of parameters")
