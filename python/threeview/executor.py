"""One executor for threeview's independent pieces of work (the jobs of ``threeview batch``, the
chunks of trials of ``threeview simulate``, the per-image features and per-triplet
initialisations of ``threeview sfm``): in this process (serial), on a dask.distributed
LocalCluster of worker processes (the default, one single-threaded worker per core), or on an
existing Dask cluster given by its scheduler address.

Tasks carry paths and small parameters, never images: each worker reads its own inputs, so
nothing large goes through the scheduler. A task that raises is re-run ``retries`` times; the
tasks of a worker that dies are re-run on another worker by the scheduler itself (up to its
``distributed.scheduler.allowed-failures``, 3 by default), after which their outcome is a
``KilledWorker`` error.
"""

from __future__ import annotations

import logging
import os
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

from . import __version__
from .errors import InvalidInputError

#: Re-runs of a task that raised (a job of ``batch`` records its own errors and never raises).
RETRIES = 1
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT_S = 10


@dataclass
class Outcome:
    """The result of ``fn(items[index])``, or the error that ended it after the retries."""

    index: int
    value: Any = None
    error: BaseException | None = None


def _threeview_version() -> str:
    return __version__


class Executor:
    """``workers=0``: in this process, one task at a time, or ``threads`` at a time on a thread
    pool (for tasks that spend their time in code that releases the GIL: OpenCV, the Rust core).
    ``workers=N`` (default: the number of cores): a
    LocalCluster of N worker processes with one thread each (the Rust core's own thread pool is
    limited to one thread per worker, so N workers use N cores). ``scheduler="tcp://host:8786"``:
    an existing cluster, whose workers must have this threeview installed and see the input and
    output paths. Use as a context manager; it closes what it started. (Worker processes are
    spawned: a script that starts a LocalCluster needs multiprocessing's ``if __name__ ==
    "__main__":`` guard.)"""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *, threads: int = 1, retries: int = RETRIES,
                 dashboard_address: str | None = ":8787", quiet: bool = True):
        if workers is not None and workers < 0:
            raise InvalidInputError(f"invalid workers: {workers}, expected 0 (serial) or more", "workers")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise InvalidInputError(f"invalid threads: {threads!r}, expected a positive integer", "threads")
        self.threads = threads
        if scheduler is not None and workers is not None:
            raise InvalidInputError("invalid workers: give either a number of local workers or a scheduler address, not both", "workers")
        self.retries = retries
        self.dashboard_address = dashboard_address
        self.client = self.cluster = None
        if scheduler is not None:
            self.mode = "remote"
            self.client = _connect(scheduler)
            self._check_workers(scheduler)
        elif workers == 0:
            self.mode = "serial"
        else:
            from dask.distributed import Client, LocalCluster

            self.mode = "local"
            n = workers or os.cpu_count() or 1
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=dashboard_address,
                                        silence_logs=logging.ERROR if quiet else logging.WARNING,
                                        env={"RAYON_NUM_THREADS": "1"},
                                        # without a dashboard, its HTTP server (health checks) on any free port
                                        scheduler_kwargs=None if dashboard_address else {"dashboard_address": ":0"})
            self.client = Client(self.cluster)

    def _check_workers(self, scheduler: str) -> None:
        try:
            versions = self.client.run(_threeview_version)
        except Exception as exc:  # a worker that cannot import threeview fails here
            self.close()
            raise InvalidInputError(f"invalid scheduler {scheduler}: its workers cannot run threeview ({type(exc).__name__}: {exc})",
                                    "scheduler") from None
        if not versions:
            self.close()
            raise InvalidInputError(f"invalid scheduler {scheduler}: it has no workers", "scheduler")
        other = {w: v for w, v in versions.items() if v != __version__}
        if other:
            self.close()
            raise InvalidInputError(f"invalid scheduler {scheduler}: workers run another threeview version {other} "
                                    f"(this is {__version__})", "scheduler")

    @property
    def workers(self) -> int:
        """Worker processes (1 when serial)."""
        return 1 if self.client is None else len(self.client.scheduler_info()["workers"])

    @property
    def dashboard_link(self) -> str | None:
        if self.client is None or (self.mode == "local" and self.dashboard_address is None):
            return None
        return self.client.dashboard_link

    def running(self) -> int:
        """Tasks now on the workers (0 when serial: asked between its tasks)."""
        if self.client is None:
            return 0
        return sum(len(keys) for keys in self.client.processing().values())

    def map(self, fn: Callable, items: Sequence, *, name: str | None = None) -> Iterator[Outcome]:
        """``fn(item)`` for every item, yielded as they complete (in order when serial). ``fn``
        must be importable by the workers (a module-level function or a ``functools.partial``
        of one). An error is returned in its outcome, not raised, so one task never ends the
        others."""
        if self.client is None:
            yield from self._map_serial(fn, items)
            return
        from dask.distributed import as_completed

        prefix = f"{name or getattr(fn, '__name__', 'task')}-{uuid.uuid4().hex[:8]}"  # unique keys, readable on the dashboard
        futures = [self.client.submit(fn, item, key=f"{prefix}-{k}", retries=self.retries, pure=False) for k, item in enumerate(items)]
        index = {f.key: k for k, f in enumerate(futures)}
        try:
            for future in as_completed(futures):
                k = index[future.key]
                try:
                    yield Outcome(k, value=future.result())
                except Exception as exc:  # the task's own error after its retries, or KilledWorker
                    yield Outcome(k, error=exc)
                future.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def _map_serial(self, fn, items) -> Iterator[Outcome]:
        if self.threads == 1:
            yield from (self._run(fn, k, item) for k, item in enumerate(items))
            return
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(self.threads)
        try:
            futures = [pool.submit(self._run, fn, k, item) for k, item in enumerate(items)]
            yield from (f.result() for f in futures)
        finally:
            # An interrupt or an abandoned iteration drops the tasks not yet started.
            pool.shutdown(wait=True, cancel_futures=True)

    def _run(self, fn, k: int, item) -> Outcome:
        for _ in range(self.retries + 1):
            try:
                return Outcome(k, value=fn(item))
            except Exception as exc:
                outcome = Outcome(k, error=exc)
        return outcome

    def describe(self) -> str:
        if self.mode == "serial":
            return "serial (this process)" if self.threads == 1 else f"this process, {self.threads} threads"
        where = "local cluster" if self.mode == "local" else f"cluster at {self.client.scheduler.address}"
        link = self.dashboard_link
        n = self.workers
        return f"{where}, {n} worker{'s' * (n != 1)}" + (f", dashboard {link}" if link else "")

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _connect(scheduler: str):
    from dask.distributed import Client

    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise InvalidInputError(f"invalid scheduler {scheduler}: cannot connect ({type(exc).__name__}: {exc})", "scheduler") from None
