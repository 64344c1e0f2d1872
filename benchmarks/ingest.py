#!/usr/bin/env python
"""Ingest throughput benchmark: palum-batch vs. bvhio vs. a numpy.loadtxt floor.

All measures run in one process, on the same files (every ``*.bvh`` of the
character folders given, found the way ``ingest`` finds them), in ``--repeats``
rounds; each round runs every measure once, so a burst of load on a shared
machine hits all rows alike. The table reports the best and the median time
and MB/s (MB = 10^6 bytes of BVH file, the whole file for every row, so rows
compare directly).

  1. bvhio parse        ``bvhio.readAsBvh(path)`` (bvhio's cheapest full parse;
                        it only takes a path, so it reads the page-cached file)
  2. bvhio parse + FK   ``bvhio.readAsHierarchy`` + ``loadPose(frame)`` and
                        ``PositionWorld`` of every joint for every frame
                        (on a subset of the files, ``--fk-mb``: it is slow)
  3. numpy.loadtxt      on the MOTION block text only (pre-extracted), the
                        floor for a parser that uses ``np.loadtxt``
  4. ours parse         ``pipeline.bvh.read.parse_bvh_bytes`` on bytes in memory
  5. ours process_file  ``pipeline.store.ingest.process_file``: read (page cache),
                        sha256, parse, mixamo policy, FK, features, 30 fps,
                        split none; serial, one core
  6. ingest             ``pipeline.store.ingest.ingest`` into a fresh temp dir with
                        workers=1 and workers=2 (local Dask cluster; start-up
                        included; the workers write their own staged shards),
                        the cluster start-up alone, and workers=2 on an
                        already started cluster (start-up excluded; the peak
                        RSS of its workers is reported after the rounds);
                        and, as this machine's parallel ceiling, process_file
                        split over 2 plain processes (no Dask, 6e)
  4b/5b/6a-b. baseline  with ``--baseline REV``: rows 4, 5 and 6a for the ``pipeline``
                        package of git revision REV (e.g. ``main``), exported to a
                        temporary folder and imported as ``pipeline_baseline``, in
                        the same rounds, so a change's speed-up is read off one run

Usage (bvhio is a benchmark-only dependency: ``pip install bvhio``)::

    python benchmarks/ingest.py --library /path/to/mixamo-unpacked [--character Aj [--character BigVegas ...]]
        [--repeats 3] [--json-out results.json] [--profile 5] [--baseline main]

``--character`` may be repeated (a library of several characters, so per-run
start-up does not dominate); ``--character all`` takes every character folder.

``--library`` (or the environment variable PALUM_MIXAMO_UNPACKED) is a
folder of ``<Character>/<Clip>.bvh``, i.e. the unpacked archives of
``shared/data/mixamo``; a folder of ``.tar.xz`` archives is refused with
the command that unpacks it.
"""

from __future__ import annotations

import os

# "One core" means one core: keep BLAS/OpenMP from spreading the numpy work
# (Dask worker processes inherit this too). Set before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import cProfile  # noqa: E402
import datetime  # noqa: E402
import importlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from importlib import metadata  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    code_fingerprint, cpu_model, fmt, git_state, machine_load, new_cluster, run_rounds, time_cluster_start)
DEFAULT_LIBRARY = REPO.parent / "shared" / "data" / "mixamo-unpacked"
ENV_LIBRARY = "PALUM_MIXAMO_UNPACKED"
TARGET_RATIO = 15.0

if str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

from pipeline.bvh.read import parse_bvh_bytes  # noqa: E402
from pipeline.store.discover import FileTask, discover  # noqa: E402
from pipeline.store.ingest import IngestOptions, ingest, process_file  # noqa: E402
from pipeline.rig.policy import load_policy  # noqa: E402


class BenchError(SystemExit):
    def __init__(self, message: str):
        super().__init__(f"benchmarks/ingest.py: {message}")


# ---------------------------------------------------------------- inputs

def resolve_library(library_arg: str | None) -> Path:
    if library_arg:
        library, source = Path(library_arg), "--library"
    elif os.environ.get(ENV_LIBRARY):
        library, source = Path(os.environ[ENV_LIBRARY]), ENV_LIBRARY
    else:
        library, source = DEFAULT_LIBRARY, "the default"
    how = (f"pass --library DIR (a folder of <Character>/<Clip>.bvh, the unpacked archives of "
           f"shared/data/mixamo) or set {ENV_LIBRARY}")
    if not library.is_dir():
        raise BenchError(f"no BVH library at {library} ({source}); {how}")
    return library


def resolve_characters(library: Path, characters: list[str]) -> list[str]:
    """The character names, with ``all`` expanded to every character folder of ``library``."""
    if "all" not in characters:
        return list(dict.fromkeys(characters))
    present = sorted(p.name for p in library.iterdir() if p.is_dir() and any(p.glob("*.bvh")))
    if not present:
        resolve_files(library, "all")  # raises with the advice for an unpacked library
    return present


def resolve_files(library: Path, character: str) -> tuple[Path, list[FileTask]]:
    """The character folder and its files (as ``ingest`` discovers them)."""
    how = (f"pass --library DIR (a folder of <Character>/<Clip>.bvh, the unpacked archives of "
           f"shared/data/mixamo) or set {ENV_LIBRARY}")
    folder = library / character
    if not folder.is_dir() and library.name == character:
        folder = library  # the character folder itself was given
    if not folder.is_dir() or not any(folder.glob("*.bvh")):
        archives = sorted(library.glob("*.tar.xz")) + sorted(library.glob("*.tar.gz")) + sorted(library.glob("*.tar"))
        if archives:
            archive = next((a for a in archives if a.name.split(".")[0] == character), archives[0])
            raise BenchError(
                f"{library} holds archives ({', '.join(a.name for a in archives)}), not unpacked BVH folders.\n"
                f"  Unpack first, e.g.:  mkdir -p /tmp/mixamo-unpacked && tar -xf {archive} -C /tmp/mixamo-unpacked\n"
                f"  then run with:       --library /tmp/mixamo-unpacked   (or {ENV_LIBRARY}=/tmp/mixamo-unpacked)")
        present = sorted(p.name for p in library.iterdir() if p.is_dir() and any(p.glob("*.bvh")))
        raise BenchError(f"no {character}/*.bvh under {library}"
                         + (f" (characters there: {', '.join(present)}); use --character" if present else f"; {how}"))
    tasks = discover([folder], "folder")
    if not tasks:
        raise BenchError(f"no .bvh files under {folder}")
    return folder, tasks


def motion_block(text: str) -> str:
    """The frame lines of a BVH text (after ``Frame Time:``)."""
    start = text.find("\nMOTION")
    if start < 0:
        raise ValueError("no MOTION section")
    at = text.find("Frame Time:", start)
    return text[text.index("\n", at) + 1:]


def fk_subset(tasks: list[FileTask], sizes: list[int], budget_mb: float) -> list[int]:
    """Indices of files spread evenly over the list, adding up to about ``budget_mb``."""
    total = sum(sizes)
    if budget_mb <= 0:
        return []
    if budget_mb * 1e6 >= total:
        return list(range(len(tasks)))
    order = np.argsort(np.arange(len(tasks)) * 0.618033988749895 % 1.0, kind="stable")  # low-discrepancy spread
    chosen, acc = [], 0
    for i in order:
        if acc >= budget_mb * 1e6:
            break
        chosen.append(int(i))
        acc += sizes[int(i)]
    return sorted(chosen)


# ---------------------------------------------------------------- timing

@dataclass
class Measure:
    key: str
    label: str
    files: int
    nbytes: int | None
    fn: Callable[[], float | None]  # returns its own time (s), or None to be timed around
    note: str = ""
    times: list[float] = field(default_factory=list)




def as_row(m: Measure) -> dict:
    best, median = min(m.times), statistics.median(m.times)
    mb = None if m.nbytes is None else m.nbytes / 1e6
    return {"key": m.key, "label": m.label, "files": m.files, "mb": mb, "times_s": m.times, "best_s": best,
            "median_s": median, "best_mb_s": None if mb is None else mb / best,
            "median_mb_s": None if mb is None else mb / median, "note": m.note}




def print_table(results: list, out=sys.stdout):
    w = max([46] + [len(r["label"]) for r in results])
    head = (f"| {'measure':<{w}} | {'files':>5} | {'MB':>6} | {'best s':>7} | {'median s':>8} | "
            f"{'best MB/s':>9} | {'median MB/s':>11} |")
    print(head, file=out)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|", file=out)
    for r in results:
        print(f"| {r['label']:<{w}} | {r['files']:>5} | {fmt(r['mb'], '6.2f'):>6} | {r['best_s']:7.3f} | "
              f"{r['median_s']:8.3f} | {fmt(r['best_mb_s'], '9.2f'):>9} | {fmt(r['median_mb_s'], '11.2f'):>11} |",
              file=out)


# ---------------------------------------------------------------- measures

def bvhio_measures(bvhio, paths, sizes, fk_idx) -> list[Measure]:
    def parse_all():
        for p in paths:
            bvhio.readAsBvh(p)
    out = [Measure("bvhio_parse", "1. bvhio readAsBvh (parse)", len(paths), sum(sizes), parse_all,
                   "reads the page-cached file by path (bvhio takes no bytes)")]
    if not fk_idx:
        return out
    sub = [paths[i] for i in fk_idx]
    sub_bytes = sum(sizes[i] for i in fk_idx)

    def fk_all():
        for p in sub:
            root = bvhio.readAsHierarchy(p)
            joints = [j for j, _, _ in root.layout()]
            frames = root.getKeyframeRange()[1] + 1
            for frame in range(frames):
                root.loadPose(frame, recursive=True)
                for j in joints:
                    j.PositionWorld  # world position (FK), evaluated per joint per frame
    subset = "" if len(sub) == len(paths) else f" [subset {len(sub)}/{len(paths)}]"
    note = "" if not subset else f"subset of {len(sub)} of {len(paths)} files ({sub_bytes / 1e6:.1f} MB), --fk-mb"
    out.append(Measure("bvhio_fk", f"2a. bvhio readAsHierarchy + FK{subset}", len(sub), sub_bytes, fk_all, note))
    if subset:  # the same subset's parse alone, so the FK cost can be read off the same files
        def parse_sub():
            for p in sub:
                bvhio.readAsBvh(p)
        out.append(Measure("bvhio_parse_subset", "2b. bvhio readAsBvh [same files as 2a]", len(sub), sub_bytes,
                           parse_sub, "the parse alone on the files of 2a"))
    return out


def loadtxt_measure(texts, sizes) -> Measure:
    blocks = [motion_block(t) for t in texts]

    def run():
        for b in blocks:
            np.loadtxt(io.StringIO(b), dtype=np.float64, ndmin=2)
    motion_mb = sum(len(b) for b in blocks) / 1e6
    return Measure("loadtxt", "3. numpy.loadtxt on MOTION text only", len(texts), sum(sizes), run,
                   f"MB/s over whole-file bytes; the MOTION text is {motion_mb:.2f} of {sum(sizes) / 1e6:.2f} MB")


def our_measures(paths, datas, tasks, options) -> list[Measure]:
    def parse():
        for p, d in zip(paths, datas):
            parse_bvh_bytes(d, p)

    def process():
        for t in tasks:
            r = process_file(t, options)
            if r.reject is not None:
                raise RuntimeError(r.reject)
    nbytes = sum(map(len, datas))
    return [Measure("ours_parse", "4. ours parse_bvh_bytes (parse)", len(paths), nbytes, parse, "bytes in memory"),
            Measure("ours_process", "5. ours process_file (parse+policy+FK+feat)", len(paths), nbytes, process,
                    "reads the page-cached file, sha256; mixamo policy, fps 30, split none; 1 core")]



def ingest_measures(folders, policy, nbytes, nfiles, stack: contextlib.ExitStack,
                    baseline=None) -> list[Measure]:
    from dask.distributed import Client

    def one(workers, scheduler=None, run=ingest):
        out = Path(tempfile.mkdtemp(prefix="palum-bench-ingest-"))
        try:
            t0 = time.perf_counter()
            summary = run(list(folders), out / "ds", policy, fps=30.0, split="none", workers=workers,
                          scheduler=scheduler)
            dt = time.perf_counter() - t0
        finally:
            shutil.rmtree(out, ignore_errors=True)
        if summary.clips_written + summary.rejects_written != nfiles:
            raise RuntimeError(f"ingest wrote {summary.clips_written} clips, {summary.rejects_written} rejects "
                               f"of {nfiles} files")
        outcomes.add((summary.clips_written, summary.rejects_written))
        if len(outcomes) > 1:
            raise RuntimeError(f"ingest runs disagree: (clips, rejects) {sorted(outcomes)}")
        return dt

    closes: list[float] = []
    outcomes: set[tuple[int, int]] = set()  # (clips, rejects) of every ingest run: all must agree

    def start():
        return time_cluster_start(closes)

    # A cluster started (and its workers' imports done) before any timing, for 6d.
    warm = stack.enter_context(new_cluster())
    with Client(warm) as client:
        client.wait_for_workers(2)
        client.run(importlib.import_module, "pipeline.store.ingest")

    class StartNote:  # filled in after the rounds
        def __str__(self):
            if not closes:
                return ""
            return f"close takes best {min(closes):.2f}s / median {statistics.median(closes):.2f}s more"

    measures = [
        Measure("ingest_w1", "6a. ingest workers=1", nfiles, nbytes, lambda: one(1),
                IngestNote("fresh temp dir each time; serial in this process", outcomes)),
        Measure("ingest_w2", "6b. ingest workers=2 (incl. cluster start)", nfiles, nbytes, lambda: one(2),
                "ingest starts and closes its own LocalCluster(2 processes)"),
        Measure("cluster_start", "6c. LocalCluster(2) start (Client ready)", 0, None, start, StartNote()),
        Measure("ingest_w2_warm", "6d. ingest workers=2 (pre-started cluster)", nfiles, nbytes,
                lambda: one(2, scheduler=warm.scheduler_address),
                "ingest(scheduler=address) of a started, warmed-up LocalCluster(2): start-up excluded"),
    ]
    if baseline is not None:  # (label, the baseline's ingest function): its row 6a
        label, base_ingest = baseline
        measures.insert(1, Measure("base_ingest_w1", f"6a-b. baseline ingest workers=1 [{label}]", nfiles, nbytes,
                                   lambda: one(1, run=base_ingest), "as 6a, the baseline's code"))
    return measures, warm


class IngestNote:
    """A row's note, with the (clips, rejects) every ingest run wrote (filled in by the rounds)."""

    def __init__(self, text: str, outcomes: set):
        self.text, self.outcomes = text, outcomes

    def __str__(self):
        got = "; ".join(f"{c} clips + {r} rejects (a reject is a file the dataset refuses, e.g. a byte-identical "
                        "copy of another file)" for c, r in sorted(self.outcomes))
        return f"{self.text}; every run wrote {got}" if got else self.text


def _peak_rss_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _unique_mb() -> float:
    import psutil  # a dependency of distributed
    return psutil.Process().memory_full_info().uss / 1e6


def worker_memory(cluster) -> tuple[list[float], list[float]]:
    """(peak RSS, unique memory now) in MB of each worker process of ``cluster``, after the rounds.
    A forked worker's RSS also counts the pages it shares with this process, which holds every
    benchmark file in memory (bytes and text): on 6 characters that was 1,055 MB against about
    260 MB for workers forked by an ``ingest`` that holds no files. The unique set (USS) is the
    worker's own."""
    from dask.distributed import Client
    with Client(cluster) as client:
        peaks, unique = client.run(_peak_rss_mb), client.run(_unique_mb)
    workers = sorted(peaks, key=peaks.get)  # by peak RSS; both lists in that order
    return [peaks[w] for w in workers], [unique[w] for w in workers]


def _process_chunk(tasks, options) -> int:
    for t in tasks:
        process_file(t, options)
    return len(tasks)


def processes_measure(tasks, options, nbytes, stack: contextlib.ExitStack) -> Measure:
    """process_file over the files split between 2 plain processes (no Dask, no writes, results
    dropped in the workers): the parallel ceiling this machine gives, to read 6b/6d against."""
    import multiprocessing
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = stack.enter_context(multiprocessing.get_context(method).Pool(2))
    pool.starmap(_process_chunk, [(tasks[:1], options)] * 2)  # warm-up
    chunks = [(tasks[0::2], options), (tasks[1::2], options)]
    return Measure("processes_2", "6e. process_file in 2 plain processes", len(tasks), nbytes,
                   lambda: (pool.starmap(_process_chunk, chunks), None)[1],
                   "multiprocessing.Pool(2), started outside the timing, files split odd/even, results not "
                   "sent back: the 2-core ceiling of this machine for row 5")


def profile_process_file(tasks, options, count, out=sys.stdout, top=25):
    picks = [tasks[int(i)] for i in np.linspace(0, len(tasks) - 1, min(count, len(tasks))).round()]
    for t in picks:  # warm-up (imports, page cache) outside the profile
        process_file(t, options)
    prof = cProfile.Profile()
    prof.enable()
    for t in picks:
        process_file(t, options)
    prof.disable()
    print(f"\ncProfile of process_file on {len(picks)} files ({', '.join(Path(t.path).name for t in picks)}):",
          file=out)
    for key in ("tottime", "cumulative"):
        stream = io.StringIO()
        pstats.Stats(prof, stream=stream).strip_dirs().sort_stats(key).print_stats(top)
        text = stream.getvalue()
        print(f"\n-- sorted by {key} --", file=out)
        print(text[text.find("   ncalls"):].rstrip(), file=out)


# ---------------------------------------------------------------- main









def load_baseline(rev: str, stack: contextlib.ExitStack):
    """The ``pipeline`` package of git revision ``rev``, exported (``git archive``) into a temporary
    folder and imported as ``pipeline_baseline`` (its imports are relative): (its bvh module, its
    ingest module, the commit)."""
    import subprocess
    import tarfile

    commit = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=REPO, capture_output=True,
                            text=True, check=False)
    if commit.returncode != 0:
        raise BenchError(f"--baseline {rev}: not a git revision of {REPO} ({commit.stderr.strip()})")
    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="palum-baseline-")))
    archive = subprocess.run(["git", "archive", "--format=tar", commit.stdout.strip(), "pipeline"], cwd=REPO,
                             capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    (folder / "pipeline").rename(folder / "pipeline_baseline")
    sys.path.insert(0, str(folder))
    stack.callback(sys.path.remove, str(folder))
    return (importlib.import_module("pipeline_baseline.bvh"), importlib.import_module("pipeline_baseline.ingest"),
            commit.stdout.strip())


def baseline_measures(bvh, ingest_module, label, paths, datas, tasks, options) -> list[Measure]:
    """Rows 4 and 5 for the baseline package (its own IngestOptions and FileTask, the same files)."""
    base_options = ingest_module.IngestOptions(**dataclasses_asdict(options))
    base_tasks = [ingest_module.FileTask(**dataclasses_asdict(t)) for t in tasks]
    bvh.parse_bvh_bytes(datas[0], paths[0])  # warm-up outside the timings, as for ours
    ingest_module.process_file(base_tasks[0], base_options)

    def parse():
        for p, d in zip(paths, datas):
            bvh.parse_bvh_bytes(d, p)

    def process():
        for t in base_tasks:
            r = ingest_module.process_file(t, base_options)
            if r.reject is not None:
                raise RuntimeError(r.reject)
    nbytes = sum(map(len, datas))
    return [Measure("base_parse", f"4b. baseline parse_bvh_bytes [{label}]", len(paths), nbytes, parse,
                    "as 4, the baseline's code"),
            Measure("base_process", f"5b. baseline process_file [{label}]", len(paths), nbytes, process,
                    "as 5, the baseline's code")]


def dataclasses_asdict(obj) -> dict:
    import dataclasses
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def ratio(results, a, b, stat):
    ra = next((r for r in results if r["key"] == a), None)
    rb = next((r for r in results if r["key"] == b), None)
    if ra is None or rb is None or ra[stat] is None or rb[stat] is None:
        return None
    return ra[stat] / rb[stat]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--library", help=f"folder of <Character>/*.bvh (default: ${ENV_LIBRARY}, else {DEFAULT_LIBRARY})")
    parser.add_argument("--character", action="append", default=None,
                        help="character folder to use; repeat it for several, 'all' for every one (default: Aj)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds; each runs every measure once (default: %(default)s)")
    parser.add_argument("--fk-mb", type=float, default=3.0,
                        help="MB of files for the slow bvhio FK measure, spread over the set; 0 skips it "
                             "(default: %(default)s)")
    parser.add_argument("--max-files", type=int, default=0, help="use only the first N files (0: all)")
    parser.add_argument("--no-bvhio", action="store_true", help="skip the bvhio rows (when bvhio is not installed)")
    parser.add_argument("--no-dask", action="store_true", help="skip the ingest and multi-process rows (6a-6e)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="afterwards, cProfile process_file on N files spread over the set (not timed)")
    parser.add_argument("--json-out", help="also write the results as JSON here")
    parser.add_argument("--baseline", metavar="REV",
                        help="also time rows 4 and 5 with the pipeline package of this git revision (e.g. main), "
                             "in the same rounds (rows 4b, 5b)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")

    bvhio = None
    if not args.no_bvhio:
        try:
            import bvhio  # noqa: F811
        except ImportError:
            raise BenchError("bvhio is not installed. It is a benchmark-only dependency (not in pyproject): "
                             "`pip install bvhio`, or run with --no-bvhio to skip its rows.") from None

    started = time.perf_counter()
    library = resolve_library(args.library)
    characters = resolve_characters(library, args.character or ["Aj"])
    folders, tasks = [], []
    for character in characters:
        folder, found = resolve_files(library, character)
        folders.append(folder)
        tasks += found
    if args.max_files:
        tasks = tasks[:args.max_files]
    paths = [t.path for t in tasks]
    datas = [Path(p).read_bytes() for p in paths]  # also warms the page cache for the path-based readers
    texts = [d.decode("utf-8") for d in datas]
    sizes = [len(d) for d in datas]
    nbytes = sum(sizes)
    policy = load_policy("mixamo")
    options = IngestOptions(policy=policy.to_dict(), fps=30.0, split="none", character_from="folder")
    fk_idx = fk_subset(tasks, sizes, args.fk_mb)
    if args.max_files and not args.no_dask:
        print("note: --max-files limits rows 1-5 and 6e; ingest (6a-6d) always takes the whole folder",
              file=sys.stderr)

    meta = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]) if argv is None else " ".join(argv),
        "library": str(library), "characters": characters, "files": len(paths), "mb": nbytes / 1e6,
        "repeats": args.repeats, "python": platform.python_version(), "numpy": np.__version__,
        "bvhio": metadata.version("bvhio") if bvhio is not None else None,
        "processor": platform.processor(), "machine": platform.machine(), "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "pipeline_sha256": code_fingerprint("pipeline"), "git": git_state(), "load_before": machine_load(),
    }
    print(f"{len(paths)} files of {', '.join(characters)} ({nbytes / 1e6:.2f} MB) from {library}; "
          f"{args.repeats} rounds; {meta['cpu_model']}, {meta['cpu_count']} CPUs", file=sys.stderr)

    # Warm-up outside the timings: imports and first-call costs.
    parse_bvh_bytes(datas[0], paths[0])
    process_file(tasks[0], options)
    if bvhio is not None:
        bvhio.readAsBvh(paths[0])

    with contextlib.ExitStack() as stack:
        measures: list[Measure] = []
        if bvhio is not None:
            measures += bvhio_measures(bvhio, paths, sizes, fk_idx)
        measures.append(loadtxt_measure(texts, sizes))
        measures += our_measures(paths, datas, tasks, options)
        baseline = None
        if args.baseline:
            base_bvh, base_ingest, base_commit = load_baseline(args.baseline, stack)
            meta["baseline"] = {"rev": args.baseline, "commit": base_commit}
            baseline = (f"{args.baseline} {base_commit[:7]}", base_ingest.ingest)
            base = baseline_measures(base_bvh, base_ingest, baseline[0], paths, datas, tasks, options)
            measures[-1:-1] = base[:1]  # 4b after 4, 5b after 5
            measures.append(base[1])
        if not args.no_dask:
            full = discover(folders, "folder")
            full_bytes = sum(Path(t.path).stat().st_size for t in full)
            pool = processes_measure(tasks, options, nbytes, stack)  # fork before any Dask threads exist
            more, warm = ingest_measures(folders, policy, full_bytes, len(full), stack, baseline)
            measures += more
            measures.append(pool)
        run_rounds(measures, args.repeats)
        if not args.no_dask:
            meta["worker_peak_rss_mb"], meta["worker_unique_mb"] = worker_memory(warm)
    results = [as_row(m) for m in measures]
    for r in results:
        r["note"] = str(r["note"])

    ratios = {}
    for stat in ("best_mb_s", "median_mb_s"):
        kind = stat.split("_")[0]
        ratios[f"ours_process_over_bvhio_parse_{kind}"] = ratio(results, "ours_process", "bvhio_parse", stat)
        ratios[f"ingest_w1_over_bvhio_parse_{kind}"] = ratio(results, "ingest_w1", "bvhio_parse", stat)
        ratios[f"ours_parse_over_bvhio_parse_{kind}"] = ratio(results, "ours_parse", "bvhio_parse", stat)
        ratios[f"base_process_over_bvhio_parse_{kind}"] = ratio(results, "base_process", "bvhio_parse", stat)
        ratios[f"base_parse_over_bvhio_parse_{kind}"] = ratio(results, "base_parse", "bvhio_parse", stat)
        ratios[f"ours_process_over_base_process_{kind}"] = ratio(results, "ours_process", "base_process", stat)
        ratios[f"ours_parse_over_base_parse_{kind}"] = ratio(results, "ours_parse", "base_parse", stat)
        ratios[f"base_ingest_w1_over_bvhio_parse_{kind}"] = ratio(results, "base_ingest_w1", "bvhio_parse", stat)
        ratios[f"ingest_w1_over_base_ingest_w1_{kind}"] = ratio(results, "ingest_w1", "base_ingest_w1", stat)
        ratios[f"ours_process_over_bvhio_fk_{kind}"] = ratio(results, "ours_process", "bvhio_fk", stat)
        ratios[f"loadtxt_over_ours_parse_{kind}"] = ratio(results, "loadtxt", "ours_parse", stat)
        ratios[f"processes_2_over_1_{kind}"] = ratio(results, "processes_2", "ours_process", stat)
        ratios[f"ingest_speedup_2w_over_1w_incl_startup_{kind}"] = ratio(results, "ingest_w2", "ingest_w1", stat)
        ratios[f"ingest_speedup_2w_over_1w_excl_startup_{kind}"] = ratio(results, "ingest_w2_warm", "ingest_w1", stat)
        ratios[f"ingest_efficiency_2w_incl_startup_{kind}"] = (
            None if ratios[f"ingest_speedup_2w_over_1w_incl_startup_{kind}"] is None
            else ratios[f"ingest_speedup_2w_over_1w_incl_startup_{kind}"] / 2)
    meta["seconds"] = time.perf_counter() - started
    meta["load_after"] = machine_load()

    out = sys.stdout
    print(f"\npalum-batch ingest benchmark, {meta['date']}", file=out)
    print(f"{meta['files']} files of {', '.join(meta['characters'])}, {meta['mb']:.2f} MB; repeats {meta['repeats']}; "
          f"python {meta['python']}, numpy {meta['numpy']}, bvhio {meta['bvhio']}; "
          f"{meta['cpu_model']} ({meta['machine']}), {meta['cpu_count']} CPUs; "
          f"pipeline code {meta['pipeline_sha256']}\n", file=out)
    print_table(results, out)
    notes = [f"{r['label'].split(' ', 1)[0]} {r['note']}" for r in results if r["note"]]
    print("\nnotes:", file=out)
    for n in notes:
        print(f"  {n}", file=out)

    def show(name, key, target=None):
        b, m = ratios.get(f"{key}_best"), ratios.get(f"{key}_median")
        if b is None:
            return
        verdict = ""
        if target is not None:
            verdict = f"   (target >= {target:g}x: {'MET' if b >= target else 'NOT MET'})"
        print(f"  {name:<66} {b:6.2f}x best, {m:6.2f}x median{verdict}", file=out)
    print("\nratios (of MB/s):", file=out)
    show("ours parse+policy+FK+features / bvhio parse", "ours_process_over_bvhio_parse", TARGET_RATIO)
    show("ours ingest workers=1 (the above + Parquet shards) / bvhio parse", "ingest_w1_over_bvhio_parse", TARGET_RATIO)
    show("ours parse / bvhio parse", "ours_parse_over_bvhio_parse")
    if args.baseline:
        show("baseline parse+policy+FK+features / bvhio parse", "base_process_over_bvhio_parse", TARGET_RATIO)
        show("baseline parse / bvhio parse", "base_parse_over_bvhio_parse")
        show("ours process_file / baseline process_file (speed-up)", "ours_process_over_base_process")
        show("ours parse / baseline parse (speed-up)", "ours_parse_over_base_parse")
        show("baseline ingest workers=1 / bvhio parse", "base_ingest_w1_over_bvhio_parse", TARGET_RATIO)
        show("ours ingest workers=1 / baseline ingest workers=1 (speed-up)", "ingest_w1_over_base_ingest_w1")
    fk_row = next((r for r in results if r["key"] == "bvhio_fk"), None)
    sub = "" if fk_row is None or fk_row["files"] == len(paths) else " (bvhio on its subset)"
    show(f"ours parse+policy+FK+features / bvhio parse+FK{sub}", "ours_process_over_bvhio_fk")
    show("numpy.loadtxt floor / ours parse", "loadtxt_over_ours_parse")
    show("ingest 2 workers / 1 worker, incl. cluster start-up", "ingest_speedup_2w_over_1w_incl_startup", 1.6)
    show("  scaling efficiency (speed-up / 2 workers), incl. start-up", "ingest_efficiency_2w_incl_startup")
    show("ingest 2 workers / 1 worker, excl. cluster start-up", "ingest_speedup_2w_over_1w_excl_startup")
    show("process_file 2 plain processes / 1 (this machine's ceiling)", "processes_2_over_1")
    if meta.get("worker_peak_rss_mb"):
        print(f"  ingest worker peak RSS (pre-started cluster, after all rounds): "
              f"{', '.join(f'{v:.0f} MB' for v in meta['worker_peak_rss_mb'])} (counts the pages a forked worker "
              f"shares with this process, which holds every file); unique memory (USS) then: "
              f"{', '.join(f'{v:.0f} MB' for v in meta['worker_unique_mb'])}", file=out)
    print(f"\nbenchmark wall time {meta['seconds']:.0f}s; machine load before: {meta['load_before']}; "
          f"after: {meta['load_after']}", file=out)

    if args.json_out:
        Path(args.json_out).write_text(json.dumps({"meta": meta, "results": results, "ratios": ratios}, indent=1))
        print(f"wrote {args.json_out}", file=sys.stderr)
    if args.profile:
        profile_process_file(tasks, options, args.profile, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
