"""What every source shares: the `Source` record, its error, the mesh suffixes and the id slug rule."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")


class SourceError(ValueError):
    """The source spec or folder is unusable; the message names it."""


@dataclass(frozen=True)
class Source:
    kind: str  # bundled | shapenet | dir
    root: Path

    @property
    def spec(self) -> str:
        return "bundled" if self.kind == "bundled" else f"{self.kind}:{self.root}"


MAX_SLUG = 96  # characters of a name kept in an id: ids are file names (markers, pictures), under 255 bytes


def slug(text: str) -> str:
    """A file-name-safe form of a relative path: '/' becomes '-', anything odd becomes '_', at most
    MAX_SLUG characters (callers add a hash of the full text where names may collide)."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", text.replace("\\", "/").replace("/", "-"))
    return s.strip("-_.")[:MAX_SLUG].strip("-_.") or "object"
