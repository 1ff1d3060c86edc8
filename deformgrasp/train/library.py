"""The template library: which shapes carry the grasps that transfer draws from.

Owns the `templates` split: `per_family` shapes of each category, drawn from the dataset's train
split by a hash of (seed, object id) (core.hashing.unit_interval, as the splits), so the draw is
fixed by the seed, does not depend on which other objects exist, and is nested (for one seed,
the 4-template library is the first 4 of the 8-template one). Retrieval and DeformNet may train on every train-split shape (they need renders
and geometry, not grasps); val and test objects are never templates and never trained on.
"""
from __future__ import annotations

from ..core.hashing import unit_interval


def template_ids(objects: dict, per_family: int, seed: int) -> list[str]:
    """Sorted ids of the library: per_family train-split objects per category (all when per_family is 0
    or a category has fewer)."""
    by_cat: dict[str, list[str]] = {}
    for oid, o in objects.items():
        if o.split == "train":
            by_cat.setdefault(o.category, []).append(oid)
    out = []
    for ids in by_cat.values():
        ranked = sorted(ids, key=lambda i: (unit_interval("templates", seed, i), i))
        out += ranked if per_family <= 0 else ranked[:per_family]
    return sorted(out)


def library_counts(objects: dict, ids: list[str]) -> dict[str, int]:
    """Templates per category."""
    out: dict[str, int] = {}
    for i in ids:
        out[objects[i].category] = out.get(objects[i].category, 0) + 1
    return dict(sorted(out.items()))
