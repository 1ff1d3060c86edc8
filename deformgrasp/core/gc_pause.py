"""`gc_paused()`: no cyclic garbage collection inside a block that allocates many small objects.

Why: CPython runs a collection every ~700 net allocations, and each older-generation pass walks
every live container of the process (~10^5 with trimesh, scipy and pyarrow loaded). Code that
makes 10^4 tuples or lists at once (mesh parsing, the vertex lists pybullet takes, the index
tuples embreex copies fastest) then spends more time collecting than working. Nothing made in
such a block forms reference cycles that must die early; collection resumes afterwards.
"""
from __future__ import annotations

import gc
from contextlib import contextmanager


@contextmanager
def gc_paused():
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
