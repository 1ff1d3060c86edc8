"""The grasp-transfer commands: `train`, `transfer`, `evaluate`, `aggregate` (they need the train extra: torch).

`deformgrasp.train` imports torch only when one of these runs, so the other commands work
without it, and a missing torch is one line saying what to install.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import pyarrow.parquet as pq
import typer
import yaml
from rich.markup import escape

from .. import train as T
from .console import app, fail, out_console


def _call(fn_name: str, *args, **kw):
    try:
        return getattr(T, fn_name)(*args, **kw)
    except (T.TorchMissing, FileNotFoundError) as e:
        fail(str(e))


def _settings(set_: Optional[List[str]]) -> dict:
    """--set KEY=VALUE items as a dict (values read as YAML)."""
    out = {}
    for kv in set_ or []:
        if "=" not in kv:
            fail(f"--set wants KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


@app.command()
def train(dataset: Path = typer.Argument(Path("dataset"), help="a deformgrasp output folder"),
          out: Path = typer.Argument(Path("runs/transfer"), help="folder for the checkpoint"),
          config: Optional[Path] = typer.Option(None, "--config", help="training config YAML (defaults in "
                                                "deformgrasp/train/config.py)"),
          set_: Optional[List[str]] = typer.Option(None, "--set", help="KEY=VALUE (YAML value) replacing a training "
                                                   "setting, e.g. --set templates_per_family=4 --set seed=1; repeatable"),
          retrieval: Optional[Path] = typer.Option(None, "--retrieval", help="take the retrieval embedding of this "
                                                   "checkpoint instead of training one (same dataset; it does not "
                                                   "depend on the library size or DeformNet's head)")):
    """Train template retrieval and DeformNet on a dataset's renders, voxels and points (needs the train extra:
    pip install deformgrasp\\[train])."""
    cfg = yaml.safe_load(config.read_text()) if config else {}
    cfg = {**((cfg or {}).get("train", cfg) or {}), **_settings(set_)}
    try:
        ckpt = _call("train", dataset, out, cfg or None, retrieval=retrieval)
    except ValueError as e:
        fail(str(e))
    out_console.print(f"checkpoint: {escape(str(ckpt))}")


@app.command()
def transfer(checkpoint: Path = typer.Argument(..., help="checkpoint written by `deformgrasp train`"),
             dataset: Path = typer.Argument(Path("dataset"), help="the dataset with the templates"),
             query: str = typer.Argument(..., help="an object id of the dataset, or an image file"),
             save: Optional[Path] = typer.Option(None, "--save", help="write the transferred grasps as Parquet")):
    """Transfer a retrieved template's grasps onto a novel object (an object id or an image)."""
    table = _call("transfer", checkpoint, dataset, query)
    if save:
        pq.write_table(table, save)
        out_console.print(f"wrote {table.num_rows} grasps to {escape(str(save))}")
    else:
        out_console.print(table.to_pandas().head(20).to_string())


@app.command()
def evaluate(checkpoint: Path = typer.Argument(..., help="checkpoint written by `deformgrasp train`"),
             dataset: Path = typer.Argument(Path("dataset"), help="the dataset (its test split is used)"),
             out: Path = typer.Argument(Path("runs/evaluate"), help="folder for results.md, results.parquet, plots"),
             set_: Optional[List[str]] = typer.Option(None, "--set", help="KEY=VALUE (YAML value) replacing a "
                                                      "test-time setting of the checkpoint's config, e.g. "
                                                      "--set silhouette_refine=false; repeatable"),
             sim: bool = typer.Option(False, "--sim", help="also try the first 1 and 5 grasps of every pool in "
                                      "pybullet, as the grasp_sim stage does (needs the dataset's collision table)")):
    """Table 1 of the paper on the test split: generated grasps and every transfer variant, paired differences,
    per family; writes results.md, results.parquet, tables/*.parquet, rfc_hist.png and panels/*.png."""
    overrides = _settings(set_)
    try:
        res = _call("evaluate", checkpoint, dataset, out, overrides=overrides or None, sim=sim)
    except ValueError as e:
        fail(str(e))
    md = Path(out) / "results.md"
    out_console.print(md.read_text() if md.is_file() else res, highlight=False)


@app.command()
def aggregate(evals: List[Path] = typer.Argument(..., help="evaluate output folders (seeds, library sizes, heads)"),
              out: Path = typer.Option(Path("runs/aggregate"), "--out", help="folder for aggregate.md and Parquet")):
    """Combine evaluations over training seeds: mean, spread across seeds and standard errors of every paired
    comparison, per library size and head (the data-efficiency curve)."""
    try:
        _call("aggregate", evals, out)
    except ValueError as e:
        fail(str(e))
    out_console.print((Path(out) / "aggregate.md").read_text(), highlight=False)
