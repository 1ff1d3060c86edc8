"""Any folder of mesh files (obj, stl, ply, off, glb/gltf), searched recursively.

Every name that a mesh could hide behind is listed, whatever the file is: links (dangling, or
leading outside the root), pipes, devices, compressed meshes (x.obj.gz) and archives (x.zip), so
that ingest refuses each by name (`base.refusal`) and the run counts it, instead of skipping it
unseen. A folder named like a mesh and hidden paths (.git, .DS_Store) are not listed.

The category is the parent folder relative to the root (`uncategorized` at the top).
The id is a slug of the relative path plus a short hash of it, so two paths that slug
alike still get different ids.
"""
from __future__ import annotations

from pathlib import Path

from ..core.hashing import digest
from .base import listed, slug


def candidates(root: Path) -> list[dict]:
    out = []
    for f in sorted(root.rglob("*")):
        if not listed(f.name) or any(p.startswith(".") for p in f.relative_to(root).parts):
            continue
        if f.is_dir() and not f.is_symlink():  # stat only: a pipe is never opened here
            continue
        rel = f.relative_to(root).as_posix()
        parent = f.parent.relative_to(root).as_posix()
        out.append(dict(object_id=f"dir-{slug(rel.rsplit('.', 1)[0])}-{digest(rel, n=6)}",
                        category="uncategorized" if parent == "." else slug(parent), synset="", source="dir",
                        source_path=rel, source_scale=1.0))
    return out
