"""Every table's columns as Markdown, from the schemas themselves (docs/tables.md is this text)."""
from __future__ import annotations

from .arrow import leaf_type, shape_of
from .table import TableSchema


def shape_text(t, sep: str = "×") -> str:
    """A column type's per-row shape, e.g. 'n×3' (n: the free dimension), '' for scalars."""
    return sep.join("n" if d is None else str(d) for d in shape_of(t))


def table_markdown(s: TableSchema) -> str:
    out = [f"### `{s.name}` (schema v{s.version}, key: {', '.join(s.key)})", "", s.doc, ""]
    if s.notes:
        out += [s.notes, ""]
    out += ["| column | shape | unit | meaning |", "|---|---|---|---|"]
    for c in s.columns:
        doc = c.doc.replace("|", "\\|")
        out.append(f"| `{c.name}` | {shape_text(c.type) or 'scalar'} {leaf_type(c.type)} | {c.unit} | {doc} |")
    return "\n".join(out) + "\n"


def schema_markdown(tables: dict[str, TableSchema]) -> str:
    """All tables, one section each, in the order given."""
    return "\n".join(table_markdown(s) for s in tables.values())
