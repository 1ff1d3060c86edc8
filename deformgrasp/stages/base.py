"""The stage contract: what every stage module declares, and what it is handed per object.

Owns: `Stage` (name, table written, tables read, parameters, a per-object function) and
`ObjectInput` (one object's row plus its rows of the tables the stage reads, a seeded
generator, and where the source files are). Does not own: how objects are found, split
into chunks, sent to workers or written (that is `deformgrasp.pipeline`, which never
looks inside a row). A stage module knows nothing of executors, shards or files.

A stage function returns a list of row dicts for the table it writes. `object_id` is
filled in when absent. An object that yields no rows must raise instead, so every
processed object leaves either rows or an `errors` row with a reason.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pyarrow as pa
from pydantic import BaseModel, ConfigDict

from ..core.errors import BadInput
from ..core.hashing import object_seed  # the one seeding rule
from ..schemas import arrow as A

__all__ = ["BadInput", "ObjectInput", "PARAMS_CONFIG", "Params", "Stage", "run_one"]

log = logging.getLogger("deformgrasp.stage")


# Every model of the recipe shares these: an unknown key is an error (a typo cannot pass silently),
# and no float, alone or inside a list, tuple or mapping, may be NaN or infinite (`.inf` as a time
# limit overflowed every object; NaN light drew every view black). A parameter for which infinity
# means something must say so and take another spelling (e.g. -1 for "no cap").
PARAMS_CONFIG = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Params(BaseModel):
    """Base for stage parameters: unknown keys and non-finite floats are errors (`PARAMS_CONFIG`)."""

    model_config = PARAMS_CONFIG


@dataclass
class ObjectInput:
    """Everything a stage sees of one object.

    object : the object's row of the `objects` table (for the root stage, its source
             candidate) as a dict of Python values.
    tables : this object's rows of each table the stage reads, as Arrow tables.
    rng    : numpy Generator seeded from (recipe seed, stage name, object id).
    source_root : folder that `object["source_path"]` is relative to.
    scratch : a private folder for temporary files of this object (removed afterwards).
    """

    object_id: str
    object: dict[str, Any]
    tables: Mapping[str, pa.Table]
    rng: np.random.Generator
    seed: int
    source_root: Path
    scratch: Path | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def source_file(self) -> Path:
        return self.source_root / self.object["source_path"]

    def table(self, name: str) -> pa.Table:
        return self.tables[name]

    def row(self, name: str) -> dict[str, Any]:
        """The single row this object has in `name`, arrays as numpy with their shapes."""
        t = self.tables[name]
        if t.num_rows != 1:
            raise BadInput(f"expected one {name} row for {self.object_id}, found {t.num_rows}")
        out: dict[str, Any] = {}
        for col in t.column_names:
            v = A.to_numpy(t.column(col))
            out[col] = v[0]
        return out

    def warn(self, message: str) -> None:
        """Record a non-fatal problem: it goes to the run log, and stages may store it too."""
        self.warnings.append(message)
        log.warning("%s: %s", self.object_id, message)


ProcessFn = Callable[[ObjectInput, Any], Sequence[dict]]
EnumerateFn = Callable[[Any], Sequence[dict]]


@dataclass(frozen=True)
class Stage:
    """One stage: reads some tables per object, writes one table.

    version : bump when a code change alters the rows; it enters the parameter hash,
              so stored rows made by older code are detected like a changed parameter.
    enumerate : only for the root stage (ingest), which has no input table: it lists
              the candidate objects from the recipe's source.
    """

    name: str
    table: str
    reads: tuple[str, ...]
    params: type[Params]
    process: ProcessFn
    version: int = 1
    doc: str = ""
    enumerate: EnumerateFn | None = None
    # Top-level recipe keys that shape this stage's rows (they enter its parameter hash).
    recipe_keys: tuple[str, ...] = ()

    def run_object(self, object_row: dict, tables: Mapping[str, pa.Table], params: Params, seed: int,
                   source_root: Path, scratch: Path | None = None) -> list[dict]:
        """The stage on one object: what the engine calls, in whatever process it runs.

        seed : this object's seed (the engine derives it with core.hashing.object_seed).
        """
        inp = ObjectInput(object_id=object_row["object_id"], object=dict(object_row), tables=dict(tables),
                          rng=np.random.default_rng(seed), seed=seed, source_root=Path(source_root),
                          scratch=scratch)
        return list(self.process(inp, params))


def run_one(stage: Stage, object_row: dict, tables: Mapping[str, pa.Table] | None = None,
            params: Params | None = None, seed: int = 0, source_root: Path | str = ".") -> list[dict]:
    """Run a stage on one object in this process, outside any pipeline (tests, notebooks)."""
    return stage.run_object(object_row, dict(tables or {}), params if params is not None else stage.params(),
                            object_seed(seed, stage.name, object_row["object_id"]), Path(source_root))
