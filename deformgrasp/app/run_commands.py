"""`deformgrasp run` and `deformgrasp stage NAME`: one set of options, one function that runs them.

The options are declared once (`RUN_OPTIONS`) and added to both commands' signatures by
`with_run_options`, which hands the command one `RunOptions` record. (No `from __future__ import annotations` here: typer
reads the option types from the signature, and they must be real types, not strings.)
"""
import functools
import inspect
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ..pipeline.executors import ExecutorError
from ..pipeline.job import Selection, check_count
from ..pipeline.logs import log_to
from ..pipeline.plan import RunRefused
from ..pipeline.runner import FailFast, RunSummary
from ..sources import SourceError
from .console import Bars, app, cannot_write, console, fail, recipe_or_fail
from .wiring import run_recipe


SHOWN_FAILURES = 20  # failed objects the summary names; the log names all


@dataclass(frozen=True)
class RunOptions:
    out: Path
    source: Optional[str]
    config: Optional[Path]
    set_: Optional[List[str]]
    category: Optional[List[str]]
    limit: Optional[int]
    workers: int
    backend: str
    scheduler: Optional[str]
    shard_index: int
    num_shards: int
    force: Optional[List[str]]
    retry_failed: bool
    on_source_change: str
    fail_fast: bool
    no_finalize: bool
    chunk_size: Optional[int]
    strict: bool
    progress: Optional[bool]
    verbose: bool


_OPTIONS = {
    "out": typer.Option(Path("dataset"), "--out", "-o", help="output folder"),
    "source": typer.Option(None, "--source", help="bundled (default), shapenet:PATH, dir:PATH, parametric[:N], or a PATH"),
    "config": typer.Option(None, "--config", help="recipe file (default: the built-in recipe, as in data_manifest.yaml)"),
    "set_": typer.Option(None, "--set", help="override a recipe value: stage.param=value or key=value (repeatable)"),
    "category": typer.Option(None, "--category", help="only this category name or ShapeNet synset id (repeatable)"),
    "limit": typer.Option(None, "--limit", help="only the first N objects by object_id"),
    "workers": typer.Option(1, "--workers", "-j", help="local worker processes (joblib loky)"),
    "backend": typer.Option("loky", "--backend", help="loky (local processes) or dask"),
    "scheduler": typer.Option(None, "--scheduler", help="Dask scheduler address, with --backend dask"),
    "shard_index": typer.Option(0, "--shard-index", help="this array task's index, 0..N-1"),
    "num_shards": typer.Option(1, "--num-shards", help="number of array tasks splitting the objects"),
    "force": typer.Option(None, "--force", help="recompute this stage and its dependents if its parameters changed "
                          "(repeatable; 'all')"),
    "retry_failed": typer.Option(False, "--retry-failed", help="try again the objects that have errors rows"),
    "on_source_change": typer.Option("recompute", "--on-source-change",
                                     help="an object whose source file changed since ingest: recompute it in every "
                                     "stage, or refuse to run"),
    "fail_fast": typer.Option(False, "--fail-fast", help="stop at the first failed object (exit 1)"),
    "no_finalize": typer.Option(False, "--no-finalize", help="leave chunks unmerged (finalize later)"),
    "chunk_size": typer.Option(None, "--chunk-size", help="objects per work unit (default from the recipe)"),
    "strict": typer.Option(False, "--strict", help="exit 1 when any object failed"),
    "progress": typer.Option(None, "--progress/--no-progress", help="progress bars (default: on a terminal)"),
    "verbose": typer.Option(False, "--verbose", "-v", help="debug detail in the log file"),
}
_TYPES = {f.name: f.type for f in fields(RunOptions)}


def with_run_options(command):
    """Add every run option to `command`'s signature; it receives them as `opts: RunOptions`."""
    sig = inspect.signature(command)
    own = [p for p in sig.parameters.values() if p.name != "opts"]
    extra = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=o, annotation=_TYPES[n])
             for n, o in _OPTIONS.items()]

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        opts = RunOptions(**{n: kwargs.pop(n) for n in _OPTIONS})
        return command(*args, opts=opts, **kwargs)

    wrapper.__signature__ = sig.replace(parameters=own + extra)
    wrapper.__annotations__ = {**{p.name: p.annotation for p in own}, **_TYPES}
    return wrapper


@app.command("run")
@with_run_options
def run_(stages: Optional[str] = typer.Option(None, "--stages", help="comma-separated stages (default: all)"), *,
         opts: RunOptions):
    """Run the stages (all by default) over the source's objects; rerun the same command to resume."""
    execute([s.strip() for s in stages.split(",") if s.strip()] if stages else None, opts)


@app.command()
@with_run_options
def stage(name: str = typer.Argument(..., help="stage name (see `deformgrasp stages`)"), *, opts: RunOptions):
    """Run one stage (its input tables must already be there)."""
    execute([name], opts)


def execute(stages: Optional[List[str]], o: RunOptions) -> None:
    """What `run` and `stage` do: resolve the recipe, source and executor, run, print the summary."""
    recipe = recipe_or_fail(o.config, o.set_, source=o.source, categories=list(o.category) if o.category else None)
    # Counts below 1 mean nothing: --limit -1 took all but the last object, --limit 0 and --chunk-size -1
    # "finalized" an empty dataset.
    for flag, value in (("--workers", o.workers), ("--limit", o.limit), ("--chunk-size", o.chunk_size),
                        ("--num-shards", o.num_shards)):
        try:
            check_count(flag, value)
        except ValueError as e:
            fail(str(e))
    if not 0 <= o.shard_index < o.num_shards:
        fail(f"--shard-index {o.shard_index} is outside 0..{o.num_shards - 1} (--num-shards {o.num_shards})")
    sel = Selection(categories=tuple(recipe.categories), limit=o.limit if o.limit is not None else recipe.limit,
                    shard_index=o.shard_index, num_shards=o.num_shards)
    try:
        o.out.mkdir(parents=True, exist_ok=True)
        logfile = log_to(o.out, "run", o.verbose)
    except OSError as e:
        cannot_write(o.out, e)
    try:
        with Bars(o.progress and sys.stderr.isatty() or o.progress is True) as bars:
            summary = run_recipe(o.out, recipe, stages=stages, sel=sel, workers=o.workers, backend=o.backend,
                                 scheduler=o.scheduler, force=set(o.force or ()), retry_failed=o.retry_failed,
                                 fail_fast=o.fail_fast, finalize=not o.no_finalize, on_progress=bars,
                                 chunk_size=o.chunk_size, on_source_change=o.on_source_change,
                                 on_notice=lambda m: console.print(f"note: {escape(m)}", highlight=False, soft_wrap=True))
    except (SourceError, RunRefused, ExecutorError, KeyError) as e:
        fail(str(e).strip("'\""))
    except FailFast as e:
        fail(f"--fail-fast: {e}", 1)
    _print_summary(summary, o, logfile)
    if summary.lost:  # this run's rows are not all there: not a completed command
        raise typer.Exit(1)
    if o.strict and summary.failed:
        raise typer.Exit(1)


def _print_summary(summary: RunSummary, o: RunOptions, logfile: Path) -> None:
    t = Table(title=None, box=None, show_header=True, header_style="bold")
    for c in ("stage", "done", "failed", "skipped", "upstream failed", "seconds"):
        t.add_column(c, justify="right" if c != "stage" else "left")
    for s in summary.stages:
        t.add_row(s.stage, str(s.done), str(s.failed), str(s.skipped), str(s.upstream_failed + s.upstream_missing),
                  f"{s.seconds:.1f}")
    console.print(t)
    for moved in summary.set_aside:
        console.print(f"set aside: {escape(moved.sentence())}", highlight=False, soft_wrap=True)
    n, nbytes = summary.temporaries_removed
    if n:
        console.print(f"removed {n} stale temporary file(s) ({nbytes} bytes) left by interrupted writes",
                      highlight=False)
    done = sum(s.done for s in summary.stages)
    skipped = sum(s.skipped for s in summary.stages)
    if summary.finalized:
        fin = "finalized"
    elif summary.not_finalized_because:
        fin = f"not finalized ({summary.not_finalized_because})"
    else:
        fin = "not finalized (other shards pending)" if not o.no_finalize else "not finalized"
    changed = f"; changed sources={len(summary.changed)}" if summary.changed else ""
    # the folder and log names as typed (escape: rich would read `ds[old]`'s brackets as markup), each in one piece
    console.print(escape(f"summary: done={done} failed={summary.failed} skipped={skipped}{changed}; {fin}; "
                         f"out={o.out}; log={logfile}"), highlight=False, soft_wrap=True)
    if summary.not_recomputed:
        console.print(f"discarded by --force and not recomputed: {', '.join(summary.not_recomputed)}; run them with "
                      f"--stages {','.join(summary.not_recomputed)}", highlight=False)
    if summary.failed:
        # Named here too, so that an input refused without being read (a pipe, a link leading out of
        # the source, x.obj.gz) is seen in the summary, not only counted.
        failures = [(s.stage, oid, msg) for s in summary.stages for oid, msg in s.failures]
        for stage_name, oid, msg in failures[:SHOWN_FAILURES]:
            console.print(f"  {stage_name}: {oid}: {msg}", highlight=False, markup=False, soft_wrap=True)
        if len(failures) > SHOWN_FAILURES:
            console.print(f"  ... and {len(failures) - SHOWN_FAILURES} more (all in the log)", highlight=False)
        console.print(f"failed objects are rows of the errors table: deformgrasp errors --out {escape(str(o.out))}",
                      highlight=False, soft_wrap=True)
