"""Headless pybullet rendering: one DIRECT client per process, TinyRenderer or EGL.

Owns: the process's pybullet connection (made once, reused for every object; the scene is
cleared with resetSimulation between objects), the choice of renderer, turning VisualParts
into bodies, and one getCameraImage call per view with an exact OpenCV camera (colour and depth
buffers; the mask is derived from depth).
Textures reach pybullet as files (its only way): each image is written as an uncompressed BMP
(lossless, ~6x cheaper than PNG both ways) to a temporary file in RAM (/dev/shm when there is
one, else the system temp folder), loaded and deleted at once.
getCameraImage holds the GIL for the whole render (measured), so other Python threads cannot
overlap it except inside their own GIL-free calls.

Renderer choice (`renderer` = auto | tiny | egl):
- tiny: pybullet's CPU TinyRenderer; always available; deterministic.
- egl : the eglRenderer plugin (OpenGL through EGL, headless). On a GPU node it uses the GPU; on a
        machine with Mesa's EGL and no GPU it runs on the llvmpipe software rasteriser (slower
        than tiny, but the same OpenGL pipeline, which is how its camera is tested off a GPU).
        The plugin "loads" even where EGL cannot render, so a probe render of a cube must hit
        pixels; DEFORMGRASP_EGL=0 disables it. An explicit egl that fails raises RuntimeError.
- auto: egl when an EGL-capable device node exists (/dev/nvidia[0-9]* or /dev/dri/renderD*, i.e.
        a GPU node) and the probe renders, else tiny: software EGL is never picked by auto.
Pixel sampling: TinyRenderer samples pixel (i, j) half a pixel off OpenGL's centres (+0.5 in x,
-0.5 in y, measured against rendered planes); `PIXEL_SHIFT` corrects it so every image obeys
the stored K exactly. EGL follows OpenGL (shift 0; tests check both against ray casting).
"""
from __future__ import annotations

import glob
import os
import pkgutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ..geometry import camera
from ..meshio.parts import VisualPart

PIXEL_SHIFT = {"tiny": (0.5, -0.5), "egl": (0.0, 0.0)}
# What each renderer leaves where nothing was drawn (measured; tests check it). Where it is the
# background asked for, the stage skips compositing the background in.
CLEAR_RGB = {"tiny": (255, 255, 255), "egl": (178, 178, 204)}
# TinyRenderer clears depth to just below 1.0 (far plane); anything under this hit a surface.
ZBUF_HIT = 1.0 - 1e-6

_CLIENT: dict = {}  # pid -> (client id, renderer name, requested renderer); per process, never shared
# What earlier scenes left in the client: removing bodies is ~0.6 ms cheaper per object than
# resetSimulation (1.4 ms for the textured duck), but it frees neither textures nor visual-shape
# meshes, so the client is reset once they add up (always under EGL, whose plugin
# crashes on changeVisualShape of a body id reused after removeBody, bullet3 #2782).
_RESIDUE: dict = {}  # pid -> dict(cid=int, bodies=[...], vertices=int, texels=int)
RESET_AFTER_VERTICES = 1_000_000
RESET_AFTER_TEXELS = 16_000_000  # ~48 MB of RGB textures: 16 to 64 typical ShapeNet ones


def _egl_devices() -> bool:
    return bool(glob.glob("/dev/nvidia[0-9]*") or glob.glob("/dev/dri/renderD*"))


def _try_egl(p, cid: int, need_device: bool) -> bool:
    """Load the EGL plugin and check that it really renders; unload it again if not.
    need_device: only on a GPU node (auto), not on software EGL."""

    if os.environ.get("DEFORMGRASP_EGL", "") == "0" or (need_device and not _egl_devices()):
        return False
    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        return False
    plugin = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=cid)
    if plugin < 0:
        return False
    vs = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.1] * 3, physicsClientId=cid)
    p.createMultiBody(0, -1, vs, physicsClientId=cid)
    V = p.computeViewMatrix([0.6, 0.4, 0.5], [0, 0, 0], [0, 0, 1], physicsClientId=cid)
    P = p.computeProjectionMatrixFOV(50, 1, 0.1, 3, physicsClientId=cid)
    img = p.getCameraImage(32, 32, V, P, renderer=p.ER_BULLET_HARDWARE_OPENGL, physicsClientId=cid)
    ok = int((np.asarray(img[4]).reshape(-1) >= 0).sum()) > 10
    p.resetSimulation(physicsClientId=cid)
    if not ok:
        p.unloadPlugin(plugin, physicsClientId=cid)
    return ok


def client(renderer: str = "auto") -> tuple[int, str]:
    """(pybullet client id, renderer used: 'tiny' | 'egl') for this process, connecting once."""
    import pybullet as p

    pid = os.getpid()
    have = _CLIENT.get(pid)
    if have is not None and p.isConnected(physicsClientId=have[0]) and have[2] == renderer:
        return have[0], have[1]
    if have is not None and p.isConnected(physicsClientId=have[0]):
        p.disconnect(physicsClientId=have[0])  # another renderer asked for: plugins cannot be mixed
    cid = p.connect(p.DIRECT)
    used = "tiny"
    if renderer in ("auto", "egl"):
        if _try_egl(p, cid, need_device=renderer == "auto"):
            used = "egl"
        elif renderer == "egl":
            p.disconnect(physicsClientId=cid)
            raise RuntimeError("renderer=egl: the EGL plugin is missing or renders nothing here (no GPU and "
                               "no Mesa EGL?); use renderer=tiny or auto")
    _CLIENT[pid] = (cid, used, renderer)
    return cid, used


@dataclass
class Lighting:
    """getCameraImage's lighting. direction: towards the light, world frame (object frame)."""

    direction: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    distance: float = 2.0
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    shadow: bool = False


def _ram_dir() -> str | None:
    """/dev/shm where it exists and is writable (files there never touch a disk), else None (system temp)."""
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


def write_texture(image, path) -> None:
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


def load_texture(p, cid: int, image) -> int:
    """pybullet texture id of a PIL image (pybullet loads textures from files only)."""

    for folder in (_ram_dir(), None):
        fd, path = tempfile.mkstemp(prefix="deformgrasp-tex-", suffix=".bmp", dir=folder)
        os.close(fd)
        try:
            write_texture(image, path)
            return p.loadTexture(path, physicsClientId=cid)
        except OSError:
            if folder is None:
                raise  # the RAM folder may be full (small /dev/shm): retried in the system temp folder
        finally:
            os.unlink(path)


def _write_obj(path: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, uvs: np.ndarray) -> None:
    """A Wavefront OBJ of one part: v, vt, vn share indices (f a/a/a); %.9g keeps float32 exact."""
    f1 = np.asarray(faces, np.int64) + 1
    with open(path, "w") as f:
        np.savetxt(f, vertices, fmt="v %.9g %.9g %.9g")
        np.savetxt(f, uvs, fmt="vt %.9g %.9g")
        np.savetxt(f, normals, fmt="vn %.9g %.9g %.9g")
        np.savetxt(f, np.repeat(f1, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")


def _egl_visual_shape(p, cid: int, part, uvs: np.ndarray) -> int:
    """A visual shape for the EGL plugin, from an OBJ file: its shape converter cannot take vertex
    arrays (pybullet 3.2.x crashes in createMultiBody after 'issue extracting mesh from COLLADA/STL
    file'), so each part goes through a temporary OBJ in RAM, with a unique name because pybullet
    caches meshes by file name."""

    for folder in (_ram_dir(), None):
        fd, path = tempfile.mkstemp(prefix="deformgrasp-part-", suffix=".obj", dir=folder)
        os.close(fd)
        try:
            _write_obj(path, part.vertices, part.faces, part.normals, uvs)
            return p.createVisualShape(p.GEOM_MESH, fileName=path, physicsClientId=cid)
        except OSError:
            if folder is None:
                raise
        finally:
            os.unlink(path)


class Scene:
    """One object's parts loaded as static bodies in the process's client, rendered many times.

    Textures: `texture_files` {id(image): file} when given, else each part's image is written to a
    temporary file, loaded and deleted (load_texture), one at a time.
    """

    def __init__(self, parts, texture_files: dict[int, str] | None = None, renderer: str = "auto"):
        import pybullet as p

        self.p = p
        self.cid, self.renderer = client(renderer)
        self._clear()
        self.bodies = []
        textures = {k: p.loadTexture(f, physicsClientId=self.cid) for k, f in (texture_files or {}).items()}
        texels = 0
        if texture_files is not None:
            texels = sum(int(np.prod(Image.open(f).size)) for f in texture_files.values())  # headers only
        else:
            for part in parts:
                if part.texture is not None and id(part.texture) not in textures:
                    textures[id(part.texture)] = load_texture(p, self.cid, part.texture)
                    texels += int(np.prod(part.texture.size))
        for part in parts:
            # TinyRenderer reads UVs even for untextured shapes; zeros keep it defined
            uvs = part.uvs if part.uvs is not None else np.zeros((len(part.vertices), 2))
            if self.renderer == "egl":
                vs = _egl_visual_shape(p, self.cid, part, uvs)
            else:
                vs = p.createVisualShape(p.GEOM_MESH, vertices=part.vertices.tolist(),
                                         indices=part.faces.reshape(-1).tolist(), normals=part.normals.tolist(),
                                         uvs=uvs.tolist(), physicsClientId=self.cid)
            body = p.createMultiBody(0, -1, vs, basePosition=[0, 0, 0], physicsClientId=self.cid)
            tex = textures.get(id(part.texture)) if part.texture is not None else None
            if tex is not None:
                p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=list(part.rgba),
                                    physicsClientId=self.cid)
            else:
                p.changeVisualShape(body, -1, rgbaColor=list(part.rgba), physicsClientId=self.cid)
            self.bodies.append(body)
        left = _RESIDUE[os.getpid()]
        left["bodies"] = list(self.bodies)
        left["vertices"] += sum(len(part.vertices) for part in parts)
        left["texels"] += texels

    def _clear(self) -> None:
        """Drop the previous object's bodies (see _RESIDUE): removeBody while cheap and safe, else reset."""
        p, pid = self.p, os.getpid()
        left = _RESIDUE.get(pid)
        if (left is None or left.get("cid") != self.cid or self.renderer == "egl"
                or left["vertices"] > RESET_AFTER_VERTICES or left["texels"] > RESET_AFTER_TEXELS):
            p.resetSimulation(physicsClientId=self.cid)
            _RESIDUE[pid] = dict(cid=self.cid, bodies=[], vertices=0, texels=0)
            return
        for b in left["bodies"]:
            p.removeBody(b, physicsClientId=self.cid)
        left["bodies"] = []

    def camera_args(self, K: np.ndarray, T: np.ndarray, width: int, height: int, near: float, far: float,
                    light: Lighting) -> dict:
        """The keyword arguments of one view's getCameraImage call (also what a bare benchmark loop replays)."""
        p = self.p
        P = camera.gl_projection(K, width, height, near, far, PIXEL_SHIFT[self.renderer])
        return dict(width=width, height=height, viewMatrix=camera.gl_matrix_list(camera.gl_view(T)),
                    projectionMatrix=camera.gl_matrix_list(P), lightDirection=list(light.direction),
                    lightColor=list(light.color), lightDistance=light.distance, shadow=int(light.shadow),
                    lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
                    lightSpecularCoeff=light.specular,
                    renderer=p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else p.ER_TINY_RENDERER,
                    # the mask is where the depth buffer was hit (one object per scene): no segmentation
                    # buffer is needed, and skipping it makes each call ~5% cheaper
                    flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.cid)

    def render(self, K: np.ndarray, T: np.ndarray, width: int, height: int, near: float, far: float,
               light: Lighting) -> tuple[np.ndarray, np.ndarray]:
        """One view: (rgba (H, W, 4) uint8, zbuf (H, W) float32 OpenGL depth in [0, 1]; < ZBUF_HIT = object)."""
        r = self.p.getCameraImage(**self.camera_args(K, T, width, height, near, far, light))
        # numpy-enabled pybullet returns arrays of these dtypes already (no copy); older builds flat tuples
        rgba = np.asarray(r[2], dtype=np.uint8).reshape(height, width, 4)
        zbuf = np.asarray(r[3], dtype=np.float32).reshape(height, width)
        return rgba, zbuf
