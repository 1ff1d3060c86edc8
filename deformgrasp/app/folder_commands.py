"""Commands about an output folder: `status`, `validate`, `finalize`, `errors`."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ..pipeline.damage import quarantine, read_fully
from ..pipeline.finalize import finalize as do_finalize
from ..pipeline.logs import log_to
from ..pipeline.plan import RunRefused, make_plan
from ..pipeline.status import folder_notes
from ..pipeline.status import status as get_status
from ..pipeline.store import DamagedFile, Store
from ..pipeline.validate import validate as do_validate
from ..reader import open_dataset
from ..sources import SourceError
from .console import app, console, fail, need_folder, out_console, stored_recipe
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
    job = job_of(recipe)
    notes, damaged = folder_notes(out, job)
    for s in get_status(out, job, damaged):
        note = "stored rows use other parameters" if s.stale else ("" if s.param_hash else "not run")
        t.add_row(s.stage, s.table, str(s.done), str(s.failed), str(s.pending), str(s.unmerged_chunks), note)
    out_console.print(t)
    for n in notes:
        out_console.print(f"[yellow]![/] {escape(n)}", highlight=False, soft_wrap=True)


@app.command()
def validate(out: Path = OUT):
    """Check schemas, checksums, row counts and object ids; exit 1 on any problem."""
    need_folder(out)
    problems = do_validate(out)
    for p in problems:
        out_console.print(f"[red]✗[/] {escape(p)}", highlight=False, soft_wrap=True)
    if problems:
        out_console.print(f"{len(problems)} problem(s) in {escape(str(out))}")
        raise typer.Exit(1)
    out_console.print(f"[green]✓[/] {escape(str(out))} is valid")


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
    store, plans = Store(out), make_plan(job)
    moved = []
    # A file that does not read is set aside (never deleted) and the merge goes on without it; its
    # rows are gone from the manifest until a run recomputes them, and we say so.
    for _ in range(100):
        try:
            ok = do_finalize(store, job, plans, wait=wait)
            break
        except RunRefused as e:
            fail(str(e))
        except DamagedFile as e:
            m = quarantine(store, e)
            if m is not None:  # else another task moved it first
                moved.append(m)
    else:
        fail(f"finalize found damaged files without end in {out}; see the log", 1)
    for m in moved:
        console.print(escape(f"set aside: {m.path} was damaged ({m.reason}): moved to {m.moved_to}; rerun the run "
                      f"command to recompute the rows it held"), highlight=False, soft_wrap=True)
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
    for f in ds.files("errors"):  # name a file that does not read, instead of a traceback
        try:
            read_fully(Path(f))
        except DamagedFile as e:
            fail(f"{e}; rerun the run command: it moves the file to .deformgrasp/quarantine and tries "
                 f"the objects that failed again", 1)
    rows = ds.to_table("errors").to_pylist()
    rows = [r for r in rows if not stage_name or r["stage"] == stage_name]
    t = Table(box=None, header_style="bold")
    for c in ("stage", "object_id", "error", "message"):
        t.add_column(c, overflow="fold")
    for r in rows[:limit]:
        t.add_row(r["stage"], r["object_id"], r["error"], r["message"])
    out_console.print(t)
    out_console.print(f"{len(rows)} error row(s)")
