"""What is wrong with a mesh file, in words: the checks before a reader runs, and the explanation after
it fails.

Readers fail with their own exception classes and texts (`IndexError: index 8 is out of bounds`,
or a missing optional module when they guess a text encoding). A user needs the file and the
problem instead: "not a readable OBJ file (binary data)", "face 3 refers to vertex 9, but the file
has 3 vertices". `precheck` refuses what is plainly not a mesh of its kind before any reader sees
it; `explain` looks at a file a reader rejected and says why, never quoting the reader.
"""
from __future__ import annotations

import re
import struct
from pathlib import Path

FORMATS = {".obj": "OBJ", ".off": "OFF", ".ply": "PLY", ".stl": "STL", ".glb": "glTF binary (GLB)",
           ".gltf": "glTF"}
TEXT_ONLY = {".obj", ".off", ".gltf"}  # formats that are text by definition
_MAGIC = [(b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"GIF87a", "a GIF image"),
          (b"GIF89a", "a GIF image"), (b"PK\x03\x04", "a ZIP archive"), (b"%PDF", "a PDF document"),
          (b"\x7fELF", "an executable"), (b"\x1f\x8b", "a gzip archive"), (b"glTF", "a glTF binary (GLB) mesh"),
          (b"ply\n", "a PLY mesh"), (b"ply\r\n", "a PLY mesh"), (b"OFF", "an OFF mesh")]
_KIND_OF_SUFFIX = {".glb": "a glTF binary (GLB) mesh", ".ply": "a PLY mesh", ".off": "an OFF mesh"}


def fmt(path: Path) -> str:
    return FORMATS.get(path.suffix.lower(), path.suffix.lstrip(".").upper() or "mesh")


def is_binary(sample: bytes) -> bool:
    """Whether bytes look like binary data rather than text: NUL bytes, or many control bytes."""
    if b"\0" in sample:
        return True
    control = sum(1 for b in sample if b < 9 or 13 < b < 32)
    return control > 0.01 * max(len(sample), 1)


def precheck(path: Path, data: bytes, size: int | None = None) -> str | None:
    """Why the file cannot be a mesh of its suffix's format, or None when a reader may try.

    data : the file's first bytes (64 KiB are plenty); size : its length (default len(data)).
    """
    name, suffix = path.name, path.suffix.lower()
    size = len(data) if size is None else size
    if not size:
        return f"{name} is an empty file (0 bytes)"
    for magic, kind in _MAGIC:
        if data.startswith(magic) and kind != _KIND_OF_SUFFIX.get(suffix):
            return f"{name} is {kind}, not {_article(fmt(path))} file (wrong extension?)"
    if suffix in TEXT_ONLY and is_binary(data[:65536]):
        return f"{name} is not a readable {fmt(path)} file (binary data)"
    if suffix == ".stl" and not is_binary(data[:4096]) and data[:5].lower() != b"solid":
        looks = " (it looks like an OBJ file: wrong extension?)" if re.search(rb"(?m)^v\s", data[:4096]) else ""
        return f"{name} is text but not an ASCII STL, which starts with 'solid'{looks}"
    if suffix == ".stl" and not (data[:5].lower() == b"solid" and not is_binary(data[:4096])):
        return _binary_stl_problem(name, data, size)
    if suffix == ".glb":
        version = struct.unpack("<I", data[4:8])[0] if len(data) >= 8 else None
        if version != 2:
            return f"{name} is not a readable glTF binary (header version {version}, expected 2)"
    return None


def _article(word: str) -> str:
    return ("an " if word[:1] in "AEIOU" else "a ") + word


def _binary_stl_problem(name: str, data: bytes, size: int) -> str | None:
    if size < 84:
        return f"{name} is too short for a binary STL ({size} bytes; its header alone is 84)"
    n = struct.unpack("<I", data[80:84])[0]
    need = 84 + 50 * n
    if size < need:
        return (f"{name}: its binary STL header says {n} triangles ({need} bytes), but the file has "
                f"{size} bytes (truncated?)")
    return None


def explain(path: Path, data: bytes) -> str:
    """Why a reader rejected this file, in words (the reader's own message is never quoted)."""
    suffix = path.suffix.lower()
    found = {".obj": _obj_problem, ".off": _off_problem, ".ply": _ply_problem}.get(suffix, lambda p, d: None)(path, data)
    return found or f"{path.name} is not a readable {fmt(path)} file (its contents do not follow the format)"


def text_of(data: bytes) -> str:
    """Text of a text-format file; odd bytes (a Latin-1 comment) become U+FFFD instead of failing."""
    return data.decode("utf-8", "replace")


_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _obj_problem(path: Path, data: bytes) -> str | None:
    """The first face index that points at no vertex, or the first vertex line that is not numbers."""
    n_v = n_vt = n_vn = 0
    faces = 0
    for ln, line in enumerate(text_of(data).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag in ("v", "vt", "vn"):
            bad = next((x for x in parts[1:4] if not _NUMBER.match(x) and x.lower() not in ("nan", "inf", "-inf")), None)
            if bad is not None or len(parts) < (3 if tag == "vt" else 4):
                return f"{path.name} line {ln}: {tag!r} needs numbers, got {line.strip()[:60]!r}"
            n_v, n_vt, n_vn = n_v + (tag == "v"), n_vt + (tag == "vt"), n_vn + (tag == "vn")
        elif tag == "f":
            faces += 1
            if len(parts) < 4:
                return f"{path.name} line {ln}: face {faces} has {len(parts) - 1} corners; a face needs 3 or more"
            for corner in parts[1:]:
                for idx, count, what in zip(corner.split("/"), (n_v, n_vt, n_vn), _KINDS):
                    problem = _index_problem(idx, count, what, faces)
                    if problem:
                        return f"{path.name} line {ln}: {problem}"
    return None


_KINDS = (("vertex", "vertices"), ("texture coordinate", "texture coordinates"), ("normal", "normals"))


def _index_problem(idx: str, count: int, kind: tuple[str, str], face: int) -> str | None:
    what, many = kind
    if idx == "":
        return None
    try:
        i = int(idx)
    except ValueError:
        return f"face {face} has {what} index {idx!r}, which is not a whole number"
    if i == 0:
        return f"face {face} refers to {what} 0; OBJ indices start at 1"
    if i > count:
        return f"face {face} refers to {what} {i}, but the file has {count} {many} before it"
    if i < -count:
        return f"face {face} refers to {what} {i} (counting back), but only {count} {many} come before it"
    return None


def _off_problem(path: Path, data: bytes) -> str | None:
    lines = [ln.split("#")[0].strip() for ln in text_of(data).splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or not lines[0].upper().endswith("OFF"):
        return f"{path.name} is not a readable OFF file (it does not start with 'OFF')"
    head = lines[0][3:].split() if len(lines[0]) > 3 else (lines[1].split() if len(lines) > 1 else [])
    body = lines[1:] if len(lines[0]) > 3 else lines[2:]
    try:
        n_v, n_f = int(head[0]), int(head[1])
    except (IndexError, ValueError):
        return f"{path.name} is not a readable OFF file (no vertex and face counts after 'OFF')"
    if len(body) < n_v + n_f:
        return (f"{path.name}: its OFF header declares {n_v} vertices and {n_f} faces, but only {len(body)} "
                f"data lines follow (truncated?)")
    return None


def _ply_problem(path: Path, data: bytes) -> str | None:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return f"{path.name} is not a readable PLY file (no 'ply' ... 'end_header' header)"
    header = text_of(data[:end]).splitlines()
    elements: list[tuple[str, int, list[str]]] = []
    for line in header:
        parts = line.split()
        if parts[:1] == ["element"] and len(parts) >= 3:
            elements.append((parts[1], int(parts[2]) if parts[2].isdigit() else -1, []))
        elif parts[:1] == ["property"] and elements:
            elements[-1][2].append(parts[-1])
    vertex = next((e for e in elements if e[0] == "vertex"), None)
    if vertex is None:
        return f"{path.name}: its PLY header declares no vertex element"
    missing = [c for c in "xyz" if c not in vertex[2]]
    if missing:
        return f"{path.name}: its PLY vertex element has no {', '.join(missing)} propert{'y' if len(missing) == 1 else 'ies'}"
    if b"format ascii" in data[:end]:
        rows = [ln for ln in text_of(data[end:]).splitlines()[1:] if ln.strip()]
        need = sum(max(n, 0) for _, n, _ in elements)
        if len(rows) < need:
            return (f"{path.name}: its PLY header declares {need} data rows "
                    f"({', '.join(f'{n} {e}' for e, n, _ in elements)}), but only {len(rows)} follow (truncated?)")
    return None
