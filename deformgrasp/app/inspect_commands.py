"""Commands that explain: `stages`, `schema`, `recipe`, `show` (pictures of one object), `report` (scores vs physics)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ..reader import open_dataset
from ..schemas import TABLES
from ..schemas.docs import schema_markdown, shape_text
from ..stages import REGISTRY
from ..viz import calibration, scores
from ..viz.views import contact_sheet
from .card import grasp_pictures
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
    out_console.print(f"wrote {escape(str(out))}")


@app.command()
def show(object_id: str = typer.Argument(..., help="object id (see the objects table)"),
         out: Path = typer.Option(Path("dataset"), "--out", "-o", help="output folder"),
         to: Path = typer.Option(Path("show"), "--to", help="folder for the pictures"),
         top: int = typer.Option(7, min=0, help="panels of the best grasps by score (quality, else rfc)"),
         failures: int = typer.Option(4, min=0, help="panels of grasps that did not hold in grasp_sim"),
         overview: int = typer.Option(10, min=0, help="grasps in the overview panel, spread out")):
    """Write pictures of one object: its grasps with the gripper at each pose, coloured by the
    grasp_sim outcome (a panel per grasp, and an overview), and a contact sheet of its renders."""
    if top + failures + overview == 0:
        fail("--top, --failures and --overview are all 0: there is no grasp panel to draw")
    need_folder(out)
    ds = open_dataset(out)
    try:
        to.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        cannot_write(to, e)
    made = [grasp_pictures(ds, object_id, to / f"{object_id}-grasps.png", top, failures, overview)]
    if "renders" in ds:
        rows = ds.rows("renders", object_id)
        if rows:
            made.append(contact_sheet(rows, to / f"{object_id}-views.png"))
    made = [p for p in made if p is not None]
    if not made:
        fail(f"nothing to show for {object_id!r} in {out} (no meshes+grasps or renders rows for it)")
    for p in made:
        out_console.print(str(p))


@app.command()
def report(out: Path = typer.Option(Path("dataset"), "--out", "-o", help="output folder"),
           to: Path = typer.Option(Path("report"), "--to", help="folder for the PNGs")):
    """What the analytic scores are worth against the grasp_sim trials: success per rfc bin, ROC AUC,
    top-1/5/10 success, by collision_free; writes the calibration curve and the outcome histogram.
    Then every score (rfc, the grasp_sim features, `quality` fitted on the train split) per split:
    ROC AUC with a bootstrap interval by object, Spearman against robust_success; the best
    score's calibration plot and quality.json (the fit's coefficients)."""
    try:
        rep = calibration.calibration_report(calibration.load(out))
    except (FileNotFoundError, ValueError, KeyError) as e:
        fail(str(e).strip("'\""))
    out_console.print(calibration.format_report(rep), highlight=False, markup=False)
    try:
        to.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        cannot_write(to, e)
    made = [calibration.draw_calibration(rep, to / "calibration.png"),
            calibration.draw_outcomes(rep, to / "outcomes.png")]
    # the grasp_sim features and `quality`, fitted on train (grasp_sim version 2 and later)
    try:
        srep = scores.scores_report(scores.load(out))
    except (FileNotFoundError, ValueError, KeyError) as e:
        out_console.print(f"no score table: {escape(str(e).strip(chr(39) + chr(34)))}", highlight=False,
                          markup=False)
    else:
        out_console.print(scores.format_scores(srep), highlight=False, markup=False)
        best = scores.best_score(srep)
        made += [scores.draw_score_calibration(srep, to / f"calibration_{best}.png", best),
                 scores.write_fit(srep, to / "quality.json", out)]
    for p in made:
        out_console.print(str(p))
