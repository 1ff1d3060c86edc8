"""Pinhole camera math: intrinsics from a field of view, look-at extrinsics, OpenCV <-> OpenGL.

Conventions (the only ones stored anywhere in deformgrasp):
- Camera frame is OpenCV: x right, y down, z forward (the optical axis).
- `K` (3, 3) float64 in pixels; pixel (u, v) = (column, row) with pixel *centres* at integer
  coordinates, so the centre of a W x H image is ((W - 1) / 2, (H - 1) / 2).
- `T` (4, 4) float64 maps world (here: object frame) points to the camera: x_cam = T @ [x_obj, 1].
- Depth is z-depth: the camera-frame z of the surface point (distance along the optical axis,
  not the length of the ray through the pixel).

OpenGL/pybullet use a camera looking down -z with y up, so  T_gl = diag(1, -1, -1, 1) @ T_cv.
pybullet takes 4x4 matrices as 16 floats in column-major order (`gl_matrix_list`).
Owns no renderer: only numpy in, numpy out.
"""
from __future__ import annotations

import numpy as np

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def intrinsics_from_fov(width: int, height: int, fov_deg: float) -> np.ndarray:
    """K (3, 3) for square pixels whose field of view `fov_deg` spans the image's LONGER side.

    (Blender's default 'auto' sensor fit, which 3D-R2N2's 35 mm lens on a 32 mm sensor used.)
    """
    f = 0.5 * max(width, height) / np.tan(np.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def spherical_eye(azimuth_deg: np.ndarray, elevation_deg: np.ndarray, distance: np.ndarray,
                  up_axis: str = "z") -> np.ndarray:
    """Camera centres (n, 3) on spheres about the origin.

    up_axis 'z': eye = d (cos e cos a, cos e sin a, sin e).  For 'y' (ShapeNet) and 'x' the axes are
    permuted cyclically (keeps the frame right-handed): 'y' gives d (cos e sin a, sin e, cos e cos a),
    so azimuth 0 looks from +z towards the origin.
    """
    a, e = np.radians(np.asarray(azimuth_deg, float)), np.radians(np.asarray(elevation_deg, float))
    d = np.asarray(distance, float)
    local = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1) * d[..., None]
    # local (h1, h2, up) -> world axes; cyclic so that h1 x h2 = up
    perm = {"z": (0, 1, 2), "x": (1, 2, 0), "y": (2, 0, 1)}[up_axis]
    out = np.empty_like(local)
    out[..., perm[0]], out[..., perm[1]], out[..., perm[2]] = local[..., 0], local[..., 1], local[..., 2]
    return out


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World-to-camera T (4, 4), OpenCV: z towards `target`, image y pointing away from `up`.

    eye, target, up : (3,). Raises ValueError when looking straight along `up` (roll undefined).
    """
    return look_at_many(np.asarray(eye, np.float64)[None], target, up)[0]


def look_at_many(eyes: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """look_at for (n, 3) eyes at once -> (n, 4, 4): one numpy pass for all of an object's views."""
    eyes = np.asarray(eyes, dtype=np.float64).reshape(-1, 3)
    target, up = np.asarray(target, np.float64), np.asarray(up, np.float64)
    z = target - eyes
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(z, up)
    nx = np.linalg.norm(x, axis=1, keepdims=True)
    if (nx < 1e-9).any():
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= nx
    y = np.cross(z, x)  # image down = -up projected onto the image plane
    T = np.zeros((len(eyes), 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, :3] = np.stack([x, y, z], 1)
    T[:, :3, 3] = -np.einsum("nij,nj->ni", T[:, :3, :3], eyes)
    return T


def gl_projection(K: np.ndarray, width: int, height: int, near: float, far: float,
                  pixel_shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """OpenGL projection (4, 4) that renders exactly the OpenCV camera K.

    Derived for a rasteriser sampling pixel (i, j) at NDC x = 2 (i + 0.5) / W - 1 (y flipped),
    i.e. standard OpenGL. `pixel_shift` (du, dv) corrects a rasteriser that samples elsewhere:
    the projection is built for cx - du, cy - dv so that the rendered image obeys K itself.
    """
    cx, cy = K[0, 2] - pixel_shift[0], K[1, 2] - pixel_shift[1]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * K[0, 0] / width
    P[0, 1] = -2.0 * K[0, 1] / width
    P[0, 2] = 1.0 - 2.0 * (cx + 0.5) / width
    P[1, 1] = 2.0 * K[1, 1] / height
    P[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def gl_view(T_cv: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (4, 4) from an OpenCV world-to-camera T."""
    return CV_TO_GL @ T_cv


def cv_from_gl_view(V_gl: np.ndarray) -> np.ndarray:
    """OpenCV world-to-camera T from an OpenGL view matrix (4, 4) (e.g. pybullet's, reshaped column-major)."""
    return CV_TO_GL @ np.asarray(V_gl, dtype=np.float64)


def gl_matrix_list(M: np.ndarray) -> list[float]:
    """A 4x4 matrix as pybullet wants it: 16 floats, column-major."""
    return np.asarray(M, dtype=np.float64).T.reshape(-1).tolist()


def linear_depth(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth-buffer values in [0, 1] -> z-depth in metres, same shape (float32)."""
    z = np.asarray(zbuf, dtype=np.float32)  # float32 is exact enough (1e-7 relative) and twice as fast
    # far * near / (far - (far - near) * z), in float32, in one buffer
    d = np.multiply(z, np.float32(far - near))
    np.subtract(np.float32(far), d, out=d)
    return np.divide(np.float32(far * near), d, out=d)


def project(points: np.ndarray, K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (n, 3) world -> (uv (n, 2) pixels, z (n,) z-depth in metres)."""
    pc = np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ K.T)[:, :2] / z[:, None]
    return uv, z


def back_project(depth: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    """depth (H, W) z-depth in metres (0 or non-finite = no hit) -> (n, 3) world points, row-major order."""
    depth = np.asarray(depth, dtype=np.float64)
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    pc = np.stack([x, y, z], -1)
    R, t = T[:3, :3], T[:3, 3]
    return (pc - t) @ R  # R^T (p - t) for each row


def sample_views(rng: np.random.Generator, n: int, mode: str, azimuth_deg: tuple[float, float],
                 elevation_deg: tuple[float, float], distance_ratio: tuple[float, float],
                 rings: int = 1) -> np.ndarray:
    """(n, 3) rows of (azimuth_deg, elevation_deg, distance_ratio).

    random : each uniform in its [lo, hi) range, as 3D-R2N2 (draws from `rng` only).
    grid   : `rings` elevations evenly over [lo, hi] (the midpoint for one ring), n / rings azimuths
             evenly spaced from azimuth lo over 360 degrees, distance ratio at the range midpoint.
    """
    if mode == "random":
        lo = np.array([azimuth_deg[0], elevation_deg[0], distance_ratio[0]], float)
        hi = np.array([azimuth_deg[1], elevation_deg[1], distance_ratio[1]], float)
        return lo + rng.random((n, 3)) * (hi - lo)
    if mode != "grid":
        raise ValueError(f"unknown view mode {mode!r}")
    per = n // rings
    elev = [0.5 * sum(elevation_deg)] if rings == 1 else np.linspace(*elevation_deg, rings)
    az = azimuth_deg[0] + 360.0 * np.arange(per) / per
    return np.array([(a, e, 0.5 * sum(distance_ratio)) for e in elev for a in az], float)
