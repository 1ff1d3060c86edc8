"""The output folder: where each table's files live, atomic writes, and which objects are done.

Layout of OUT (documented in the README):
    OUT/<table>/train-00000-of-00004.parquet   merged shards, named as the Hugging Face Hub names them:
    OUT/<table>/validation-00000-of-00001.parquet  one set per split of the objects (train, validation,
    OUT/<table>/test-00000-of-00001.parquet        test); a table not about objects (errors) is one split
    OUT/data_manifest.yaml                      realized recipe, files, counts, sha256, versions
    OUT/README.md                               dataset card: `datasets.load_dataset(OUT, "<table>")`
    OUT/logs/                                   one log file per command
    OUT/.deformgrasp/stages/<stage>.json        parameter hash and parameters of stored rows
    OUT/.deformgrasp/chunks/<table>/<hash>/     rows written by workers, not merged yet
    OUT/.deformgrasp/errors/<stage>/<hash>/     errors rows written by workers
    OUT/.deformgrasp/inflight/<stage>/          one marker per object being processed now
    OUT/.deformgrasp/deaths/<stage>/            one record per worker death seen on an object
    OUT/.deformgrasp/shards/<run>/              completion markers of array tasks
    OUT/.deformgrasp/quarantine/<run>/          damaged files a run set aside, at their relative paths
    OUT/.deformgrasp/repair/<table>.json        files set aside whose rows no finished run has recomputed yet

Every file is written to a sibling temporary name and renamed into place, so a reader or
a kill at any moment sees either the old file or the new one. Chunk names derive from
their content's object ids, so two tasks writing the same folder never pick one name for
different rows, and a redone chunk replaces its earlier copy.
"""
from __future__ import annotations

import errno
import io
import json
import os
import re
import socket
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from ..core.hashing import digest
from ..schemas.table import PRECOMPRESSED_KEY  # a field-metadata flag: no knowledge of any table

STATE = ".deformgrasp"


class DamagedFile(Exception):
    """A file of the output folder that exists but cannot be read as what it should be (a truncated
    or overwritten Parquet file, a bad disk block). The run sets it aside and recomputes its rows."""

    def __init__(self, path, reason: str):
        super().__init__(str(path), reason)  # plain args, so it pickles from a worker process
        self.path = Path(path)
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.path} is damaged ({self.reason})"


@contextmanager
def reading(path: Path) -> Iterator[None]:
    """Turn a failed read of `path` into DamagedFile. A missing file is not damage (another task
    merged or removed it meanwhile: callers list again), nor a permission error (the user's to fix), nor
    running out of memory or file handles; a decoding failure or EIO (a bad block) is."""
    try:
        yield
    except (FileNotFoundError, PermissionError, DamagedFile, MemoryError):
        raise
    except (pa.ArrowException, OSError) as e:
        if isinstance(e, OSError) and e.errno not in (None, errno.EIO):
            raise  # the system's trouble (too many open files, a lost mount), not the file's bytes
        if _reads_in_full(path):
            raise  # the request was wrong (a column the file lacks), not the file
        text = re.sub(r"Could not open Parquet input source '[^']*': ", "", " ".join(str(e).split()))
        raise DamagedFile(path, f"{type(e).__name__}: {text[:200]}") from e


def _reads_in_full(path: Path) -> bool:
    """Whether every row group of `path` decodes, one at a time (so a large shard needs little memory)."""
    try:
        f = pq.ParquetFile(path)
        for i in range(f.num_row_groups):
            f.read_row_group(i)
    except (pa.ArrowException, OSError):
        return False
    return True


TMP_SUFFIX = ".tmp"


def _tmp_name(path: Path) -> Path:
    """`.<name>.<host>.<pid>.<8 hex>.tmp` beside `path`: who wrote it says whether it is stale (`temporaries`)."""
    return path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex[:8]}{TMP_SUFFIX}")


@contextmanager
def _temporary(path: Path) -> Iterator[Path]:
    """A temporary name beside `path`, renamed onto it when the block succeeds and removed when it
    fails (a full disk, a kill by exception), so a failed write leaves nothing behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with _temporary(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


_OPTIONS_CACHE: dict[str, dict] = {}


def parquet_options(schema: pa.Schema, codec: str = "zstd") -> dict:
    """Per-leaf writer options for `pq.write_table`: compression, use_dictionary, write_statistics.

    - compression: `codec`, except "none" under fields whose Arrow metadata marks them
      precompressed (PNG bytes: zstd would cost time and save ~4%);
    - dictionary encoding only for scalar leaves that are not floats (ids, names, counts, flags):
      on coordinates, face indices and PNG bytes it is built, found too large and dropped, which
      took a third of the points table's write time and made the file 7% larger;
    - statistics on every scalar leaf (the object_id ranges are what filtered reads skip row
      groups by; a float column's let a reader filter on it), none for list elements, whose min
      and max over thousands of points select nothing, nor for PNG bytes.
    """
    marked = {f.name for f in schema if (f.metadata or {}).get(PRECOMPRESSED_KEY.encode()) == b"true"}
    key = schema.to_string(show_field_metadata=False) + "|" + ",".join(sorted(marked)) + "|" + codec
    if key not in _OPTIONS_CACHE:
        buf = io.BytesIO()  # the leaf paths as the writer names them, from an empty file
        pq.write_table(schema.empty_table(), buf)
        leaves = pq.ParquetFile(io.BytesIO(buf.getvalue())).schema
        compression, dictionary, statistics = {}, [], []
        for i in range(len(leaves)):
            leaf = leaves.column(i)
            top = leaf.path.split(".")[0]
            compression[leaf.path] = "none" if top in marked else codec
            if top in marked or leaf.max_repetition_level > 0:
                continue
            statistics.append(leaf.path)
            if leaf.physical_type not in ("FLOAT", "DOUBLE"):
                dictionary.append(leaf.path)
        _OPTIONS_CACHE[key] = dict(compression=compression if marked else codec, use_dictionary=dictionary,
                                   write_statistics=statistics)
    return _OPTIONS_CACHE[key]


def atomic_write_parquet(path: Path, table: pa.Table, metadata: dict[str, str] | None = None,
                         group_rows: list[int] | None = None) -> None:
    """Write `table` to `path` (fsynced, then renamed into place).

    group_rows : row counts of consecutive row groups; default groups of 2048 rows. A chunk file
        gives each object its own group, so the merge's reads of a few objects skip the others'
        rows by the groups' object_id statistics instead of decoding the whole file once per shard.
    """
    if metadata:
        meta = dict(table.schema.metadata or {})
        meta.update({k.encode(): v.encode() for k, v in metadata.items()})
        table = table.replace_schema_metadata(meta)
    options = parquet_options(table.schema)
    with _temporary(path) as tmp:
        if group_rows and sum(group_rows) == table.num_rows and table.num_rows:
            with pq.ParquetWriter(tmp, table.schema, **options) as w:
                start = 0
                for n in group_rows:
                    if n:
                        w.write_table(table.slice(start, n), row_group_size=n)
                    start += n
        else:
            # Row groups of modest size keep filtered reads by object_id cheap.
            pq.write_table(table, tmp, row_group_size=2048, **options)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())


# The objects' split names as the Hub names its splits (the recipe and the objects table say "val").
HUB_SPLITS = {"train": "train", "val": "validation", "test": "test"}
_PART = re.compile(r"^(?P<split>[a-z]+)-(?P<i>\d{5})-of-(?P<n>\d{5})\.parquet$")


def part_name(i: int, n: int, split: str = "train") -> str:
    """The file name of shard i of n of one split: `train-00000-of-00004.parquet`."""
    return f"{split}-{i:05d}-of-{n:05d}.parquet"


def part_split(path: Path) -> str | None:
    """The split a merged shard belongs to, from its name; None for a name that is not a shard's."""
    m = _PART.match(path.name)
    return m["split"] if m else None


class Store:
    """Paths and reads of one output folder. Holds no state beyond the root path and the damaged
    files to look past (`ignored`: what `status` counts as the next run will, before it sets them aside)."""

    def __init__(self, root: str | Path, ignored: Iterable[Path] = ()):
        self.root = Path(root)
        self.ignored = {Path(p) for p in ignored}

    # -- paths ---------------------------------------------------------------
    @property
    def state(self) -> Path:
        return self.root / STATE

    def table_dir(self, table: str) -> Path:
        return self.root / table

    def chunk_dir(self, table: str, param_hash: str) -> Path:
        return self.state / "chunks" / table / param_hash

    def error_dir(self, stage: str, param_hash: str) -> Path:
        return self.state / "errors" / stage / param_hash

    def inflight_dir(self, stage: str) -> Path:
        return self.state / "inflight" / stage

    def deaths_dir(self, stage: str) -> Path:
        return self.state / "deaths" / stage

    def stage_file(self, stage: str) -> Path:
        return self.state / "stages" / f"{stage}.json"

    @property
    def manifest_path(self) -> Path:
        return self.root / "data_manifest.yaml"

    # -- listing ---------------------------------------------------------------
    def parts(self, table: str) -> list[Path]:
        """The merged shards of a table, every split (and shards of the older name `part-*`)."""
        d = self.table_dir(table)
        return self._keep(p for p in d.glob("*-*-of-*.parquet") if part_split(p)) if d.is_dir() else []

    def chunks(self, table: str, param_hash: str) -> list[Path]:
        d = self.chunk_dir(table, param_hash)
        return self._keep(d.glob("chunk-*.parquet")) if d.is_dir() else []

    def error_chunks(self, stage: str, param_hash: str) -> list[Path]:
        d = self.error_dir(stage, param_hash)
        return self._keep(d.glob("chunk-*.parquet")) if d.is_dir() else []

    def _keep(self, paths: Iterable[Path]) -> list[Path]:
        return sorted(p for p in paths if p not in self.ignored)

    def row_files(self, tables: Iterable[str], stages: Iterable[str]) -> list[Path]:
        """Every Parquet file holding rows of `tables` (shards, chunks of any hash) or errors of `stages`."""
        out = []
        for t in tables:
            out += self.parts(t)
            d = self.state / "chunks" / t
            out += self._keep(d.glob("*/chunk-*.parquet")) if d.is_dir() else []
        for s in stages:
            d = self.state / "errors" / s
            out += self._keep(d.glob("*/chunk-*.parquet")) if d.is_dir() else []
        return out + self.parts("errors")

    def chunk_hashes(self, table: str) -> list[str]:
        d = self.state / "chunks" / table
        return sorted(p.name for p in d.iterdir() if p.is_dir() and any(p.iterdir())) if d.is_dir() else []

    def files(self, table: str, param_hash: str) -> list[Path]:
        """Every file holding rows of `table` made with `param_hash`: merged parts first, then chunks."""
        return [p for p in self.parts(table) if file_param_hash(p) == param_hash] + self.chunks(table, param_hash)

    # -- stage state -------------------------------------------------------------
    def read_stage_state(self, stage: str) -> dict | None:
        """The stage's recorded hash and parameters; None when absent or unreadable (a run writes it
        again before it runs the stage, and the rows' own metadata still carry their hash)."""
        f = self.stage_file(stage)
        try:
            st = json.loads(f.read_text()) if f.is_file() else None
        except (OSError, ValueError):
            return None
        return st if isinstance(st, dict) and isinstance(st.get("param_hash"), str) else None

    def write_stage_state(self, stage: str, state: dict) -> None:
        atomic_write_text(self.stage_file(stage), json.dumps(state, indent=2, sort_keys=True))

    # -- reading -----------------------------------------------------------------
    def done_ids(self, table: str, stage: str, param_hash: str) -> tuple[set[str], set[str]]:
        """(objects with rows, objects with an errors row) for this stage at this hash."""
        for attempt in range(5):
            try:
                return self._done_ids(table, stage, param_hash)
            except FileNotFoundError:  # another task merged chunks meanwhile: list again
                if attempt == 4:
                    raise
        raise AssertionError("unreachable")

    def _done_ids(self, table: str, stage: str, param_hash: str) -> tuple[set[str], set[str]]:
        have: set[str] = set()
        for s in self.ids_in(self.files(table, param_hash)):
            have |= s
        failed: set[str] = set()
        for s in self.ids_in(self.error_chunks(stage, param_hash)):
            failed |= s
        merged = self.merged_errors(stage, param_hash)
        failed |= set(merged.column("object_id").to_pylist()) if merged is not None else set()
        return have, failed - have

    def merged_errors(self, stage: str, param_hash: str | None = None) -> pa.Table | None:
        parts = self.parts("errors")
        if not parts:
            return None
        expr = pads.field("stage") == stage
        if param_hash is not None:
            expr = expr & (pads.field("param_hash") == param_hash)
        pieces = []
        for p in parts:
            with reading(p):
                pieces.append(pads.dataset(str(p), format="parquet").to_table(filter=expr))
        return pa.concat_tables(pieces, promote_options="default")

    def read_rows(self, table: str, param_hash: str, ids: Iterable[str], columns: list[str] | None = None) -> pa.Table:
        """Rows of `table` for `ids`. An object found in two files (a merge cut short) is taken
        from the first file only, so readers never see it twice. A chunk that vanishes while
        being read was merged into a part by another task: list again and read from there."""
        ids = list(ids)
        for attempt in range(5):
            try:
                return self._read_rows(table, param_hash, ids, columns)
            except FileNotFoundError:
                if attempt == 4 or not self.files(table, param_hash):
                    raise
        raise AssertionError("unreachable")

    def ids_in(self, files: Iterable[Path]) -> list[set[str]]:
        return [set(object_ids_of(f)) for f in files]

    def _read_rows(self, table: str, param_hash: str, ids: list[str], columns: list[str] | None) -> pa.Table:
        files = self.files(table, param_hash)
        if not files:
            raise FileNotFoundError(f"table {table!r} has no rows made with parameters {param_hash}")
        pieces, seen = [], set()
        wanted = set(ids)
        flt = pads.field("object_id").isin(ids)
        for f in files:
            if not wanted & object_ids_of(f):
                continue  # most chunks hold none of these objects: skip them unopened
            with reading(f):
                t = pads.dataset(str(f), format="parquet").to_table(filter=flt, columns=columns)
            if t.num_rows == 0:
                continue
            got = set(t.column("object_id").to_pylist())
            dup = got & seen
            if dup:
                t = t.filter(pa.compute.invert(pa.compute.is_in(t.column("object_id"), pa.array(sorted(dup)))))
            seen |= got
            pieces.append(t)
        if not pieces:
            with reading(files[0]):
                return pads.dataset(str(files[0]), format="parquet").schema.empty_table()
        return pa.concat_tables(pieces, promote_options="none")


_IDS: dict[tuple[str, int, int], frozenset] = {}


def object_ids_of(path: Path) -> frozenset:
    """The object ids in one Parquet file, cached per process by (path, mtime, size): chunk
    files never change once written, and a rewritten part changes its mtime."""
    st = os.stat(path)
    key = (str(path), st.st_mtime_ns, st.st_size)
    ids = _IDS.get(key)
    if ids is None:
        with reading(path):
            ids = frozenset(pq.read_table(path, columns=["object_id"]).column(0).to_pylist())
        if len(_IDS) > 100_000:
            _IDS.clear()
        _IDS[key] = ids
    return ids


def file_param_hash(path: Path) -> str | None:
    with reading(path):
        meta = pq.read_schema(path).metadata or {}
    v = meta.get(b"deformgrasp.param_hash")
    return v.decode() if v else None


def chunk_name(stage: str, param_hash: str, ids: Iterable[str]) -> str:
    return f"chunk-{digest(stage, param_hash, sorted(ids), n=20)}.parquet"
