"""Running a plain function over many items: in this process or on Dask.

``map_in_order(fn, items, *args, workers=..., scheduler=...)`` yields
``fn(item, *args)`` for every item, in the items' order, so what a run writes
does not depend on which worker finished first. With ``workers <= 1`` and no
scheduler it runs in this process (no Dask at all); with ``workers >= 2`` it
starts a local cluster of that many single-threaded processes; with
``scheduler`` it connects to an existing cluster. Items are handed out one per worker
thread, the next one whenever any worker finishes (not the oldest: a slow item holds up
no other worker), and at most ``window`` (or two per worker thread, when that is more) are
handed out and not yet yielded, so results never pile up in worker memory. ``stop()``,
when given, is asked before each new item is handed out: once it is true no more are, and
the items already handed out are still yielded (so a consumer can clean up after each of them).

How the local cluster's worker processes start (:func:`worker_start_method`): on Linux,
from a driver that has not loaded torch (``ingest`` never does), they are forked, so they
start with the driver's imports in place (a 2-worker cluster is ready in 0.10-0.12 s instead
of 0.49-0.54 s, and closes in 0.04 s instead of 0.13 s, on the 2-core machine of
benchmarks/RESULTS-ingest.md); otherwise they are spawned, Dask's default, because a fork
of a process whose OpenMP runtime (torch's) has started threads can hang in the child.
They are spawned too from a driver that has loaded Blender's ``bpy`` (one that has read an
FBX or glTF file, as a test or a script may before ``ingest``): a forked child inherits the
driver's Blender, bound to a thread it does not run its tasks on, and the first Blender operator
a task calls there kills the worker (SIGSEGV, measured with bpy 5.0.1; a fork whose task thread
imports bpy itself works, as does a spawned worker).
A method set in Dask's config (``distributed.worker.multiprocessing-method``, other than
the default ``spawn``) is always used as it is.
"""

from __future__ import annotations

import collections
import logging
import sys
import time
from typing import Callable, Iterable, Iterator


def worker_start_method() -> str:
    """The multiprocessing start method for a local cluster's workers: Dask's configured one
    when it is not the default ``spawn``; else ``fork`` on Linux when this process has
    imported neither torch nor bpy; else ``spawn``."""
    import dask
    import distributed  # noqa: F401  (loads distributed's config defaults)

    configured = dask.config.get("distributed.worker.multiprocessing-method", "spawn")
    if configured != "spawn":
        return configured
    if sys.platform.startswith("linux") and "torch" not in sys.modules and "bpy" not in sys.modules:
        return "fork"
    return "spawn"


def worker_environment() -> dict:
    """The environment Dask's nannies set before they start a worker process
    (``distributed.nanny.pre-spawn-environ``), less ``MALLOC_TRIM_THRESHOLD_``: with any
    malloc threshold set, glibc no longer raises its mmap threshold as large buffers are freed,
    so every numpy or torch buffer over 128 KiB is a fresh mmap whose pages fault in again. A
    retarget task ran 1.25-1.6x slower on a Dask worker than in this process for that alone
    (3x the page faults, 3x the system time; benchmarks/retarget_scale.py). Without it,
    workers allocate as this process does."""
    import dask
    import distributed  # noqa: F401  (loads distributed's config defaults)

    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", None) or {})
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    return environ


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` single-threaded processes, started by
    :func:`worker_start_method` with :func:`worker_environment`, without a dashboard or log
    noise (each worker preloads ``pipeline.store.worker_setup``: :func:`quiet_task_failures`; the
    caller closes it)."""
    import dask
    from dask.distributed import LocalCluster

    preload = list(dask.config.get("distributed.worker.preload", None) or []) + ["pipeline.store.worker_setup"]
    with dask.config.set({"distributed.worker.multiprocessing-method": worker_start_method(),
                          "distributed.nanny.pre-spawn-environ": worker_environment(),
                          "distributed.worker.preload": preload}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=40)


def map_in_order(fn: Callable, items: Iterable, *args, workers: int = 1, scheduler: str | None = None,
                 window: int | None = None, stop: Callable[[], bool] | None = None) -> Iterator:
    if scheduler is None and workers <= 1:
        for item in items:
            if stop is not None and stop():
                return
            yield fn(item, *args)
        return
    from dask.distributed import Client

    window = window or max(4, 4 * max(workers, 1))
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    cluster = client = None
    try:
        if scheduler is None:
            cluster = local_cluster(workers)
            client = Client(cluster)
        else:
            client = Client(scheduler)
        yield from _in_order(client, fn, iter(items), args, window, _WorkerThreads(client, workers), stop)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


class _TaskFailureFilter(logging.Filter):
    """Drops a Dask worker's "Compute Failed" record (the task, its exception and traceback)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Compute Failed")


def quiet_task_failures() -> None:
    """Run as each worker of a local cluster starts (``pipeline.store.worker_setup``, a restarted one
    too): a task that raises is no longer also logged by its worker. :func:`map_in_order` raises
    that same exception in the driver, where the command reports it once; a user's own cluster
    keeps its logging as it is."""
    logger = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _TaskFailureFilter) for f in logger.filters):
        logger.addFilter(_TaskFailureFilter())


class _WorkerThreads:
    """How many items may be handed out and unfinished: one per worker thread of the cluster, so an
    item waits in the driver until some worker is free rather than in the queue of a busy one.
    Asked of the scheduler at most once a second (workers may join a running cluster)."""

    def __init__(self, client, workers: int):
        self.client, self.fallback = client, max(workers, 1)
        self.count, self.asked = self.fallback, -1.0

    def __call__(self) -> int:
        now = time.monotonic()
        if now - self.asked >= 1.0:
            self.asked = now
            self.count = sum(self.client.nthreads().values()) or self.fallback
        return self.count


def _in_order(client, fn: Callable, iterator: Iterator, args: tuple, window: int, busy: Callable[[], int],
              stop: Callable[[], bool] | None) -> Iterator:
    """Hand items out as workers finish theirs (any of them, not the oldest: a slow item does not
    hold up the others' refills, and no item waits behind another on a busy worker), and yield
    the results in item order. At most ``busy()`` items are handed out and unfinished, and at
    most ``max(window, 2 * busy())`` handed out and not yet yielded (finished results wait in
    the cluster, not here, until their turn; a large cluster is never held to ``window``)."""
    from dask.distributed import wait

    pending: collections.deque = collections.deque()  # handed out, not yet yielded, in item order
    running: set = set()  # handed out, not known to be finished
    exhausted = False
    while True:
        running = {future for future in running if not future.done()}
        threads = busy()
        while not exhausted and len(pending) < max(window, 2 * threads) and len(running) < threads:
            item = next(iterator, _END) if stop is None or not stop() else _END
            if item is _END:
                exhausted = True
                break
            future = client.submit(fn, item, *args, pure=False)
            pending.append(future)
            running.add(future)
        if not pending:
            return
        head = pending[0]
        if not head.done():
            # The head too: a finished result whose worker died is computed again, and is then
            # not in ``running``. At most a second, so workers that join are given items.
            try:
                wait(running | {head}, timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                pass
            continue
        pending.popleft()
        result = head.result()
        head.release()
        yield result


_END = object()
