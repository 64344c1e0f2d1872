"""The worker side of a retargeting run: what one task computes, in whatever process runs it
(this one, or a Dask worker). The model is loaded once per process (:func:`cached_model`,
:data:`MODEL_LOADS` counts the loads), the dataset and its name cache once per process too;
:func:`compute_rows` reads the task's clips (one read per shard), retargets them (the model
through palum.retarget.infer, or the copy baseline) and returns one row per (clip, target), an error
row with the reason where a clip cannot be retargeted."""

from __future__ import annotations

import collections
import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.store.dataset import Dataset, DatasetError, clip_from_row, open_dataset
from pipeline.names import NameEmbeddingCache, NameEmbeddingError, cache_path
from pipeline.rig.character import Rig
from pipeline.rig.bind import Canonical
from pipeline.store.shards import read_table

from palum.model.checkpoint import load_checkpoint, model_from_checkpoint
from palum.evaluate.metrics import clip_positions
from palum.retarget.plan import ClipItem, RetargetTask

if TYPE_CHECKING:
    from palum.model.rest_pose import TPosed
    from palum.model.skeleton_batch import SkeletonInput

_CLIP_COLUMNS = ["character", "clip", "frames", "joints", "fps", "frame_time", "source_path",
                 "root_position", "rotation_6d"]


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
            table = read_table(path, columns=_CLIP_COLUMNS, filters=[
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


@dataclass
class _Source:
    """A source character as a task needs it: its rig in the canonical world (Y up, +Z forward;
    pipeline.rig.world) and its body frame there, and for palum its model input (and that input on a
    T-pose, :class:`palum.model.rest_pose.TPosed`, made on first use)."""

    rig: Rig
    canon: Canonical
    input: SkeletonInput | None = None
    t_posed: TPosed | None = None

    def canonical_clip(self, clip):
        """``clip`` (on the source's own rig and world) on the canonical bind and world; itself when
        the rig is canonical already."""
        if self.canon.is_identity:
            return clip
        root, rot = self.canon.to_canonical(clip.root_position, clip.rotation_6d)
        return dataclasses.replace(clip, root_position=root, rotation_6d=rot)


@dataclass
class _Target:
    """A target as a task needs it: the rig on the canonical bind and world, and the way back."""

    rig: Rig
    canon: Canonical


_CANONICAL: "collections.OrderedDict[tuple, tuple[Rig, Canonical]]" = collections.OrderedDict()


def _canonical(rig: Rig) -> tuple[Rig, Canonical]:
    """(``rig`` on the canonical bind and world, its pipeline.rig.bind.Canonical): Rig.canonical, once
    per process for a given rig (its name, kept skeleton and bind)."""
    key = (rig.name, rig.skeleton.parents.tobytes(), rig.skeleton.offsets.tobytes(), tuple(rig.skeleton.names),
           None if rig.bind is None else rig.bind.tobytes(), float(rig.root_height), float(rig.height))
    with _MODEL_LOCK:
        if key in _CANONICAL:
            _CANONICAL.move_to_end(key)
            return _CANONICAL[key]
    value = rig.canonical()
    with _MODEL_LOCK:
        _CANONICAL[key] = value
        while len(_CANONICAL) > 64:
            _CANONICAL.popitem(last=False)
    return value


def _source(dataset: Dataset, name: str, encoder_id: str | None, use_role_names: bool = False) -> _Source:
    """The source character ``name`` in the canonical world; with ``encoder_id`` (palum) its model
    input too."""
    from palum.model.skeleton_batch import SkeletonInput

    rig, canon = _canonical(dataset.character(name))
    if encoder_id is None:
        return _Source(rig, canon)
    embeddings = _source_embeddings(_name_cache(str(dataset.root)), encoder_id, rig.skeleton, use_role_names)
    return _Source(rig, canon, SkeletonInput.from_rig(rig, embeddings))


def _source_embeddings(cache: NameEmbeddingCache, encoder_id: str, skeleton, use_role_names: bool) -> np.ndarray:
    """(J, E) name embeddings of a source rig: its own names from the dataset's cache, or with
    ``use_role_names`` each role joint under its Mixamo name (pipeline.rig.roles.role_names), from the
    cache or, for the built-in encoder, computed here; a T5 cache lacking those names gives the
    rig's own names."""
    names = list(skeleton.names)
    if use_role_names:
        from pipeline.names import BUILTIN_ID, BuiltinNameEncoder
        from pipeline.rig.roles import role_names

        wanted = role_names(skeleton)
        if wanted != names:
            if not cache.missing(encoder_id, wanted):
                return cache.get(encoder_id, wanted)
            if encoder_id == BUILTIN_ID:
                return np.asarray(BuiltinNameEncoder().encode(wanted), dtype=np.float32)
    return cache.get(encoder_id, names)


def _target_input(task: RetargetTask, target: Rig):
    """The target's model input (palum: the task carries its name embeddings)."""
    from palum.model.skeleton_batch import SkeletonInput

    return SkeletonInput.from_rig(target, task.target_name_emb[target.name])


def _model_rigs(source: _Source, target: Rig, task: RetargetTask, cache: dict):
    # ``target``: the target rig in the canonical world (named as the task's target)
    """(source, target) as :class:`palum.model.rest_pose.TPosed`: on a T-pose with ``task.t_pose``, else as
    they rest (``cache``: target name -> its TPosed)."""
    from palum.model.rest_pose import TPosed, t_posed

    if not task.t_pose:
        return TPosed(source.input), TPosed(_target_input(task, target))
    if source.t_posed is None:
        source.t_posed = t_posed(source.rig.skeleton, source.input)
    if target.name not in cache:
        cache[target.name] = t_posed(target.skeleton, _target_input(task, target))
    return source.t_posed, cache[target.name]


def _infer(model, jobs: list, keys: list, task: RetargetTask) -> dict:
    """(key -> (root, rot6d) or a reason). All jobs in one call; one by one if that fails."""
    from palum.retarget.infer import retarget_clips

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


def _source_positions(cache: dict, key: tuple, source: "_Source", clip) -> np.ndarray:
    """(F, J, 3) FK of a source clip in the canonical world, once per task (``cache``: (character,
    clip) -> positions; the foot lock and the quality signals both read it)."""
    if key not in cache:
        cache[key] = clip_positions(source.rig.skeleton, clip.root_position, clip.rotation_6d)
    return cache[key]


def _lock_feet(outputs: dict, keys: list, contexts: list, source_positions: dict) -> None:
    """Hold the retargeted feet still where the source's are planted (palum.retarget.foot_lock), in place in
    ``outputs``; a row the lock fails on becomes an error row saying so."""
    from palum.retarget.foot_lock import lock_retargeted_feet

    for key, (source, clip, target, *_) in zip(keys, contexts):
        out = outputs.get(key)
        if isinstance(out, str):
            continue
        try:
            positions = _source_positions(source_positions, key[:2], source, clip)
            outputs[key] = (out[0], lock_retargeted_feet(source.rig.skeleton, source.rig.groups, source.rig.height,
                                                         positions, clip.fps,
                                                         target.skeleton, target.groups, out[0], out[1]))
        except Exception as error:
            outputs[key] = f"foot lock failed: {_reason(error)}"


def compute_rows(task: RetargetTask) -> list[dict]:
    """The task's result rows, in plan order (clip by clip, targets in order)."""
    dataset = _dataset(task.dataset)
    clips, problems = _load_clips(dataset, task.clips)
    sources: dict[str, _Source | str] = {}  # character -> its source, or why it cannot be one
    outputs: dict[tuple, tuple | str] = {}  # (character, clip, target) -> (root, rot6d) or reason
    canonical_clips: dict[tuple, tuple] = {}  # (character, clip) -> (its source, the clip in the canonical world)
    pending = _ModelJobs()
    # ---- each clip: copied at once (copy), or queued for the model (palum)
    for item in task.clips:
        key = (item.character, item.clip)
        source = _source_or_reason(dataset, task, item, clips, problems, sources)
        if isinstance(source, str):
            outputs.update({(*key, target): source for target in item.targets})
            continue
        try:
            clip = source.canonical_clip(clips[key])
        except Exception as error:
            outputs.update({(*key, target): _reason(error) for target in item.targets})
            continue
        canonical_clips[key] = (source, clip)
        for target_name in item.targets:
            row_key = (*key, target_name)
            try:
                target = _target(task, target_name, pending)
                _copy_or_queue(task, source, clip, target, row_key, outputs, pending)
            except Exception as error:
                outputs[row_key] = _reason(error)
    # ---- the model over every queued job at once, back onto the targets' rest poses, feet locked
    if pending.jobs:
        _run_model(task, pending, outputs)
    # ---- the rows, as stored (float32, FK of the stored values), each scored against its source
    rows = []
    scorer = _Scorer(task.quality, pending) if task.quality is not None else None
    for item in task.clips:
        clip = clips.get((item.character, item.clip))
        for target_name in item.targets:
            target = task.targets[target_name]
            out = _stored(outputs[(item.character, item.clip, target_name)], target)
            row = _row(task, item, target, clip, out)
            if scorer is not None:
                row.update(scorer.score(canonical_clips.get((item.character, item.clip)), target_name, task, out))
            rows.append(row)
    return rows


class _Scorer:
    """The quality columns of a task's rows (pipeline.quality): each source clip's canonical-world
    positions once, each target's scoring rig once, then signals and verdict per row."""

    def __init__(self, thresholds, pending: "_ModelJobs"):
        self.thresholds = thresholds
        self.pending = pending
        self.sources: dict[tuple, object] = {}
        self.targets: dict[str, object] = {}

    def score(self, source_clip: tuple | None, target_name: str, task: RetargetTask, out) -> dict:
        from pipeline.quality.score import ScoringRig, scoring_rig
        from pipeline.quality.signals import body_parts, clip_signals, nan_signals
        from pipeline.quality.verdict import verdict

        if isinstance(out, str) or source_clip is None:
            return {**nan_signals(), "verdict": "error", "flags": []}
        try:
            source, clip = source_clip
            key = (source.rig.name, clip.clip)
            if key not in self.sources:  # the source rig and clip are canonical already
                rig = source.rig
                side = ScoringRig(rig.name, np.eye(3), body_parts(rig.skeleton), float(rig.height),
                                  float(rig.root_height))
                self.sources[key] = side.motion(
                    _source_positions(self.pending.source_positions, key, source, clip), clip.fps)
            if target_name not in self.targets:
                target = _target(task, target_name, self.pending)
                self.targets[target_name] = scoring_rig(task.targets[target_name], (target.rig, target.canon))
            signals = clip_signals(self.sources[key], self.targets[target_name].motion(out[2], clip.fps))
            label, flags = verdict(signals, self.thresholds)
            return {**signals, "verdict": label, "flags": flags}
        except Exception as error:  # a rig whose body parts cannot be found is not scored, not an error row
            return {**nan_signals(), "verdict": "", "flags": [f"unscored: {_reason(error)}"]}


@dataclass
class _ModelJobs:
    """What a task builds on the way: for the model, one palum.retarget.infer.RetargetJob per row key and
    the context the steps after the model need, (source, clip, target rig, target TPosed); and
    what it reuses across rows (each source and target's copy plan, each target's TPosed)."""

    jobs: list = field(default_factory=list)
    keys: list = field(default_factory=list)
    contexts: list = field(default_factory=list)
    copy_plans: dict = field(default_factory=dict)  # (character, target) -> palum.retarget.baselines.CopyPlan
    t_posed_targets: dict = field(default_factory=dict)  # target name -> palum.model.rest_pose.TPosed
    source_positions: dict = field(default_factory=dict)  # (character, clip) -> canonical FK (_source_positions)
    targets: dict = field(default_factory=dict)  # target name -> _Target (the rig in the canonical world)


def _target(task: RetargetTask, name: str, pending: _ModelJobs) -> _Target:
    """The task's target ``name`` in the canonical world (made once per task)."""
    if name not in pending.targets:
        rig, canon = _canonical(task.targets[name])
        pending.targets[name] = _Target(rig, canon)
    return pending.targets[name]


def _back_in_world(output: tuple | str, target: _Target) -> tuple | str:
    """A canonical output (root, rot6d) back on the target's own rest frames and world."""
    if isinstance(output, str) or target.canon.is_identity:
        return output
    return target.canon.from_canonical(output[0], output[1])


def _source_or_reason(dataset: Dataset, task: RetargetTask, item: ClipItem, clips: dict, problems: dict,
                      sources: dict) -> _Source | str:
    """The item's source character, or why its clip cannot be retargeted (the clip's problem
    first, then the character's; ``sources`` caches each character's answer)."""
    key = (item.character, item.clip)
    reason = problems.get(key)
    if reason is None:
        reason = _clip_problem(clips[key])
    if reason is not None:
        return reason
    if item.character not in sources:
        try:
            sources[item.character] = _source(dataset, item.character,
                                              task.encoder_id if task.method == "palum" else None, task.role_names)
        except Exception as error:
            sources[item.character] = f"source character {item.character!r}: {_reason(error)}"
    return sources[item.character]


def _copy_or_queue(task: RetargetTask, source: _Source, clip, target: _Target, row_key: tuple, outputs: dict,
                   pending: _ModelJobs) -> None:
    """copy: the row's output now (one copy plan per source and target); palum: the row's job
    queued. ``clip`` and both rigs are in the canonical world; outputs go back to the target's."""
    from palum.retarget.baselines import copy_rotation_plan, copy_rotation_retarget
    from palum.retarget.infer import RetargetJob
    from pipeline.rig.character import floor_root_height

    rig = target.rig
    if task.method == "copy":
        plan_key = (row_key[0], row_key[2])  # (source character, target)
        if plan_key not in pending.copy_plans:
            pending.copy_plans[plan_key] = copy_rotation_plan(source.rig.skeleton, rig.skeleton)
        outputs[row_key] = _back_in_world(copy_rotation_retarget(  # the root path scaled by floor heights
            source.rig.skeleton, rig.skeleton, clip.root_position, clip.rotation_6d,
            floor_root_height(source.rig.skeleton, source.rig.root_height),
            floor_root_height(rig.skeleton, rig.root_height), plan=pending.copy_plans[plan_key]), target)
        return
    source_pose, target_pose = _model_rigs(source, rig, task, pending.t_posed_targets)
    pending.jobs.append(RetargetJob(source_pose.input, target_pose.input, clip.root_position,
                                    source_pose.to_model(clip.rotation_6d)))
    pending.keys.append(row_key)
    pending.contexts.append((source, clip, rig, target_pose, target))


def _run_model(task: RetargetTask, pending: _ModelJobs, outputs: dict) -> None:
    """The model on every queued job (palum.retarget.infer), each output put back onto its target's rest
    pose, then (``task.foot_lock``) the feet locked; in place in ``outputs``."""
    model, _ = cached_model(task.checkpoint, task.device)
    outputs.update(_infer(model, pending.jobs, pending.keys, task))
    for key, (_, _, _, target_pose, _) in zip(pending.keys, pending.contexts):  # back onto the target's rest pose
        if not isinstance(outputs[key], str):
            outputs[key] = (outputs[key][0], target_pose.from_model(outputs[key][1]))
    if task.foot_lock:
        _lock_feet(outputs, pending.keys, pending.contexts, pending.source_positions)
    for key, context in zip(pending.keys, pending.contexts):  # back into the target's own world
        outputs[key] = _back_in_world(outputs[key], context[4])


def _stored(out: tuple | str, target: Rig) -> tuple | str:
    """An output as its row stores it: (root (F, 3), rot6d (F, J, 6), FK positions (F, J, 3)), all
    float32, the positions FK of the stored float32 values (so the row agrees with itself
    exactly); or the reason it cannot be stored (a wrong joint count, NaN or infinity)."""
    if isinstance(out, str):
        return out
    try:
        root = np.ascontiguousarray(out[0], dtype=np.float32).reshape(-1, 3)
        rot = np.ascontiguousarray(out[1], dtype=np.float32).reshape(root.shape[0], -1, 6)
        if rot.shape[1] != target.skeleton.num_joints:
            raise ValueError(f"output has {rot.shape[1]} joints, target has {target.skeleton.num_joints}")
        positions = clip_positions(target.skeleton, root, rot).astype(np.float32)
        if not (np.isfinite(root).all() and np.isfinite(rot).all() and np.isfinite(positions).all()):
            raise ValueError("the retargeted motion contains NaN or infinite values")
        return root, rot, positions
    except Exception as error:
        return _reason(error)


_EMPTY = np.zeros(0, dtype=np.float32)


def _row(task: RetargetTask, item: ClipItem, target: Rig, clip, out) -> dict:
    ok = not isinstance(out, str)
    return {
        "source_character": item.character, "clip": item.clip, "target": target.name,
        "method": task.method, "checkpoint_id": task.checkpoint_id,
        "status": "ok" if ok else "error", "error": "" if ok else out,
        "frames": int(out[0].shape[0]) if ok else 0, "joints": target.skeleton.num_joints,
        "fps": float(clip.fps) if clip is not None else 0.0,
        "frame_time": float(clip.frame_time) if clip is not None else 0.0,
        "root_position": out[0].reshape(-1) if ok else _EMPTY,
        "rotation_6d": out[1].reshape(-1) if ok else _EMPTY,
        "positions": out[2].reshape(-1) if ok else _EMPTY,
    }
