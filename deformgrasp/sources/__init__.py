"""Where objects come from: the bundled pybullet objects, ShapeNetCore v1/v2, or a folder of meshes.

Owns: turning a `--source` spec into a root folder and a list of candidates
(object_id, category, synset, source, source_path, source_scale). Does not open meshes;
the ingest stage does that per object, so one bad file costs one errors row.
"""
from __future__ import annotations

from pathlib import Path

from . import bundled, directory, parametric, shapenet
from .base import MESH_SUFFIXES, Source, SourceError, refusal, slug

__all__ = ["MESH_SUFFIXES", "Source", "SourceError", "refusal", "slug", "resolve", "candidates", "canonical_categories",
           "select_categories"]


def resolve(spec: str) -> Source:
    """`bundled`, `shapenet:PATH`, `dir:PATH`, or a plain PATH (ShapeNet if it looks like one)."""
    if spec == "bundled":
        return Source("bundled", bundled.data_root())
    kind, _, rest = spec.partition(":")
    if kind == "parametric":  # generated families with part labels, cached on first use

        try:
            return Source("parametric", parametric.ensure(rest))
        except ValueError as e:
            raise SourceError(str(e)) from None
    if kind in ("shapenet", "dir") and rest:
        path = Path(rest).expanduser()
    else:
        kind, path = "", Path(spec).expanduser()
    if not path.exists():
        raise SourceError(f"source folder does not exist: {path}")
    if not path.is_dir():
        raise SourceError(f"source is not a folder: {path}")
    if not kind:
        kind = "shapenet" if shapenet.looks_like_shapenet(path) else "dir"
    return Source(kind, path.resolve())


def candidates(source: Source) -> list[dict]:
    lister = {"bundled": bundled.candidates, "shapenet": shapenet.candidates, "dir": directory.candidates,
              "parametric": parametric.candidates}[source.kind]
    found = lister(source.root)
    if not found:
        raise SourceError(f"no meshes found in {source.kind} source {source.root}"
                          + (" (expected <synset>/<model_id>/model.obj or .../models/model_normalized.obj)"
                             if source.kind == "shapenet" else f" (looked for {', '.join(MESH_SUFFIXES)})"))
    ids = [c["object_id"] for c in found]
    if len(set(ids)) != len(ids):
        raise SourceError(f"two source files map to the same object id in {source.root}")
    return sorted(found, key=lambda c: c["object_id"])


def _names(c: dict) -> set[str]:
    return {c["category"], *c.get("aliases", ()), *([c["synset"]] if c["synset"] else [])}


def canonical_categories(found: list[dict], wanted: list[str]) -> list[str]:
    """The category names meant by `wanted` (names, aliases or synset ids); unknown ones are an error."""
    out = []
    for w in wanted:
        hits = sorted({c["category"] for c in found if w in _names(c)})
        if not hits:
            names = sorted({c["category"] for c in found})
            shown = ", ".join(names[:30]) + (" …" if len(names) > 30 else "")
            raise SourceError(f"unknown category {w!r}; this source has: {shown}")
        out += [h for h in hits if h not in out]
    return out


def select_categories(found: list[dict], wanted: list[str]) -> list[dict]:
    """Keep candidates whose category, alias or synset id is in `wanted`."""
    if not wanted:
        return found
    keep = set(canonical_categories(found, wanted))
    return [c for c in found if c["category"] in keep]
