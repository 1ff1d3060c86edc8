"""`errors`: one row per object a stage could not process; the batch goes on without it."""
from .arrow import string
from .table import TableSchema, column

SCHEMA = TableSchema(
    name="errors",
    version=1,
    doc="Objects a stage failed on, with the reason. A failed object counts as done for that stage "
        "(rerun with --retry-failed to try it again).",
    key=("stage", "object_id"),
    split_by_object=False,
    columns=[
        column("object_id", string, "the object that failed"),
        column("stage", string, "the stage that failed on it"),
        column("error", string, "error kind: the exception class, 'Timeout' or 'Crash'"),
        column("message", string, "one line naming what was wrong"),
        column("param_hash", string, "parameter hash of the stage when it failed"),
    ],
)
