"""Materials and textures of a source mesh: the safe reading of files beside it, and one rule for colours.

Owns: `read_beside` (material and texture files are read relative to the model folder and never
from outside the source root; ShapeNet has `map_Kd ../x.png`), the trimesh resolver that goes
through it, and `finish_material`, the one rule both loaders use to turn a diffuse colour and an
optional texture image into what a part is drawn with. Problems are passed to `warn`; the part
is then drawn with its plain colour.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Callable

from PIL import Image


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def _check_image(data: bytes, name: str, warn) -> None:
    """trimesh swallows image errors silently; open the header here so the problem is recorded."""

    try:
        Image.open(io.BytesIO(data))
    except Exception:
        warn(f"texture {name!r} is not a readable image ({_why(data)}): rendered without it")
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


def safe_resolver(model_dir: Path, root: Path, warn: Callable[[str], None]):
    """A trimesh resolver that reads material and texture files through read_beside."""
    from trimesh.resolvers import FilePathResolver

    class SafeResolver(FilePathResolver):
        def get(self, name):
            return read_beside(model_dir, root, name, warn)

    return SafeResolver(str(model_dir))


def rgb_texture(image, warn: Callable[[str], None]):
    """A PIL image as RGB, or None after a warning when it cannot be decoded (PIL opens lazily, so
    a corrupt or truncated file fails here, not when it was opened)."""
    if image is None:
        return None
    try:
        return image.convert("RGB")
    except Exception:
        warn("a texture image could not be decoded (truncated or corrupt): rendered without it")
        return None


def decode_texture(data: bytes, warn: Callable[[str], None]):
    """Texture file bytes (already checked by read_beside) as an RGB PIL image, or None."""

    try:
        return rgb_texture(Image.open(io.BytesIO(data)), warn)
    except Exception:
        warn(f"a texture image is not a readable image ({_why(data)}): rendered without it")
        return None


def _why(data: bytes) -> str:
    return "an empty file" if not data else "not an image format PIL reads, or corrupt"


def drawn_rgba(rgba: tuple, textured: bool) -> tuple:
    """The colour a part is drawn with: white (keeping alpha) when textured, since the texture is the
    colour (as pybullet, MeshLab and Blender show it), else its own diffuse colour."""
    return (1.0, 1.0, 1.0, rgba[3]) if textured else tuple(rgba)
