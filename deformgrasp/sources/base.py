"""What every source shares: the `Source` record, its error, the mesh suffixes, the id slug rule, and
which listed paths are not mesh files to open (`refusal`)."""
from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
# Listed too, so that they are refused by name instead of skipped unseen: a compressed mesh (x.obj.gz)
# and an archive (x.zip), which the readers cannot open.
COMPRESSED = {".gz": ("gzip", "gunzip"), ".bz2": ("bzip2", "bunzip2"), ".xz": ("xz", "unxz"), ".zst": ("zstd", "unzstd")}
ARCHIVES = {".zip": "zip", ".tar": "tar", ".tgz": "tar", ".7z": "7-Zip", ".rar": "RAR"}


def listed(name: str) -> bool:
    """A name a folder source lists: a mesh, a compressed mesh or an archive (that may hold meshes)."""
    n = name.lower()
    base, ext = os.path.splitext(n)
    return ext in MESH_SUFFIXES or ext in ARCHIVES or (ext in COMPRESSED and os.path.splitext(base)[1] in
                                                       (*MESH_SUFFIXES, ".tar"))


def refusal(path: Path, root: Path) -> str | None:
    """Why the listed `path` is no mesh file to open, in words, or None. Never opens it (a FIFO
    would block): links, pipes, devices and folders are told apart by lstat/stat alone. A link
    must lead to a file inside the source root, as texture paths must."""
    name = path.name
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None  # the caller says "missing"
    if stat.S_ISLNK(st.st_mode):
        real = Path(os.path.realpath(path))
        if not real.exists():
            return f"{name} is a link to {os.readlink(path)!r}, which does not exist (a dangling link)"
        if not real.is_relative_to(Path(os.path.realpath(root))):
            return f"{name} is a link that leads outside the source root (to {real}); copy the file into the source"
        st = os.stat(path)
    kind = ("a named pipe (FIFO)" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
            or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "a folder"
            if stat.S_ISDIR(st.st_mode) else None)
    if kind:
        return f"{name} is {kind}, not a file; it was not opened"
    base, ext = os.path.splitext(name.lower())
    if ext in COMPRESSED and os.path.splitext(base)[1] != ".tar":
        fmt, tool = COMPRESSED[ext]
        return f"{name} is {fmt}-compressed; decompress it ({tool} {name}) to use the mesh inside"
    if ext in ARCHIVES or ext in COMPRESSED:
        return f"{name} is a {ARCHIVES.get(ext, 'tar')} archive; unpack it into the source folder to use its meshes"
    return None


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
