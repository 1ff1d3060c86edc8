"""Arrow column types for arrays, and the conversions between numpy and Arrow.

Owns: how an array of a documented shape becomes an Arrow column that plain pyarrow,
pandas and Hugging Face `datasets` read with no deformgrasp code. Fixed shapes become
nested fixed-size lists (`mat4` is a fixed_size_list of 4 fixed_size_lists of 4), and
shapes with one free leading dimension (V×3 vertices) become a list of fixed-size lists.
Does not own: which table has which column (the per-table modules beside this one).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import pyarrow as pa


def fixed(value_type: pa.DataType, *shape: int) -> pa.DataType:
    """Nested fixed-size list for an array of exactly `shape`, e.g. fixed(float32, 4, 4)."""
    t = value_type
    for n in reversed(shape):
        t = pa.list_(t, n)
    return t


def ragged(value_type: pa.DataType, *inner: int) -> pa.DataType:
    """List of `inner`-shaped items: an (n, *inner) array with n free, e.g. (V, 3) vertices."""
    return pa.list_(fixed(value_type, *inner) if inner else value_type)


def shape_of(t: pa.DataType) -> tuple[int | None, ...]:
    """The numpy shape a column type holds per row; None marks the free dimension."""
    dims: list[int | None] = []
    while pa.types.is_list(t) or pa.types.is_fixed_size_list(t) or pa.types.is_large_list(t):
        dims.append(t.list_size if pa.types.is_fixed_size_list(t) else None)
        t = t.value_type
    return tuple(dims)


def leaf_type(t: pa.DataType) -> pa.DataType:
    while pa.types.is_list(t) or pa.types.is_fixed_size_list(t) or pa.types.is_large_list(t):
        t = t.value_type
    return t


def _fixed_from_flat(flat: np.ndarray, t: pa.DataType) -> pa.Array:
    """Build a (nested) fixed-size-list array from a flat numpy buffer of leaf values."""
    if not pa.types.is_fixed_size_list(t):
        return pa.array(flat, type=t)
    child = _fixed_from_flat(flat, t.value_type)
    return pa.FixedSizeListArray.from_arrays(child, t.list_size)


def to_arrow(values: Sequence[Any], t: pa.DataType) -> pa.Array:
    """Convert one column of row values to Arrow, fast for numpy arrays.

    values : sequence of length n_rows; each item is a scalar, or an array whose shape
             matches `shape_of(t)` (the first dimension free for list types).
    """
    dims = shape_of(t)
    if not dims:
        return pa.array(list(values), type=t)
    np_leaf = leaf_type(t).to_pandas_dtype()
    if pa.types.is_fixed_size_list(t):
        n = len(values)
        per_row = int(np.prod(dims))
        arr = np.asarray(values, dtype=np_leaf).reshape(n * per_row) if n else np.zeros(0, np_leaf)
        return _fixed_from_flat(arr, t)
    # A list of fixed-shape items: concatenate rows, keep offsets.
    inner = dims[1:]
    rows = [np.asarray(v, dtype=np_leaf).reshape(-1, *inner) if inner else np.asarray(v, dtype=np_leaf).reshape(-1)
            for v in values]
    lengths = np.array([len(r) for r in rows], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = np.concatenate([r.reshape(-1) for r in rows]) if rows else np.zeros(0, np_leaf)
    child = _fixed_from_flat(flat.astype(np_leaf, copy=False), t.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), child)


def _leaf_values(arr: pa.Array) -> np.ndarray:
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    return arr.to_numpy(zero_copy_only=False)


def to_numpy(arr: pa.Array | pa.ChunkedArray) -> list[np.ndarray] | np.ndarray:
    """Arrow column back to numpy: one stacked array for fixed shapes, a list for ragged ones."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    dims = shape_of(arr.type)
    if not dims:
        return arr.to_numpy(zero_copy_only=False)
    if all(d is not None for d in dims):
        return _leaf_values(arr).reshape(len(arr), *dims)
    inner = dims[1:]
    # `offsets` of a sliced list array index into its whole, unsliced child.
    offsets = arr.offsets.to_numpy()
    flat = _leaf_values(arr.values)
    per = int(np.prod(inner)) if inner else 1
    return [flat[int(a) * per:int(b) * per].reshape(-1, *inner) if inner else flat[int(a):int(b)]
            for a, b in zip(offsets[:-1], offsets[1:])]


# Short names used across the table modules.
f32 = pa.float32()
f64 = pa.float64()
i32 = pa.int32()
i64 = pa.int64()
string = pa.string()
binary = pa.binary()
vec3 = fixed(f32, 3)
mat3 = fixed(f64, 3, 3)
mat4 = fixed(f64, 4, 4)
# A PNG as Hugging Face's Image feature stores it: the file's bytes and a name (path) for it.
IMAGE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
