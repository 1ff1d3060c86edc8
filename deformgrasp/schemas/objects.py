"""`objects`: one row per source object that ingest accepted; every other table keys on it."""
import pyarrow as pa

from .arrow import f64, i64, string
from .table import TableSchema, column

SCHEMA = TableSchema(
    name="objects",
    version=1,
    doc="One row per source object. `object_id` is stable across runs and machines and safe in file names.",
    columns=[
        column("object_id", string, "stable id: '<source>-<path slug>', safe in file names"),
        column("category", string, "category name (ShapeNet taxonomy name, bundled object name, or folder name)"),
        column("synset", string, "ShapeNet synset id, or '' for other sources"),
        column("source", string, "source kind: bundled, shapenet, dir, parametric"),
        column("source_path", string, "mesh path relative to the source root, '/'-separated"),
        column("source_sha256", string, "sha256 of the mesh file bytes"),
        column("split", string, "train, val or test, from a hash of object_id and the recipe's ratios; every "
               "per-object table's shards follow it (files train-*, validation-*, test-*)"),
        column("source_scale", f64, "scale the source itself declares (a URDF mesh scale), 1.0 if none"),
        column("num_vertices", i64, "vertex count of the source mesh as loaded"),
        column("num_faces", i64, "face count of the source mesh as loaded"),
        column("bounds", pa.list_(pa.list_(f64, 3), 2), "source-frame axis-aligned bounds [[min xyz], [max xyz]] (glTF: turned Z-up)", "source units"),
    ],
)
