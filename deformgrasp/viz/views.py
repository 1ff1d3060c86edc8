"""Contact sheets: an object's rendered views as one PNG grid, for people to look at."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image

from ..render.decode import decode_view


def _depth_image(depth: np.ndarray) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8, near = bright, no hit = black (scaled per view)."""
    hit = depth > 0
    out = np.zeros(depth.shape + (3,), np.uint8)
    if hit.any():
        lo, hi = depth[hit].min(), depth[hit].max()
        g = 1.0 - (depth - lo) / max(hi - lo, 1e-9)
        out[hit] = (55 + 200 * g[hit, None]).astype(np.uint8)
    return out


def contact_sheet(rows: Sequence[dict], path: str | Path, depth: bool = True, mask: bool = True,
                  columns: int = 8) -> Path:
    """Write a PNG grid of views for people to look at: per view an RGB tile, with optional
    depth (near = bright) and mask tiles stacked under it. rows: `renders` rows, one object's views."""

    views = [decode_view(r) for r in sorted(rows, key=lambda r: int(r["view"]))]
    if not views:
        raise ValueError("contact_sheet: no rows")
    h, w = views[0]["rgb"].shape[:2]
    pad = 2
    tiles = []
    for v in views:
        stack = [v["rgb"]]
        if depth:
            stack.append(_depth_image(v["depth"]))
        if mask:
            stack.append(np.repeat((v["mask"] * 255).astype(np.uint8)[..., None], 3, -1))
        tiles.append(np.concatenate(stack, 0))
    th, tw = tiles[0].shape[:2]
    ncol = min(columns, len(tiles))
    nrow = -(-len(tiles) // ncol)
    sheet = np.full((nrow * (th + pad) + pad, ncol * (tw + pad) + pad, 3), 128, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, ncol)
        y, x = pad + r * (th + pad), pad + c * (tw + pad)
        sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
    path = Path(path)
    Image.fromarray(sheet).save(path, format="PNG")
    return path
