"""What every command shares: the typer app, the two consoles, one-line failures, recipes, progress bars.

Exit status (all commands): 0 when the command completed (objects that failed are errors rows,
and the summary counts them; --strict exits 1 when any failed); 1 on --fail-fast stops and
unexpected failures; 2 on input the command itself cannot run with (a recipe error, a missing
source, an output folder made another way), always as one line naming the thing.
"""
from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from .recipe import RecipeError, load_recipe, recipe_model

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Staged, resumable dataset generation for grasp transfer by shape deformation.")
console = Console(stderr=True)
out_console = Console()


def fail(msg: str, code: int = 2):
    # msg is plain text: rich would read its brackets (a key `stages[grasps]`, a folder `ds[old]`,
    # the recipe's `[and 1 more]`) as markup tags and drop them
    console.print(f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def recipe_or_fail(config, sets, **top):
    try:
        return load_recipe(config, sets, **top)
    except RecipeError as e:
        fail(str(e))


def stored_recipe(out: Path, config, sets):
    """The recipe an output folder was made with, unless the user names one."""
    f = out / ".deformgrasp" / "recipe.json"
    if config is None and not sets and f.is_file():
        try:
            return recipe_model().model_validate(json.loads(f.read_text()))
        except ValueError as e:  # a broken run-state file: the realized manifest records the recipe too
            recipe = _manifest_recipe(out)
            if recipe is None:
                fail(f"{f} is unreadable ({type(e).__name__}) and {out / 'data_manifest.yaml'} holds no readable "
                     f"recipe; pass --config with the recipe the folder was made with")
            return recipe
    return recipe_or_fail(config, sets)


def _manifest_recipe(out: Path):
    from ..pipeline.manifest import ManifestError, read_manifest

    try:
        return recipe_model().model_validate(read_manifest(out / "data_manifest.yaml")["recipe"])
    except (OSError, KeyError, ValueError, ManifestError):
        return None


def need_folder(out: Path) -> None:
    if not out.is_dir():
        fail(f"no output folder at {out}" if not out.exists() else f"{out} is not a folder")


def cannot_write(path: Path, e: OSError):
    """One line for an output place the command cannot write (read-only, a file where a folder goes...)."""
    fail(f"cannot write to {path}: {e.strerror or e}" + (f" ({e.filename})" if e.filename and str(e.filename) != str(path) else ""))


class Bars:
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
