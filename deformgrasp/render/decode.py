"""A `renders` row back as arrays: images, depth in metres, mask, and the exact camera.

`decode_view` is the reader every consumer uses (the schema's docs point here); `back_project`
(from geometry.camera) is its partner, turning a depth image into object-frame points.
"""
from __future__ import annotations

import numpy as np

from ..geometry.camera import back_project  # noqa: F401  (re-exported: decode_view's partner)
from .png import DEPTH_UNIT_M, decode_png


def png_bytes(value) -> bytes:
    """The PNG of an image column however it was read: the Image struct as pyarrow and pandas give it
    ({'bytes': ..., 'path': ...}), or bare bytes (renders tables before render stage version 5)."""
    return value["bytes"] if isinstance(value, dict) else value


def image_array(value) -> np.ndarray:
    """An image column's pixels: from PNG bytes or an Image struct (see png_bytes), or from the PIL
    image that Hugging Face `datasets` decodes it to."""
    if hasattr(value, "mode") and hasattr(value, "size"):  # a PIL image
        return np.asarray(value, dtype=np.uint16) if value.mode.startswith("I") else np.asarray(value)
    return decode_png(png_bytes(value))


def decode_view(row: dict) -> dict:
    """A `renders` row -> dict(rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 = none),
    mask (H, W) bool, K (3, 3) float64, T_world_to_cam (4, 4) float64 OpenCV)."""
    return dict(rgb=image_array(row["rgb"]),
                depth=image_array(row["depth"]).astype(np.float32) * np.float32(DEPTH_UNIT_M),
                mask=_as_mask(image_array(row["mask"])),
                K=np.asarray(row["intrinsics"], np.float64).reshape(3, 3),
                T_world_to_cam=np.asarray(row["extrinsics"], np.float64).reshape(4, 4))


def _as_mask(a: np.ndarray) -> np.ndarray:
    """A decoded mask PNG as bool: 1-bit PNGs decode to bool already; 8-bit ones are > 127."""
    return a if a.dtype == bool else a > 127
