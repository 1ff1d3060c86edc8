"""The `deformgrasp` command line (typer). Every command has --help.

Exit status: 0 when the command completed (objects that failed are errors rows, and
the summary counts them; use --strict to exit 1 when any failed); 1 on --fail-fast
stops and unexpected failures; 2 on bad input the command itself cannot run with (a
recipe error, a missing source, an output folder made another way).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Staged, resumable dataset generation for grasp transfer by shape deformation.")
console = Console(stderr=True)
out_console = Console()


def _fail(msg: str, code: int = 2):
    console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _recipe(config, sets, **top):
    from .recipe import RecipeError, load_recipe

    try:
        return load_recipe(config, sets, **top)
    except RecipeError as e:
        _fail(str(e))


def _stored_recipe(out: Path, config, sets):
    """The recipe an output folder was made with, unless the user names one."""
    from .recipe import recipe_model

    f = out / ".deformgrasp" / "recipe.json"
    if config is None and not sets and f.is_file():
        return recipe_model().model_validate(json.loads(f.read_text()))
    return _recipe(config, sets)


class _Bars:
    """Rich progress bars, one per stage, with objects/s and an ETA."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.progress = Progress(TextColumn("[bold]{task.description:<11}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("eta"),
                                 TimeRemainingColumn(), console=console, disable=not enabled, transient=False)
        self.tasks: dict[str, int] = {}

    def __call__(self, stage: str, n: int, total: int):
        if stage not in self.tasks:
            self.tasks[stage] = self.progress.add_task(stage, total=max(total, 0), rate="")
            return
        tid = self.tasks[stage]
        self.progress.advance(tid, n)
        task = self.progress.tasks[tid]
        if task.elapsed:
            self.progress.update(tid, rate=f"{task.completed / task.elapsed:6.1f} obj/s")

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *a):
        self.progress.__exit__(*a)


def _run(out: Path, stages, source, config, sets, categories, limit, workers, backend, scheduler, shard_index,
         num_shards, force, retry_failed, fail_fast, no_finalize, chunk_size, strict, progress, verbose):
    from .pipeline.executors import ExecutorError
    from .pipeline.logs import log_to
    from .pipeline.plan import RunRefused
    from .pipeline.runner import FailFast, Selection, run
    from .pipeline.store import atomic_write_text
    from .sources import SourceError

    recipe = _recipe(config, sets, source=source, categories=list(categories) if categories else None)
    if not 0 <= shard_index < num_shards:
        _fail(f"--shard-index {shard_index} is outside 0..{num_shards - 1} (--num-shards {num_shards})")
    if workers < 1:
        _fail("--workers must be at least 1")
    sel = Selection(categories=tuple(recipe.categories), limit=limit if limit is not None else recipe.limit,
                    shard_index=shard_index, num_shards=num_shards)
    out.mkdir(parents=True, exist_ok=True)
    logfile = log_to(out, "run", verbose)
    atomic_write_text(out / ".deformgrasp" / "recipe.json", json.dumps(recipe.model_dump(mode="json"), indent=2))
    try:
        with _Bars(progress and sys.stderr.isatty() or progress is True) as bars:
            summary = run(out, recipe, stages=stages, sel=sel, workers=workers, backend=backend, scheduler=scheduler,
                          force=set(force or ()), retry_failed=retry_failed, fail_fast=fail_fast,
                          finalize=not no_finalize, on_progress=bars, chunk_size=chunk_size)
    except (SourceError, RunRefused, ExecutorError, KeyError) as e:
        _fail(str(e).strip("'\""))
    except FailFast as e:
        _fail(f"--fail-fast: {e}", 1)
    t = Table(title=None, box=None, show_header=True, header_style="bold")
    for c in ("stage", "done", "failed", "skipped", "upstream failed", "seconds"):
        t.add_column(c, justify="right" if c != "stage" else "left")
    for s in summary.stages:
        t.add_row(s.stage, str(s.done), str(s.failed), str(s.skipped), str(s.upstream_failed + s.upstream_missing),
                  f"{s.seconds:.1f}")
    console.print(t)
    done = sum(s.done for s in summary.stages)
    failed = sum(s.failed for s in summary.stages)
    skipped = sum(s.skipped for s in summary.stages)
    fin = "finalized" if summary.finalized else ("not finalized (other shards pending)" if not no_finalize else "not finalized")
    console.print(f"summary: done={done} failed={failed} skipped={skipped}; {fin}; out={out}; log={logfile}",
                  highlight=False)
    if failed:
        console.print(f"failed objects are rows of the errors table: deformgrasp errors --out {out}", highlight=False)
    if strict and failed:
        raise typer.Exit(1)


_OUT = typer.Option(Path("dataset"), "--out", "-o", help="output folder")
_SOURCE = typer.Option(None, "--source", help="bundled (default), shapenet:PATH, dir:PATH, or a PATH")
_CONFIG = typer.Option(None, "--config", help="recipe file (default: the repository's data_manifest.yaml)")
_SET = typer.Option(None, "--set", help="override a recipe value: stage.param=value or key=value (repeatable)")
_CAT = typer.Option(None, "--category", help="only this category name or ShapeNet synset id (repeatable)")
_LIMIT = typer.Option(None, "--limit", help="only the first N objects by object_id")
_WORKERS = typer.Option(1, "--workers", "-j", help="local worker processes (joblib loky)")
_BACKEND = typer.Option("loky", "--backend", help="loky (local processes) or dask")
_SCHED = typer.Option(None, "--scheduler", help="Dask scheduler address, with --backend dask")
_SI = typer.Option(0, "--shard-index", help="this array task's index, 0..N-1")
_NS = typer.Option(1, "--num-shards", help="number of array tasks splitting the objects")
_FORCE = typer.Option(None, "--force", help="recompute this stage and its dependents if its parameters changed (repeatable; 'all')")
_RETRY = typer.Option(False, "--retry-failed", help="try again the objects that have errors rows")
_FF = typer.Option(False, "--fail-fast", help="stop at the first failed object (exit 1)")
_NOFIN = typer.Option(False, "--no-finalize", help="leave chunks unmerged (finalize later)")
_CHUNK = typer.Option(None, "--chunk-size", help="objects per work unit (default from the recipe)")
_STRICT = typer.Option(False, "--strict", help="exit 1 when any object failed")
_PROGRESS = typer.Option(None, "--progress/--no-progress", help="progress bars (default: on a terminal)")
_VERBOSE = typer.Option(False, "--verbose", "-v", help="debug detail in the log file")


@app.command()
def run(out: Path = _OUT, stages: Optional[str] = typer.Option(None, "--stages", help="comma-separated stages (default: all)"),
        source: Optional[str] = _SOURCE, config: Optional[Path] = _CONFIG, set_: Optional[List[str]] = _SET,
        category: Optional[List[str]] = _CAT, limit: Optional[int] = _LIMIT, workers: int = _WORKERS,
        backend: str = _BACKEND, scheduler: Optional[str] = _SCHED, shard_index: int = _SI, num_shards: int = _NS,
        force: Optional[List[str]] = _FORCE, retry_failed: bool = _RETRY, fail_fast: bool = _FF,
        no_finalize: bool = _NOFIN, chunk_size: Optional[int] = _CHUNK, strict: bool = _STRICT,
        progress: Optional[bool] = _PROGRESS, verbose: bool = _VERBOSE):
    """Run the stages (all by default) over the source's objects; rerun the same command to resume."""
    names = [s.strip() for s in stages.split(",") if s.strip()] if stages else None
    _run(out, names, source, config, set_, category, limit, workers, backend, scheduler, shard_index, num_shards,
         force, retry_failed, fail_fast, no_finalize, chunk_size, strict, progress, verbose)


@app.command()
def stage(name: str = typer.Argument(..., help="stage name (see `deformgrasp stages`)"), out: Path = _OUT,
          source: Optional[str] = _SOURCE, config: Optional[Path] = _CONFIG, set_: Optional[List[str]] = _SET,
          category: Optional[List[str]] = _CAT, limit: Optional[int] = _LIMIT, workers: int = _WORKERS,
          backend: str = _BACKEND, scheduler: Optional[str] = _SCHED, shard_index: int = _SI, num_shards: int = _NS,
          force: Optional[List[str]] = _FORCE, retry_failed: bool = _RETRY, fail_fast: bool = _FF,
          no_finalize: bool = _NOFIN, chunk_size: Optional[int] = _CHUNK, strict: bool = _STRICT,
          progress: Optional[bool] = _PROGRESS, verbose: bool = _VERBOSE):
    """Run one stage (its input tables must already be there)."""
    _run(out, [name], source, config, set_, category, limit, workers, backend, scheduler, shard_index, num_shards,
         force, retry_failed, fail_fast, no_finalize, chunk_size, strict, progress, verbose)


@app.command()
def stages():
    """List the stages in run order, with the tables they read and write."""
    from .stages import REGISTRY

    t = Table(box=None, header_style="bold")
    for c in ("stage", "reads", "writes", "what it does"):
        t.add_column(c)
    for s in REGISTRY:
        t.add_row(s.name, ", ".join(s.reads) or "(source)", s.table, s.doc)
    out_console.print(t)


@app.command()
def status(out: Path = _OUT, config: Optional[Path] = _CONFIG, set_: Optional[List[str]] = _SET):
    """Per stage: objects done, failed and pending, and unmerged chunks."""
    from .pipeline.status import status as get_status

    if not out.is_dir():
        _fail(f"no output folder at {out}")
    recipe = _stored_recipe(out, config, set_)
    t = Table(box=None, header_style="bold")
    for c in ("stage", "table", "done", "failed", "pending", "unmerged chunks", "note"):
        t.add_column(c, justify="left" if c in ("stage", "table", "note") else "right")
    for s in get_status(out, recipe):
        note = "stored rows use other parameters" if s.stale else ("" if s.param_hash else "not run")
        t.add_row(s.stage, s.table, str(s.done), str(s.failed), str(s.pending), str(s.unmerged_chunks), note)
    out_console.print(t)


@app.command()
def validate(out: Path = _OUT):
    """Check schemas, checksums, row counts and object ids; exit 1 on any problem."""
    from .pipeline.validate import validate as do_validate

    if not out.is_dir():
        _fail(f"no output folder at {out}")
    problems = do_validate(out)
    for p in problems:
        out_console.print(f"[red]✗[/] {p}", highlight=False)
    if problems:
        out_console.print(f"{len(problems)} problem(s) in {out}")
        raise typer.Exit(1)
    out_console.print(f"[green]✓[/] {out} is valid")


@app.command()
def finalize(out: Path = _OUT, config: Optional[Path] = _CONFIG, set_: Optional[List[str]] = _SET,
             wait: bool = typer.Option(True, help="wait if another task is finalizing")):
    """Merge chunk files into shards and write the realized data_manifest.yaml."""
    from .pipeline.finalize import finalize as do_finalize
    from .pipeline.logs import log_to
    from .pipeline.plan import make_plan
    from .pipeline.store import Store
    from .sources import SourceError, resolve

    if not out.is_dir():
        _fail(f"no output folder at {out}")
    recipe = _stored_recipe(out, config, set_)
    log_to(out, "finalize")
    try:
        source = resolve(recipe.source)
    except SourceError:
        source = None
    ok = do_finalize(Store(out), recipe, make_plan(recipe), source, wait=wait)
    out_console.print("finalized" if ok else "another task is finalizing")


@app.command()
def errors(out: Path = _OUT, stage_name: Optional[str] = typer.Option(None, "--stage", help="only this stage"),
           limit: int = typer.Option(50, help="rows to show")):
    """Show the errors table: which objects failed, where, and why."""
    from .dataset import open_dataset

    ds = open_dataset(out)
    if "errors" not in ds:
        out_console.print("no errors")
        return
    rows = ds.to_table("errors").to_pylist()
    rows = [r for r in rows if not stage_name or r["stage"] == stage_name]
    t = Table(box=None, header_style="bold")
    for c in ("stage", "object_id", "error", "message"):
        t.add_column(c, overflow="fold")
    for r in rows[:limit]:
        t.add_row(r["stage"], r["object_id"], r["error"], r["message"])
    out_console.print(t)
    out_console.print(f"{len(rows)} error row(s)")


def schema_markdown() -> str:
    """Every table's columns as Markdown (the README's table reference is made from this)."""
    from .schemas import TABLES
    from .schemas.arrow import leaf_type, shape_of

    out = []
    for name, s in TABLES.items():
        out += [f"### `{name}` (schema v{s.version}, key: {', '.join(s.key)})", "", s.doc, ""]
        if s.notes:
            out += [s.notes, ""]
        out += ["| column | shape | unit | meaning |", "|---|---|---|---|"]
        for c in s.columns:
            shape = "×".join("n" if d is None else str(d) for d in shape_of(c.type)) or "scalar"
            doc = c.doc.replace("|", "\\|")
            out.append(f"| `{c.name}` | {shape} {leaf_type(c.type)} | {c.unit} | {doc} |")
        out.append("")
    return "\n".join(out)


@app.command()
def schema(table: Optional[str] = typer.Argument(None, help="table name (default: list them)"),
           markdown: bool = typer.Option(False, "--markdown", help="every table as Markdown")):
    """Print a table's columns with shapes, units and docs."""
    from .schemas import TABLES
    from .schemas.arrow import shape_of

    if markdown:
        print(schema_markdown())
        return
    if table is None:
        for name, s in TABLES.items():
            out_console.print(f"[bold]{name}[/] (v{s.version}): {s.doc}", highlight=False)
        return
    if table not in TABLES:
        _fail(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    s = TABLES[table]
    out_console.print(f"[bold]{s.name}[/] v{s.version}: {s.doc}", highlight=False)
    if s.notes:
        out_console.print(s.notes, highlight=False)
    t = Table(box=None, header_style="bold")
    for c in ("column", "type", "shape", "unit", "doc"):
        t.add_column(c, overflow="fold")
    for c in s.columns:
        shape = "x".join("n" if d is None else str(d) for d in shape_of(c.type))
        t.add_row(c.name, str(c.type).replace("fixed_size_list", "fsl"), shape, c.unit, c.doc)
    out_console.print(t)


@app.command()
def show(object_id: str = typer.Argument(..., help="object id (see the objects table)"), out: Path = _OUT,
         to: Path = typer.Option(Path("show"), "--to", help="folder for the pictures"),
         top: int = typer.Option(20, help="grasps to draw, best rfc first")):
    """Write pictures of one object: its grasps coloured by rfc, and a contact sheet of its renders."""
    from .dataset import open_dataset

    ds = open_dataset(out)
    to.mkdir(parents=True, exist_ok=True)
    made = []
    if "meshes" in ds and "grasps" in ds:
        mesh = ds.rows("meshes", object_id)
        grasps = ds.to_table("grasps", filter=__import__("pyarrow.dataset").dataset.field("object_id") == object_id)
        if mesh:
            from .viz.grasps import draw_grasps

            path = to / f"{object_id}-grasps.png"
            draw_grasps(mesh[0]["vertices"], mesh[0]["faces"], grasps, path, top=top)
            made.append(path)
    if "renders" in ds:
        rows = ds.rows("renders", object_id)
        if rows:
            from .render_io import contact_sheet

            path = to / f"{object_id}-views.png"
            contact_sheet(rows, path)
            made.append(path)
    if not made:
        _fail(f"nothing to show for {object_id!r} in {out} (no meshes+grasps or renders rows for it)")
    for p in made:
        out_console.print(str(p))


@app.command()
def report(out: Path = _OUT, to: Path = typer.Option(Path("report"), "--to", help="folder for the PNGs")):
    """Print what the analytic scores are worth against the grasp_sim trials, and write the
    calibration curve and the outcome histogram as PNGs."""
    from .viz import calibration as C

    try:
        rep = C.calibration_report(C.load(out))
    except (FileNotFoundError, ValueError) as e:
        _fail(str(e))
    out_console.print(C.format_report(rep), highlight=False, markup=False)
    to.mkdir(parents=True, exist_ok=True)
    for p in (C.draw_calibration(rep, to / "calibration.png"), C.draw_outcomes(rep, to / "outcomes.png")):
        out_console.print(str(p))


@app.command()
def recipe(config: Optional[Path] = _CONFIG, set_: Optional[List[str]] = _SET):
    """Print the fully resolved recipe, every default included."""
    import yaml

    r = _recipe(config, set_)
    out_console.print(yaml.safe_dump(r.model_dump(mode="json"), sort_keys=False), highlight=False)


def _train_call(fn_name: str, *args, **kw):
    import deformgrasp.train as T

    try:
        return getattr(T, fn_name)(*args, **kw)
    except T.TorchMissing as e:
        _fail(str(e))
    except FileNotFoundError as e:
        _fail(str(e))


@app.command()
def train(dataset: Path = typer.Argument(Path("dataset"), help="a deformgrasp output folder"),
          out: Path = typer.Argument(Path("runs/transfer"), help="folder for the checkpoint"),
          config: Optional[Path] = typer.Option(None, "--config", help="training config YAML (defaults in deformgrasp/train/config.py)")):
    """Train template retrieval and DeformNet on a dataset's renders, voxels and points (needs the train extra: pip install deformgrasp\\[train])."""
    ckpt = _train_call("train", dataset, out, str(config) if config else None)
    out_console.print(f"checkpoint: {ckpt}")


@app.command()
def transfer(checkpoint: Path = typer.Argument(..., help="checkpoint written by `deformgrasp train`"),
             dataset: Path = typer.Argument(Path("dataset"), help="the dataset with the templates"),
             query: str = typer.Argument(..., help="an object id of the dataset, or an image file"),
             save: Optional[Path] = typer.Option(None, "--save", help="write the transferred grasps as Parquet")):
    """Transfer a retrieved template's grasps onto a novel object (an object id or an image)."""
    import pyarrow.parquet as pq

    table = _train_call("transfer", checkpoint, dataset, query)
    if save:
        pq.write_table(table, save)
        out_console.print(f"wrote {table.num_rows} grasps to {save}")
    else:
        out_console.print(table.to_pandas().head(20).to_string())


@app.command()
def evaluate(checkpoint: Path = typer.Argument(..., help="checkpoint written by `deformgrasp train`"),
             dataset: Path = typer.Argument(Path("dataset"), help="the dataset (its test split is used)"),
             out: Path = typer.Argument(Path("runs/evaluate"), help="folder for results.md, results.parquet, plots"),
             set_: Optional[List[str]] = typer.Option(None, "--set", help="KEY=VALUE (YAML value) replacing a "
                                                      "test-time setting of the checkpoint's config, e.g. "
                                                      "--set silhouette_refine=false; repeatable")):
    """Table 1 of the paper on the test split: generated vs deformed vs rigid-only grasps, and semantic retention."""
    import yaml

    overrides = {}
    for kv in set_ or []:
        if "=" not in kv:
            _fail(f"--set wants KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        overrides[k.strip()] = yaml.safe_load(v)
    try:
        res = _train_call("evaluate", checkpoint, dataset, out, overrides=overrides or None)
    except ValueError as e:
        _fail(str(e))
    md = Path(out) / "results.md"
    out_console.print(md.read_text() if md.is_file() else res, highlight=False)


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    app()
