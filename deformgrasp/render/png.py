"""The PNG codecs of the `renders` table: fast writers for the render stage and their reader.

Encodings (also in the `renders` schema docs):
- rgb   : 8-bit RGB PNG, background pixels set to the configured colour.
- depth : 16-bit greyscale PNG of z-depth in units of DEPTH_UNIT_M (0.1 mm; 65535 = 6.5535 m);
          0 = no surface. z-depth is the camera-frame z (along the optical axis), not the ray length.
- mask  : 1-bit greyscale PNG, 1 (white) = object, 0 = background (a mask needs one bit; the
          encode is 3x cheaper and the file half the size of an 8-bit one).
PNGs are written by `encode_png` (Up filter, none on 1-bit masks; deflate by zlib level 1). The stage's per-view paths
(`rgb_scanlines`, `depth_scanlines` + `finish_png`) give the same bytes with fewer numpy passes.
Why zlib and not ISA-L (python-isal), which deflated these PNGs about twice as fast: ISA-L's output
for the same input differed between processes. In a main job, 10 of 24,288 depth PNGs came out
with other (valid) bytes than a fresh process gives for the same scanlines (the pixels were
equal), so a rerun did not reproduce the dataset's bytes. zlib is deterministic for a given
level; the extra ~0.3 ms per view is about 7 s of a main job.
"""
from __future__ import annotations

import functools
import io
import struct
import zlib
from typing import NamedTuple

import numpy as np
from PIL import Image

DEPTH_UNIT_M = 1e-4
PNG_LEVEL = 1


class Scanlines(NamedTuple):
    """A PNG image before compression: raw (height, 1 + row bytes) uint8, column 0 = filter type."""

    width: int
    height: int
    bit_depth: int
    colour: int  # PNG colour type: 0 grey, 2 RGB
    raw: np.ndarray


def _up_filtered(rows: np.ndarray) -> np.ndarray:
    """(h, n) uint8 rows -> (h, n + 1) scanlines with the 'Up' filter (each byte minus the one above)."""
    h, n = rows.shape
    raw = np.empty((h, n + 1), np.uint8)
    raw[:, 0] = 2
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])
    return raw


def scanlines(a: np.ndarray) -> Scanlines:
    """(H, W, 3) uint8 RGB, (H, W) uint8 grey or (H, W) uint16 grey -> filtered scanlines (see encode_png)."""
    a = np.asarray(a)
    if a.dtype not in (np.uint8, np.uint16) or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"encode_png: unsupported array {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    rows = a.astype(">u2" if a.dtype == np.uint16 else np.uint8, copy=False).view(np.uint8).reshape(h, -1)
    return Scanlines(w, h, 16 if a.dtype == np.uint16 else 8, 2 if a.ndim == 3 else 0, _up_filtered(rows))


def rgb_scanlines(rgba: np.ndarray, mask: np.ndarray | None, background) -> Scanlines:
    """Renderer output -> RGB scanlines: rgba (H, W, 4) uint8, mask (H, W) bool, background (3,) uint8.

    Pixels outside `mask` get `background` (mask None: the pixels are taken as they are, for
    a renderer whose clear colour is the background already); alpha is dropped. Exactly
    `scanlines(np.where(mask[..., None], rgba[..., :3], background))`, at a fraction of the cost:
    the composite is one select on whole 4-byte pixels and the Up filter runs on contiguous rows
    (both per byte, so alpha never leaks into RGB); only the final alpha drop is strided.
    """
    h, w = np.shape(rgba)[:2]
    if mask is None:
        comp = np.ascontiguousarray(rgba, dtype=np.uint8).reshape(h, 4 * w)
    else:
        mask = np.asarray(mask, bool)
        px = np.ascontiguousarray(rgba, dtype=np.uint8).reshape(h, w, 4).view(np.uint32).reshape(h, w)
        bg = np.zeros(4, np.uint8)
        bg[:3] = background
        comp = np.where(mask, px, bg.view(np.uint32)[0]).view(np.uint8).reshape(h, 4 * w)
    filt = np.empty_like(comp)
    filt[0] = comp[0]
    np.subtract(comp[1:], comp[:-1], out=filt[1:])
    raw = np.empty((h, 3 * w + 1), np.uint8)
    raw[:, 0] = 2
    body = raw[:, 1:].view()
    body.shape = (h, w, 3)  # a view into raw (raises rather than copy)
    f4 = filt.reshape(h, w, 4)
    for c in range(3):
        body[..., c] = f4[..., c]
    return Scanlines(w, h, 8, 2, raw)


def depth_scanlines(depth_m: np.ndarray, valid: np.ndarray) -> tuple[Scanlines, bool]:
    """depth_m (H, W) float metres, valid (H, W) bool -> (16-bit scanlines, True if any depth was clipped).

    Valid pixels: rint(depth / DEPTH_UNIT_M) clipped to [1, 65535]; others 0.
    """
    valid = np.asarray(valid, bool)
    return depth_values_scanlines(np.asarray(depth_m)[valid], valid)


def depth_values_scanlines(values_m: np.ndarray, valid: np.ndarray) -> tuple[Scanlines, bool]:
    """depth_scanlines given only the valid pixels' depths (values_m = depth_m[valid], row-major).

    Why: an object covers a fraction of the frame, so quantising just its pixels and scattering
    them into a zeroed image halves the per-view depth cost at 137 px.
    """
    v = np.asarray(values_m)
    if v.dtype.kind != "f":
        v = v.astype(np.float64)
    q = np.divide(v, v.dtype.type(DEPTH_UNIT_M))  # a fresh array, finished in place
    np.rint(q, out=q)
    clipped = bool(q.max(initial=0) > 65535)
    np.clip(q, 1, 65535, out=q)
    h, w = valid.shape
    img = np.zeros((h, w), ">u2")  # PNG is big-endian
    img[valid] = q
    return Scanlines(w, h, 16, 0, _up_filtered(img.view(np.uint8).reshape(h, 2 * w))), clipped


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(tag)))


@functools.lru_cache(maxsize=64)
def _png_head(width: int, height: int, bit_depth: int, colour: int) -> bytes:
    """Signature + IHDR, the same for every view of a size and kind (built once)."""
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0))


_PNG_TAIL = _chunk(b"IEND", b"")


_IDAT_CRC = zlib.crc32(b"IDAT")


def finish_png(s: Scanlines, level: int = PNG_LEVEL) -> bytes:
    """Compress scanlines into PNG bytes (one IDAT, zlib `level` 0-9: 0 stores, 9 is smallest)."""
    idat = zlib.compress(s.raw, level)  # raw is C-contiguous: no bytes copy
    return b"".join((_png_head(s.width, s.height, s.bit_depth, s.colour), struct.pack(">I", len(idat)), b"IDAT",
                     idat, struct.pack(">I", zlib.crc32(idat, _IDAT_CRC)), _PNG_TAIL))


def mask_scanlines(mask: np.ndarray) -> Scanlines:
    """(H, W) bool -> 1-bit greyscale scanlines (no filter: filter type 0), 1 = object.

    Why no filter: on masks the Up filter made the deflate stream larger (297 against 231 bytes
    a view at 137 px, measured on the bundled objects) and cost a numpy pass.
    """
    m = np.asarray(mask, bool)
    h, w = m.shape
    raw = np.empty((h, (w + 7) // 8 + 1), np.uint8)
    raw[:, 0] = 0
    raw[:, 1:] = np.packbits(m, axis=1)
    return Scanlines(w, h, 1, 0, raw)


def encode_mask_png(mask: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """(H, W) bool -> 1-bit greyscale PNG (PIL opens it as mode "1"; numpy gets a bool array)."""
    return finish_png(mask_scanlines(mask), level)


def encode_png(a: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """(H, W, 3) uint8 -> RGB PNG, (H, W) uint8 -> greyscale PNG, (H, W) uint16 -> 16-bit greyscale PNG.

    A minimal writer (one IDAT, the 'Up' filter on every row, ISA-L deflate at `level`), because Pillow's
    adaptive filtering costs as much as the render at 137 px; the output is standard PNG.
    """
    return finish_png(scanlines(a), level)


def encode_rgb_png(rgba: np.ndarray, mask: np.ndarray, background, level: int = PNG_LEVEL) -> bytes:
    """encode_png of rgba[..., :3] with pixels outside `mask` set to `background` (see rgb_scanlines)."""
    return finish_png(rgb_scanlines(rgba, mask, background), level)


def depth_to_png(depth_m: np.ndarray, valid: np.ndarray) -> tuple[bytes, bool]:
    """depth_m (H, W) float metres, valid (H, W) bool -> (16-bit PNG bytes, True if any depth was clipped)."""
    s, clipped = depth_scanlines(depth_m, valid)
    return finish_png(s), clipped


def decode_png(b: bytes) -> np.ndarray:
    """PNG bytes -> array: (H, W, 3) uint8, (H, W) uint8, (H, W) uint16 for 16-bit, (H, W) bool for 1-bit."""

    img = Image.open(io.BytesIO(b))
    if img.mode in ("I;16", "I;16B", "I"):
        return np.asarray(img, dtype=np.uint16)
    return np.asarray(img)
