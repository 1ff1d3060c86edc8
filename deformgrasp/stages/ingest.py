"""`ingest`: list the source's objects and record each in the `objects` table.

Per object it hashes the file and loads it once, so an unreadable, empty or corrupt
mesh is an errors row here and never reaches a geometry stage. The split is fixed by a
hash of (recipe seed, object id) against the recipe's ratios, so adding objects never
moves an existing one to another split.
"""
from __future__ import annotations

import os

from pydantic import Field

from ..core.hashing import file_sha256, unit_interval
from ..meshio.geometry import load_mesh
from ..sources import candidates, refusal, resolve, select_categories
from .base import BadInput, ObjectInput, Params, Stage


class IngestParams(Params):
    max_file_mb: float = Field(512, gt=0, description="larger source files are refused with an errors row")


def split_of(object_id: str, seed: int, splits) -> str:
    u = unit_interval("split", seed, object_id)
    if u < splits.train:
        return "train"
    return "val" if u < splits.train + splits.val else "test"


def enumerate_objects(recipe) -> list[dict]:
    """The source's candidate objects with their splits (recipe: its source, categories, seed, splits)."""
    found = select_categories(candidates(resolve(recipe.source)), list(recipe.categories))
    for c in found:
        c["split"] = split_of(c["object_id"], recipe.seed, recipe.splits)
    return found


def ingest(obj: ObjectInput, params: IngestParams) -> list[dict]:
    rel = obj.object["source_path"]
    try:
        rel.encode("utf-8")
    except UnicodeEncodeError:  # a file name of bytes that are not UTF-8: Parquet strings cannot hold it
        raise BadInput(f"file name {ascii(rel)} is not valid UTF-8; rename the file") from None
    path = obj.source_file
    why = refusal(path, obj.source_root)
    if why:
        raise BadInput(why)
    if not path.is_file():
        raise BadInput(f"source file missing: {obj.object['source_path']}")
    size_mb = os.path.getsize(path) / 2**20
    if size_mb == 0:
        raise BadInput(f"{path.name} is an empty file")
    if size_mb > params.max_file_mb:
        raise BadInput(f"{path.name} is {size_mb:.0f} MB, over ingest.max_file_mb={params.max_file_mb:g}")
    mesh = load_mesh(path)
    o = obj.object
    return [dict(object_id=o["object_id"], category=o["category"], synset=o["synset"], source=o["source"],
                 source_path=o["source_path"], source_sha256=file_sha256(path), split=o["split"],
                 source_scale=float(o.get("source_scale", 1.0)), num_vertices=len(mesh.vertices),
                 num_faces=len(mesh.faces), bounds=mesh.bounds.astype(float).tolist())]


# v2: glTF bounds are Z-up (meshio.geometry.z_up); links, pipes, devices, compressed files and archives
#     are listed and refused by name (sources.refusal).
STAGE = Stage(name="ingest", table="objects", reads=(), params=IngestParams, process=ingest, version=2,
              enumerate=enumerate_objects, recipe_keys=("source", "splits"),
              doc="list the source's objects, hash and load each file, assign splits")
