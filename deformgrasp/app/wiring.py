"""Wiring the stages into the engine: a recipe and the stage registry become the engine's `Job`.

The engine (`deformgrasp.pipeline`) is handed its steps and never looks for them; this is the
one place that knows both the registry and the recipe. Each stage's step carries its validated
parameters and the top-level recipe values it names (`recipe_keys`), which enter its hash.
"""
from __future__ import annotations

from dataclasses import replace

from ..pipeline.executors import make_executor
from ..pipeline.job import Job, Selection, Settings, StepConfig
from ..pipeline.runner import RunSummary, run
from ..sources import Source, candidates, canonical_categories, resolve
from ..stages import REGISTRY
from .card import card_body


def steps_of(recipe) -> tuple[StepConfig, ...]:
    data = recipe.model_dump(mode="json")
    return tuple(StepConfig(step=s, params=data["stages"][s.name], shaping={k: data[k] for k in s.recipe_keys},
                            root=s.enumerate is not None) for s in REGISTRY)


def settings_of(recipe) -> Settings:
    return Settings(chunk_size=recipe.run.chunk_size, timeout_s=recipe.run.timeout_s,
                    target_part_mb=recipe.run.target_part_mb)


def job_of(recipe, source: Source | None = None) -> Job:
    """The engine's job for a recipe. `source` (resolved by the caller, who reports a bad one) may be
    None for commands that only read an output folder (status, finalize)."""
    root = next(s for s in REGISTRY if s.enumerate is not None)
    return Job(steps=steps_of(recipe), seed=recipe.seed, source_spec=source.spec if source else recipe.source,
               source_root=source.root if source else None, settings=settings_of(recipe),
               candidates=lambda: root.enumerate(recipe), recipe=recipe.model_dump(mode="json"), card=card_body)


def selection_of(source: Source, sel: Selection) -> Selection:
    """`sel` with its categories as the names stored in `objects` (names, aliases or synset ids in;
    an unknown one is a SourceError naming it)."""
    if not sel.categories:
        return sel
    return replace(sel, categories=tuple(canonical_categories(candidates(source), list(sel.categories))))


def resolve_source(recipe) -> Source:
    return resolve(recipe.source)


def run_recipe(out, recipe, *, stages: list[str] | None = None, sel: Selection = Selection(), workers: int = 1,
               backend: str = "loky", scheduler: str | None = None, **options) -> RunSummary:
    """`deformgrasp run` as a function: the recipe's job over its source on the executor that `workers`,
    `backend` and `scheduler` name. options: those of `pipeline.runner.run` (force, retry_failed,
    fail_fast, finalize, on_progress, chunk_size)."""
    executor = make_executor(backend, workers, scheduler)
    source = resolve_source(recipe)
    return run(out, job_of(recipe, source), stages=stages, sel=selection_of(source, sel), executor=executor, **options)
