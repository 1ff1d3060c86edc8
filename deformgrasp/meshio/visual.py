"""The visual of an object for rendering: its source mesh with materials, in the object frame.

Owns: `load_visual`, which turns any source file (OBJ+MTL+images, GLB, PLY, STL, ...) into
`VisualPart`s (one per material: vertices in metres, normals, UVs, one texture image or a
colour). OBJ files go to tinyobjloader (`meshio.obj`), everything else, and any OBJ that parser
rejects, to trimesh. Does not own: the renderer (`deformgrasp.render`) or the camera.

Why arrays instead of handing pybullet the OBJ file: pybullet takes one texture per OBJ,
resolves texture paths itself (`../` included) and fails opaquely on odd MTLs. Loading here
gives one part per material (each keeps its own texture), a path check we control, and the
same code for every file type. The frame rule is applied here in numpy, exactly:
object = source * scale + offset.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from . import obj as obj_reader
from .diagnose import explain
from .geometry import z_up
from .materials import drawn_rgba, read_beside, rgb_texture, safe_resolver
from .parts import DEFAULT_RGBA, MAX_SHAPE_INDICES, MAX_SHAPE_VERTICES, VisualPart, split_part


def load_visual(path: Path, root: Path, scale: float, offset: np.ndarray, warn: Callable[[str], None],
                textures: bool = True, max_vertices: int = MAX_SHAPE_VERTICES,
                max_indices: int = MAX_SHAPE_INDICES) -> list[VisualPart]:
    """The source mesh at `path` as VisualParts in the object frame (object = source * scale + offset).

    Problems with materials (missing, outside `root`, unreadable) are passed to `warn` and the
    part is rendered with its plain colour; an unreadable mesh raises ValueError.
    """
    import trimesh

    path, root = Path(path), Path(root)
    if not path.is_file():
        raise ValueError(f"source file missing: {path.name}")
    suffix = path.suffix.lower().lstrip(".")
    if suffix == "obj":
        fast = obj_reader.load_obj_parts(path, root, scale, offset, warn, textures,
                                         lambda name: read_beside(path.parent, root, name, warn))
        if fast is not None:
            return [q for part in fast for q in split_part(part, max_vertices, max_indices)]
    kwargs = {}
    if suffix == "obj":
        kwargs = dict(resolver=safe_resolver(path.parent, root, warn), skip_materials=not textures)
    try:
        loaded = trimesh.load(str(path), process=False, **kwargs)
    except Exception:
        try:  # an OBJ whose materials trimesh cannot read is still geometry
            if suffix != "obj" or not textures:
                raise
            loaded = trimesh.load(str(path), process=False, skip_materials=True)
        except Exception:
            raise ValueError(explain(path, path.read_bytes())) from None
        warn(f"a material file of {path.name} is unreadable: rendered without materials")
    if isinstance(loaded, trimesh.Trimesh):
        geoms = [loaded]
    elif isinstance(loaded, trimesh.Scene):
        geoms = []
        for node in loaded.graph.nodes_geometry:
            T, name = loaded.graph[node]
            g = loaded.geometry[name]
            if isinstance(g, trimesh.Trimesh):
                g = g.copy()
                g.apply_transform(T)  # a scene's node transforms are part of the source frame
                geoms.append(g)
    else:
        raise ValueError(f"{path.name} holds no triangle mesh (got {type(loaded).__name__})")
    geoms = [g for g in geoms if len(g.faces)]
    if not geoms:
        raise ValueError(f"{path.name} has no faces")

    offset = np.asarray(offset, np.float64).reshape(3)
    parts: list[VisualPart] = []
    colours_averaged = False
    for g in geoms:
        img, rgba, averaged = _trimesh_material(g.visual, warn) if textures else (None, DEFAULT_RGBA, False)
        colours_averaged |= averaged
        uv = getattr(g.visual, "uv", None) if img is not None else None
        if img is not None and (uv is None or len(uv) != len(g.vertices)):
            warn(f"a textured part of {path.name} has no per-vertex UVs: rendered without its texture")
            img, uv = None, None
        v = z_up(path, g.vertices) * float(scale) + offset  # glTF is Y-up; the object frame is Z-up
        part = VisualPart(v, np.asarray(g.faces, np.int32), z_up(path, g.vertex_normals),
                          None if uv is None else np.asarray(uv, np.float64), img, rgba)
        parts.extend(split_part(part, max_vertices, max_indices))
    if colours_averaged:
        warn(f"{path.name} has per-vertex/face colours; pybullet shapes take one colour, so they are averaged")
    return parts


def _trimesh_material(visual, warn) -> tuple[object | None, tuple, bool]:
    """(texture image or None, rgba, has per-vertex/face colours) of a trimesh visual."""
    kind = getattr(visual, "kind", None)
    if kind == "texture":
        mat = visual.material
        img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        col = getattr(mat, "diffuse", None)
        if col is None:
            col = getattr(mat, "baseColorFactor", None)
        rgba = DEFAULT_RGBA if col is None else tuple(float(c) for c in np.asarray(col, float)[:4] / 255.0)
        if len(rgba) == 3:
            rgba = rgba + (1.0,)
        img = rgb_texture(img, warn)
        return img, drawn_rgba(rgba, img is not None), False
    if kind in ("vertex", "face"):
        c = np.asarray(visual.vertex_colors if kind == "vertex" else visual.face_colors, float)
        return None, tuple(c.mean(0)[:4] / 255.0), True
    return None, DEFAULT_RGBA, False
