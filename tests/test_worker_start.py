"""How local Dask workers start (pipeline.store.distributed.worker_start_method): forked from a driver
without torch, spawned otherwise, and a forked worker never holds the folder lock of its driver."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pipeline.store.distributed import worker_start_method
from pipeline.store.shards import FolderBusy, FolderLock

REPO = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def _python(code: str, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_workers_are_spawned_from_a_driver_that_has_loaded_torch():
    import torch  # noqa: F401  (the retarget driver has)

    assert worker_start_method() == "spawn"


def test_a_start_method_set_in_dasks_config_is_used_as_it_is():
    import dask

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        assert worker_start_method() == "forkserver"


@pytest.mark.skipif(not LINUX, reason="workers are forked on Linux only")
def test_an_ingest_driver_forks_its_workers_and_gets_the_serial_dataset(tmp_path):
    done = _python("""
        import sys
        from pipeline.store.dataset import open_dataset
        from pipeline.store.distributed import worker_start_method
        from pipeline.store.ingest import ingest
        from pipeline.rig.policy import load_policy
        from pipeline.rig.synthetic import write_example_library

        library = write_example_library(sys.argv[1] + "/library", frames=40)
        policy = load_policy("mixamo")
        assert "torch" not in sys.modules, "ingest imported torch"
        print("method", worker_start_method())
        serial = open_dataset(ingest([library], sys.argv[1] + "/a", policy, split="san").dataset)
        forked = open_dataset(ingest([library], sys.argv[1] + "/b", policy, split="san", workers=2).dataset)
        assert serial.dataset_id == forked.dataset_id
        keys = lambda ds: sorted(zip(ds.clip_table()["character"], ds.clip_table()["clip"]))
        assert keys(serial) == keys(forked) and len(keys(serial)) == 12
        assert serial.skeleton_rows().keys() == forked.skeleton_rows().keys()
        for character, clip in keys(serial):
            a, b = serial.load_clip(character, clip), forked.load_clip(character, clip)
            assert (a.features == b.features).all() and (a.positions == b.positions).all()
        print("ok")
    """, str(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    assert "method fork" in done.stdout and "ok" in done.stdout


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork here")
def test_a_forked_child_does_not_keep_its_parents_folder_lock(tmp_path):
    """A child forked while the folder is locked (a local Dask worker of ingest) closes its copy
    of the lock: once the parent dies, even by SIGKILL, the folder is free at once, while the
    child still runs."""
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import os, sys, time
        from pipeline.store.shards import FolderLock
        FolderLock(sys.argv[1], "ingest").acquire()
        child = os.fork()
        if child == 0:  # the fork hook has run by now: say so, then live on
            open(sys.argv[2], "w").close()
            time.sleep(60)
            os._exit(0)
        while not os.path.exists(sys.argv[2]):  # a loaded machine may schedule the child late
            time.sleep(0.01)
        print(child, flush=True)
        time.sleep(60)
    """), str(tmp_path), str(tmp_path.parent / f"{tmp_path.name}-child-ready")], cwd=REPO, stdout=subprocess.PIPE,
        text=True)
    child = int(holder.stdout.readline())
    try:
        with pytest.raises(FolderBusy, match=f"pid {holder.pid}, ingest"):
            FolderLock(tmp_path).acquire()  # the parent holds it
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        os.kill(child, 0)  # the child is still alive ...
        with FolderLock(tmp_path, "after"):  # ... and does not hold the lock
            pass
    finally:
        for pid in (holder.pid, child):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        holder.stdout.close()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # reap nothing: the child is the holder's; just let it go
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)


def test_local_workers_get_dasks_environment_less_the_malloc_trim_threshold():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_ for its workers, which pins glibc's mmap threshold:
    every large buffer is a fresh mmap (a retarget task ran 1.25-1.6x slower). Our clusters drop it
    and keep the rest (one BLAS/OpenMP thread per worker until a task says otherwise)."""
    import dask
    from dask.distributed import Client

    from pipeline.store.distributed import local_cluster, worker_environment

    assert "MALLOC_TRIM_THRESHOLD_" in dask.config.get("distributed.nanny.pre-spawn-environ")
    assert "MALLOC_TRIM_THRESHOLD_" not in worker_environment()
    assert worker_environment()["OMP_NUM_THREADS"] == 1
    cluster = local_cluster(1)
    try:
        with Client(cluster) as client:
            environ = next(iter(client.run(lambda: dict(os.environ)).values()))
    finally:
        cluster.close()
    assert "MALLOC_TRIM_THRESHOLD_" not in environ and environ.get("OMP_NUM_THREADS") == "1"


def _pid_after(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def test_a_slow_item_does_not_hold_up_the_items_behind_it():
    """Items go to a worker when it is free, not all at once: handed out together, Dask gave each
    worker its share at once, so the item behind a slow one waited while the other worker sat
    idle (ingest chunks of one character take longer than another's; retarget tasks differ 2x)."""
    from pipeline.store.distributed import map_in_order

    pids = list(map_in_order(_pid_after, [2.0, 0.1, 0.1, 0.1, 0.1], workers=2, window=5))
    assert pids[0] not in pids[1:], pids


def _started_at(seconds: float) -> float:
    started = time.time()
    time.sleep(seconds)
    return started


def test_workers_that_join_a_running_cluster_are_given_items():
    """With ``scheduler=``, a cluster may have no worker yet when the run starts: the count of
    worker threads is asked again while an item runs, so workers that join get items at once
    rather than after the first item (which retarget hands out first: its longest)."""
    import threading

    from dask.distributed import LocalCluster

    from pipeline.store.distributed import map_in_order

    cluster = LocalCluster(n_workers=0, processes=False, threads_per_worker=1, dashboard_address=":0",
                           silence_logs=40)
    try:
        threading.Timer(0.3, cluster.scale, args=(3,)).start()
        begun = time.time()
        starts = list(map_in_order(_started_at, [3.0, 3.0, 3.0], scheduler=cluster.scheduler_address))
    finally:
        cluster.close()
    # asked again within a second: about 1.0-1.3 s; before, only once the first item ended (3.3 s)
    assert max(starts) - begun < 2.5, [round(s - begun, 2) for s in starts]


def test_a_window_below_one_is_refused():
    from pipeline.store.distributed import map_in_order

    with pytest.raises(ValueError, match="window"):
        list(map_in_order(_pid_after, [0.0], workers=2, window=-1))


def test_a_failing_task_is_reported_once_by_the_driver():
    """A task that raises on a local cluster: map_in_order raises its exception in the driver (the
    command reports it), and the worker no longer also prints "Compute Failed" with the traceback."""
    done = _python("""
        from pipeline.store.distributed import map_in_order

        def fails_on_three(x):
            if x == 3:
                raise OSError(28, "No space left on device")
            return x

        if __name__ == "__main__":
            try:
                list(map_in_order(fails_on_three, range(6), workers=2))
            except OSError as error:
                print("driver:", error)
        """)
    assert done.returncode == 0, done.stderr
    assert "driver: [Errno 28] No space left on device" in done.stdout
    assert "Compute Failed" not in done.stderr and "No space left" not in done.stderr, done.stderr


def test_a_restarted_worker_is_quiet_too(tmp_path):
    """A worker that dies is restarted by its nanny, which preloads ``pipeline.store.worker_setup`` in it
    as in the first one, so a task failing there is not logged twice either."""
    done = _python("""
        import logging, os, sys, time
        from pathlib import Path
        from pipeline.store.distributed import _TaskFailureFilter, map_in_order

        marker = Path(sys.argv[1])

        def task(x):
            if x == 0 and not marker.exists():
                marker.touch()
                os._exit(1)  # the worker dies; the nanny starts a new one
            time.sleep(0.3)
            quiet = any(isinstance(f, _TaskFailureFilter) for f in logging.getLogger("distributed.worker").filters)
            return os.getpid(), quiet

        if __name__ == "__main__":
            results = set(map_in_order(task, range(8), workers=2))
            print(len({pid for pid, _ in results}), all(quiet for _, quiet in results))
            print("driver keeps no filter:", not logging.getLogger("distributed.worker").filters)
        """, str(tmp_path / "killed"))
    assert done.returncode == 0, done.stderr
    workers, quiet = done.stdout.splitlines()[0].split()
    assert quiet == "True" and int(workers) >= 2, done.stdout
    assert "driver keeps no filter: True" in done.stdout
