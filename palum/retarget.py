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
one run at a time: the run holds ``RESULTS/.lock`` (pipeline.shards.FolderLock) throughout, and a
second run into the same folder is refused while the first is alive.

With the built-in name encoder (or ``encoder`` given), source joint names the dataset's name
cache lacks are embedded on the way, into that cache as `embed-names` would (the summary's
``names_embedded`` says how many); otherwise they must be embedded first.

Tasks run in this process (``workers=1``), on a local Dask cluster of ``workers`` processes
(one thread each), or on an existing scheduler (its workers must see the dataset, checkpoint and
results paths: a task reads its clips and writes its part itself, and sends back only a small
report); reports are consumed in task order with a
bounded number of tasks in flight. Each worker process loads the model once (a module-level
cache keyed by the checkpoint's path, mtime, size and device; :data:`MODEL_LOADS` counts the
loads) and runs a task's clips through :func:`palum.infer.retarget_clips` together (windows,
batching, blended seams). A clip that cannot be retargeted (NaN in its arrays, joints without
name embeddings, any exception while processing it) becomes an error row with the reason;
the other clips go on.

Results on disk: docs/CONVENTIONS.md, "Retargeting results on disk"; pipeline.results owns the
layout (:data:`RESULT_SCHEMA`, part names, manifest.json, targets.parquet, reading rows).
"""

from __future__ import annotations

import collections
import fnmatch
import hashlib
import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.dataset import Dataset, DatasetError, clip_from_row, open_dataset
from pipeline.distributed import map_in_order
from pipeline.names import (
    BUILTIN_ID, BuiltinNameEncoder, NameEmbeddingCache, NameEmbeddingError, cache_path, embed_dataset_names,
    load_encoder,
)
from pipeline.rotations import rotation_6d_to_matrix
from pipeline.results import (  # noqa: F401  (RESULT_SCHEMA, read_results, result_arrays: also palum.retarget.*)
    RESULT_SCHEMA, RESULTS_FILES, RESULTS_FORMAT, part_file_name, part_files, read_manifest, read_results,
    result_arrays, write_manifest, write_part, write_targets,
)
from pipeline.results import read_manifest as results_manifest  # noqa: F401  (the old name)
from pipeline.shards import FolderBusy, FolderLock, remove_stale_temporaries
from pipeline.skeleton import forward_kinematics
from pipeline.targets import TargetError, TargetRig, resolve_targets

from .checkpoint import (  # noqa: F401  (checkpoint_id: also palum.retarget.checkpoint_id)
    CheckpointError,
    checkpoint_encoder,
    checkpoint_id,
    load_checkpoint,
    model_from_checkpoint,
)

METHODS = ("palum", "copy")
_CLIP_COLUMNS = ["character", "clip", "frames", "joints", "fps", "frame_time", "source_path",
                 "root_position", "rotation_6d"]


class RetargetError(RuntimeError):
    """A run that cannot start: bad options, missing checkpoint, unknown target, a folder of another run."""


# ---------------------------------------------------------------- the model, once per process

MODEL_LOADS = 0  # how many times this process has loaded a checkpoint (tests assert on it)
_MODELS: "collections.OrderedDict[tuple, tuple]" = collections.OrderedDict()
_MODEL_LOCK = threading.Lock()
_MAX_MODELS = 2


def cached_model(path: str | Path, device: str = "cpu"):
    """(model in eval mode, checkpoint meta), loaded once per process for a given file version."""
    global MODEL_LOADS

    resolved = Path(path).resolve()
    stat = resolved.stat()
    key = (str(resolved), stat.st_mtime_ns, stat.st_size, str(device))
    with _MODEL_LOCK:
        if key in _MODELS:
            _MODELS.move_to_end(key)
            return _MODELS[key]
        payload = load_checkpoint(resolved, map_location=device)
        model = model_from_checkpoint(payload).to(device).eval()
        entry = (model, dict(payload.get("meta") or {}))
        del payload
        _MODELS[key] = entry
        while len(_MODELS) > _MAX_MODELS:
            _MODELS.popitem(last=False)
        MODEL_LOADS += 1
        return entry


def clear_model_cache() -> None:
    """Forget this process's loaded models and reset :data:`MODEL_LOADS`."""
    global MODEL_LOADS
    with _MODEL_LOCK:
        _MODELS.clear()
        MODEL_LOADS = 0


# ---------------------------------------------------------------- tasks

@dataclass
class TargetInput:
    """What a worker needs of a target (small, sent with every task)."""

    name: str
    joint_names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    groups: list[list[int]]
    root_height: float
    name_emb: np.ndarray | None = None  # (J, E), palum only
    height: float = 0.0  # SAN height, BVH units

    @classmethod
    def from_rig(cls, rig: TargetRig, name_emb: np.ndarray | None = None) -> "TargetInput":
        return cls(rig.name, list(rig.skeleton.names), rig.skeleton.parents.copy(), rig.skeleton.offsets.copy(),
                   [list(g) for g in rig.groups], float(rig.root_height), name_emb, float(rig.height))


@dataclass
class ClipItem:
    character: str
    clip: str
    shard: str            # file name of the clip's shard under DATASET/clips
    targets: list[str]    # target names, in row order


@dataclass
class RetargetTask:
    index: int
    part: str             # file name under RESULTS/parts
    results: str
    dataset: str
    method: str
    checkpoint: str | None
    checkpoint_id: str
    encoder_id: str | None
    device: str
    clips: list[ClipItem]
    targets: dict[str, TargetInput]
    infer_batch: int = 32
    torch_threads: int | None = None

    @property
    def num_rows(self) -> int:
        return sum(len(item.targets) for item in self.clips)


@dataclass
class TaskReport:
    """What a task sends back (the rows themselves stay in the part it wrote)."""

    index: int
    part: str
    clips: int
    rows: int
    ok: int
    errors: list[dict]      # source_character, clip, target, error
    frames: int             # source frames retargeted (ok rows)
    pid: int
    model_loads: int        # MODEL_LOADS of the process that ran it, after it
    seconds: float
    skipped: bool = False   # the part existed already


def _plain(value):
    """numpy scalars and arrays as JSON values."""
    return value.tolist() if hasattr(value, "tolist") else str(value)


def _stable_hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_plain).encode()).hexdigest()


def target_identity(row: dict) -> str:
    """A hash of a target's skeleton row (everything but where it was read from)."""
    return _stable_hash({k: v for k, v in row.items() if k != "source_path"})[:16]


def part_name(rows: Sequence[tuple], method: str, checkpoint: str) -> str:
    """``part-<hash>.parquet`` for a task's rows ((character, clip, clip sha, target, target identity))."""
    return part_file_name(_stable_hash({"rows": [list(r) for r in rows], "method": method,
                                        "checkpoint": checkpoint})[:16])


# ---------------------------------------------------------------- one task (runs on a worker)

_DATASETS: dict[tuple, Dataset] = {}
_NAME_CACHES: dict[str, NameEmbeddingCache] = {}


def _dataset(root: str) -> Dataset:
    manifest = Path(root) / "manifest.json"
    key = (str(Path(root).resolve()), manifest.stat().st_mtime_ns if manifest.exists() else None)
    if key not in _DATASETS:
        _DATASETS.clear()
        _DATASETS[key] = open_dataset(root)
    return _DATASETS[key]


def _name_cache(root: str) -> NameEmbeddingCache:
    key = str(Path(root).resolve())
    if key not in _NAME_CACHES:
        _NAME_CACHES[key] = NameEmbeddingCache(cache_path(root))
    return _NAME_CACHES[key]


def _reason(error: BaseException) -> str:
    message = str(error) or type(error).__name__
    return message if isinstance(error, (DatasetError, NameEmbeddingError, ValueError)) \
        else f"{type(error).__name__}: {message}"


def _load_clips(dataset: Dataset, items: list[ClipItem]) -> tuple[dict, dict]:
    """(clips by key, error reason by key) for the task's clips, one read per shard."""
    clips, errors = {}, {}
    by_shard: dict[str, list[ClipItem]] = collections.defaultdict(list)
    for item in items:
        by_shard[item.shard].append(item)
    for shard, members in by_shard.items():
        path = dataset.root / "clips" / shard
        wanted = {(m.character, m.clip) for m in members}
        try:
            table = pq.read_table(path, columns=_CLIP_COLUMNS, filters=[
                ("character", "in", sorted({m.character for m in members})),
                ("clip", "in", sorted({m.clip for m in members}))])
            rows = table.to_pylist()
        except Exception as error:  # an unreadable shard fails its clips, not the run
            for key in wanted:
                errors[key] = f"{path}: cannot read the clip's shard: {_reason(error)}"
            continue
        for row in rows:
            key = (row["character"], row["clip"])
            if key not in wanted:
                continue
            try:
                clips[key] = clip_from_row(row)
            except Exception as error:
                errors[key] = f"clip arrays do not match frames x joints: {_reason(error)}"
        for key in wanted - clips.keys() - errors.keys():
            errors[key] = f"{path}: clip {key[1]!r} of {key[0]!r} is not in its shard"
    return clips, errors


def _clip_problem(clip) -> str | None:
    if clip.frames == 0:
        return "the clip has no frames"
    for name in ("root_position", "rotation_6d"):
        values = getattr(clip, name)
        bad = ~np.isfinite(values)
        if bad.any():
            frame = int(np.argwhere(bad.reshape(clip.frames, -1).any(axis=1))[0, 0])
            return f"the clip's {name} contains NaN or infinite values (first at frame {frame})"
    return None


class _Source:
    """A source character as a task needs it."""

    def __init__(self, dataset: Dataset, name: str, encoder_id: str | None):
        from .skeleton_batch import SkeletonInput

        info = dataset.character(name)
        self.names = list(info.skeleton.names)
        self.root_height = float(info.root_height)
        self.input = None
        if encoder_id is not None:
            embeddings = _name_cache(str(dataset.root)).get(encoder_id, self.names)
            self.input = SkeletonInput(parents=info.skeleton.parents, offsets=info.skeleton.offsets,
                                       name_emb=embeddings, groups=info.groups, root_height=info.root_height,
                                       height=info.height)


def _target_input(target: TargetInput):
    from .skeleton_batch import SkeletonInput

    return SkeletonInput(parents=target.parents, offsets=target.offsets, name_emb=target.name_emb,
                         groups=target.groups, root_height=target.root_height, height=target.height)


def _infer(model, jobs: list, keys: list, task: RetargetTask) -> dict:
    """(key -> (root, rot6d) or a reason). All jobs in one call; one by one if that fails."""
    from .infer import retarget_clips

    try:
        results = retarget_clips(model, jobs, batch_size=task.infer_batch, device=task.device)
        return {key: (r.root_position, r.rotation_6d) for key, r in zip(keys, results)}
    except Exception:
        out = {}
        for key, job in zip(keys, jobs):
            try:
                r = retarget_clips(model, [job], batch_size=task.infer_batch, device=task.device)[0]
                out[key] = (r.root_position, r.rotation_6d)
            except Exception as error:
                out[key] = f"inference failed: {_reason(error)}"
        return out


def target_positions(target: TargetInput, root_position: np.ndarray, rotation_6d: np.ndarray) -> np.ndarray:
    """(F, J, 3) global FK positions on the target's kept skeleton (non-root joints at their rest offsets)."""
    frames = root_position.shape[0]
    rotations = rotation_6d_to_matrix(np.asarray(rotation_6d, dtype=np.float64))
    translations = np.broadcast_to(target.offsets, (frames, len(target.parents), 3)).copy()
    translations[:, 0] = root_position
    return forward_kinematics(target.parents, rotations, translations)[0]


def compute_rows(task: RetargetTask) -> list[dict]:
    """The task's result rows, in plan order (clip by clip, targets in order)."""
    from .baselines import copy_rotation_retarget
    from .infer import RetargetJob

    dataset = _dataset(task.dataset)
    clips, problems = _load_clips(dataset, task.clips)
    sources: dict[str, _Source | str] = {}
    outputs: dict[tuple, tuple | str] = {}  # (character, clip, target) -> (root, rot6d) or reason
    jobs, job_keys = [], []
    for item in task.clips:
        key = (item.character, item.clip)
        reason = problems.get(key)
        if reason is None:
            reason = _clip_problem(clips[key])
        if reason is None:
            if item.character not in sources:
                try:
                    sources[item.character] = _Source(dataset, item.character,
                                                      task.encoder_id if task.method == "palum" else None)
                except Exception as error:
                    sources[item.character] = f"source character {item.character!r}: {_reason(error)}"
            source = sources[item.character]
            reason = source if isinstance(source, str) else None
        if reason is not None:
            for target in item.targets:
                outputs[(*key, target)] = reason
            continue
        clip = clips[key]
        for target_name in item.targets:
            target = task.targets[target_name]
            row_key = (*key, target_name)
            try:
                if task.method == "copy":
                    outputs[row_key] = copy_rotation_retarget(
                        source.names, target.joint_names, clip.root_position, clip.rotation_6d,
                        source.root_height, target.root_height)
                else:
                    jobs.append(RetargetJob(source.input, _target_input(target), clip.root_position, clip.rotation_6d))
                    job_keys.append(row_key)
            except Exception as error:
                outputs[row_key] = _reason(error)
    if jobs:
        model, _ = cached_model(task.checkpoint, task.device)
        outputs.update(_infer(model, jobs, job_keys, task))

    rows = []
    for item in task.clips:
        clip = clips.get((item.character, item.clip))
        for target_name in item.targets:
            target = task.targets[target_name]
            out = outputs[(item.character, item.clip, target_name)]
            if not isinstance(out, str):
                try:
                    root = np.ascontiguousarray(out[0], dtype=np.float32).reshape(-1, 3)
                    rot = np.ascontiguousarray(out[1], dtype=np.float32).reshape(root.shape[0], -1, 6)
                    if rot.shape[1] != len(target.parents):
                        raise ValueError(f"output has {rot.shape[1]} joints, target has {len(target.parents)}")
                    # FK from the stored (float32) values, so the row agrees with itself exactly.
                    positions = target_positions(target, root.astype(np.float64), rot).astype(np.float32)
                    if not (np.isfinite(root).all() and np.isfinite(rot).all() and np.isfinite(positions).all()):
                        raise ValueError("the retargeted motion contains NaN or infinite values")
                    out = (root, rot, positions)
                except Exception as error:
                    out = _reason(error)
            rows.append(_row(task, item, target, clip, out))
    return rows


_EMPTY = np.zeros(0, dtype=np.float32)


def _row(task: RetargetTask, item: ClipItem, target: TargetInput, clip, out) -> dict:
    ok = not isinstance(out, str)
    return {
        "source_character": item.character, "clip": item.clip, "target": target.name,
        "method": task.method, "checkpoint_id": task.checkpoint_id,
        "status": "ok" if ok else "error", "error": "" if ok else out,
        "frames": int(out[0].shape[0]) if ok else 0, "joints": len(target.parents),
        "fps": float(clip.fps) if clip is not None else 0.0,
        "frame_time": float(clip.frame_time) if clip is not None else 0.0,
        "root_position": out[0].reshape(-1) if ok else _EMPTY,
        "rotation_6d": out[1].reshape(-1) if ok else _EMPTY,
        "positions": out[2].reshape(-1) if ok else _EMPTY,
    }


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
                      frames=sum(r["frames"] for r in rows), pid=os.getpid(), model_loads=MODEL_LOADS,
                      seconds=time.perf_counter() - started)


# ---------------------------------------------------------------- running tasks

# ---------------------------------------------------------------- planning

def _encoder_for(encoder_id: str, spec: str | None):
    if spec is not None:
        encoder = load_encoder(spec)
        if encoder.encoder_id != encoder_id:
            raise RetargetError(f"--encoder {spec} is {encoder.encoder_id!r}, but the checkpoint was trained "
                                f"with {encoder_id!r}")
        return encoder
    if encoder_id == BUILTIN_ID:
        return BuiltinNameEncoder()
    if encoder_id.startswith("t5:") and "@" not in encoder_id:
        return load_encoder(encoder_id)  # offline: the local Hugging Face cache
    raise RetargetError(
        f"the checkpoint's name encoder {encoder_id!r} was a local T5 directory; pass its path "
        f"(encoder='t5:/path/to/dir', --encoder t5:/path/to/dir) to embed target joint names")


def _embed_source_names(dataset: Dataset, encoder_id: str, encoder_spec: str | None) -> int:
    """Embed the dataset's joint names the cache lacks for ``encoder_id``, when that needs no
    weights to find (the built-in encoder) or ``encoder_spec`` names the encoder; the cache is
    filled as `embed-names` would. Returns how many names were embedded (0 when none were
    missing, or when the encoder is not at hand: then a missing name is reported as before)."""
    if encoder_id != BUILTIN_ID and encoder_spec is None:
        return 0
    names = [n for c in dataset.characters for n in dataset.character(c).skeleton.names]
    if not NameEmbeddingCache(cache_path(dataset.root)).missing(encoder_id, names):
        return 0
    encoder = _encoder_for(encoder_id, encoder_spec)
    try:
        return int(embed_dataset_names(dataset.root, encoder=encoder)["computed"])
    except NameEmbeddingError as error:
        raise RetargetError(f"{dataset.root}: cannot embed the joint names with the checkpoint's name encoder "
                            f"{encoder_id!r}: {error}") from None
    except OSError as error:
        raise RetargetError(f"{error.filename or cache_path(dataset.root)}: cannot write the name embeddings: "
                            f"{error.strerror or error}") from None


def target_name_embeddings(rigs: list[TargetRig], dataset: Dataset, encoder_id: str, dim: int,
                           encoder_spec: str | None = None) -> dict[str, np.ndarray]:
    """(J, dim) name embeddings per target: the dataset's cache where it has them, else computed
    with the checkpoint's encoder (the dataset is not modified)."""
    cache = NameEmbeddingCache(cache_path(dataset.root))
    needed = list(dict.fromkeys(n for rig in rigs for n in rig.joint_names))
    missing = cache.missing(encoder_id, needed)
    have = [n for n in needed if n not in set(missing)]
    vectors = dict(zip(have, cache.get(encoder_id, have))) if have else {}
    if missing:
        try:
            encoder = _encoder_for(encoder_id, encoder_spec)
            encoded = np.asarray(encoder.encode(missing), dtype=np.float32)
        except NameEmbeddingError as error:
            raise RetargetError(f"cannot embed the target joint names {missing[:5]} with the checkpoint's "
                                f"name encoder {encoder_id!r}: {error}") from None
        vectors.update(zip(missing, encoded))
    out = {}
    for rig in rigs:
        emb = np.stack([vectors[n] for n in rig.joint_names]).astype(np.float32)
        if emb.shape[1] != dim:
            raise RetargetError(f"target {rig.name!r}: name embeddings of {encoder_id!r} have dim {emb.shape[1]}, "
                                f"the checkpoint expects {dim}")
        out[rig.name] = emb
    return out


def _select_rows(dataset: Dataset, rigs: list[TargetRig], characters, clips_glob, pairs):
    """Ordered plan rows [(character, clip, target)] and the clip table indexed by (character, clip)."""
    table = dataset.clip_table()
    by_key = {(r.character, r.clip): r for r in table.itertuples(index=False)}
    available = dataset.characters
    if characters is not None:
        characters = list(characters)
        unknown = [c for c in characters if c not in available]
        if unknown:
            raise RetargetError(f"unknown source character(s) {', '.join(map(repr, unknown))} in {dataset.root} "
                                f"(available characters: {', '.join(available) or 'none'})")

    def wanted(character: str, clip: str) -> bool:
        return ((characters is None or character in characters)
                and (clips_glob is None or fnmatch.fnmatchcase(clip, clips_glob)))

    target_names = [r.name for r in rigs]
    rows: list[tuple[str, str, str]] = []
    if pairs is not None:
        for pair in pairs:
            character, clip, target = (str(v) for v in pair)
            if target not in target_names:
                raise RetargetError(f"pair {pair!r}: unknown target {target!r} (targets: {', '.join(target_names)})")
            if (character, clip) not in by_key:
                raise RetargetError(f"pair {pair!r}: no clip {clip!r} of character {character!r} in {dataset.root}")
            if wanted(character, clip):
                rows.append((character, clip, target))
        rows = list(dict.fromkeys(rows))
    else:
        for key in sorted(by_key):
            if wanted(*key):
                rows.extend((*key, t) for t in target_names)
    if not rows:
        what = []
        if characters is not None:
            what.append(f"characters {', '.join(characters)}")
        if clips_glob is not None:
            what.append(f"clips matching {clips_glob!r}")
        raise RetargetError(f"{dataset.root}: no clips selected" + (f" ({'; '.join(what)})" if what else ""))
    return rows, by_key


def _plan_tasks(rows, by_key, rigs, batch_clips, common: dict) -> list[RetargetTask]:
    identities = {r.name: target_identity(r.row) for r in rigs}
    items: "collections.OrderedDict[tuple, ClipItem]" = collections.OrderedDict()
    for character, clip, target in rows:
        key = (character, clip)
        if key not in items:
            items[key] = ClipItem(character, clip, str(by_key[key].shard), [])
        items[key].targets.append(target)
    ordered = list(items.values())
    tasks = []
    for index, first in enumerate(range(0, len(ordered), batch_clips)):
        chunk = ordered[first:first + batch_clips]
        hashed = [(i.character, i.clip, str(by_key[(i.character, i.clip)].source_sha256), t, identities[t])
                  for i in chunk for t in i.targets]
        tasks.append(RetargetTask(index=index, part=part_name(hashed, common["method"], common["checkpoint_id"]),
                                  clips=chunk, **common))
    return tasks


# ---------------------------------------------------------------- the run

@dataclass
class RetargetProgress:
    """What the progress callback sees after each task."""

    tasks_total: int
    clips_total: int
    tasks_done: int = 0
    clips_done: int = 0
    rows_done: int = 0
    errors: int = 0
    started: float = field(default_factory=time.perf_counter)

    @property
    def clips_per_s(self) -> float:
        return self.clips_done / max(time.perf_counter() - self.started, 1e-9)


def _part_complete(path: Path, rows: int) -> bool:
    try:
        return pq.read_metadata(path).num_rows == rows
    except Exception:
        return False


def _versions() -> dict:
    import torch

    from pipeline import __version__
    return {"palum_batch": __version__, "torch": torch.__version__, "numpy": np.__version__, "pyarrow": pa.__version__}


def retarget_library(motions_dataset: str | Path, targets: Iterable[str | Path], out: str | Path, *,
                     checkpoint: str | Path | None = None, method: str = "palum",
                     characters: Iterable[str] | None = None, clips_glob: str | None = None,
                     pairs: Iterable[tuple[str, str, str]] | None = None, workers: int = 1,
                     scheduler: str | None = None, batch_clips: int = 16, device: str = "cpu",
                     progress: Callable[[TaskReport | None, RetargetProgress], None] | None = None,
                     encoder: str | None = None, infer_batch: int = 32) -> dict:
    """Retarget the selected clips of ``motions_dataset`` onto ``targets``; write RESULTS at ``out``.

    ``targets``: character names of the dataset, BVH files or folders (pipeline.targets).
    ``pairs``: explicit (source_character, clip, target) rows instead of all clips x all targets.
    ``encoder``: the name encoder spec, only needed when the checkpoint's encoder is a local T5
    directory and some target joint names are not in the dataset's name cache.
    ``progress(report, state)`` is called once with ``report=None`` before the first task, then
    after each task in task order.
    Returns a summary dict (counts, error rows, model loads per worker process, timings).
    """
    started = time.perf_counter()
    if method not in METHODS:
        raise RetargetError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if batch_clips < 1:
        raise RetargetError(f"batch_clips must be at least 1, got {batch_clips}")
    dataset = open_dataset(motions_dataset)
    in_process = scheduler is None and workers <= 1

    encoder_id, name_dim, checkpoint_path, ck_id = None, None, None, "copy"
    names_embedded = 0
    if method == "palum":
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
        names_embedded = _embed_source_names(dataset, encoder_id, encoder)
        cached = NameEmbeddingCache(cache_path(dataset.root))
        cached_dim = cached.dim(encoder_id)
        if cached_dim is None:
            raise RetargetError(f"{dataset.root}: no {encoder_id!r} name embeddings (the checkpoint's encoder); "
                                f"run `palum-batch embed-names {dataset.root} --encoder ...` first")
        if cached_dim != name_dim:
            raise RetargetError(f"{dataset.root}: {encoder_id!r} embeddings have dim {cached_dim}, the checkpoint "
                                f"expects {name_dim}")
        ck_id = checkpoint_id(checkpoint_path)

    try:
        rigs = resolve_targets(list(targets), dataset)
    except TargetError as error:
        raise RetargetError(str(error)) from None
    embeddings = (target_name_embeddings(rigs, dataset, encoder_id, name_dim, encoder)
                  if method == "palum" else {})
    target_inputs = {r.name: TargetInput.from_rig(r, embeddings.get(r.name)) for r in rigs}

    rows, by_key = _select_rows(dataset, rigs, characters, clips_glob, pairs)
    results = Path(out)
    threads = None if scheduler is not None or workers <= 1 else max(1, (os.cpu_count() or 1) // workers)
    common = dict(results=str(results.resolve()), dataset=str(dataset.root.resolve()), method=method,
                  checkpoint=str(checkpoint_path) if checkpoint_path else None, checkpoint_id=ck_id,
                  encoder_id=encoder_id, device=device, targets=target_inputs, infer_batch=infer_batch,
                  torch_threads=threads)
    tasks = _plan_tasks(rows, by_key, rigs, batch_clips, common)
    part_names = [t.part for t in tasks]
    run_id = _stable_hash(part_names)[:16]

    # ---- the results folder: one plan per folder, one writer at a time
    try:
        results.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RetargetError(f"{results}: cannot create the results folder: {error.strerror or error}") from None
    try:
        lock = FolderLock(results, "retarget").acquire()
    except FolderBusy as error:
        raise RetargetError(str(error)) from None
    try:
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
        remove_stale_temporaries(results, RESULTS_FILES)
        write_targets(results, [r.row for r in rigs])
        manifest = {
            "format": RESULTS_FORMAT, "run_id": run_id, "method": method,
            "checkpoint": {"path": str(checkpoint_path) if checkpoint_path else None, "id": ck_id},
            "checkpoint_id": ck_id, "name_encoder_id": encoder_id,
            "dataset": {"path": str(dataset.root.resolve()), "id": dataset.dataset_id},
            "targets": [r.name for r in rigs], "target_sources": {r.name: r.origin for r in rigs},
            "selection": {"characters": list(characters) if characters is not None else None,
                          "clips_glob": clips_glob, "pairs": pairs is not None},
            "batch_clips": batch_clips, "parts": part_names, "versions": _versions(),
        }
        write_manifest(results, {**manifest, "complete": False})

        # ---- run what is missing
        todo = [t for t in tasks if not _part_complete(results / "parts" / t.part, t.num_rows)]
        state = RetargetProgress(tasks_total=len(todo), clips_total=sum(len(t.clips) for t in todo))
        model_loads: dict[int, int] = {}
        tasks_per_worker: dict[int, int] = collections.Counter()
        window = max(2, 2 * max(workers, 1))
        if progress is not None:
            progress(None, state)  # the start, so a progress bar's clock starts with the work
        for report in map_in_order(run_task, todo, workers=workers, scheduler=scheduler, window=window):
            model_loads[report.pid] = max(model_loads.get(report.pid, 0), report.model_loads)
            tasks_per_worker[report.pid] += 1
            state.tasks_done += 1
            state.clips_done += report.clips
            state.rows_done += report.rows
            state.errors += len(report.errors)
            if progress is not None:
                progress(report, state)
        seconds = time.perf_counter() - started

        # ---- counts over every part of the plan (this run's and earlier runs')
        status = read_results(results, columns=["source_character", "clip", "target", "status", "error"]) \
            if part_names else []
        error_rows = [{k: r[k] for k in ("source_character", "clip", "target", "error")}
                      for r in status if r["status"] != "ok"]
        counts = {"rows": len(status), "ok": len(status) - len(error_rows), "errors": len(error_rows),
                  "clips": len({(r[0], r[1]) for r in rows}), "targets": len(rigs), "parts": len(part_names)}
        write_manifest(results, {**manifest, "complete": counts["rows"] == len(rows), "counts": counts})
        return {
            "results": str(results), "method": method, "checkpoint": manifest["checkpoint"]["path"],
            "checkpoint_id": ck_id, "dataset": str(dataset.root), "dataset_id": dataset.dataset_id,
            **{k: v for k, v in counts.items() if k != "targets"}, "targets": [r.name for r in rigs],
            "error_rows": error_rows,
            "parts_written": len(todo), "parts_skipped": len(tasks) - len(todo),
            "clips_retargeted": state.clips_done, "model_loads": model_loads, "names_embedded": names_embedded,
            "tasks_per_worker": dict(tasks_per_worker), "seconds": seconds,
            "clips_per_s": state.clips_done / max(seconds, 1e-9),
        }
    finally:
        lock.release()
