"""`render`: multi-view RGB, depth and mask renders of each object with exact cameras (`renders` table).

Glue: the ORIGINAL source mesh with its materials/textures is loaded (meshio.load_visual), put in
the object frame of the `meshes` row (object = source * scale + offset, applied in numpy) and
rendered headless by pybullet (deformgrasp.render: one DIRECT client per worker process, reused).

Views (defaults = 3D-R2N2): 24 views at 137x137, azimuth U[0, 360), elevation U[25, 30) deg,
distance = U[0.65, 0.95) x 1.75 x (bbox diagonal of the meshes row), FOV 2 atan(16/35) = 49.13 deg
(35 mm lens, 32 mm sensor) over the longer image side. That relative distance suits unit-normalised
data, but on objects in metres it tells whoever sees the camera the object's size (to about
+-19%); `camera_distance: metric` draws the distance from `distance_m` metres instead, the same
for every object (the grasp-transfer recipes use it). The camera looks at the bbox centre of the
`meshes` row (the object-frame origin). Up axis: z, or y for ShapeNet sources (up_axis=auto).
Drawn from obj.rng only, so a seed gives identical bytes for a renderer.

Camera: OpenCV, K in pixels with pixel centres at integers, extrinsics world(object)-to-camera.
Depth: z-depth (along the optical axis), 16-bit PNG in 0.1 mm, 0 = no hit.
Lighting: pybullet's directional light, given in the camera frame by default (so every view is lit
alike) with pybullet's default coefficients; no shadows. Background: pixels outside the
mask are set to background_rgb (white), so the renderer's own clear colour never shows.
"""
from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from ..core.gc_pause import gc_paused
from ..geometry import camera
from ..meshio.parts import parts_from_arrays
from ..meshio.visual import load_visual
from ..render.bullet import Lighting, Scene
from ..render.views import plan_views, render_views
from .base import BadInput, ObjectInput, Params, Stage

Byte = Annotated[int, Field(ge=0, le=255)]
Unit = Annotated[float, Field(ge=0, le=1)]
R2N2_FOV_DEG = float(np.degrees(2 * np.arctan(16.0 / 35.0)))  # 49.134: 32 mm sensor, 35 mm lens


class RenderParams(Params):
    num_views: int = Field(24, ge=1, le=4096, description="views per object")
    width: int = Field(137, ge=8, le=4096, description="image width, pixels")
    height: int = Field(137, ge=8, le=4096, description="image height, pixels")
    view_mode: Literal["random", "grid"] = Field("random", description="random: uniform in the ranges (3D-R2N2); "
                                                 "grid: evenly spaced azimuths on grid_rings elevations")
    azimuth_deg: tuple[float, float] = Field((0.0, 360.0), description="azimuth range [lo, hi), degrees")
    elevation_deg: tuple[float, float] = Field((25.0, 30.0), description="elevation range [lo, hi), degrees, "
                                               "inside (-90, 90)")
    distance_ratio: tuple[float, float] = Field((0.65, 0.95), description="camera distance range as a fraction "
                                                "of max_distance_diagonals x bbox diagonal")
    max_distance_diagonals: float = Field(1.75, gt=0, description="maximum camera distance in bbox diagonals "
                                          "(3D-R2N2: 1.75 for unit-diagonal ShapeNet objects)")
    camera_distance: Literal["relative", "metric"] = Field("relative", description="relative: distance_ratio x "
                                                           "max_distance_diagonals x bbox diagonal (3D-R2N2; it "
                                                           "carries the object's size); metric: U[distance_m) metres, "
                                                           "independent of the object")
    distance_m: tuple[float, float] = Field((0.55, 0.75), description="metric mode: camera distance range [lo, hi), "
                                            "metres")
    fov_deg: float = Field(R2N2_FOV_DEG, gt=1, lt=179, description="field of view over the longer image side, "
                           "degrees (3D-R2N2: 35 mm lens, 32 mm sensor)")
    grid_rings: int = Field(1, ge=1, description="grid mode: number of elevation rings (num_views divisible by it)")
    up_axis: Literal["auto", "x", "y", "z"] = Field("auto", description="object-frame up axis for azimuth/elevation;"
                                                    " auto: y for ShapeNet sources, z otherwise")
    renderer: Literal["auto", "tiny", "egl"] = Field("auto", description="tiny: CPU TinyRenderer; egl: GPU plugin; "
                                                     "auto: egl when it is present and renders, else tiny")
    textures: bool = Field(True, description="render the source's materials/textures (False: plain grey)")
    background_rgb: tuple[Byte, Byte, Byte] = Field((255, 255, 255), description="RGB of pixels outside the mask")
    light_direction: tuple[float, float, float] = Field((-0.4, -0.8, -1.0), description="direction TOWARDS the "
                                                        "light, in light_frame (camera: OpenCV x right, y down, "
                                                        "z forward; default above-left, behind the camera)")
    light_frame: Literal["camera", "world"] = Field("camera", description="frame of light_direction; camera keeps "
                                                    "every view lit alike, world = object frame")
    light_color: tuple[Unit, Unit, Unit] = Field((1.0, 1.0, 1.0), description="light RGB in [0, 1]")
    ambient: float = Field(0.6, ge=0, description="ambient coefficient (pybullet default 0.6)")
    diffuse: float = Field(0.35, ge=0, description="diffuse coefficient (pybullet default 0.35)")
    specular: float = Field(0.05, ge=0, description="specular coefficient (pybullet default 0.05)")
    shadow: bool = Field(False, description="cast shadows (TinyRenderer shadow map)")
    png_level: int = Field(1, ge=0, le=9, description="zlib deflate level of the rgb/depth/mask PNGs: 1 is fast, "
                           "9 smallest, 0 stores them uncompressed; the pixels are the same")
    max_total_vertices: int = Field(2_000_000, ge=3, description="source visuals with more vertices are replaced by "
                                    "the watertight mesh (untextured, with a warning)")

    @model_validator(mode="after")
    def _ranges(self):
        for name in ("azimuth_deg", "elevation_deg", "distance_ratio", "distance_m"):
            lo, hi = getattr(self, name)
            if hi < lo:
                raise ValueError(f"{name}: upper bound {hi} is below lower bound {lo}")
        if not (-90 < self.elevation_deg[0] and self.elevation_deg[1] < 90):
            raise ValueError("elevation_deg must lie inside (-90, 90): at the poles the camera roll is undefined")
        if self.distance_ratio[0] <= 0 or self.distance_m[0] <= 0:
            raise ValueError("distance_ratio and distance_m must be positive")
        if self.view_mode == "grid" and self.num_views % self.grid_rings:
            raise ValueError(f"num_views={self.num_views} is not divisible by grid_rings={self.grid_rings}")
        if not np.any(self.light_direction):
            raise ValueError("light_direction must not be zero")
        return self


def _up(obj: ObjectInput, params: RenderParams) -> tuple[str, np.ndarray]:
    axis = params.up_axis if params.up_axis != "auto" else ("y" if obj.object.get("source") == "shapenet" else "z")
    return axis, np.eye(3)[{"x": 0, "y": 1, "z": 2}[axis]]


def _visual(obj: ObjectInput, params: RenderParams, mesh: dict, warn):
    """The source mesh's parts in the object frame, or the watertight mesh when it cannot be used."""
    scale, offset = float(mesh["scale"]), np.asarray(mesh["offset"], np.float64)
    try:
        parts = load_visual(obj.source_file, obj.source_root, scale, offset, warn, textures=params.textures)
    except (ValueError, OSError) as e:
        warn(f"source visual unusable ({e}); rendered the watertight mesh, untextured")
        return parts_from_arrays(mesh["vertices"], mesh["faces"])
    n = sum(len(p.vertices) for p in parts)
    if n > params.max_total_vertices:
        warn(f"source visual has {n} vertices > render.max_total_vertices={params.max_total_vertices}; "
             f"rendered the watertight mesh, untextured")
        return parts_from_arrays(mesh["vertices"], mesh["faces"])
    return parts


def _prepare(obj: ObjectInput, params: RenderParams, warn):
    """(parts, cameras, K) of one object: its visual, and every view's camera."""
    mesh = obj.row("meshes")
    scale = float(mesh["scale"])
    verts = np.asarray(mesh["vertices"], np.float64).reshape(-1, 3)
    if not (np.isfinite(scale) and scale > 0) or len(verts) == 0 or not np.isfinite(verts).all():
        raise BadInput(f"meshes row unusable for rendering (scale={scale}, {len(verts)} vertices)")
    parts = _visual(obj, params, mesh, warn)
    lo, hi = verts.min(0), verts.max(0)
    centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    if diag <= 0:
        raise BadInput("meshes row has a zero-size bounding box")
    vlo = np.min([p.vertices.min(0) for p in parts], 0)
    vhi = np.max([p.vertices.max(0) for p in parts], 0)
    if np.abs(np.r_[vlo - lo, vhi - hi]).max() > 0.05 * diag:
        # the contract says both are in one frame; a mismatch means scale/offset or the source changed
        warn(f"source visual bounds differ from the meshes row bounds by "
             f"{np.abs(np.r_[vlo - lo, vhi - hi]).max() / diag:.0%} of the diagonal")
    # clip planes tight around everything drawn: the depth buffer's precision is spent on the object
    all_lo, all_hi = np.minimum(lo, vlo), np.maximum(hi, vhi)
    radius = 1.01 * float(np.linalg.norm(np.maximum(centre - all_lo, all_hi - centre)))

    axis, up = _up(obj, params)
    metric = params.camera_distance == "metric"  # the drawn "ratio" is then the distance in metres itself
    views = camera.sample_views(obj.rng, params.num_views, params.view_mode, params.azimuth_deg,
                                params.elevation_deg, params.distance_m if metric else params.distance_ratio,
                                params.grid_rings)
    K = camera.intrinsics_from_fov(params.width, params.height, params.fov_deg)
    lighting = Lighting((0.0, 0.0, 1.0), params.light_color, 1.0, params.ambient, params.diffuse,
                        params.specular, params.shadow)
    cams = plan_views(views, centre, 1.0 if metric else diag, radius, axis, up,
                      1.0 if metric else params.max_distance_diagonals, params.light_direction, params.light_frame,
                      lighting)
    if metric and radius > min(c.distance for c in cams) * np.tan(np.radians(params.fov_deg) / 2):
        warn(f"the object's bounding sphere (radius {radius:.3f} m) exceeds the view at the nearest camera "
             f"distance {min(c.distance for c in cams):.3f} m: it may be cut off at the image border")
    return parts, cams, K


def render(obj: ObjectInput, params: RenderParams) -> list[dict]:
    # loading a mesh allocates ~10^4 lists (trimesh parsing, the vertex lists pybullet takes):
    # the duck's scene took 10 ms with collections running, 5 without
    with gc_paused():
        return _render(obj, params)


def _render(obj: ObjectInput, params: RenderParams) -> list[dict]:
    warnings: list[str] = []

    def warn(msg: str) -> None:
        if msg not in warnings:
            warnings.append(msg)
            obj.warn(msg)

    parts, cams, K = _prepare(obj, params, warn)
    scene = Scene(parts, None, params.renderer)
    images, clipped = render_views(scene, cams, K, params.width, params.height, params.background_rgb,
                                   params.png_level)
    if clipped:
        warn("depth beyond 6.5535 m was clipped to 65535 in the 16-bit depth PNG")
    return [dict(object_id=obj.object_id, view=i, **_images(obj.object_id, i, img), intrinsics=K, extrinsics=cam.T,
                 azimuth_deg=cam.azimuth_deg, elevation_deg=cam.elevation_deg, distance=cam.distance,
                 width=params.width, height=params.height, renderer=scene.renderer, warnings=list(warnings))
            for i, (img, cam) in enumerate(zip(images, cams))]


def _images(object_id: str, view: int, pngs: dict) -> dict:
    """The PNGs as Hugging Face Image structs, each named `<object>-<view>-<kind>.png` (the name a viewer
    or a saved copy shows)."""
    return {k: {"bytes": b, "path": f"{object_id}-{view:03d}-{k}.png"} for k, b in pngs.items()}


# version 5: the PNG columns became Image structs {bytes, path}, deflated by zlib (deterministic; ISA-L
# was not across processes); the pixels are those of version 4
# version 6: glTF sources are drawn Z-up (their specification's Y-up turned at load), as their meshes rows are
STAGE = Stage(name="render", table="renders", reads=("meshes",), params=RenderParams, process=render, version=6,
              doc="multi-view RGB/depth/mask renders of the textured source mesh, exact OpenCV cameras")
