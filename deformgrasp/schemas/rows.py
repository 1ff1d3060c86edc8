"""Row dicts from a stage into an Arrow table of its declared schema, and back."""
from __future__ import annotations

from typing import Any, Sequence

import pyarrow as pa

from .arrow import to_arrow, to_numpy
from .table import TableSchema


class RowError(ValueError):
    """A stage returned rows that do not fit its table; the message names the column."""


def rows_to_table(schema: TableSchema, rows: Sequence[dict[str, Any]]) -> pa.Table:
    """rows : list of dicts with every column of `schema` (numpy arrays in their documented shapes)."""
    target = schema.arrow_schema
    names = set(target.names)
    for i, r in enumerate(rows):
        missing = names - r.keys()
        extra = r.keys() - names
        if missing or extra:
            raise RowError(f"{schema.name} row {i}: missing columns {sorted(missing)}, unexpected {sorted(extra)}")
    arrays = []
    for f in target:
        try:
            arrays.append(to_arrow([r[f.name] for r in rows], f.type))
        except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError, TypeError) as e:
            raise RowError(f"{schema.name}.{f.name}: value does not fit {f.type}: {e}") from None
    return pa.Table.from_arrays(arrays, schema=target)


def table_to_rows(table: pa.Table) -> list[dict[str, Any]]:
    """An Arrow table back to row dicts with numpy arrays (for tests and small tables)."""
    cols = {c: to_numpy(table.column(c)) for c in table.column_names}
    return [{c: cols[c][i] for c in cols} for i in range(table.num_rows)]
