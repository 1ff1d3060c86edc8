"""The dataset card, OUT/README.md: the Hub's `configs` (one per table, one data_files entry per split)
so `datasets.load_dataset(OUT, "grasps", split="test")` works with no deformgrasp code, then a body.

The engine writes the front matter, which follows its file names; the body (what the dataset is,
its columns, pictures) comes from the job's `card` function, which the app layer provides.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import yaml

from .store import HUB_SPLITS, Store, part_split

CardBody = Callable[[Path, dict], str]  # (output folder, realized manifest) -> Markdown


def configs(tables: dict[str, dict]) -> list[dict]:
    """The card's `configs`: per table, its splits' shard patterns, train first."""
    order = {s: i for i, s in enumerate(HUB_SPLITS.values())}  # train, validation, test
    out = []
    for name, desc in tables.items():
        splits = sorted({part_split(Path(f["path"])) for f in desc["files"]} - {None}, key=lambda s: order.get(s, 9))
        if splits:
            out.append({"config_name": name,
                        "data_files": [{"split": s, "path": f"{name}/{s}-*.parquet"} for s in splits]})
    return out


def dataset_card(store: Store, manifest: dict, body: CardBody | None) -> str:
    front = {"configs": configs(manifest["tables"]), "license": "other", "tags": ["robotics", "grasping", "3d"]}
    text = body(store.root, manifest) if body else _plain(manifest)
    return "---\n" + yaml.safe_dump(front, sort_keys=False, width=120) + "---\n\n" + text.rstrip() + "\n"


def _plain(manifest: dict) -> str:
    lines = ["# deformgrasp dataset", "", "Each folder is one table of Parquet shards, per split; "
             "`data_manifest.yaml` holds the recipe, row counts, checksums and versions.", ""]
    lines += [f"- `{t}`: {d['rows']} rows in {len(d['files'])} file(s)" for t, d in manifest["tables"].items()]
    return "\n".join(lines)
