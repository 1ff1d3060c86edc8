"""ShapeNetCore v1 (`<synset>/<id>/model.obj`) and v2 (`<synset>/<id>/models/model_normalized.obj`).

`taxonomy.json` (a list of {synsetId, name, ...}) gives category names: the first
comma-separated name is the category (`04074963` -> `remote_control`), and every name
of the list, like the synset id, filters (`--category remote`). Materials and textures are resolved by the stages that use them,
relative to the model folder and never outside the source root.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

from ..core.hashing import digest
from .base import slug

_SYNSET = re.compile(r"^\d{8}$")


def looks_like_shapenet(root: Path) -> bool:
    if (root / "taxonomy.json").is_file():
        return True
    return any(_SYNSET.match(p.name) for p in root.iterdir() if p.is_dir())


def taxonomy(root: Path) -> dict[str, str]:
    f = root / "taxonomy.json"
    if not f.is_file():
        return {}
    try:
        entries = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{f}: not valid JSON ({e})") from None
    names = {}
    for e in entries if isinstance(entries, list) else []:
        sid, name = e.get("synsetId"), e.get("name", "")
        if sid:
            names[sid] = [n.strip().replace(" ", "_") for n in name.split(",") if n.strip()] or [sid]
    return names


def _model_key(name: str) -> str:
    """A model folder's name as it appears in the id: as it is (ShapeNet's hex ids), or, for a name
    that is not file-name safe, its slug plus a hash of the name (so two such names never collide)."""
    return name if slug(name) == name else f"{slug(name)}-{digest(name, n=6)}"


def candidates(root: Path) -> list[dict]:
    names = taxonomy(root)
    out = []
    for syn in sorted(p for p in root.iterdir() if p.is_dir() and _SYNSET.match(p.name)):
        for model in sorted(p for p in syn.iterdir() if p.is_dir()):
            v2 = model / "models" / "model_normalized.obj"
            v1 = model / "model.obj"
            # lexists: a dangling or escaping link is listed, and ingest refuses it by name
            mesh = v2 if os.path.lexists(v2) else v1 if os.path.lexists(v1) else None
            if mesh is None:
                continue
            aliases = names.get(syn.name, [syn.name])
            out.append(dict(object_id=f"shapenet-{syn.name}-{_model_key(model.name)}", category=aliases[0], aliases=aliases,
                            synset=syn.name, source="shapenet", source_path=mesh.relative_to(root).as_posix(),
                            source_scale=1.0))
    return out
