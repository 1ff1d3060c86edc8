"""A source mesh file's geometry as one triangle mesh, in the file's own units and face order.

Owns the loading that ingest, watertight and parts share (trimesh, no processing, so vertex
and face order are the file's), and the rule for what cannot become an object: an unreadable
file, a point cloud, a file with no triangles, NaN coordinates. glTF files, Y-up by their
specification, come out Z-up like every other format (`z_up`). Each is a `BadInput` whose
message names the file and the problem in words (`diagnose`), never a reader's exception.
"""
from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from ..core.errors import BadInput
from .diagnose import TEXT_ONLY, explain, precheck, text_of

_HEAD = 1 << 16  # bytes the checks before reading look at
# An OBJ index 0 (of a vertex, UV or normal) is invalid, yet trimesh reads it as the last vertex.
_OBJ_ZERO_INDEX = re.compile(rb"(?m)^f[ \t][^\n]*?(?<=[ \t/])0(?=[ \t/\r\n]|$)")


def _trimesh_load(path: Path, process: bool):
    """trimesh's reading of the file. A text format that is not UTF-8 (a Latin-1 comment) is read
    again with its odd bytes replaced: trimesh would otherwise ask an optional module to guess the
    encoding, and fail with a missing-module error where that is not installed."""
    import trimesh  # heavy (seconds to import): only where a mesh is read

    try:
        return trimesh.load(str(path), process=process)
    except Exception:
        if path.suffix.lower() not in TEXT_ONLY:
            raise
        text = text_of(path.read_bytes()).encode()
        return trimesh.load(file_obj=io.BytesIO(text), file_type=path.suffix.lower()[1:], process=process,
                            resolver=trimesh.resolvers.FilePathResolver(str(path.parent)))


GLTF_SUFFIXES = (".glb", ".gltf")


def z_up(path: Path, xyz: np.ndarray) -> np.ndarray:
    """(n, 3) points or normals of the file at `path` in the project's Z-up frame. glTF is Y-up by its
    specification, so its (x, y, z) becomes (x, -z, y): +90 degrees about x, exact (a permutation
    and a sign), winding kept. Every other format is taken as Z-up, as it is."""
    xyz = np.asarray(xyz, np.float64)
    if Path(path).suffix.lower() not in GLTF_SUFFIXES:
        return xyz
    return np.stack([xyz[:, 0], -xyz[:, 2], xyz[:, 1]], axis=1)


def load_mesh(path, process: bool = False):
    """Load any supported mesh file as one Trimesh, or raise BadInput saying what is wrong with it."""
    import trimesh

    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(_HEAD)
        f.seek(0, 2)
        size = f.tell()
    problem = precheck(path, head, size)
    if problem:
        raise BadInput(problem)
    try:
        loaded = _trimesh_load(path, process)
        if path.suffix.lower() == ".obj" and _OBJ_ZERO_INDEX.search(path.read_bytes()):
            raise ValueError("index 0")
    except Exception:  # the readers raise many kinds: say what is wrong instead
        raise BadInput(explain(path, path.read_bytes())) from None
    if isinstance(loaded, trimesh.PointCloud):
        raise BadInput(f"{path.name} has {len(loaded.vertices)} vertices but no faces (a point cloud, not a mesh)")
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            kinds = sorted({type(g).__name__ for g in loaded.geometry.values()})
            raise BadInput(f"{path.name} holds no triangle mesh" + (f" (only {', '.join(kinds)})" if kinds else ""))
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise BadInput(f"{path.name} holds no triangle mesh (got {type(loaded).__name__})")
    if len(loaded.vertices) == 0:
        raise BadInput(f"{path.name} has no vertices")
    if len(loaded.faces) == 0:
        raise BadInput(f"{path.name} has {len(loaded.vertices)} vertices but no faces (a point cloud, not a mesh)")
    if not np.isfinite(loaded.vertices).all():
        bad = int((~np.isfinite(loaded.vertices).all(axis=1)).sum())
        raise BadInput(f"{path.name} has NaN or infinite vertex coordinates ({bad} of {len(loaded.vertices)} vertices)")
    if path.suffix.lower() in GLTF_SUFFIXES:
        loaded = trimesh.Trimesh(z_up(path, loaded.vertices), loaded.faces, process=process)
    return loaded
