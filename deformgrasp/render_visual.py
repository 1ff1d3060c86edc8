"""The visual of an object for rendering: its source mesh with materials, in the object frame.

Owns: loading any source file trimesh reads (OBJ+MTL+images, GLB, PLY, STL, ...) into
`VisualPart`s (one per material: vertices in metres, normals, UVs, one texture image or a
colour), the safety rules for material/texture paths, and splitting parts to the renderer's
per-shape limits. Does not own: the renderer (`render_bullet`) or the camera.

Why arrays instead of handing pybullet the OBJ file: pybullet takes one texture per OBJ,
resolves texture paths itself (`../` included) and fails opaquely on odd MTLs. Loading with
trimesh gives one part per material (each keeps its own texture), a path check we control,
and the same code for every file type. The frame rule is applied here in numpy, exactly:
object = source * scale + offset.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

# pybullet's per-shape caps on Linux (B3_MAX_NUM_VERTICES / B3_MAX_NUM_INDICES): over them
# createVisualShape fails, so parts are split below them.
MAX_SHAPE_VERTICES = 131072
MAX_SHAPE_INDICES = 524288
DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)


@dataclass
class VisualPart:
    """One renderable shape.

    vertices : (n, 3) float64, object frame, metres
    faces    : (m, 3) int32 into vertices
    normals  : (n, 3) float64 unit vertex normals
    uvs      : (n, 2) float64 texture coordinates, or None
    texture  : PIL RGB image or None (None: plain `rgba`)
    rgba     : (4,) float colour in [0, 1]; white for textured parts (the texture is the colour)
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None
    texture: object | None
    rgba: tuple[float, float, float, float]


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def _check_image(data: bytes, name: str, warn) -> None:
    """trimesh swallows image errors silently; open the header here so the problem is recorded."""
    import io

    from PIL import Image

    try:
        Image.open(io.BytesIO(data))
    except Exception as e:
        warn(f"texture {name!r} unreadable ({type(e).__name__}): rendered without it")
        raise


def read_beside(model_dir: Path, root: Path, name: str, warn: Callable[[str], None]) -> bytes:
    """The bytes of a material or texture file named relative to the model folder.

    Refuses anything that resolves outside the source root (ShapeNet has `map_Kd ../x.png`);
    missing or refused files are passed to `warn` and raise FileNotFoundError.
    """
    name = str(name).strip().replace("\\", "/")
    # `map_Kd -s 1 1 1 tex.png`: options before the file name; the file is the last token
    candidates = [name] + ([name.split()[-1]] if " " in name else [])
    kind = "material file" if name.lower().endswith(".mtl") else "texture"
    for c in candidates:
        p = model_dir / c
        if not _inside(p, root):
            warn(f"{kind} {c!r} points outside the source root: dropped")
            raise FileNotFoundError(c)
        if p.is_file():
            data = p.read_bytes()
            if kind == "texture":
                _check_image(data, c, warn)
            return data
    warn(f"{kind} {name!r} not found beside {model_dir.name}/: rendered without it")
    raise FileNotFoundError(name)


def _resolver(model_dir: Path, root: Path, warn: Callable[[str], None]):
    """A trimesh resolver that reads material and texture files through read_beside."""
    from trimesh.resolvers import FilePathResolver

    class SafeResolver(FilePathResolver):
        def get(self, name):
            return read_beside(model_dir, root, name, warn)

    return SafeResolver(str(model_dir))


def _material(visual, warn) -> tuple[object | None, tuple, bool]:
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
        if img is not None:
            try:
                img = img.convert("RGB")  # PIL opens lazily: a corrupt file fails here
            except Exception as e:
                warn(f"texture image unreadable ({type(e).__name__}): rendered without it")
                img = None
        if img is not None:
            rgba = (1.0, 1.0, 1.0, rgba[3])  # the texture is the colour (as pybullet, MeshLab, Blender show it)
        return img, rgba, False
    if kind in ("vertex", "face"):
        c = np.asarray(visual.vertex_colors if kind == "vertex" else visual.face_colors, float)
        return None, tuple(c.mean(0)[:4] / 255.0), True
    return None, DEFAULT_RGBA, False


def _split(part: VisualPart, max_vertices: int, max_indices: int) -> list[VisualPart]:
    """Cut a part into face blocks whose vertex and index counts fit one renderer shape."""
    if len(part.vertices) <= max_vertices and 3 * len(part.faces) <= max_indices:
        return [part]
    out = []
    step = max(1, min(max_indices // 3, len(part.faces)))
    start = 0
    while start < len(part.faces):
        block = part.faces[start:start + step]
        used, inv = np.unique(block.reshape(-1), return_inverse=True)
        if len(used) > max_vertices and step > 1:
            step //= 2  # a block with many unshared vertices: retry smaller
            continue
        out.append(VisualPart(part.vertices[used], inv.reshape(-1, 3).astype(np.int32), part.normals[used],
                              None if part.uvs is None else part.uvs[used], part.texture, part.rgba))
        start += step
    return out


def parts_from_arrays(vertices: np.ndarray, faces: np.ndarray, rgba=DEFAULT_RGBA) -> list[VisualPart]:
    """One untextured part from object-frame arrays (the watertight mesh fallback)."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    return [VisualPart(m.vertices.copy(), m.faces.astype(np.int32), np.asarray(m.vertex_normals), None, None,
                       tuple(rgba))]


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
        from .render_obj import load_obj_parts

        fast = load_obj_parts(path, root, scale, offset, warn, textures,
                              lambda name: read_beside(path.parent, root, name, warn))
        if fast is not None:
            return [q for part in fast for q in _split(part, max_vertices, max_indices)]
    kwargs = {}
    if suffix == "obj":
        kwargs = dict(resolver=_resolver(path.parent, root, warn), skip_materials=not textures)
    try:
        loaded = trimesh.load(str(path), process=False, **kwargs)
    except Exception as e:
        if suffix != "obj" or not textures:
            raise ValueError(f"cannot read {path.name}: {type(e).__name__}: {e}") from None
        warn(f"material file of {path.name} unreadable ({type(e).__name__}): rendered without materials")
        loaded = trimesh.load(str(path), process=False, skip_materials=True)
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
        img, rgba, averaged = _material(g.visual, warn) if textures else (None, DEFAULT_RGBA, False)
        colours_averaged |= averaged
        uv = getattr(g.visual, "uv", None) if img is not None else None
        if img is not None and (uv is None or len(uv) != len(g.vertices)):
            warn(f"a textured part of {path.name} has no per-vertex UVs: rendered without its texture")
            img, uv = None, None
        v = np.asarray(g.vertices, np.float64) * float(scale) + offset
        part = VisualPart(v, np.asarray(g.faces, np.int32), np.asarray(g.vertex_normals, np.float64),
                          None if uv is None else np.asarray(uv, np.float64), img, rgba)
        parts.extend(_split(part, max_vertices, max_indices))
    if colours_averaged:
        warn(f"{path.name} has per-vertex/face colours; pybullet shapes take one colour, so they are averaged")
    return parts


def write_texture(image, path: str | Path) -> None:
    """Write a texture image as an uncompressed 24-bit BMP, the cheapest file pybullet reads.

    Lossless like PNG (the renderer gets the very same RGB pixels), but writing and reading it is
    ~6x cheaper than a re-encoded PNG (duck 512^2: ~3 ms instead of ~20 ms).
    """
    img = image if image.mode == "RGB" else image.convert("RGB")
    img.save(path, format="BMP")


def texture_files(parts: list[VisualPart], folder: Path) -> dict[int, str]:
    """Write each distinct texture image once under `folder` (see write_texture); {id(image): file path}."""
    out: dict[int, str] = {}
    for p in parts:
        if p.texture is not None and id(p.texture) not in out:
            f = os.path.join(folder, f"tex{len(out)}.bmp")
            write_texture(p.texture, f)
            out[id(p.texture)] = f
    return out
