"""Embree's thread pool (oneTBB) held to the process's thread budget, `OMP_NUM_THREADS`.

Embree builds its BVHs on oneTBB, and embreex's wheel ships its own copy of libtbb with no way to
configure it: every `EmbreeScene` starts a device with TBB's default of one thread per core. Our
scenes are small (a BVH over 20k faces builds in ~3 ms), so TBB's extra workers mostly spin while
they wait for work: measured on this 2-core machine, 5 inside/outside checks of 200k points
against a 20k-face sphere took the same wall time with TBB's 2 threads as pinned to 1 core
(1.0-1.2 s against 1.04 s) but 1.45-1.55 s of CPU against 1.0 s. With 2 pipeline workers on 2 cores
those spinning threads take the other worker's core, which is what kept 2 workers from scaling.

The budget is the one the executors already give each worker: joblib's loky rule sets
`OMP_NUM_THREADS` to cores // workers, and Dask's nanny sets it to 1. Outside a worker (no
`OMP_NUM_THREADS`), TBB keeps its default. TBB's own `global_control(max_allowed_parallelism)` is
the limit, created through libtbb's exported C++ entry points because no Python package wraps the
copy embreex loads; TBB applies the smallest live limit, so Embree's own (unlimited) one loses.
"""
from __future__ import annotations

import ctypes
import glob
import os

_MAX_ALLOWED_PARALLELISM = 0  # tbb::global_control::parameter, oneTBB 2021+ (d1 ABI)

# oneTBB's exported entry points behind tbb::global_control (Itanium-mangled, d1/r1 ABI versions)
_CREATE = "_ZN3tbb6detail2r16createERNS0_2d114global_controlE"
_DESTROY = "_ZN3tbb6detail2r17destroyERNS0_2d114global_controlE"
_ACTIVE_VALUE = "_ZN3tbb6detail2r127global_control_active_valueEi"


class _GlobalControl(ctypes.Structure):
    """The memory layout of tbb::detail::d1::global_control: TBB keeps a pointer to it while it lives."""

    _fields_ = [("value", ctypes.c_size_t), ("reserved", ctypes.c_ssize_t), ("param", ctypes.c_int)]


_applied = False
_limit: _GlobalControl | None = None  # alive for the life of the process: TBB reads it in place


def _libtbb() -> ctypes.CDLL | None:
    """The libtbb embreex loaded (its own vendored copy), found among this process's mapped files,
    else beside embreex's package; None when neither holds one (another platform's wheel layout)."""
    paths: list[str] = []
    try:
        with open("/proc/self/maps") as maps:
            paths = [ln.split(None, 5)[-1].strip() for ln in maps if "libtbb" in ln]
    except OSError:
        pass
    if not paths:
        import embreex

        here = os.path.dirname(embreex.__file__)
        paths = sorted(glob.glob(os.path.join(here, "..", "embreex*libs", "*tbb*"))
                       + glob.glob(os.path.join(here, ".dylibs", "*tbb*")))
    for p in paths:
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        if all(hasattr(lib, s) for s in (_CREATE, _DESTROY, _ACTIVE_VALUE)):
            return lib
    return None


def tbb_thread_limit() -> int | None:
    """TBB's current max_allowed_parallelism in this process (None when libtbb is not found)."""
    lib = _libtbb()
    if lib is None:
        return None
    f = lib[_ACTIVE_VALUE]
    f.restype, f.argtypes = ctypes.c_size_t, [ctypes.c_int]
    return int(f(_MAX_ALLOWED_PARALLELISM))


def set_tbb_thread_limit(threads: int) -> bool:
    """Hold TBB (so Embree) to `threads` threads in this process, replacing any limit set here before.
    Returns whether libtbb was found and the limit applied."""
    global _limit
    lib = _libtbb()
    if lib is None:
        return False
    create, destroy = lib[_CREATE], lib[_DESTROY]
    create.argtypes = destroy.argtypes = [ctypes.POINTER(_GlobalControl)]
    create.restype = destroy.restype = None
    new = _GlobalControl(value=max(1, int(threads)), reserved=0, param=_MAX_ALLOWED_PARALLELISM)
    create(ctypes.byref(new))
    if _limit is not None:
        destroy(ctypes.byref(_limit))
    _limit = new
    return True


def follow_thread_budget() -> None:
    """Once per process, before the first Embree scene: TBB's limit = `OMP_NUM_THREADS` when it is set."""
    global _applied
    if _applied:
        return
    _applied = True
    budget = os.environ.get("OMP_NUM_THREADS", "").strip()
    if budget.isdigit() and int(budget) >= 1:
        set_tbb_thread_limit(int(budget))
