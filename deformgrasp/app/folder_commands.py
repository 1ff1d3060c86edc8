"""Commands about an output folder: `status`, `validate`, `finalize`, `errors`."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from ..pipeline.finalize import finalize as do_finalize
from ..pipeline.logs import log_to
from ..pipeline.plan import make_plan
from ..pipeline.status import status as get_status
from ..pipeline.store import Store
from ..pipeline.validate import validate as do_validate
from ..reader import open_dataset
from ..sources import SourceError
from .console import app, need_folder, out_console, stored_recipe
from .wiring import job_of, resolve_source

OUT = typer.Option(Path("dataset"), "--out", "-o", help="output folder")
CONFIG = typer.Option(None, "--config", help="recipe file (default: the one the folder was made with)")
SET = typer.Option(None, "--set", help="override a recipe value: stage.param=value or key=value (repeatable)")


@app.command()
def status(out: Path = OUT, config: Optional[Path] = CONFIG, set_: Optional[List[str]] = SET):
    """Per stage: objects done, failed and pending, and unmerged chunks."""
    need_folder(out)
    recipe = stored_recipe(out, config, set_)
    t = Table(box=None, header_style="bold")
    for c in ("stage", "table", "done", "failed", "pending", "unmerged chunks", "note"):
        t.add_column(c, justify="left" if c in ("stage", "table", "note") else "right")
    for s in get_status(out, job_of(recipe)):
        note = "stored rows use other parameters" if s.stale else ("" if s.param_hash else "not run")
        t.add_row(s.stage, s.table, str(s.done), str(s.failed), str(s.pending), str(s.unmerged_chunks), note)
    out_console.print(t)


@app.command()
def validate(out: Path = OUT):
    """Check schemas, checksums, row counts and object ids; exit 1 on any problem."""
    need_folder(out)
    problems = do_validate(out)
    for p in problems:
        out_console.print(f"[red]✗[/] {p}", highlight=False)
    if problems:
        out_console.print(f"{len(problems)} problem(s) in {out}")
        raise typer.Exit(1)
    out_console.print(f"[green]✓[/] {out} is valid")


@app.command()
def finalize(out: Path = OUT, config: Optional[Path] = CONFIG, set_: Optional[List[str]] = SET,
             wait: bool = typer.Option(True, help="wait if another task is finalizing")):
    """Merge chunk files into shards and write the realized data_manifest.yaml."""
    need_folder(out)
    recipe = stored_recipe(out, config, set_)
    log_to(out, "finalize")
    try:
        source = resolve_source(recipe)
    except SourceError:  # a folder moved since: the manifest records the spec without its root
        source = None
    job = job_of(recipe, source)
    ok = do_finalize(Store(out), job, make_plan(job), wait=wait)
    out_console.print("finalized" if ok else "another task is finalizing")


@app.command()
def errors(out: Path = OUT, stage_name: Optional[str] = typer.Option(None, "--stage", help="only this stage"),
           limit: int = typer.Option(50, help="rows to show")):
    """Show the errors table: which objects failed, where, and why."""
    need_folder(out)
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
