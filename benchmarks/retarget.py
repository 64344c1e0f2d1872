#!/usr/bin/env python
"""Retargeting throughput: a plain per-clip loop vs. batching vs. ``retarget_library`` (1 and 2 workers).

All measures run in one process, on the same clips (the first ``--clips`` clips of the
``--characters``, in (character, clip) order, each onto every ``--to`` target), in
``--repeats`` rounds; each round runs every measure once, so a burst of load on a shared
machine hits all rows alike. The table reports the best and the median time, clips/s and
windows/s (a "clip" is one clip x target result; a window is one ``window``-frame piece the
model sees, ``palum.retarget.infer.window_starts``), and each row's speed over row 1, measured in the
same run.

  1. loop            the model loaded once; for each clip one ``RetargetJob`` and one
                     ``palum.retarget.infer.retarget_clips([job])`` call (no batching across clips):
                     the baseline. Clips are read into memory before the timing.
  2. batched         the same process and model, ``retarget_clips(all jobs, batch_size=32)``
                     (windows of all clips batched together); clips in memory, as in 1
  3. library w1      ``palum.retarget.library.retarget_library(workers=1)`` in this process: reads the
                     clips' shards, infers (per task, batched), FK of the output, writes Parquet
                     parts into a fresh temp dir each time (model cached in-process, as a
                     long-lived caller would have it)
  4a. library w2     ``retarget_library(workers=2)``: it starts (and closes) its own local
                     Dask cluster; worker start-up and their model loads included
  4b. cluster start  ``LocalCluster(2 processes)`` start until the Client sees both workers
  4c. library w2     on a pre-started cluster (``scheduler=address``) whose workers have
      (warm)         imported palum and loaded the model: start-up excluded
  5. copy w1         ``retarget_library(method="copy", workers=1)``: the machinery (read,
                     FK, write) with no model
  2/3 on cuda        the rows 2 and 3 again with ``device="cuda"`` when CUDA is available

Memory: the peak RSS of this process (``resource.getrusage``) after each row of the first
round (a high-water mark, so it only grows down the table) and before the warm-up, and the
peak RSS of each worker of the pre-started cluster, asked with ``client.run`` before closing
it: ``/proc/self/status`` VmHWM, next to ``getrusage``'s ru_maxrss, which on Linux starts at
this process's RSS when the worker was spawned (fork+exec keeps the pre-exec high-water mark).

Usage::

    python benchmarks/retarget.py --checkpoint runs/small/checkpoint.pt          # built-in example
    python benchmarks/retarget.py --checkpoint runs/small/checkpoint.pt \\
        --dataset data/mixamo --characters Aj --to BigVegas [--to Goblin_m] \\
        [--clips 32] [--repeats 3] [--batch-clips 16] [--threads N] [--no-dask] [--extra-device cuda]
        [--json-out results.json] [--profile]
    python benchmarks/retarget.py --untrained small ...   # a randomly initialised `small` model

``--checkpoint`` defaults to the shipped model (models/palum-small/checkpoint.pt, the
demo's); when that file does not exist, pass a checkpoint from ``palum-batch train``, or
``--untrained PRESET`` to time a random-init model of that preset (the same cost per
window as a trained one; its output is meaningless, which a throughput figure does not
mind). Without ``--dataset`` the built-in procedural example is generated and ingested
into a temp dir (``--clips`` clips of Robo, onto Stretch). With the defaults (32 clips x 1
target, 3 rounds: two tasks of 16 clips, so the 2 workers of rows 4a/4c can split them evenly) it
is sized to finish in about 2 minutes, well under 4, on an idle 2-core machine with the ``small``
model. The machine should be idle: other processes on the cores slow torch's multi-threaded rows
(1-3 use torch's default thread count, 4a/4c's workers one thread each on 2 cores) far more than
the rest; ``--threads 1`` takes that out of the comparison.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

# Heavy imports (torch, palum, pipeline, dask) happen inside main(): Dask starts its worker
# processes with "spawn", which re-imports this module in every worker, and the cluster
# start-up row should not include torch's import on this module's behalf.

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    code_fingerprint, cpu_model, fmt, git_state, machine_load, new_cluster, run_rounds, time_cluster_start)
if str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

SHIPPED_CHECKPOINT = REPO / "models" / "palum-small" / "checkpoint.pt"  # = cli.demo.SHIPPED_CHECKPOINT
EXAMPLE_SOURCE, EXAMPLE_TARGET = "Robo", "Stretch"


class BenchError(SystemExit):
    def __init__(self, message: str):
        super().__init__(f"benchmarks/retarget.py: {message}")


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------- inputs

def example_dataset(folder: Path, clips: int, frames: int) -> Path:
    """The built-in example (pipeline.rig.synthetic) with ``clips`` procedural clips per character,
    ingested (mixamo policy, 30 fps) and its names embedded (built-in encoder)."""
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy
    from pipeline.rig.synthetic import write_example_library

    golden = 0.618033988749895
    params = {f"Walk {k:03d}": dict(speed=0.6 + 0.8 * ((k * golden) % 1.0), turn=-30.0 + 60.0 * ((k * 0.382) % 1.0),
                                    wave=1.0 if k % 3 == 2 else 0.0) for k in range(max(1, clips))}
    library = write_example_library(folder / "library", frames=frames, clips=params)
    dataset = folder / "dataset"
    summary = ingest([library], dataset, load_policy("mixamo"))
    if summary.rejects_written:
        raise BenchError(f"the example library had {summary.rejects_written} rejects")
    embed_dataset_names(dataset, "builtin")
    return dataset


def untrained_checkpoint(path: Path, preset: str, dataset) -> Path:
    """A random-init checkpoint of ``preset`` for the dataset's built-in name embeddings."""
    import torch

    from palum.model.config import PalumConfig
    from palum.model.network import PalumModel
    from palum.model.checkpoint import save_checkpoint
    from pipeline.names import BUILTIN_ID, NameEmbeddingCache, cache_path

    dim = NameEmbeddingCache(cache_path(dataset.root)).dim(BUILTIN_ID)
    if dim is None:
        raise BenchError(f"{dataset.root}: no {BUILTIN_ID!r} name embeddings for --untrained; run "
                         f"`palum-batch embed-names {dataset.root} --encoder builtin` first")
    torch.manual_seed(0)
    model = PalumModel(PalumConfig.preset(preset, name_emb_dim=int(dim)))
    save_checkpoint(path, model, None, 0, {"name_encoder_id": BUILTIN_ID, "name_encoder_dim": int(dim),
                                           "untrained": preset}, {})
    return path


def split_names(values) -> list[str]:
    return [n.strip() for v in values or [] for n in v.split(",") if n.strip()]


def select_pairs(dataset, characters: list[str] | None, targets: list[str], count: int):
    """(pairs [(character, clip, target)], clip keys [(character, clip)]): the first ``count``
    clips of ``characters`` in (character, clip) order, each onto every target."""
    table = dataset.clip_table()
    if characters:
        unknown = [c for c in characters if c not in dataset.characters]
        if unknown:
            raise BenchError(f"unknown --characters {', '.join(unknown)} in {dataset.root} "
                             f"(characters there: {', '.join(dataset.characters)})")
        table = table[table["character"].isin(characters)]
    keys = [(str(c), str(k)) for c, k in zip(table["character"], table["clip"])][:count]
    if not keys:
        raise BenchError(f"{dataset.root}: no clips selected")
    return [(c, k, t) for c, k in keys for t in targets], keys


# ---------------------------------------------------------------- timing (as benchmarks/ingest.py)

@dataclass
class Measure:
    key: str
    label: str
    clips: int          # clip x target results
    windows: int
    fn: Callable[[], float | None]  # returns its own time (s), or None to be timed around
    note: object = ""
    times: list[float] = field(default_factory=list)
    rss_mb: float | None = None     # this process's peak RSS after the row's first run


def rss_mb(who=resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024  # KiB on Linux




def as_row(m: Measure) -> dict:
    best, median = min(m.times), statistics.median(m.times)
    rate = (lambda n, s: n / s if n else None)
    return {"key": m.key, "label": m.label, "clips": m.clips, "windows": m.windows, "times_s": m.times,
            "best_s": best, "median_s": median,
            "best_clips_s": rate(m.clips, best), "median_clips_s": rate(m.clips, median),
            "best_windows_s": rate(m.windows, best), "median_windows_s": rate(m.windows, median),
            "main_peak_rss_mb": m.rss_mb, "note": str(m.note)}




def print_table(results: list, baseline: str, out=sys.stdout):
    base = next((r for r in results if r["key"] == baseline), None)
    w = max([50] + [len(r["label"]) for r in results])
    head = (f"| {'measure':<{w}} | {'clips':>5} | {'windows':>7} | {'best s':>7} | {'median s':>8} | "
            f"{'clips/s best':>12} | {'clips/s med':>11} | {'win/s best':>10} | {'win/s med':>9} | "
            f"{'x(1) best':>9} | {'x(1) med':>8} | {'main RSS MB':>11} |")
    print(head, file=out)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|", file=out)
    for r in results:
        xb = xm = None
        if base is not None and r["best_clips_s"] is not None:
            xb, xm = r["best_clips_s"] / base["best_clips_s"], r["median_clips_s"] / base["median_clips_s"]
        print(f"| {r['label']:<{w}} | {r['clips']:>5} | {r['windows']:>7} | {r['best_s']:7.3f} | "
              f"{r['median_s']:8.3f} | {fmt(r['best_clips_s'], '12.2f')} | {fmt(r['median_clips_s'], '11.2f')} | "
              f"{fmt(r['best_windows_s'], '10.1f')} | {fmt(r['median_windows_s'], '9.1f')} | "
              f"{fmt(xb, '9.2f')} | {fmt(xm, '8.2f')} | {fmt(r['main_peak_rss_mb'], '11.0f')} |", file=out)


# ---------------------------------------------------------------- machine









# ---------------------------------------------------------------- Dask helpers (run on workers)


def _warm_worker(checkpoint: str, device: str, threads: int) -> dict:
    """Import palum, load the model into the worker's cache, set torch's threads as
    retarget_library does for a cluster it starts itself (cpu_count // workers)."""
    import torch

    from palum.retarget import library as retarget
    default_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    retarget.cached_model(checkpoint, device)
    return {"pid": os.getpid(), "torch_threads_default": default_threads, "torch_threads": torch.get_num_threads(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "model_loads": retarget.MODEL_LOADS}


def proc_status_mb(field_name: str) -> float | None:
    """A memory line of /proc/self/status (VmHWM: peak RSS of this process image, VmRSS: now), MB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _worker_memory() -> dict:
    import torch

    from palum.retarget import library as retarget
    return {"pid": os.getpid(), "ru_maxrss_mb": rss_mb(), "vm_hwm_mb": proc_status_mb("VmHWM"),
            "vm_rss_mb": proc_status_mb("VmRSS"), "torch_threads": torch.get_num_threads(),
            "model_loads": retarget.MODEL_LOADS}


# ---------------------------------------------------------------- main

def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--dataset", help="ingested dataset (default: the built-in example, generated in a temp dir)")
    parser.add_argument("--characters", action="append", metavar="NAME[,NAME...]",
                        help="source characters (repeatable; default: every character; the example: Robo)")
    parser.add_argument("--to", action="append", metavar="TARGET",
                        help="target: a dataset character or a BVH file/folder (repeatable; default: the first "
                             "character that is not a source; the example: Stretch)")
    parser.add_argument("--clips", type=int, default=32,
                        help="the first N clips of the sources (default: %(default)s: two full tasks of the "
                             "library's batch_clips 16, so 2 workers can split them evenly)")
    parser.add_argument("--checkpoint", help=f"PALUM checkpoint (default: the shipped {_rel(SHIPPED_CHECKPOINT)})")
    parser.add_argument("--untrained", metavar="PRESET",
                        help="time a random-init model of this preset (tiny, small, paper) instead of a checkpoint")
    parser.add_argument("--repeats", type=int, default=3,
                        help="rounds; each runs every measure once (default: %(default)s)")
    parser.add_argument("--batch-clips", type=int, default=16,
                        help="retarget_library batch_clips, clips per task (default: %(default)s, the library's)")
    parser.add_argument("--infer-batch", type=int, default=32,
                        help="windows per forward pass, rows 2-5 (default: %(default)s, the library's)")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads in this process, rows 1-3 (default 0: torch's default)")
    parser.add_argument("--example-frames", type=int, default=200,
                        help="frames per generated example clip at 60 fps, ingested at 30 (default: %(default)s, "
                             "about a Mixamo clip)")
    parser.add_argument("--extra-device", action="append", metavar="DEVICE",
                        help="rerun rows 2 and 3 on this torch device (default: cuda when torch.cuda.is_available())")
    parser.add_argument("--no-dask", action="store_true", help="skip the 2-worker rows (4a-4c)")
    parser.add_argument("--foot-lock", action="store_true",
                        help="retarget_library rows with the foot lock (palum's default; off here, so they time "
                             "the same model path as rows 1-2 and agree with them)")
    parser.add_argument("--profile", action="store_true",
                        help="afterwards, cProfile one retarget_library workers=1 run (not timed)")
    parser.add_argument("--json-out", help="also write the results as JSON here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    if args.clips < 1:
        parser.error("--clips must be at least 1")

    started = time.perf_counter()
    load_before = machine_load()
    if hasattr(os, "getloadavg") and os.getloadavg()[0] > 0.5:
        print(f"warning: the machine is busy ({load_before}); the numbers will be noisy, the multi-threaded "
              "rows most of all", file=sys.stderr)
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="palum-bench-retarget-")))
        return _run(args, argv, tmp, stack, started, load_before)


def _checkpoint_argument(args) -> Path | None:
    """The --checkpoint to time (the shipped model by default), None with --untrained."""
    if args.checkpoint and args.untrained:
        raise BenchError("pass --checkpoint or --untrained, not both")
    if args.untrained:
        return None
    checkpoint = Path(args.checkpoint).expanduser() if args.checkpoint else SHIPPED_CHECKPOINT
    if not checkpoint.is_file():
        what = "the shipped model" if not args.checkpoint else "--checkpoint"
        raise BenchError(
            f"no checkpoint at {checkpoint} ({what}).\n"
            f"  Pass --checkpoint PATH, a checkpoint from `palum-batch train` (its OUT/checkpoint.pt),\n"
            f"  or --untrained small to time a randomly initialised `small` model (same cost per window,\n"
            f"  meaningless output).")
    return checkpoint


def _data_arguments(args, tmp: Path):
    """(dataset, source characters or None, target specs, a description) from --dataset or the example."""
    from pipeline.store.dataset import DatasetError, open_dataset

    if args.dataset:
        try:
            dataset = open_dataset(args.dataset)
        except DatasetError as error:
            raise BenchError(str(error)) from None
        sources = split_names(args.characters) or None
        targets = args.to or [next((c for c in dataset.characters if c not in (sources or dataset.characters[:1])),
                                   None)]
        if targets[0] is None:
            raise BenchError(f"{dataset.root}: no character to retarget onto; pass --to")
        return dataset, sources, targets, str(dataset.root)
    print(f"no --dataset: generating the built-in example ({args.clips} clips of {EXAMPLE_SOURCE} and of "
          f"{EXAMPLE_TARGET}, {args.example_frames} frames at 60 fps) ...", file=sys.stderr, flush=True)
    dataset = open_dataset(example_dataset(tmp / "example", args.clips, args.example_frames))
    return (dataset, split_names(args.characters) or [EXAMPLE_SOURCE], args.to or [EXAMPLE_TARGET],
            "built-in example (pipeline.rig.synthetic)")


def _speed_ratios(results: list[dict]) -> dict[str, float]:
    """Each row's clips/s over the loop's, and the library rows over each other (best, median)."""
    ratios = {}
    for r in results:
        if r["key"] != "loop" and r["best_clips_s"] is not None:
            for stat in ("best", "median"):
                ratios[f"{r['key']}_over_loop_{stat}"] = r[f"{stat}_clips_s"] / results[0][f"{stat}_clips_s"]
    by_key = {r["key"]: r for r in results}
    for a, b in (("library_w2", "library_w1"), ("library_w2_warm", "library_w1"), ("library_w1", "batched")):
        if a in by_key and b in by_key:
            for stat in ("best", "median"):
                ratios[f"{a}_over_{b}_{stat}"] = by_key[a][f"{stat}_clips_s"] / by_key[b][f"{stat}_clips_s"]
    return ratios


def _run(args, argv, tmp: Path, stack: contextlib.ExitStack, started: float, load_before: str) -> int:
    """The benchmark after argument parsing: inputs, warm-up and agreement check, the measures'
    rounds, the report (stdout), the JSON and the profile."""
    busy = hasattr(os, "getloadavg") and os.getloadavg()[0] > 0.5
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)

    checkpoint = _checkpoint_argument(args)  # first: the cheapest thing to get wrong

    # ---- data, the model and the jobs of rows 1-2 (everything in memory before any timing)
    bench = _prepare(args, tmp, checkpoint)
    extra_devices = args.extra_device if args.extra_device is not None else (
        ["cuda"] if torch.cuda.is_available() else [])
    meta_out = _run_meta(args, argv, bench, extra_devices, load_before)
    _announce(meta_out)

    # ---- warm-up (not timed) and a check that every path computes the same thing
    rss_start_mb = rss_mb()
    check_n = min(4, len(bench.keys)) * len(bench.target_names)
    agree, extra_models = _warm_up_and_check(bench, check_n, extra_devices)

    # ---- the measures: rows 1-3, the 2-worker rows 4a-4c, row 5, the extra devices' rows
    measures, balance = _process_measures(bench, meta_out)
    worker_info: dict = {}
    warm_client = None
    if not args.no_dask:
        warm_client, dask_measures = _dask_measures(bench, stack, worker_info, check_n, balance)
        measures += dask_measures
    measures += _copy_and_device_measures(bench, extra_devices, extra_models)

    # ---- the rounds
    def record_rss(m: Measure) -> None:
        if m.rss_mb is None:
            m.rss_mb = rss_mb()

    run_rounds(measures, args.repeats, after_each=record_rss, label_width=50)
    if warm_client is not None:
        worker_info["warm_end"] = list(warm_client.run(_worker_memory).values())

    # ---- results and the report
    results = _results(measures, bench.extras)
    ratios = _speed_ratios(results)
    meta_out.update(seconds=time.perf_counter() - started, load_after=machine_load(), agreement=agree,
                    main_peak_rss_mb=rss_mb(), main_rss_before_warmup_mb=rss_start_mb,
                    dask_workers=worker_info)

    _print_report(sys.stdout, meta_out, results, ratios, worker_info, agree, check_n, busy)

    if args.json_out:
        Path(args.json_out).write_text(json.dumps({"meta": meta_out, "results": results, "ratios": ratios},
                                                  indent=1, default=str))
        print(f"wrote {args.json_out}", file=sys.stderr)
    if args.profile:
        profile_library(lambda: bench.library("profile"), sys.stdout)
    return 0


@dataclass
class _Bench:
    """What every measure runs on, in memory before any timing: the dataset, the targets, the
    (private copy of the) checkpoint and its model, the clip keys, the (character, clip, target)
    pairs and the jobs of rows 1-2. Its methods are the measured paths (rows 1, 2 and 3-5);
    ``extras`` collects, per library measure, its task seconds and last summary."""

    args: argparse.Namespace
    tmp: Path
    dataset: object
    targets: list[str]        # as given (--to, or the default target)
    where: str                # the dataset's description in the report
    checkpoint: Path          # the private copy
    checkpoint_given: Path
    model: object
    window: int
    overlap: int
    keys: list[tuple[str, str]]
    pairs: list[tuple[str, str, str]]
    target_names: list[str]
    jobs: list
    frames: int
    n_windows: int
    extras: dict[str, dict] = field(default_factory=dict)

    @property
    def n_clips(self) -> int:
        return len(self.jobs)

    def loop(self, device="cpu", mdl=None):
        """Row 1: one ``retarget_clips([job])`` per clip x target."""
        from palum.retarget.infer import retarget_clips

        mdl = self.model if mdl is None else mdl
        for job in self.jobs:
            retarget_clips(mdl, [job], device=device)

    def batched(self, device="cpu", mdl=None, subset=None):
        """Row 2: one ``retarget_clips`` call on all jobs (or the first ``subset``)."""
        from palum.retarget.infer import retarget_clips

        mdl = self.model if mdl is None else mdl
        return retarget_clips(mdl, self.jobs if subset is None else self.jobs[:subset],
                              batch_size=self.args.infer_batch, device=device)

    def library(self, key, *, workers=1, scheduler=None, method="palum", device="cpu", keep=False, run_pairs=None,
                quality=True):
        """Rows 3-5: ``retarget_library`` into a fresh temp dir (removed after); its wall time (and
        the rows it wrote with ``keep``). Records the run's task seconds in ``extras[key]``."""
        from palum.retarget import library as R
        args, pairs = self.args, self.pairs
        out = Path(tempfile.mkdtemp(prefix="run-", dir=self.tmp)) / "results"
        task_seconds = []

        def progress(report, state):
            if report is not None:
                task_seconds.append(report.seconds)
        try:
            t0 = time.perf_counter()
            summary = R.retarget_library(self.dataset.root, self.targets, out,
                                         checkpoint=self.checkpoint if method == "palum" else None,
                                         method=method, pairs=run_pairs or pairs, workers=workers, scheduler=scheduler,
                                         batch_clips=args.batch_clips, device=device, progress=progress,
                                         infer_batch=args.infer_batch, foot_lock=args.foot_lock,
                                         quality=quality)
            dt = time.perf_counter() - t0
            expected = len(run_pairs or pairs)
            if summary["rows"] != expected or summary["errors"]:
                first = summary["error_rows"][0] if summary["error_rows"] else None
                raise RuntimeError(f"{key}: retarget_library wrote {summary['rows']} rows ({summary['errors']} errors) "
                                   f"of {expected}; first error: {first}")
            rows = R.read_results(out) if keep else None
        finally:
            shutil.rmtree(out.parent, ignore_errors=True)
        info = self.extras.setdefault(key, {"wall": [], "in_tasks": [], "summary": None})
        info["wall"].append(dt)
        info["in_tasks"].append(sum(task_seconds))
        info["summary"] = {k: summary[k] for k in ("parts", "model_loads", "tasks_per_worker", "seconds")}
        return (dt, rows) if keep else dt


def _prepare(args, tmp: Path, checkpoint: Path | None) -> _Bench:
    """The data (--dataset or the example), a private copy of the checkpoint (or an untrained
    one), its model as row 3's in-process cache holds it, the resolved targets and the jobs."""
    from palum.retarget import library as R
    from palum.model.checkpoint import CheckpointError, read_checkpoint_encoder
    from palum.retarget.infer import window_starts

    dataset, sources, targets, where = _data_arguments(args, tmp)
    if args.untrained:
        checkpoint = untrained_checkpoint(tmp / f"untrained-{args.untrained}.pt", args.untrained, dataset)
    checkpoint_given = checkpoint.resolve()
    # A private copy: a training run that rewrites its checkpoint.pt mid-benchmark would otherwise
    # change the weights, the checkpoint id and the model caches' keys (a reload) between rows.
    checkpoint = tmp / "checkpoint.pt"
    shutil.copy2(checkpoint_given, checkpoint)
    try:
        encoder_id, encoder_dim = read_checkpoint_encoder(checkpoint)
    except CheckpointError as error:
        raise BenchError(str(error)) from None
    pairs, keys = select_pairs(dataset, sources, targets, args.clips)

    # ---- the model and the jobs of rows 1-2 (everything in memory before any timing)
    model, _ = R.cached_model(checkpoint, "cpu")  # the very object row 3 uses (the in-process cache)
    window = model.config.window
    overlap = min(16, window // 2)  # retarget_clips' default
    target_inputs, target_names = _target_inputs(dataset, targets, encoder_id, encoder_dim)
    pairs = [(c, k, t) for c, k in keys for t in target_names]  # targets by their resolved names
    jobs = _jobs(dataset, encoder_id, keys, pairs, target_inputs)
    n_windows = sum(len(window_starts(j.root_position.shape[0], window, overlap)) for j in jobs)
    frames = sum(j.root_position.shape[0] for j in jobs)
    return _Bench(args, tmp, dataset, targets, where, checkpoint, checkpoint_given, model, window, overlap, keys,
                  pairs, target_names, jobs, frames, n_windows)


def _target_inputs(dataset, targets: list[str], encoder_id: str, encoder_dim: int) -> tuple[dict, list[str]]:
    """(resolved target name -> its ``SkeletonInput``, names embedded with the checkpoint's
    encoder; the resolved names, in the order of the targets)."""
    from palum.retarget import library as R
    from palum.model.skeleton_batch import SkeletonInput
    from pipeline.store.targets import TargetError, resolve_targets

    try:
        rigs = resolve_targets(targets, dataset)
        target_emb = R.target_name_embeddings(rigs, dataset, encoder_id, encoder_dim)
    except (TargetError, R.RetargetError) as error:
        raise BenchError(str(error)) from None
    target_inputs = {r.name: SkeletonInput.from_rig(r, target_emb[r.name]) for r in rigs}
    return target_inputs, [r.name for r in rigs]


def _jobs(dataset, encoder_id: str, keys: list[tuple[str, str]], pairs: list[tuple[str, str, str]],
          target_inputs: dict) -> list:
    """One ``RetargetJob`` per pair, its source clip read into memory."""
    from palum.train.data import CharacterBank
    from palum.retarget.infer import RetargetJob

    bank = CharacterBank.from_dataset(dataset, encoder_id, sorted({c for c, _ in keys}))
    wanted = set(keys)
    clips = {}
    for clip in dataset.iter_clips(characters=sorted({c for c, _ in keys}), clips=sorted({k for _, k in keys}),
                                   columns=("root_position", "rotation_6d")):
        if (clip.character, clip.clip) in wanted:
            clips[(clip.character, clip.clip)] = clip
    return [RetargetJob(bank.inputs[c], target_inputs[t], clips[(c, k)].root_position, clips[(c, k)].rotation_6d)
            for c, k, t in pairs]


def _run_meta(args, argv, bench: _Bench, extra_devices: list[str], load_before: str) -> dict:
    """The run's description (JSON ``meta``): the command, data, model, machine and code."""
    import numpy as np
    import torch

    cuda_name = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    keys, model = bench.keys, bench.model
    meta_out = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]) if argv is None else " ".join(argv),
        "dataset": bench.where, "sources": sorted({c for c, _ in keys}), "targets": bench.target_names,
        "clips": len(keys), "results": bench.n_clips, "windows": bench.n_windows, "frames": bench.frames,
        "window": bench.window, "overlap": bench.overlap, "checkpoint": str(bench.checkpoint_given),
        "untrained": args.untrained, "config": model.config.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "repeats": args.repeats, "batch_clips": args.batch_clips, "infer_batch": args.infer_batch,
        "tasks": -(-len(keys) // args.batch_clips),
        "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
        "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "torch_threads": torch.get_num_threads(), "cuda": cuda_name, "extra_devices": extra_devices,
        "palum_sha256": code_fingerprint("palum"), "git": git_state(), "load_before": load_before,
    }
    meta_out["model_note"] = f"untrained {args.untrained}" if args.untrained else _rel(bench.checkpoint_given)
    return meta_out


def _announce(meta_out: dict) -> None:
    """One line on stderr: what is timed, on what."""
    print(f"{meta_out['clips']} clips of {', '.join(meta_out['sources'])} -> {', '.join(meta_out['targets'])} = "
          f"{meta_out['results']} results, {meta_out['frames']} frames, {meta_out['windows']} windows of "
          f"{meta_out['window']} frames; model {meta_out['model_note']} "
          f"({meta_out['parameters']:,} parameters); {meta_out['repeats']} rounds; {meta_out['cpu_model']}, "
          f"{meta_out['cpu_count']} CPUs, torch {meta_out['torch_threads']} threads; "
          f"cuda: {meta_out['cuda'] or 'not available'}",
          file=sys.stderr, flush=True)


def _max_diff(a, b) -> float:
    import numpy as np

    return max(float(np.abs(np.asarray(x, np.float32).reshape(-1) - np.asarray(y, np.float32).reshape(-1)).max())
               for x, y in zip(a, b))


def _warm_up_and_check(bench: _Bench, check_n: int, extra_devices: list[str]) -> tuple[dict, dict]:
    """Run rows 1, 2, 3 and 5 (and the extra devices' 2 and 3) once on the first ``check_n``
    results, untimed; (agreement: max |difference| of each path vs row 1, the extra devices'
    models)."""
    from palum.retarget import library as R
    from palum.retarget.infer import retarget_clips

    pairs = bench.pairs
    print("warm-up and agreement check ...", file=sys.stderr, flush=True)
    ref = [retarget_clips(bench.model, [j])[0] for j in bench.jobs[:check_n]]
    together = bench.batched(subset=check_n)
    _, lib_rows = bench.library("warmup", keep=True, run_pairs=pairs[:check_n])
    bench.library("warmup", method="copy", run_pairs=pairs[:check_n])
    agree = {
        "batched_vs_loop": max(_max_diff([r.root_position, r.rotation_6d], [s.root_position, s.rotation_6d])
                               for r, s in zip(ref, together)),
        "library_vs_loop": max(_max_diff([r.root_position, r.rotation_6d], [row["root_position"], row["rotation_6d"]])
                               for r, row in zip(ref, lib_rows)),
    }
    extra_models = {}
    for dev in extra_devices:
        extra_models[dev] = R.cached_model(bench.checkpoint, dev)[0]
        on_dev = bench.batched(device=dev, mdl=extra_models[dev], subset=check_n)
        bench.library(f"warmup-{dev}", device=dev, run_pairs=pairs[:check_n])
        agree[f"batched_{dev}_vs_loop_cpu"] = max(
            _max_diff([r.root_position, r.rotation_6d], [s.root_position, s.rotation_6d]) for r, s in zip(ref, on_dev))
    bench.extras.pop("warmup", None)
    print("  max |difference| over the check's results (root_position, rotation_6d): "
          + ", ".join(f"{k} {v:.2e}" for k, v in agree.items()), file=sys.stderr, flush=True)
    return agree, extra_models


def _process_measures(bench: _Bench, meta_out: dict) -> tuple[list[Measure], str]:
    """Rows 1-3 (this process), and the 2-worker balance note of rows 4a-4c; records the task
    sizes in ``meta_out``."""
    args, keys = bench.args, bench.keys
    n_clips, n_windows = bench.n_clips, bench.n_windows
    task_sizes = [min(args.batch_clips, len(keys) - i) for i in range(0, len(keys), args.batch_clips)]
    # 2 workers take tasks in order as they free up; with equal clip cost, the busier one does at least this:
    loads = [0, 0]
    for size in task_sizes:
        loads[loads.index(min(loads))] += size
    balance = f"tasks of {'+'.join(map(str, task_sizes))} clips: at most {len(keys) / max(loads):.2f}x over 1 worker"
    meta_out["task_sizes"] = task_sizes
    measures = [
        Measure("loop", "1. loop: retarget_clips per clip (baseline)", n_clips, n_windows, bench.loop,
                "model loaded before; clips in memory; one retarget_clips([job]) per clip x target"),
        Measure("batched", f"2. one process, batched (infer batch {args.infer_batch})", n_clips, n_windows,
                lambda: (bench.batched(), None)[1],
                "as 1, one retarget_clips(all jobs) call"),
        Measure("library_w1", "3. retarget_library workers=1", n_clips, n_windows,
                lambda: bench.library("library_w1"),
                f"in this process; batch_clips {args.batch_clips} ({meta_out['tasks']} tasks); reads shards, FK, "
                "writes Parquet parts into a fresh temp dir; model cached in-process; every row scored "
                "(pipeline.quality)"),
        Measure("library_w1_noq", "3n. retarget_library workers=1 --no-quality", n_clips, n_windows,
                lambda: bench.library("library_w1_noq", quality=False),
                "as 3 without the quality signals: 3 over 3n is their cost"),
    ]
    return measures, balance


class _CloseNote:
    """Row 4b's note, filled in after the rounds: how long closing the started clusters took."""

    def __init__(self, closes: list[float]):
        self.closes = closes

    def __str__(self):
        closes = self.closes
        return (f"close takes best {min(closes):.2f}s / median {statistics.median(closes):.2f}s more"
                if closes else "")


def _dask_measures(bench: _Bench, stack: contextlib.ExitStack, worker_info: dict, check_n: int,
                   balance: str) -> tuple[object, list[Measure]]:
    """Rows 4a-4c, and the pre-started cluster of 4c (closed by ``stack``): workers with palum
    imported and the model loaded, warmed up once. Returns (its client, the measures)."""
    from dask.distributed import Client

    n_clips, n_windows, checkpoint = bench.n_clips, bench.n_windows, bench.checkpoint
    closes: list[float] = []
    # The pre-started cluster of 4c: workers with palum imported and the model loaded.
    worker_threads = max(1, (os.cpu_count() or 1) // 2)  # what retarget_library gives its own 2 workers
    warm = stack.enter_context(new_cluster())
    warm_client = stack.enter_context(Client(warm))
    warm_client.wait_for_workers(2)
    worker_info["warm_start"] = list(warm_client.run(_warm_worker, str(checkpoint), "cpu", worker_threads).values())
    default_threads = sorted({w["torch_threads_default"] for w in worker_info["warm_start"]})
    bench.library("warmup", scheduler=warm.scheduler_address, run_pairs=bench.pairs[:check_n])
    bench.extras.pop("warmup", None)
    return warm_client, [
        Measure("library_w2", "4a. retarget_library workers=2 (incl. cluster start)", n_clips, n_windows,
                lambda: bench.library("library_w2", workers=2),
                f"starts and closes its own LocalCluster(2 processes); worker imports and model loads included; "
                f"{balance}"),
        Measure("cluster_start", "4b. LocalCluster(2) start (Client ready)", 0, 0,
                lambda: time_cluster_start(closes), _CloseNote(closes)),
        Measure("library_w2_warm", "4c. retarget_library workers=2 (pre-started cluster)", n_clips, n_windows,
                lambda: bench.library("library_w2_warm", scheduler=warm.scheduler_address),
                f"scheduler=address of a started LocalCluster(2) with palum imported, the model loaded and "
                f"torch set to {worker_threads} thread(s) per worker, what 4a's workers get (a worker's own "
                f"default: {', '.join(map(str, default_threads))}; retarget_library leaves it as it is with "
                f"scheduler=): start-up excluded"),
    ]


def _copy_and_device_measures(bench: _Bench, extra_devices: list[str], extra_models: dict) -> list[Measure]:
    """Row 5 (the copy method) and rows 2 and 3 again on each extra device."""
    n_clips, n_windows = bench.n_clips, bench.n_windows
    measures = [Measure("copy_w1", "5. retarget_library --method copy workers=1", n_clips, n_windows,
                        lambda: bench.library("copy_w1", method="copy"),
                        "no model: the machinery (read shards, copy rotations, FK, write parts, quality signals); "
                        "windows/s is nominal"),
                Measure("copy_w1_noq", "5n. retarget_library --method copy workers=1 --no-quality", n_clips,
                        n_windows, lambda: bench.library("copy_w1_noq", method="copy", quality=False),
                        "as 5 without the quality signals")]
    for dev in extra_devices:
        measures += [
            Measure(f"batched_{dev}", f"2-{dev}. one process, batched, device={dev}", n_clips, n_windows,
                    (lambda d=dev: (bench.batched(device=d, mdl=extra_models[d]), None)[1])),
            Measure(f"library_w1_{dev}", f"3-{dev}. retarget_library workers=1, device={dev}", n_clips, n_windows,
                    (lambda d=dev: bench.library(f"library_w1_{d}", device=d))),
        ]
    return measures


def _results(measures: list[Measure], extras: dict[str, dict]) -> list[dict]:
    """The table's rows (:func:`as_row`), the library rows with their task seconds and summary."""
    results = [as_row(m) for m in measures]
    for r in results:
        info = extras.get(r["key"])
        if info:
            outside = [w - t for w, t in zip(info["wall"], info["in_tasks"])]
            r["task_seconds_sum"] = info["in_tasks"]
            r["library"] = info["summary"]
            r["seconds_outside_tasks_median"] = statistics.median(outside)
    return results


def _print_report(out, meta_out: dict, results: list[dict], ratios: dict, worker_info: dict, agree: dict,
                  check_n: int, busy: bool) -> None:
    """The benchmark's report: header, table, notes, speed ratios, memory, agreement, load."""
    print(f"\npalum-batch retarget benchmark, {meta_out['date']}", file=out)
    print(f"{meta_out['dataset']}: {meta_out['clips']} clips of {', '.join(meta_out['sources'])} -> "
          f"{', '.join(meta_out['targets'])} ({meta_out['results']} results, {meta_out['frames']} frames, "
          f"{meta_out['windows']} windows of {meta_out['window']} frames, overlap {meta_out['overlap']}); model "
          f"{meta_out['model_note']}, {meta_out['parameters']:,} parameters, {meta_out['config']['attention']} "
          f"attention; repeats {meta_out['repeats']}", file=out)
    print(f"device cpu: {meta_out['cpu_model']}, {meta_out['cpu_count']} CPUs, torch {meta_out['torch_threads']} "
          f"threads in this process; cuda: {meta_out['cuda'] or 'not available'}"
          + (f"; extra device rows: {', '.join(meta_out['extra_devices'])}" if meta_out['extra_devices'] else "")
          + f"; python {meta_out['python']}, torch {meta_out['torch']}; palum code {meta_out['palum_sha256']}\n",
          file=out)
    print_table(results, "loop", out)
    print("\nnotes:", file=out)
    for r in results:
        note = r["note"]
        if "seconds_outside_tasks_median" in r:
            inside = statistics.median(r["task_seconds_sum"])
            if r["key"].startswith("library_w2"):  # tasks run in parallel: their sum is not wall time
                note += (f"{'; ' if note else ''}median {inside:.2f}s summed over its tasks (TaskReport.seconds, "
                         f"on 2 workers) in {r['median_s']:.2f}s wall")
            else:
                note += (f"{'; ' if note else ''}median {inside:.2f}s in its tasks (TaskReport.seconds), "
                         f"{r['seconds_outside_tasks_median']:.2f}s wall outside them")
        if note:
            print(f"  {r['label'].split(' ', 1)[0]} {note}", file=out)
    print("\nspeed ratios (clips/s, best / median):", file=out)
    for name, key in (("2 batched / 1 loop", "batched_over_loop"), ("3 library w1 / 1 loop", "library_w1_over_loop"),
                      ("4a library w2 incl. start-up / 1 loop", "library_w2_over_loop"),
                      ("4c library w2 pre-started / 1 loop", "library_w2_warm_over_loop"),
                      ("5 copy w1 / 1 loop", "copy_w1_over_loop"),
                      ("3 library w1 / 2 batched (machinery cost)", "library_w1_over_batched"),
                      ("4a library w2 / 3 library w1, incl. start-up", "library_w2_over_library_w1"),
                      ("4c library w2 / 3 library w1, excl. start-up", "library_w2_warm_over_library_w1"),
                      *((f"2-{d} batched {d} / 1 loop cpu", f"batched_{d}_over_loop") for d in meta_out['extra_devices']),
                      *((f"3-{d} library w1 {d} / 1 loop cpu", f"library_w1_{d}_over_loop") for d in meta_out['extra_devices'])):
        if f"{key}_best" in ratios:
            print(f"  {name:<48} {ratios[key + '_best']:6.2f}x  {ratios[key + '_median']:6.2f}x", file=out)
    print("\nmemory (peak RSS):", file=out)
    print(f"  this process: {meta_out['main_peak_rss_mb']:.0f} MB (per row, as it grew: the table's last column)",
          file=out)
    print(f"  this process before the warm-up (imports, data, model, jobs of rows 1-2): {meta_out['main_rss_before_warmup_mb']:.0f} MB",
          file=out)
    for w in worker_info.get("warm_end", []):
        print(f"  pre-started Dask worker pid {w['pid']}: {fmt(w['vm_hwm_mb'], '.0f')} MB (VmHWM; "
              f"getrusage ru_maxrss says {w['ru_maxrss_mb']:.0f} MB), {fmt(w['vm_rss_mb'], '.0f')} MB now; torch "
              f"{w['torch_threads']} threads, model loads {w['model_loads']}", file=out)
    if worker_info.get("warm_end"):
        print("  (a worker's ru_maxrss starts at this process's RSS when the Nanny spawned it: Linux keeps the\n"
              "   pre-exec high-water mark of a fork+exec'd child, so VmHWM is the worker's own peak)", file=out)
    by_key = {r["key"]: r for r in results}
    lib2 = by_key.get("library_w2", {}).get("library")
    if lib2:
        print(f"  4a's last run: tasks per worker {lib2['tasks_per_worker']}, model loads {lib2['model_loads']}",
              file=out)
    print(f"\nagreement (max |difference| of root_position and rotation_6d vs row 1, first {check_n} results): "
          + ", ".join(f"{k} {v:.2e}" for k, v in agree.items()), file=out)
    print(f"benchmark wall time {meta_out['seconds']:.0f}s; machine load before: {meta_out['load_before']}; "
          f"after: {meta_out['load_after']}", file=out)
    if busy:
        print(f"WARNING: the machine was busy before the run ({meta_out['load_before']}): with other processes on "
              "the cores, torch's multi-threaded rows (1-3 use torch's default threads) slow down far more than the "
              "1-thread Dask workers; rerun on an idle machine (or compare at --threads 1)", file=out)



def profile_library(run: Callable[[], float], out=sys.stdout, top=25) -> None:
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    run()
    prof.disable()
    print("\ncProfile of one retarget_library workers=1 run:", file=out)
    for key in ("tottime", "cumulative"):
        stream = io.StringIO()
        pstats.Stats(prof, stream=stream).strip_dirs().sort_stats(key).print_stats(top)
        text = stream.getvalue()
        print(f"\n-- sorted by {key} --", file=out)
        print(text[text.find("   ncalls"):].rstrip(), file=out)


if __name__ == "__main__":
    sys.exit(main())
