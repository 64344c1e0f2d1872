"""Preloaded by every worker of a local cluster that palum-batch starts
(``distributed.worker.preload``, set by :func:`pipeline.store.distributed.local_cluster`): a nanny
passes it to each worker it starts, a worker it restarts after a crash included."""

from __future__ import annotations


def dask_setup(worker) -> None:
    """Dask's preload hook, run as the worker starts."""
    from pipeline.store.distributed import quiet_task_failures

    quiet_task_failures()
