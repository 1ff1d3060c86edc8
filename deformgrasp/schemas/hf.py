"""Hugging Face `datasets` features of a table, written into its Parquet schema.

`datasets` reads a Parquet file's features from the schema metadata key `huggingface`
(`{"info": {"features": {...}}}`) and otherwise infers them from the Arrow types; the PNG columns
of `renders` would then load as raw bytes. Writing every column's feature here (Arrow types as
`Value`/`List`, image columns as `Image`) makes `ds[0]["rgb"]` a PIL image with no deformgrasp code.
The JSON follows `datasets.Features.to_dict()` (a test compares the two); the pipeline itself does
not import `datasets`.
"""
from __future__ import annotations

import json

import pyarrow as pa

# Arrow type -> the dtype name `datasets.Value` uses
_DTYPES = {pa.bool_(): "bool", pa.int8(): "int8", pa.int16(): "int16", pa.int32(): "int32", pa.int64(): "int64",
           pa.uint8(): "uint8", pa.uint16(): "uint16", pa.uint32(): "uint32", pa.uint64(): "uint64",
           pa.float16(): "float16", pa.float32(): "float32", pa.float64(): "float64", pa.string(): "string",
           pa.large_string(): "large_string", pa.binary(): "binary", pa.large_binary(): "large_binary"}


def feature(t: pa.DataType) -> dict:
    """The `datasets` feature (as its to_dict() JSON) of an Arrow column type."""
    if pa.types.is_fixed_size_list(t):
        return {"feature": feature(t.value_type), "length": t.list_size, "_type": "List"}
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        return {"feature": feature(t.value_type), "_type": "List"}
    if t not in _DTYPES:
        raise TypeError(f"no datasets feature for Arrow type {t}")
    return {"dtype": _DTYPES[t], "_type": "Value"}


def features(columns) -> dict:
    """{column name: feature} for schemas.table.Column records; image columns are `Image`."""
    return {c.name: ({"_type": "Image"} if c.image else feature(c.type)) for c in columns}


def metadata(columns) -> dict[str, str]:
    """The Parquet schema metadata entry that carries the features."""
    return {"huggingface": json.dumps({"info": {"features": features(columns)}}, separators=(",", ":"))}
