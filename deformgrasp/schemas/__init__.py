"""One Arrow schema per output table, versioned; the only place a column is defined.

Every module here that defines `SCHEMA` is a table. Writers cast rows to it, `validate`
checks files against it, and `deformgrasp schema` prints its docs.
"""
from __future__ import annotations

import importlib
import pkgutil

from .table import Column, TableSchema, column

__all__ = ["Column", "TableSchema", "column", "TABLES", "get"]


def _discover() -> dict[str, TableSchema]:
    found: dict[str, TableSchema] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"{__name__}.{info.name}")
        schema = getattr(mod, "SCHEMA", None)
        if isinstance(schema, TableSchema):
            found[schema.name] = schema
    return found


TABLES: dict[str, TableSchema] = _discover()


def get(name: str) -> TableSchema:
    try:
        return TABLES[name]
    except KeyError:
        raise KeyError(f"unknown table {name!r}; known tables: {', '.join(sorted(TABLES))}") from None
