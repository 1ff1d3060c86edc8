"""The stage registry: the run order of every stage. A new stage is one module plus one line here."""
from __future__ import annotations

from . import (
    collision,
    grasp_parts,
    grasp_sim,
    grasps,
    ingest,
    parts,
    points,
    render,
    voxels,
    watertight,
)
from .base import BadInput, ObjectInput, Params, Stage, run_one

REGISTRY: list[Stage] = [
    ingest.STAGE,
    watertight.STAGE,
    voxels.STAGE,
    points.STAGE,
    render.STAGE,
    grasps.STAGE,
    parts.STAGE,
    grasp_parts.STAGE,
    collision.STAGE,
    grasp_sim.STAGE,
]

__all__ = ["BadInput", "ObjectInput", "Params", "Stage", "run_one", "REGISTRY", "get", "by_table"]


def _check(registry: list[Stage]) -> None:
    written: set[str] = set()
    for s in registry:
        missing = [t for t in s.reads if t not in written]
        if missing:
            raise RuntimeError(f"stage {s.name!r} reads {missing}, which no earlier stage writes")
        written.add(s.table)


_check(REGISTRY)


def get(name: str) -> Stage:
    for s in REGISTRY:
        if s.name == name:
            return s
    raise KeyError(f"unknown stage {name!r}; stages are: {', '.join(s.name for s in REGISTRY)}")


def by_table(table: str) -> Stage:
    for s in REGISTRY:
        if s.table == table:
            return s
    raise KeyError(f"no stage writes table {table!r}")
