"""Commands that explain: `stages`, `schema`, `recipe`, `show` (pictures of one object), `report` (scores vs physics)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import pyarrow.dataset as pads
import typer
from rich.table import Table

from ..reader import open_dataset
from ..schemas import TABLES
from ..schemas.docs import schema_markdown, shape_text
from ..stages import REGISTRY
from ..viz import calibration
from ..viz.grasps import draw_grasps
from ..viz.views import contact_sheet
from .console import app, cannot_write, fail, need_folder, out_console, recipe_or_fail
from .recipe import recipe_yaml

CONFIG = typer.Option(None, "--config", help="recipe file (default: the built-in recipe)")
SET = typer.Option(None, "--set", help="override a recipe value: stage.param=value or key=value (repeatable)")


@app.command()
def stages():
    """List the stages in run order, with the tables they read and write."""
    t = Table(box=None, header_style="bold")
    for c in ("stage", "reads", "writes", "what it does"):
        t.add_column(c)
    for s in REGISTRY:
        t.add_row(s.name, ", ".join(s.reads) or "(source)", s.table, s.doc)
    out_console.print(t)


@app.command()
def schema(table: Optional[str] = typer.Argument(None, help="table name (default: list them)"),
           markdown: bool = typer.Option(False, "--markdown", help="every table as Markdown (docs/tables.md)")):
    """Print a table's columns with shapes, units and docs."""
    if markdown:
        print(schema_markdown(TABLES))
        return
    if table is None:
        for name, s in TABLES.items():
            out_console.print(f"[bold]{name}[/] (v{s.version}): {s.doc}", highlight=False)
        return
    if table not in TABLES:
        fail(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    s = TABLES[table]
    out_console.print(f"[bold]{s.name}[/] v{s.version}: {s.doc}", highlight=False)
    if s.notes:
        out_console.print(s.notes, highlight=False)
    t = Table(box=None, header_style="bold")
    for c in ("column", "type", "shape", "unit", "doc"):
        t.add_column(c, overflow="fold")
    for c in s.columns:
        t.add_row(c.name, str(c.type).replace("fixed_size_list", "fsl"), shape_text(c.type, "x"), c.unit, c.doc)
    out_console.print(t)


@app.command()
def recipe(config: Optional[Path] = CONFIG, set_: Optional[List[str]] = SET,
           out: Optional[Path] = typer.Option(None, "--out", "-o", help="write it to this file (for editing, "
                                              "then --config FILE) instead of printing it")):
    """The fully resolved recipe, every default included, with each key's meaning as a comment."""
    text = recipe_yaml(recipe_or_fail(config, set_))
    if out is None:
        print(text, end="")
        return
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    except OSError as e:
        cannot_write(out, e)
    out_console.print(f"wrote {out}")


@app.command()
def show(object_id: str = typer.Argument(..., help="object id (see the objects table)"),
         out: Path = typer.Option(Path("dataset"), "--out", "-o", help="output folder"),
         to: Path = typer.Option(Path("show"), "--to", help="folder for the pictures"),
         top: int = typer.Option(20, help="grasps to draw, best rfc first")):
    """Write pictures of one object: its grasps coloured by rfc, and a contact sheet of its renders."""
    need_folder(out)
    ds = open_dataset(out)
    try:
        to.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        cannot_write(to, e)
    made = []
    if "meshes" in ds and "grasps" in ds:
        mesh = ds.rows("meshes", object_id)
        grasps = ds.to_table("grasps", filter=pads.field("object_id") == object_id)
        if mesh:
            path = to / f"{object_id}-grasps.png"
            draw_grasps(mesh[0]["vertices"], mesh[0]["faces"], grasps, path, top=top)
            made.append(path)
    if "renders" in ds:
        rows = ds.rows("renders", object_id)
        if rows:
            path = to / f"{object_id}-views.png"
            contact_sheet(rows, path)
            made.append(path)
    if not made:
        fail(f"nothing to show for {object_id!r} in {out} (no meshes+grasps or renders rows for it)")
    for p in made:
        out_console.print(str(p))


@app.command()
def report(out: Path = typer.Option(Path("dataset"), "--out", "-o", help="output folder"),
           to: Path = typer.Option(Path("report"), "--to", help="folder for the PNGs")):
    """What the analytic scores are worth against the grasp_sim trials: success per rfc bin, ROC AUC,
    top-1/5/10 success, by collision_free; writes the calibration curve and the outcome histogram."""
    try:
        rep = calibration.calibration_report(calibration.load(out))
    except (FileNotFoundError, ValueError, KeyError) as e:
        fail(str(e).strip("'\""))
    out_console.print(calibration.format_report(rep), highlight=False, markup=False)
    try:
        to.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        cannot_write(to, e)
    for p in (calibration.draw_calibration(rep, to / "calibration.png"),
              calibration.draw_outcomes(rep, to / "outcomes.png")):
        out_console.print(str(p))
