"""ShapeNet's `.binvox` voxel files: write and read, no third-party code.

Format (binvox by P. Min, as read by binvox-rw-py): an ASCII header

    #binvox 1
    dim D D D
    translate tx ty tz
    scale s
    data

then run-length bytes: (value, count) pairs, value 0 or 1, count 1..255. The runs
cover the D^3 voxels in the order  index = x*D*D + z*D + y  (y fastest, then z, then
x): "x-z-y order". Voxel (x, y, z) has its centre at translate + scale*((x, y, z) +
0.5)/D, so translate is the cube's minimum corner and scale its side.

Here grids are always indexed occ[x, y, z] (like the `voxels` table); the reordering to
and from x-z-y happens only inside this module. With a `voxels` row:
translate = origin, scale = pitch * resolution.
"""
from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np


def _rle(flat: np.ndarray) -> bytes:
    """(m,) bool -> run-length (value, count) byte pairs, runs split at 255."""
    flat = flat.astype(np.uint8)
    change = np.flatnonzero(np.diff(flat)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(flat)]]))
    values = flat[starts]
    # A run longer than 255 becomes ceil(len / 255) pairs of the same value.
    pieces = -(-lengths // 255)
    vals = np.repeat(values, pieces)
    counts = np.full(len(vals), 255, dtype=np.int64)
    last = np.cumsum(pieces) - 1
    counts[last] = lengths - 255 * (pieces - 1)
    return np.column_stack([vals, counts]).astype(np.uint8).tobytes()


def write_binvox(path_or_file: str | Path | BinaryIO, occ: np.ndarray, translate, scale: float) -> None:
    """Write a cubic grid as a .binvox file.

    occ       : (D, D, D) bool indexed [x, y, z]
    translate : (3,) the cube's minimum corner
    scale     : the cube's side (same units as translate)
    """
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise ValueError(f"binvox needs a cubic grid, got shape {occ.shape}")
    d = occ.shape[0]
    t = [float(x) for x in np.asarray(translate, dtype=np.float64).reshape(3)]
    header = (f"#binvox 1\ndim {d} {d} {d}\ntranslate {t[0]!r} {t[1]!r} {t[2]!r}\n"
              f"scale {float(scale)!r}\ndata\n").encode("ascii")
    # [x, y, z] -> [x, z, y] so that C order runs y fastest, then z, then x.
    body = _rle(np.transpose(occ, (0, 2, 1)).reshape(-1))
    if hasattr(path_or_file, "write"):
        path_or_file.write(header + body)
    else:
        Path(path_or_file).write_bytes(header + body)


def read_binvox(path_or_file: str | Path | BinaryIO):
    """Read a .binvox file.

    Returns occ (D, D, D) bool indexed [x, y, z], translate (3,) float64, scale float.
    """
    data = path_or_file.read() if hasattr(path_or_file, "read") else Path(path_or_file).read_bytes()
    end = data.index(b"\n")
    if not data[:end].startswith(b"#binvox"):
        raise ValueError("not a binvox file (first line is not '#binvox')")
    fields, pos = {}, end + 1
    while True:  # header lines up to 'data'; the RLE bytes follow it
        end = data.index(b"\n", pos)
        words = data[pos:end].split()
        pos = end + 1
        if words and words[0] == b"data":
            break
        if words:
            fields[words[0]] = words[1:]
    dims = [int(x) for x in fields[b"dim"]]
    if len(dims) != 3 or len(set(dims)) != 1:
        raise ValueError(f"only cubic binvox grids are supported, got dim {dims}")
    translate = np.array([float(x) for x in fields[b"translate"]], dtype=np.float64)
    scale = float(fields[b"scale"][0])
    raw = np.frombuffer(data[pos:], dtype=np.uint8)
    values, counts = raw[0::2], raw[1::2]
    flat = np.repeat(values.astype(bool), counts)
    if flat.size != int(np.prod(dims)):
        raise ValueError(f"binvox data has {flat.size} voxels, header says {dims}")
    # stored as [x, z, y] (y fastest) -> [x, y, z]
    occ = flat.reshape(dims).transpose(0, 2, 1)
    return np.ascontiguousarray(occ), translate, scale
