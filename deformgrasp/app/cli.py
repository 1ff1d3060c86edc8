"""The `deformgrasp` command line (typer). Every command has --help; `console` states the exit codes.

The commands live in modules by what they are about; importing them registers them on `app`:
`run_commands` (run, stage), `folder_commands` (status, validate, finalize, errors),
`inspect_commands` (stages, schema, recipe, show), `exchange_commands` (export, import-grasps),
`train_commands` (train, transfer, evaluate).
"""
from __future__ import annotations

# Imported for their effect, in the order `deformgrasp --help` lists the commands.
from . import (
    exchange_commands,  # noqa: F401
    folder_commands,  # noqa: F401
    inspect_commands,  # noqa: F401
    run_commands,  # noqa: F401,I001
    train_commands,  # noqa: F401
)
from .console import app

__all__ = ["app", "main"]


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    app()
