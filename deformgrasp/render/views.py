"""An object's views: where each camera is, and each view rendered and encoded as PNGs.

Owns the camera of every view (look-at from azimuth, elevation and distance about an up axis,
clip planes that hug the object, the light in the camera or the object frame) and the loop that
renders a `Scene` once per camera into RGB, depth and mask PNG bytes. The sampling of azimuth,
elevation and distance is `geometry.camera.sample_views`; the renderer is `render.bullet`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry import camera
from . import png
from .bullet import CLEAR_RGB, ZBUF_HIT, Lighting, Scene


@dataclass
class ViewCamera:
    """One view's camera: OpenCV extrinsics T (4, 4) world(object)-to-camera, clip planes and light."""

    azimuth_deg: float
    elevation_deg: float
    distance: float
    T: np.ndarray
    near: float
    far: float
    light: Lighting


def plan_views(views: np.ndarray, centre: np.ndarray, diag: float, radius: float, axis: str, up: np.ndarray,
               max_distance_diagonals: float, light_direction, light_frame: str,
               lighting: Lighting) -> list[ViewCamera]:
    """Cameras for the (n, 3) (azimuth_deg, elevation_deg, distance_ratio) rows of camera.sample_views.

    Distance = ratio x max_distance_diagonals x diag. Clip planes hug the sphere of `radius` about
    `centre` that holds everything drawn. light_direction points towards the light, in the camera
    frame (light_frame "camera": every view lit alike) or the object frame ("world"); `lighting`
    gives the other light settings (its direction and distance are set per view).
    """
    ldir = np.asarray(light_direction, np.float64)
    ldir = ldir / np.linalg.norm(ldir)
    views = np.asarray(views, np.float64).reshape(-1, 3)
    dists = views[:, 2] * max_distance_diagonals * diag
    eyes = centre + camera.spherical_eye(views[:, 0], views[:, 1], dists, axis)  # elementwise: as one by one
    Ts = camera.look_at_many(eyes, centre, up)
    if light_frame == "camera":
        lights = Ts[:, :3, :3].transpose(0, 2, 1) @ ldir  # R^T d: the camera-frame light in the world
    else:
        lights = np.tile(ldir, (len(Ts), 1))
    cams = []
    for (az, el, _), dist, T, world_light in zip(views.tolist(), dists.tolist(), Ts, lights.tolist()):
        near, far = max(dist - radius, 0.01 * dist), dist + radius
        light = replace(lighting, direction=tuple(world_light), distance=2.0 * dist)
        cams.append(ViewCamera(float(az), float(el), float(dist), T, near, far, light))
    return cams


def render_views(scene: Scene, cams: list[ViewCamera], K: np.ndarray, width: int, height: int,
                 background_rgb, png_level: int) -> tuple[list[dict], bool]:
    """Each camera's view of `scene` as dict(rgb, depth, mask) PNG bytes, and whether any depth was
    clipped at 65535 (6.5535 m). The mask is where the depth buffer was hit (the object is all
    there is in the scene); pixels outside it get `background_rgb`, unless that is the renderer's
    own clear colour already."""
    bg = np.asarray(background_rgb, np.uint8)
    composite = tuple(background_rgb) != CLEAR_RGB[scene.renderer]
    out, clipped = [], False
    for cam in cams:
        rgba, zbuf = scene.render(K, cam.T, width, height, cam.near, cam.far, cam.light)
        mask = zbuf < ZBUF_HIT
        depth, c = png.depth_values_scanlines(camera.linear_depth(zbuf[mask], cam.near, cam.far), mask)
        clipped |= c
        out.append(dict(rgb=png.encode_rgb_png(rgba, mask if composite else None, bg, png_level),
                        depth=png.finish_png(depth, png_level), mask=png.encode_mask_png(mask, png_level)))
    return out, clipped
