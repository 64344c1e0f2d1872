"""Mass retargeting: every selected clip of a dataset onto every target skeleton.

    summary = retarget_library("data/mixamo", ["Aj", "rigs/robot.bvh"], "results/aj",
                               checkpoint="runs/small/checkpoint.pt", workers=4)

The run is planned up front: the selected clips (``characters``, ``clips_glob``, or explicit
``pairs``) in (character, clip) order, each with its targets, are cut into tasks of
``batch_clips`` clips x their targets. A task is the unit of work, of output and of resume:
it writes one Parquet part, ``RESULTS/parts/part-<hash>.parquet``, atomically, named by a hash
of its rows (clip keys and contents, target skeletons), the method and the checkpoint id. A
re-run skips every part that exists, so a killed run is completed by the next one and no row
is lost or written twice. A results folder belongs to one plan: a run with another plan
(other clips, targets, checkpoint or ``batch_clips``) is refused instead of mixing parts, and to
one run at a time: the run holds ``RESULTS/.lock`` (pipeline.store.shards.FolderLock) throughout, and a
second run into the same folder is refused while the first is alive.

With the built-in name encoder (or ``encoder`` given), source joint names the dataset's name
cache lacks are embedded on the way, into that cache as `embed-names` would (the summary's
``names_embedded`` says how many); otherwise they must be embedded first.

Tasks run in this process (``workers=1``), on a local Dask cluster of ``workers`` processes
(one thread each), or on an existing scheduler (its workers must see the dataset, checkpoint and
results paths: a task reads its clips and writes its part itself, and sends back only a small
report); on workers the tasks go out largest first (frames x targets), each to a free worker,
and reports are consumed in that order with a bounded number of tasks in flight. Each worker
process loads the model once (a module-level
cache keyed by the checkpoint's path, mtime, size and device; :data:`MODEL_LOADS` counts the
loads) and runs a task's clips through :func:`palum.retarget.infer.retarget_clips` together (windows,
batching, blended seams). A clip that cannot be retargeted (NaN in its arrays, joints without
name embeddings, any exception while processing it) becomes an error row with the reason;
the other clips go on.

Results on disk: docs/CONVENTIONS.md, "Retargeting results on disk"; pipeline.store.results owns the
layout (:data:`RESULT_SCHEMA`, part names, manifest.json, targets.parquet, reading rows).

This module is the driver (:func:`retarget_library`, in phases, and :func:`run_task`, the function
a worker runs); palum/retarget/plan.py plans the tasks and palum/retarget/worker.py computes
one. Their public names are importable from here too.
"""

from __future__ import annotations

import collections
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pyarrow as pa

from pipeline.store.dataset import Dataset, open_dataset
from pipeline.store.distributed import map_in_order
from pipeline.names import NameEmbeddingCache, cache_path
from pipeline.store.results import (
    RESULTS_FILES, RESULTS_FORMAT, part_files, read_manifest, read_results, write_manifest, write_part, write_targets,
)
from pipeline.quality.summary import quality_summary, verdict_counts
from pipeline.quality.verdict import load_thresholds
from pipeline.store.shards import FolderBusy, FolderLock, remove_stale_temporaries, row_count
from pipeline.rig.character import Rig
from pipeline.store.targets import TargetError, resolve_targets

from palum.retarget import worker as _worker
from palum.model.checkpoint import (
    CheckpointError,
    checkpoint_encoder,
    checkpoint_id,
    load_checkpoint,
    model_from_checkpoint,
)
from palum.retarget.plan import (
    METHODS, RetargetError, RetargetTask, TaskReport, embed_source_names, longest_first, plan_tasks, select_rows, stable_hash, target_name_embeddings, task_cost,
)
from palum.retarget.worker import cached_model, compute_rows


def __getattr__(name: str):
    # MODEL_LOADS changes as models load, in palum.retarget.worker; read it there, not as a copy
    if name == "MODEL_LOADS":
        return _worker.MODEL_LOADS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------- one task (the function a worker runs)

def run_task(task: RetargetTask) -> TaskReport:
    """Compute and write one task's part (the function a Dask worker runs)."""
    started = time.perf_counter()
    if task.torch_threads:
        import torch

        if torch.get_num_threads() != task.torch_threads:
            torch.set_num_threads(task.torch_threads)
    rows = compute_rows(task)
    write_part(Path(task.results) / "parts" / task.part, rows)
    errors = [{k: r[k] for k in ("source_character", "clip", "target", "error")} for r in rows if r["status"] != "ok"]
    return TaskReport(index=task.index, part=task.part, clips=len(task.clips), rows=len(rows),
                      ok=len(rows) - len(errors), errors=errors,
                      frames=sum(r["frames"] for r in rows), pid=os.getpid(), model_loads=_worker.MODEL_LOADS,
                      seconds=time.perf_counter() - started)


# ---------------------------------------------------------------- the run

@dataclass
class RetargetProgress:
    """What the progress callback sees after each task."""

    tasks_total: int
    clips_total: int
    work_total: int = 0  # output frames (every clip's frames x its targets): what a task costs
    tasks_done: int = 0
    clips_done: int = 0
    work_done: int = 0
    rows_done: int = 0
    errors: int = 0
    started: float = field(default_factory=time.perf_counter)

    @property
    def clips_per_s(self) -> float:
        return self.clips_done / max(time.perf_counter() - self.started, 1e-9)


@dataclass
class _ModelSetup:
    """What the checkpoint gives a run (``--method palum``); the copy baseline has none (id "copy")."""

    encoder_id: str | None = None
    name_dim: int | None = None
    path: Path | None = None
    id: str = "copy"
    names_embedded: int = 0


def _part_complete(path: Path, rows: int) -> bool:
    try:
        return row_count(path) == rows
    except Exception:
        return False


def _versions() -> dict:
    import torch

    from pipeline import __version__
    return {"palum_batch": __version__, "torch": torch.__version__, "numpy": np.__version__, "pyarrow": pa.__version__}


def _check_options(method: str, batch_clips: int) -> None:
    if method not in METHODS:
        raise RetargetError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if batch_clips < 1:
        raise RetargetError(f"batch_clips must be at least 1, got {batch_clips}")


def _prepare_model(dataset: Dataset, checkpoint: str | Path | None, device: str, in_process: bool,
                   encoder: str | None) -> _ModelSetup:
    """Check the checkpoint (it builds a model) and the dataset's name embeddings for its encoder,
    embedding the missing source names on the way where the encoder is at hand."""
    if checkpoint is None:
        raise RetargetError("--method palum needs --checkpoint (or use --method copy)")
    checkpoint_path = Path(checkpoint).expanduser()
    if not checkpoint_path.is_file():
        raise RetargetError(f"{checkpoint_path}: no such checkpoint file")
    checkpoint_path = checkpoint_path.resolve()
    try:
        if in_process:  # the model this process's tasks will use
            meta = cached_model(checkpoint_path, device)[1]
        else:  # workers load it; build it once here so a bad checkpoint fails before the cluster starts
            payload = load_checkpoint(checkpoint_path)
            model_from_checkpoint(payload)
            meta = dict(payload.get("meta") or {})
            del payload
        encoder_id, name_dim = checkpoint_encoder(meta, checkpoint_path)
    except CheckpointError as error:
        raise RetargetError(str(error)) from None
    except (RuntimeError, ValueError, KeyError, TypeError) as error:
        raise RetargetError(f"{checkpoint_path}: cannot build the model from the checkpoint "
                            f"({type(error).__name__}: {error})") from None
    names_embedded = embed_source_names(dataset, encoder_id, encoder)
    cached = NameEmbeddingCache(cache_path(dataset.root))
    cached_dim = cached.dim(encoder_id)
    if cached_dim is None:
        raise RetargetError(f"{dataset.root}: no {encoder_id!r} name embeddings (the checkpoint's encoder); "
                            f"run `palum-batch embed-names {dataset.root} --encoder ...` first")
    if cached_dim != name_dim:
        raise RetargetError(f"{dataset.root}: {encoder_id!r} embeddings have dim {cached_dim}, the checkpoint "
                            f"expects {name_dim}")
    return _ModelSetup(encoder_id, name_dim, checkpoint_path, checkpoint_id(checkpoint_path), names_embedded)


def _targets_and_embeddings(targets: Iterable[str | Path], dataset: Dataset, method: str, setup: _ModelSetup,
                            encoder: str | None, use_role_names: bool = False, bind_frame: int | None = None
                            ) -> tuple[list[Rig], dict[str, np.ndarray]]:
    """The target rigs, and each one's (J, E) name embeddings (palum; none for the copy baseline)."""
    try:
        rigs = resolve_targets(list(targets), dataset, bind_frame=bind_frame)
    except TargetError as error:
        raise RetargetError(str(error)) from None
    embeddings = (target_name_embeddings(rigs, dataset, setup.encoder_id, setup.name_dim, encoder, use_role_names)
                  if method == "palum" else {})
    return rigs, embeddings


def _claim_results(results: Path) -> FolderLock:
    """Create the results folder and take its lock (one writer at a time)."""
    try:
        results.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RetargetError(f"{results}: cannot create the results folder: {error.strerror or error}") from None
    try:
        return FolderLock(results, "retarget").acquire()
    except FolderBusy as error:
        raise RetargetError(str(error)) from None


def _check_same_plan(results: Path, run_id: str, part_names: list[str]) -> None:
    """Refuse a results folder that holds another plan's manifest or parts (one plan per folder)."""
    previous = read_manifest(results, strict=True)
    if previous is not None and previous.get("run_id") != run_id:
        raise RetargetError(
            f"{results} holds the results of another run (method {previous.get('method')!r}, checkpoint "
            f"{previous.get('checkpoint_id')!r}, targets {previous.get('targets')}, other clips or "
            "--batch-clips); retarget into a new --out, or repeat that run's options to complete it")
    foreign = sorted(p.name for p in part_files(results) if p.name not in set(part_names))
    if foreign:
        raise RetargetError(f"{results}/parts holds {len(foreign)} part(s) of another run (e.g. {foreign[0]}); "
                            "retarget into a new --out")


def _run_tasks(todo: list[RetargetTask], workers: int, scheduler: str | None,
               progress: Callable[[TaskReport | None, RetargetProgress], None] | None):
    """Run ``todo`` (in this process in plan order, or on a cluster largest task first), consuming
    reports in that order: (progress state, model loads per worker pid, tasks per worker pid)."""
    cost = {t.index: task_cost(t) for t in todo}
    state = RetargetProgress(tasks_total=len(todo), clips_total=sum(len(t.clips) for t in todo),
                             work_total=sum(cost.values()))
    model_loads: dict[int, int] = {}
    tasks_per_worker: dict[int, int] = collections.Counter()
    # Tasks handed out and not yet reported: reports are consumed in hand-out order, so a long task
    # holds later reports back; four per worker lets the others go on meanwhile (a task costs the
    # driver a few KB; with a scheduler, eight or two per worker thread, whichever is more).
    window = 8 if scheduler is not None else max(2, 4 * max(workers, 1))
    if workers > 1 or scheduler is not None:
        todo = longest_first(todo)  # so the run does not end on one worker's long task
    if progress is not None:
        progress(None, state)  # the start, so a progress bar's clock starts with the work
    for report in map_in_order(run_task, todo, workers=workers, scheduler=scheduler, window=window):
        model_loads[report.pid] = max(model_loads.get(report.pid, 0), report.model_loads)
        tasks_per_worker[report.pid] += 1
        state.tasks_done += 1
        state.clips_done += report.clips
        state.work_done += cost[report.index]
        state.rows_done += report.rows
        state.errors += len(report.errors)
        if progress is not None:
            progress(report, state)
    return state, model_loads, tasks_per_worker


def _plan_counts(results: Path, part_names: list[str], rows: list[tuple], rigs: list[Rig]):
    """(counts, error rows) over every part of the plan (this run's and earlier runs')."""
    columns = ["source_character", "clip", "target", "status", "error", "verdict", "flags"]
    status = [{**{"verdict": "", "flags": []}, **r} for r in read_results(results, columns=columns, missing_ok=True)] \
        if part_names else []
    error_rows = [{k: r[k] for k in ("source_character", "clip", "target", "error")}
                  for r in status if r["status"] != "ok"]
    counts = {"rows": len(status), "ok": len(status) - len(error_rows), "errors": len(error_rows),
              "clips": len({(r[0], r[1]) for r in rows}), "targets": len(rigs), "parts": len(part_names),
              "verdicts": verdict_counts(status)}
    return counts, error_rows, status


def _results_manifest(run_id: str, method: str, setup: _ModelSetup, dataset, rigs: list[Rig], selection: dict,
                      batch_clips: int, common: dict, part_names: list[str]) -> dict:
    """RESULTS/manifest.json of a run (without ``complete`` and ``counts``, which come after it)."""
    return {
        "format": RESULTS_FORMAT, "run_id": run_id, "method": method,
        "checkpoint": {"path": str(setup.path) if setup.path else None, "id": setup.id},
        "checkpoint_id": setup.id, "name_encoder_id": setup.encoder_id,
        "dataset": {"path": str(dataset.root.resolve()), "id": dataset.dataset_id},
        "targets": [r.name for r in rigs], "target_sources": {r.name: r.origin for r in rigs},
        "selection": selection, "batch_clips": batch_clips, "foot_lock": common["foot_lock"],
        "t_pose": common["t_pose"], "role_names": common["role_names"], "parts": part_names,
        "versions": _versions(),
    }


def resolve_device(device: str, method: str = "palum") -> str:
    """The torch device inference runs on: ``auto`` is cuda where CUDA is available, else cpu (the
    copy baseline needs no torch: cpu); a cuda device where CUDA is not available is an error."""
    if method != "palum":
        return "cpu" if device == "auto" else device
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise RetargetError(f"--device {device}: CUDA is not available on this machine (use --device cpu or auto)")
    return device


def retarget_library(motions_dataset: str | Path, targets: Iterable[str | Path], out: str | Path, *,
                     checkpoint: str | Path | None = None, method: str = "palum",
                     characters: Iterable[str] | None = None, clips_glob: str | None = None,
                     pairs: Iterable[tuple[str, str, str]] | None = None, workers: int = 1,
                     scheduler: str | None = None, batch_clips: int = 16, device: str = "cpu",
                     progress: Callable[[TaskReport | None, RetargetProgress], None] | None = None,
                     encoder: str | None = None, infer_batch: int = 32, foot_lock: bool = True,
                     t_pose: bool = True, role_names: bool = True, exclude_clips: Iterable[str] = (),
                     bind_frame: int | None = None, quality: bool = True,
                     thresholds: str | Path | None = None) -> dict:
    """Retarget the selected clips of ``motions_dataset`` onto ``targets``; write RESULTS at ``out``.

    ``targets``: character names of the dataset, BVH files or folders (pipeline.store.targets).
    ``pairs``: explicit (source_character, clip, target) rows instead of all clips x all targets.
    ``encoder``: the name encoder spec, only needed when the checkpoint's encoder is a local T5
    directory and some target joint names are not in the dataset's name cache.
    ``progress(report, state)`` is called once with ``report=None`` before the first task, then
    after each task, in the order the tasks are handed out (plan order in this process; largest
    first on workers).
    ``exclude_clips``: globs of clip names left out (e.g. ``std_bvh``, a skeleton file's clip).
    ``device``: a torch device, or ``auto`` (:func:`resolve_device`).
    ``foot_lock`` (palum only): hold the target's feet still where the source's are planted
    (palum.retarget.foot_lock: two-bone IK on the legs, the root untouched); the copy baseline never is.
    ``t_pose`` (palum only): rigs resting away from a T-pose (A-pose, CMU) are re-posed exactly
    onto one for the model and the output is put back on the target's own rest pose
    (palum.model.rest_pose); Mixamo rigs are untouched either way. ``role_names`` (palum only): each
    role joint is embedded under its Mixamo name (pipeline.rig.roles.role_names: UE5 ``thigh_l`` and
    Rigify ``DEF-thigh.L`` read as ``LeftUpLeg``); Mixamo rigs' names are unchanged either way.
    ``bind_frame``: each ``--to FILE.bvh`` target's bind pose from the file's own frame N (a T-pose
    calibration frame; pipeline.store.targets.target_from_bvh).
    ``quality``: score every ok row without ground truth (pipeline.quality: signals, a verdict and
    its flags in the row; ``thresholds`` a TOML file, default data_manifests/quality.toml); off,
    the quality columns are NaN and the verdict "". Parts already written keep the verdicts they
    were written with.
    Returns a summary dict (counts, verdict counts, error rows, model loads per worker process, timings).
    """
    started = time.perf_counter()
    _check_options(method, batch_clips)
    scoring = load_thresholds(thresholds) if quality else None
    device = resolve_device(device, method)
    dataset = open_dataset(motions_dataset)
    in_process = scheduler is None and workers <= 1

    # ---- the model, the targets and the plan
    setup = _prepare_model(dataset, checkpoint, device, in_process, encoder) if method == "palum" else _ModelSetup()
    rigs, target_name_emb = _targets_and_embeddings(targets, dataset, method, setup, encoder,
                                                    use_role_names=role_names and method == "palum",
                                                    bind_frame=bind_frame)
    exclude_clips = tuple(exclude_clips or ())
    rows, by_key = select_rows(dataset, rigs, characters, clips_glob, pairs, exclude_clips)
    results = Path(out)
    threads = None if scheduler is not None or workers <= 1 else max(1, (os.cpu_count() or 1) // workers)
    palum = method == "palum"
    common = dict(results=str(results.resolve()), dataset=str(dataset.root.resolve()), method=method,
                  checkpoint=str(setup.path) if setup.path else None, checkpoint_id=setup.id,
                  encoder_id=setup.encoder_id, device=device, targets={r.name: r for r in rigs},
                  target_name_emb=target_name_emb, infer_batch=infer_batch, torch_threads=threads,
                  foot_lock=bool(foot_lock and palum), t_pose=bool(t_pose and palum),
                  role_names=bool(role_names and palum), quality=scoring)
    tasks = plan_tasks(rows, by_key, rigs, batch_clips, common)
    part_names = [t.part for t in tasks]
    run_id = stable_hash(part_names)[:16]

    # ---- the results folder: one plan per folder, one writer at a time
    lock = _claim_results(results)
    try:
        _check_same_plan(results, run_id, part_names)
        remove_stale_temporaries(results, RESULTS_FILES)
        write_targets(results, [r.row() for r in rigs])
        selection = {"characters": list(characters) if characters is not None else None,
                     "clips_glob": clips_glob, "pairs": pairs is not None,
                     **({"exclude_clips": list(exclude_clips)} if exclude_clips else {})}
        manifest = _results_manifest(run_id, method, setup, dataset, rigs, selection, batch_clips, common,
                                     part_names)
        write_manifest(results, {**manifest, "complete": False})

        # ---- run what is missing
        todo = [t for t in tasks if not _part_complete(results / "parts" / t.part, t.num_rows)]
        state, model_loads, tasks_per_worker = _run_tasks(todo, workers, scheduler, progress)
        seconds = time.perf_counter() - started

        # ---- counts over every part of the plan
        counts, error_rows, status = _plan_counts(results, part_names, rows, rigs)
        write_manifest(results, {**manifest, "complete": counts["rows"] == len(rows), "counts": counts})
        return {
            "results": str(results), "method": method, "checkpoint": manifest["checkpoint"]["path"],
            "checkpoint_id": setup.id, "dataset": str(dataset.root), "dataset_id": dataset.dataset_id,
            **{k: v for k, v in counts.items() if k != "targets"}, "targets": [r.name for r in rigs],
            "error_rows": error_rows, "quality_summary": quality_summary(status) if quality else "",
            "parts_written": len(todo), "parts_skipped": len(tasks) - len(todo),
            "clips_retargeted": state.clips_done, "model_loads": model_loads, "names_embedded": setup.names_embedded,
            "tasks_per_worker": dict(tasks_per_worker), "seconds": seconds,
            "clips_per_s": state.clips_done / max(seconds, 1e-9),
        }
    finally:
        lock.release()
