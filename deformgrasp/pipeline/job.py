"""What the engine is handed: the steps to run, in order, and everything that shapes their rows.

The engine never imports the stage registry, the recipe or the sources: the app layer builds a
`Job` from them (`deformgrasp.app.wiring`) and hands it over, as datatrove hands its executor a
list of steps. A step is anything with the attributes of `Step`; the stages of
`deformgrasp.stages` are such steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from ..core.hashing import shard_of


class Step(Protocol):
    """The engine's view of a stage: a name, the table it writes, the tables it reads, a code
    version (enters the parameter hash), a parameter model, and a per-object function."""

    name: str
    table: str
    reads: tuple[str, ...]
    version: int
    params: Any  # a pydantic model class: params.model_validate(dict) -> the stage's settings

    def run_object(self, object_row: dict, tables: dict, params: Any, seed: int, source_root: Path,
                   scratch: Path | None) -> list[dict]: ...


@dataclass(frozen=True)
class StepConfig:
    """One step with its settings.

    params  : the step's parameters as plain JSON values (validated again in each worker).
    shaping : top-level recipe values that shape its rows (they enter its parameter hash).
    root    : the step that lists the objects: it is handed the job's candidates instead of reading
              the root table, and the table it writes is the root table every other step reads
              (columns object_id, category, synset, and num_faces for ordering work by size;
              source_path, source_sha256 and source_bytes, where it has them, let a rerun notice a
              source file that changed since, see `changed`).
    """

    step: Step
    params: dict
    shaping: dict = field(default_factory=dict)
    root: bool = False

    @property
    def name(self) -> str:
        return self.step.name


def check_count(name: str, value: int | None) -> None:
    """A count of things (workers, objects, chunk size) given by a caller: None is "the default"; below 1
    it means nothing (a chunk size of -1 cut no chunks, and the run "finalized" an empty dataset), so
    it is a ValueError that names it and the value."""
    if value is not None and value < 1:
        raise ValueError(f"{name} must be at least 1, got {value}")


@dataclass(frozen=True)
class Settings:
    """How work is cut and merged: objects per chunk, the per-object time limit, merged shard size."""

    chunk_size: int = 8
    timeout_s: float = 600.0
    target_part_mb: float = 256.0


@dataclass(frozen=True)
class Job:
    """Everything one command runs: steps in run order, the seed, the source and the settings.

    candidates : called once, when the root step runs, for the objects it may list (dicts with
                 object_id, category, synset and what the root step needs).
    recipe     : the resolved recipe as JSON, recorded in the realized manifest as it is.
    card       : (output folder, realized manifest) -> the dataset card's Markdown body (pictures it
                 refers to are written by it); None: a plain list of the tables.
    """

    steps: tuple[StepConfig, ...]
    seed: int
    source_spec: str
    source_root: Path
    settings: Settings = Settings()
    candidates: Callable[[], Sequence[dict]] | None = None
    recipe: dict = field(default_factory=dict)
    card: Callable[[Path, dict], str] | None = None

    @property
    def root(self) -> StepConfig:
        return next(s for s in self.steps if s.root)

    def get(self, name: str) -> StepConfig:
        for s in self.steps:
            if s.name == name:
                return s
        raise KeyError(f"unknown stage {name!r}; stages are: {', '.join(s.name for s in self.steps)}")


@dataclass(frozen=True)
class Selection:
    """Which objects a command covers: categories, a limit, and this task's shard."""

    categories: tuple[str, ...] = ()
    limit: int | None = None
    shard_index: int = 0
    num_shards: int = 1

    def pick(self, rows: list[dict]) -> list[dict]:
        if self.categories:
            keep = set(self.categories)
            rows = [r for r in rows if r.get("category") in keep or r.get("synset") in keep]
        rows = sorted(rows, key=lambda r: r["object_id"])
        if self.limit is not None:
            rows = rows[: self.limit]
        if self.num_shards > 1:
            rows = [r for r in rows if shard_of(r["object_id"], self.num_shards) == self.shard_index]
        return rows
