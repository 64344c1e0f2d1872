"""Retarget scale-out (issue 11, target 4): N Dask workers against one 1-thread worker, and memory
against the row count.

Rows of the report, all ``palum.retarget.library.retarget_library`` on the real dataset, every one into a
fresh results folder, in rounds (each round runs every row once, so load from a neighbour hits
all rows alike):

  w1 (1 thread)       ``workers=1``: in this process, torch set to 1 thread - "one 1-thread worker"
  wN (warm)           ``scheduler=`` a pre-started local cluster of N single-threaded worker
                      processes (pipeline.store.distributed.local_cluster) that have imported palum,
                      loaded the model, set torch to 1 thread and run a first task: start-up
                      excluded
  wN (own cluster)    ``workers=N``: retarget_library starts and closes its own cluster (worker
                      start, imports and model loads included; torch threads = cores / N)

The target: wN (warm) >= 0.9 N x w1. The work is all (or ``--clips``) clips of ``--characters``
onto ``--to`` targets (default: 2 characters onto 8), ``--batch-clips`` clips per task, so there
are several tasks per worker and the load evens out.

Memory: after the timed rounds, a fresh warm cluster (a fresh high-water mark) is started and the same work runs at 1/4, 1/2 and all of the clips; after each size, each worker's
peak RSS (``/proc/self/status`` VmHWM) is read. Flat memory: the peak does not grow with rows.

``--profile``: afterwards, cProfile of one w1 run: the share of the time inside the model
(``palum.retarget.worker._infer``) against reading, FK, the foot lock and the writes.

Usage::

    python benchmarks/retarget_scale.py --dataset data/mixamo [--characters Aj --characters BigVegas]
        [--to T ...] [--clips 16] [--batch-clips 4] [--workers 2] [--repeats 3] [--no-own-cluster]
        [--profile] [--json-out FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import json
import os
import pstats
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import code_fingerprint, cpu_model, machine_load  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "models" / "palum-small" / "checkpoint.pt"
TARGET = 0.9


def _warm(checkpoint: str) -> dict:
    """On a worker: 1 torch thread, the model in the worker's cache."""
    import torch

    from palum.retarget import worker as retarget_worker
    torch.set_num_threads(1)
    retarget_worker.cached_model(checkpoint, "cpu")
    return {"pid": os.getpid(), "torch_threads": torch.get_num_threads()}


def _peak_rss_mb() -> float | None:
    """On a worker: its peak RSS (VmHWM), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return None


def _select(dataset_dir: str, characters: list[str], targets: list[str], clips: int) -> list[tuple]:
    from pipeline.store.dataset import open_dataset

    table = open_dataset(dataset_dir).clip_table()
    pairs = []
    for character in characters:
        names = sorted(table.loc[table["character"] == character, "clip"])
        if not names:
            raise SystemExit(f"{dataset_dir}: no clips of {character!r}")
        pairs += [(character, clip, target) for clip in names[:clips or None] for target in targets]
    return pairs


class Runner:
    """One retarget_library call per measure, into a fresh folder under ``scratch``."""

    def __init__(self, args, scratch: Path):
        self.args, self.scratch, self.count = args, scratch, 0

    def run(self, pairs, **how) -> float:
        from palum.retarget.library import retarget_library

        self.count += 1
        out = self.scratch / f"run-{self.count}"
        started = time.perf_counter()
        summary = retarget_library(self.args.dataset, sorted({t for _, _, t in pairs}), out,
                                   checkpoint=self.args.checkpoint, pairs=pairs,
                                   batch_clips=self.args.batch_clips, **how)
        took = time.perf_counter() - started
        if summary["errors"] or summary["rows"] != len(pairs):
            raise SystemExit(f"{summary['rows']} rows of {len(pairs)}, {summary['errors']} errors: "
                             f"{summary['error_rows'][:3]}")
        shutil.rmtree(out)
        return took


def _profile_share(runner: Runner, pairs) -> dict:
    profile = cProfile.Profile()
    profile.enable()
    total = runner.run(pairs, workers=1)
    profile.disable()
    stats = pstats.Stats(profile, stream=io.StringIO())
    share = {}
    for (file, _, name), row in stats.stats.items():
        if file.endswith("retarget_worker.py") and name in ("_infer", "_lock_feet", "_load_clips", "compute_rows"):
            share[name] = row[3]
        if file.endswith("results.py") and name == "write_part":
            share["write_part"] = row[3]
    return {"total_s": total, **{k: v for k, v in sorted(share.items())}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default=str(REPO / "data" / "mixamo"))
    parser.add_argument("--checkpoint", default=str(SHIPPED))
    parser.add_argument("--characters", action="append", default=None, help="source characters (default: Aj, BigVegas)")
    parser.add_argument("--to", action="append", default=None,
                        help="target characters (default: the dataset's first 8)")
    parser.add_argument("--clips", type=int, default=16, help="clips per source character (0: all)")
    parser.add_argument("--batch-clips", type=int, default=4, help="clips per task")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-own-cluster", action="store_true", help="skip the row with the cluster start")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--json-out")
    args = parser.parse_args(argv)

    import torch
    from dask.distributed import Client

    from pipeline.store.dataset import open_dataset
    from pipeline.store.distributed import local_cluster

    characters = args.characters or ["Aj", "BigVegas"]
    targets = args.to or open_dataset(args.dataset).characters[:8]
    pairs = _select(args.dataset, characters, targets, args.clips)
    n = args.workers
    torch.set_num_threads(1)
    load_before = machine_load()
    scratch = Path(tempfile.mkdtemp(prefix="retarget-scale-"))
    runner = Runner(args, scratch)
    cluster = local_cluster(n)
    client = Client(cluster)
    try:
        client.wait_for_workers(n)
        client.run(_warm, str(Path(args.checkpoint).resolve()))
        rows = {"w1 (1 thread)": lambda: runner.run(pairs, workers=1),
                f"w{n} (warm)": lambda: runner.run(pairs, scheduler=cluster.scheduler_address)}
        if not args.no_own_cluster:
            rows[f"w{n} (own cluster)"] = lambda: runner.run(pairs, workers=n)
        warm_up = [p for p in pairs if p[2] == targets[0]][: 2 * n * args.batch_clips]  # a task or two each
        runner.run(warm_up, workers=1)  # this process's model cache, imports and first inference
        runner.run(warm_up, scheduler=cluster.scheduler_address)  # the workers' first tasks
        times = {label: [] for label in rows}
        for round_no in range(args.repeats):
            for label, fn in rows.items():
                times[label].append(fn())
                print(f"  round {round_no + 1}/{args.repeats}: {label:<20} {times[label][-1]:7.2f}s",
                      file=sys.stderr, flush=True)
        memory = []
        client.close()
        cluster.close()
        cluster = local_cluster(n)  # fresh workers: a fresh high-water mark
        client = Client(cluster)
        client.wait_for_workers(n)
        client.run(_warm, str(Path(args.checkpoint).resolve()))
        full = max(1, len(pairs) // (len(characters) * len(targets)))
        for clips in sorted({max(1, full // 4), max(1, full // 2), full}):
            sized = _select(args.dataset, characters, targets, clips)
            runner.run(sized, scheduler=cluster.scheduler_address)
            memory.append({"rows": len(sized), "worker_peak_rss_mb": sorted(client.run(_peak_rss_mb).values())})
        profile = _profile_share(runner, pairs) if args.profile else None
    finally:
        client.close()
        cluster.close()
        shutil.rmtree(scratch, ignore_errors=True)
    return _report(args, characters, targets, pairs, times, memory, profile, load_before)


def _report(args, characters, targets, pairs, times, memory, profile, load_before) -> int:
    n = args.workers
    tasks = -(-len({(c, k) for c, k, _ in pairs}) // args.batch_clips)
    print(f"\npalum-batch retarget scale-out benchmark, {datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}")
    print(f"{len(pairs)} rows: {', '.join(characters)} ({len(pairs) // len(characters) // len(targets)} clips each) onto "
          f"{len(targets)} targets ({', '.join(targets)}); {tasks} tasks of {args.batch_clips} clips; "
          f"{args.repeats} rounds; {cpu_model()}, {os.cpu_count()} CPUs; palum code {code_fingerprint('palum')}\n")
    print(f"| {'measure':<20} | best s | median s | rows/s best | rows/s median |")
    print(f"|{'-' * 22}|--------|----------|-------------|---------------|")
    for label, values in times.items():
        best, median = min(values), statistics.median(values)
        print(f"| {label:<20} | {best:6.2f} | {median:8.2f} | {len(pairs) / best:11.1f} | {len(pairs) / median:13.1f} |")
    w1 = times["w1 (1 thread)"]
    result = {"rows": len(pairs), "tasks": tasks, "times": times, "memory": memory, "profile": profile}
    print("\nratios (of rows/s):")
    for label in times:
        if label.startswith(f"w{n}"):
            best = min(w1) / min(times[label])
            median = statistics.median(w1) / statistics.median(times[label])
            verdict = "met" if best >= TARGET * n else "NOT MET"
            print(f"  {label} / w1 (1 thread): {best:.2f}x best, {median:.2f}x median   "
                  f"(target >= {TARGET * n:.1f}x: {verdict}); scaling efficiency {best / n:.2f} best")
            result[label] = {"best": best, "median": median}
    print("\nworker peak RSS (VmHWM) after each size, on a restarted warm cluster:")
    for entry in memory:
        print(f"  {entry['rows']:6d} rows: {', '.join(f'{m:.0f} MB' for m in entry['worker_peak_rss_mb'])}")
    if profile:
        total = profile["total_s"]
        print(f"\nprofile of one w1 run ({total:.2f} s; cumulative, so nested entries overlap):")
        for name, seconds in profile.items():
            if name != "total_s":
                print(f"  {name:<14} {seconds:7.2f} s  {100 * seconds / total:5.1f}%")
    print(f"\nmachine load before: {load_before}; after: {machine_load()}")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
