"""Reading a deformgrasp output folder: `open_dataset(path)` (also `deformgrasp.open_dataset`).

The files are plain Parquet: `pyarrow.dataset.dataset(OUT/"grasps")`, `pandas.read_parquet`
and `datasets.load_dataset(OUT, "grasps", split="test")` read them with no deformgrasp code. This
module only adds the conveniences: tables by name, one split of a table, and array columns back
as numpy.
"""
from __future__ import annotations

from pathlib import Path

import pyarrow.dataset as pads

from ..pipeline.manifest import ManifestError, read_manifest
from ..pipeline.store import Store, part_split
from ..schemas.rows import table_to_rows


class DeformgraspDataset:
    """Tables of one output folder, each a `pyarrow.dataset.Dataset`.

    >>> ds = open_dataset("dataset")
    >>> ds["grasps"].to_table(columns=["object_id", "rfc"], filter=pads.field("collision_free"))
    >>> ds.split("renders", "validation")  # the views of the validation objects
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"no dataset folder at {self.root}")
        mf = self.root / "data_manifest.yaml"
        try:
            self.manifest = read_manifest(mf) if mf.is_file() else {}
        except ManifestError:  # edited or broken by hand: read the shards that are there (validate says what is wrong)
            self.manifest = {}
        listed = self.manifest.get("tables", {})
        self._files = {t: [str(self.root / f["path"]) for f in d["files"]] for t, d in listed.items()}
        if not self._files:  # not finalized (or no readable manifest): whatever shards exist
            store = Store(self.root)
            for d in sorted(self.root.iterdir()):
                parts = store.parts(d.name) if d.is_dir() else []
                if parts:
                    self._files[d.name] = [str(p) for p in parts]

    @property
    def tables(self) -> list[str]:
        return sorted(self._files)

    def __getitem__(self, table: str) -> pads.Dataset:
        if table not in self._files:
            raise KeyError(f"{self.root} has no table {table!r}; it has: {', '.join(self.tables) or 'none'}")
        return pads.dataset(self._files[table], format="parquet")

    def split(self, table: str, split: str) -> pads.Dataset:
        """One split of a table (train, validation or test: its objects' split in `objects`)."""
        self[table]  # names the table when it is missing
        files = [f for f in self._files[table] if part_split(Path(f)) == split]
        if not files:
            have = sorted({part_split(Path(f)) for f in self._files[table]} - {None})
            raise KeyError(f"table {table!r} has no split {split!r}; it has: {', '.join(have)}")
        return pads.dataset(files, format="parquet")

    def files(self, table: str) -> list[str]:
        """The paths of a table's shards (none opened)."""
        if table not in self._files:
            raise KeyError(f"{self.root} has no table {table!r}; it has: {', '.join(self.tables) or 'none'}")
        return list(self._files[table])

    def __contains__(self, table: str) -> bool:
        return table in self._files

    def to_table(self, table: str, columns=None, filter=None):
        return self[table].to_table(columns=columns, filter=filter)

    def rows(self, table: str, object_id: str, columns=None) -> list[dict]:
        """One object's rows as dicts, array columns as numpy in their documented shapes."""

        return table_to_rows(self.to_table(table, columns=columns, filter=pads.field("object_id") == object_id))

    def __repr__(self) -> str:
        return f"DeformgraspDataset({str(self.root)!r}, tables={self.tables})"


def open_dataset(path: str | Path, table: str | None = None):
    ds = DeformgraspDataset(path)
    return ds[table] if table else ds
