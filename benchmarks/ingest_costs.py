#!/usr/bin/env python
"""Where a 1-worker ingest's time goes, and what 2 Dask workers cost beyond the work itself.

The figures behind issue 11's targets 2 and 3 (benchmarks/RESULTS-ingest.md), on one library:

  1. stages: a cProfile of ``ingest(workers=1)`` into a fresh folder, summed per stage (pyarrow's
     float cast, the frame reader's own numpy passes, Parquet writes, FK, Euler angles, sha256,
     reading the files), with the run's wall time without the profiler;
  2. CPU: the serial run's CPU time, and a 2-worker run on a started cluster: the driver's CPU
     (``time.process_time``) and the workers' (the same, asked of each worker before and after);
  3. memory: each worker's peak RSS and unique memory (USS) after every one of ``--rounds``
     ingests in a row on that cluster (forked from this process, which holds no file in memory).

Usage::

    python benchmarks/ingest_costs.py --library DIR --character Aj --character BigVegas [--rounds 4]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, cpu_model, git_state, machine_load, new_cluster  # noqa: E402

if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from pipeline.store.ingest import ingest  # noqa: E402
from pipeline.rig.policy import load_policy  # noqa: E402

# stage -> (file name ending, function name, "tottime" or "cumtime") entries summed from the profile
STAGES = {
    "pyarrow's string-to-float64 cast": [("pyarrow/compute.py", "cast", "tottime")],
    "the frame reader's numpy passes": [("pipeline/bvh/frames.py", "_plain_layout_values", "tottime"),
                                        ("~", "<method 'nonzero' of 'numpy.ndarray' objects>", "tottime"),
                                        ("~", "<built-in method numpy._core._multiarray_umath.count_nonzero>",
                                         "tottime")],
    "Parquet writes (pyarrow write_table)": [("pyarrow/parquet/core.py", "write_table", "tottime")],
    "FK (pipeline.rig.skeleton.fk_positions)": [("pipeline/rig/skeleton.py", "fk_positions", "cumtime")],
    "Euler angles to matrices": [("pipeline/rig/rotations.py", "euler_to_matrix", "cumtime")],
    "sha256": [("~", "<built-in method _hashlib.openssl_sha256>", "tottime")],
    "reading the files": [("~", "<method 'read' of '_io.BufferedReader' objects>", "tottime")],
}


def _fresh(fn):
    out = Path(tempfile.mkdtemp(prefix="palum-ingest-costs-"))
    try:
        return fn(out / "ds")
    finally:
        shutil.rmtree(out, ignore_errors=True)


def stage_times(folders, policy) -> tuple[float, float, dict]:
    """(wall s without the profiler, wall s with it, stage -> seconds in the profile)."""
    _fresh(lambda out: ingest(folders, out, policy, workers=1))  # warm-up: imports, page cache
    started = time.perf_counter()
    _fresh(lambda out: ingest(folders, out, policy, workers=1))
    plain = time.perf_counter() - started
    profile = cProfile.Profile()
    started = time.perf_counter()
    profile.enable()
    _fresh(lambda out: ingest(folders, out, policy, workers=1))
    profile.disable()
    profiled = time.perf_counter() - started
    stats = pstats.Stats(profile).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    found = {}
    for stage, entries in STAGES.items():
        total = 0.0
        for ending, name, column in entries:
            for (file, _, func), (_, _, tottime, cumtime, _) in stats.items():
                if func == name and (file == ending if ending == "~" else file.endswith(ending)):
                    total += tottime if column == "tottime" else cumtime
        found[stage] = total
    return plain, profiled, found


def _cpu() -> float:
    return time.process_time()


def _memory() -> tuple[float, float]:
    import resource

    import psutil  # a dependency of distributed
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, psutil.Process().memory_full_info().uss / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", required=True, help="folder of <Character>/*.bvh (unpacked shared/data/mixamo)")
    parser.add_argument("--character", action="append", required=True, help="a character folder; repeat for more")
    parser.add_argument("--rounds", type=int, default=4, help="2-worker ingests in a row (default: %(default)s)")
    args = parser.parse_args()
    folders = [Path(args.library) / c for c in args.character]
    missing = [str(f) for f in folders if not f.is_dir()]
    if missing:
        raise SystemExit(f"benchmarks/ingest_costs.py: no character folder {', '.join(missing)}")
    policy = load_policy("mixamo")
    print(f"palum-batch ingest costs, {', '.join(args.character)}; {cpu_model()}, {os.cpu_count()} CPUs; "
          f"code {git_state()}; load before: {machine_load()}")

    plain, profiled, stages = stage_times(folders, policy)
    print(f"\n1. ingest workers=1: {plain:.3f} s ({profiled:.3f} s under cProfile); stages in the profile:")
    for stage, seconds in stages.items():
        print(f"   {stage:45s} {seconds:6.3f} s")
    print(f"   {'sum of these':45s} {sum(stages.values()):6.3f} s")

    serial_cpu = time.process_time()
    _fresh(lambda out: ingest(folders, out, policy, workers=1))
    serial_cpu = time.process_time() - serial_cpu
    from dask.distributed import Client

    with new_cluster() as cluster, Client(cluster) as client:
        client.wait_for_workers(2)
        _fresh(lambda out: ingest(folders, out, policy, scheduler=cluster.scheduler_address))  # warm-up
        print(f"\n2. CPU seconds: serial ingest {serial_cpu:.3f}; on a started 2-worker cluster, per run:")
        for round_no in range(args.rounds):
            before, driver = client.run(_cpu), time.process_time()
            started = time.perf_counter()
            _fresh(lambda out: ingest(folders, out, policy, scheduler=cluster.scheduler_address))
            wall, driver = time.perf_counter() - started, time.process_time() - driver
            after = client.run(_cpu)
            workers = sum(after[w] - before[w] for w in after)
            memory = client.run(_memory)
            print(f"   run {round_no + 1}: wall {wall:.3f} s, driver CPU {driver:.3f} s, workers' CPU {workers:.3f} s; "
                  "worker peak RSS / USS: "
                  + ", ".join(f"{rss:.0f} / {uss:.0f} MB" for rss, uss in sorted(memory.values())))
    print(f"\nload after: {machine_load()}")


if __name__ == "__main__":
    main()
