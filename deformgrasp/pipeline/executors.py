"""Where work units run: this process, local loky workers, or a Dask cluster, all through joblib.

The runner hands over a function and a list of tasks and gets results back as they
finish, in any order; nothing else about the executor leaks out. Results do not depend
on which executor ran them, because every task writes deterministic rows of its own.
"""
from __future__ import annotations

import contextlib
import warnings
from typing import Callable, Iterable, Iterator

from joblib import Parallel, delayed, parallel_config

BACKENDS = ("loky", "dask")


class ExecutorError(RuntimeError):
    pass


@contextlib.contextmanager
def _dask_client(scheduler: str | None):
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover - dask is a dependency, but say what to install
        raise ExecutorError("--backend dask needs dask.distributed: pip install 'dask[distributed]'") from None
    if not scheduler:
        raise ExecutorError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
    try:
        client = Client(scheduler, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError) as e:
        raise ExecutorError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
    try:
        yield client
    finally:
        client.close()


def map_unordered(fn: Callable, tasks: Iterable, *, backend: str = "loky", workers: int = 1,
                  scheduler: str | None = None) -> Iterator:
    """Yield fn(task) for every task as each finishes.

    loky with workers == 1 runs in this process (joblib's sequential backend), which
    keeps single-worker runs cheap to start and easy to debug.
    """
    tasks = list(tasks)
    if not tasks:
        return
    if backend == "loky":
        par = Parallel(n_jobs=workers, backend="loky", return_as="generator_unordered", max_nbytes=None)
        with warnings.catch_warnings():
            # loky retires a worker whose memory grew 300 MB since it started (its leak guard) and
            # starts another; no task is lost, yet it warns "A worker stopped ... memory leak" on
            # every full run (the worker has run several stages by then). A real crash still raises.
            warnings.filterwarnings("ignore", message="A worker stopped while some jobs", category=UserWarning)
            yield from par(delayed(fn)(t) for t in tasks)
    elif backend == "dask":
        with _dask_client(scheduler) as client:
            with parallel_config(backend="dask", wait_for_workers_timeout=60, client=client):  # type: ignore[call-arg]
                par = Parallel(n_jobs=-1, return_as="generator_unordered")
                yield from par(delayed(fn)(t) for t in tasks)
    else:
        raise ExecutorError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
