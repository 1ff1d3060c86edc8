"""Where work units run: local loky worker processes, a Dask cluster, or (library use) this process.

Every executor has the one interface the runner uses: `map_unordered(fn, tasks)` yields
fn(task) as each finishes, in any order, and a worker process that dies (a native crash, an
OOM kill) surfaces as `WorkerDied`, whatever the backend calls it. `slots` says how many tasks
run at once (the runner cuts work finer when more than one does), and `isolated()` gives an
executor that runs each task in a fresh process of its own, for retrying the tasks a dead worker
held one by one. Results never depend on the executor: every task writes deterministic rows of
its own, so the runner never names a backend.
"""
from __future__ import annotations

import contextlib
import warnings
from abc import ABC, abstractmethod
from typing import Callable, Iterable, Iterator

BACKENDS = ("loky", "dask")


class ExecutorError(RuntimeError):
    """The executor cannot be set up (a missing package, an unreachable scheduler); one line."""


class WorkerDied(RuntimeError):
    """A worker process died while it held tasks; they may be unfinished (their output says which)."""


class Executor(ABC):
    slots: int = 1  # tasks that run at once

    @property
    def parallel(self) -> bool:
        return self.slots > 1

    @abstractmethod
    def _map(self, fn: Callable, tasks: list) -> Iterator:
        """fn(task) for each task as each finishes; backend exceptions pass through."""

    def _death(self, exc: BaseException) -> bool:
        """Whether `exc` is this backend's way of saying a worker process died."""
        return False

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator:
        tasks = list(tasks)
        if not tasks:
            return
        try:
            yield from self._map(fn, tasks)
        except Exception as e:
            if self._death(e):
                raise WorkerDied(f"{type(e).__name__}: {e}") from e
            raise

    def isolated(self) -> "Executor":
        """An executor that runs tasks in worker processes, so a task that kills its process costs
        only that process (the default: this one)."""
        return self


class InProcess(Executor):
    """Tasks one after another in this process, for library use and debugging: a task that kills its
    process kills the caller too (the CLI never uses it; `--workers 1` is a one-worker pool)."""

    slots = 1

    def _map(self, fn, tasks):
        for t in tasks:
            yield fn(t)

    def isolated(self) -> Executor:
        return Loky(1)


def worker_env(workers: int) -> dict[str, str]:
    """The environment of `workers` local workers: joblib's own rule for its loky backend (each
    worker's OpenMP, OpenBLAS, MKL and numexpr pools get cores // workers threads, unless this
    process's environment already sets them. The stages hold any other pool, such as a TBB one,
    to OMP_NUM_THREADS: joblib's ENABLE_IPC for TBB needs an IPC-enabled TBB, which the copies
    wheels vendor are not).

    Without it every worker starts a thread per core in each library: on 2 cores, 2 workers ran
    the main job's chunks with 1.3x the CPU time of 1 worker (OpenBLAS threads spin while they
    wait), and the 2 workers came out 1.28x one worker instead of 1.60x.
    """
    from joblib._parallel_backends import LokyBackend  # the rule Parallel(backend="loky") applies

    return LokyBackend()._prepare_worker_env(n_jobs=workers)


def _has_class_named(exc: BaseException, names: set[str]) -> bool:
    return bool({c.__name__ for c in type(exc).__mro__} & names)


class Loky(Executor):
    """Local worker processes: loky's reusable process pool (the one joblib uses), with any number of
    workers, one included, so a native crash in a task costs that task, never the caller. A worker
    that dies breaks the pool: loky raises TerminatedWorkerError (or BrokenProcessPool), which is
    WorkerDied here; the next map starts a fresh pool."""

    def __init__(self, workers: int):
        if workers < 1:
            raise ExecutorError("--workers must be at least 1")
        self.slots = workers

    def _map(self, fn, tasks):
        from joblib.executor import get_memmapping_executor
        from joblib.externals.loky import as_completed

        # joblib's own reusable pool (what Parallel(backend="loky") uses): one pool per process,
        # shared with any joblib code in it, kept between stages so workers start once
        pool = get_memmapping_executor(self.slots, timeout=300, env=worker_env(self.slots))
        with warnings.catch_warnings():
            # loky retires a worker whose memory grew 300 MB since it started (its leak guard) and
            # starts another; no task is lost, yet it warns "A worker stopped ... memory leak" on
            # every full run (the worker has run several stages by then). A real crash still raises.
            warnings.filterwarnings("ignore", message="A worker stopped while some jobs", category=UserWarning)
            futures = [pool.submit(fn, t) for t in tasks]
            try:
                for f in as_completed(futures):
                    yield f.result()
            finally:
                for f in futures:
                    f.cancel()

    def _death(self, exc):
        return _has_class_named(exc, {"TerminatedWorkerError", "BrokenProcessPool"})


class Dask(Executor):
    """A Dask cluster through joblib's dask backend (tasks are sent to the scheduler at `address`).
    A worker that dies makes the scheduler give up on its tasks: KilledWorker or CommClosedError."""

    def __init__(self, scheduler: str | None, slots: int = 2):
        try:
            import dask.distributed  # noqa: F401
        except ImportError:  # pragma: no cover - dask is a dependency, but say what to install
            raise ExecutorError("--backend dask needs dask.distributed: pip install 'dask[distributed]'") from None
        if not scheduler:
            raise ExecutorError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
        self.scheduler = scheduler
        # How finely to cut work: as for local workers, at least this many tasks at once.
        self.slots = max(2, slots)

    @contextlib.contextmanager
    def _client(self):
        from dask.distributed import Client

        try:
            client = Client(self.scheduler, timeout="20s", set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise ExecutorError(f"cannot reach the Dask scheduler at {self.scheduler}: {e}") from None
        try:
            yield client
        finally:
            client.close()

    def _map(self, fn, tasks):
        from joblib import Parallel, delayed, parallel_config

        with self._client() as client:
            with parallel_config(backend="dask", wait_for_workers_timeout=60, client=client):  # type: ignore[call-arg]
                par = Parallel(n_jobs=-1, return_as="generator_unordered")
                yield from par(delayed(fn)(t) for t in tasks)

    def _death(self, exc):
        return _has_class_named(exc, {"KilledWorker", "CommClosedError"})


def make_executor(backend: str = "loky", workers: int = 1, scheduler: str | None = None) -> Executor:
    """The executor for a command's --backend, --workers and --scheduler."""
    if backend == "loky":
        return Loky(workers)
    if backend == "dask":
        return Dask(scheduler, workers)
    raise ExecutorError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
