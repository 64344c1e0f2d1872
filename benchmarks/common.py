"""Helpers the benchmark scripts share: machine load, CPU name, code version."""

from __future__ import annotations

import hashlib
import os
import platform
import gc
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def machine_load() -> str:
    """1-min load average and Linux CPU pressure ("some avg60": % of time some task waited for a CPU)."""
    parts = []
    if hasattr(os, "getloadavg"):
        parts.append(f"loadavg1 {os.getloadavg()[0]:.2f}")
    try:
        some = Path("/proc/pressure/cpu").read_text().split("\n")[0]
        parts.append("cpu pressure avg60 " + some.split("avg60=")[1].split()[0] + "%")
    except (OSError, IndexError):
        pass
    return ", ".join(parts) or "unknown"


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo; platform.processor() is often empty on Linux)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_state() -> str | None:
    """HEAD commit, with "+dirty" when tracked files differ from it (None outside git)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def code_fingerprint(package: str) -> str:
    """sha256 (12 hex) of REPO/<package>/*.py, to tell which version of the code a result is for."""
    digest = hashlib.sha256()
    for path in sorted((REPO / package).glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def new_cluster():
    """The local cluster palum-batch starts for workers=2 (pipeline.store.distributed.map_in_order)."""
    from pipeline.store.distributed import local_cluster

    return local_cluster(2)


def time_cluster_start(closes: list[float]) -> float:
    """Seconds to start a 2-worker cluster until both workers are ready; appends the close time."""
    from dask.distributed import Client

    t0 = time.perf_counter()
    cluster = new_cluster()
    client = Client(cluster)
    client.wait_for_workers(2)
    took = time.perf_counter() - t0
    t0 = time.perf_counter()
    client.close()
    cluster.close()
    closes.append(time.perf_counter() - t0)
    return took


def run_rounds(measures, repeats: int, after_each=None, label_width: int = 46) -> None:
    """Round-robin: every round runs each measure once, so a burst of load from a neighbour
    on the shared machine hits all rows alike instead of one row's repeats; every other round
    runs them in reverse, so no row always runs right after the same one (in a fixed order, a
    baseline timed after our row on the same data read 0.88-0.97x of identical code). A measure
    has ``fn`` (returns its own time in seconds, or None to be timed here), ``label`` and
    ``times``; ``after_each(measure)`` runs after each timing (e.g. to record memory)."""
    for round_no in range(repeats):
        for m in (measures if round_no % 2 == 0 else measures[::-1]):
            gc.collect()
            t0 = time.perf_counter()
            own = m.fn()
            m.times.append(own if own is not None else time.perf_counter() - t0)
            if after_each is not None:
                after_each(m)
            print(f"  round {round_no + 1}/{repeats}: {m.label:<{label_width}} {m.times[-1]:7.3f}s", file=sys.stderr,
                  flush=True)


def fmt(value, spec: str) -> str:
    """``value`` formatted with ``spec``, or "-" for None."""
    return "-" if value is None else format(value, spec)
