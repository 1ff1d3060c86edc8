"""The benchmarks' inputs: a seeded sample of the bundled objects, and a small dataset built from it.

A benchmark that needs tables (meshes, collision, grasps...) builds them here with the pipeline
itself, into a temporary folder, so it runs on a fresh clone with nothing but the README's install.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deformgrasp.pipeline.job import Selection


def bundled_sample(n: int, seed: int) -> list[dict]:
    """n bundled objects (with their split), drawn with `seed`: the same on every run and checkout."""
    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.stages.ingest import enumerate_objects

    rows = sorted(enumerate_objects(load_recipe()), key=lambda r: r["object_id"])
    pick = np.sort(np.random.default_rng(seed).choice(len(rows), size=min(n, len(rows)), replace=False))
    return [rows[i] for i in pick]


@dataclass(frozen=True)
class Sample(Selection):
    """A selection of exactly these object ids (the pipeline's own Selection takes the first N by id)."""

    ids: tuple[str, ...] = ()

    def pick(self, rows: list[dict]) -> list[dict]:
        keep = set(self.ids)
        return super().pick([r for r in rows if r["object_id"] in keep])


def sample_selection(n: int, seed: int = 0) -> Sample:
    return Sample(ids=tuple(o["object_id"] for o in bundled_sample(n, seed)))


def small_dataset(out: Path, stages: list[str], n: int, seed: int = 0) -> Path:
    """The pipeline's `stages` (their inputs included by the caller) on n sampled bundled objects, into out."""
    from deformgrasp.app.recipe import load_recipe
    from deformgrasp.app.wiring import run_recipe

    summary = run_recipe(out, load_recipe(), stages=stages, sel=sample_selection(n, seed))
    failed = getattr(summary, "failed", 0)
    print(f"built a {n}-object dataset ({','.join(stages)}) in {out}" + (f", {failed} failed" if failed else ""))
    return out
