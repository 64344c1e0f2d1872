"""Running a plain function over many items: in this process or on Dask.

``map_in_order(fn, items, *args, workers=..., scheduler=...)`` yields
``fn(item, *args)`` for every item, in the items' order, so what a run writes
does not depend on which worker finished first. With ``workers <= 1`` and no
scheduler it runs in this process (no Dask at all); with ``workers >= 2`` it
starts a local cluster of that many single-threaded processes; with
``scheduler`` it connects to an existing cluster. At most ``window`` items are
in flight, so results never pile up in worker memory. ``stop()``, when given, is asked
before each new item is handed out: once it is true no more are, and the items already
handed out are still yielded (so a consumer can clean up after each of them).
"""

from __future__ import annotations

import collections
from typing import Callable, Iterable, Iterator


def map_in_order(fn: Callable, items: Iterable, *args, workers: int = 1, scheduler: str | None = None,
                 window: int | None = None, stop: Callable[[], bool] | None = None) -> Iterator:
    if scheduler is None and workers <= 1:
        for item in items:
            if stop is not None and stop():
                return
            yield fn(item, *args)
        return
    from dask.distributed import Client, LocalCluster

    window = window or max(4, 2 * max(workers, 1))
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        pending: collections.deque = collections.deque()
        iterator = iter(items)
        for item in iterator:
            pending.append(client.submit(fn, item, *args, pure=False))
            if len(pending) >= window:
                break
        while pending:
            future = pending.popleft()
            result = future.result()
            future.release()
            nxt = None if stop is not None and stop() else next(iterator, None)
            if nxt is not None:
                pending.append(client.submit(fn, nxt, *args, pure=False))
            yield result
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
