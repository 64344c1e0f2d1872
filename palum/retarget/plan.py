"""Planning a retargeting run (palum/retarget/library.py drives it): the task types, the selected rows
(character, clip, target) in plan order, the tasks they are cut into (``batch_clips`` clips x
their targets, each named by a hash of its rows), and the name embeddings a run needs: source
joint names the dataset's cache lacks (embedded on the way where the encoder is at hand) and
every target's (J, dim) matrix."""

from __future__ import annotations

import collections
import fnmatch
import hashlib
import json
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pipeline.store.dataset import Dataset
from pipeline.names import (
    BUILTIN_ID, BuiltinNameEncoder, NameEmbeddingCache, NameEmbeddingError, cache_path, embed_dataset_names,
    load_encoder,
)
from pipeline.store.results import part_file_name
from pipeline.rig.character import Rig
from pipeline.quality.verdict import Thresholds

METHODS = ("palum", "copy")


class RetargetError(RuntimeError):
    """A run that cannot start: bad options, missing checkpoint, unknown target, a folder of another run."""


# ---------------------------------------------------------------- tasks

@dataclass
class ClipItem:
    character: str
    clip: str
    shard: str            # file name of the clip's shard under DATASET/clips
    targets: list[str]    # target names, in row order
    frames: int = 0       # the clip's frame count (what a task costs goes with it)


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
    targets: dict[str, Rig]               # target name -> its rig
    target_name_emb: dict[str, np.ndarray]  # target name -> (J, E) joint-name embeddings; palum only ({} for copy)
    infer_batch: int = 32
    torch_threads: int | None = None
    foot_lock: bool = False  # palum only: planted feet held still (palum.retarget.foot_lock)
    t_pose: bool = False     # palum only: the model sees every rig in a T-pose (palum.model.rest_pose)
    role_names: bool = False  # palum only: role joints embedded under their Mixamo names (pipeline.rig.roles)
    quality: Thresholds | None = None  # score every ok row (pipeline.quality) with these; None: unscored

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


def stable_hash(obj) -> str:
    """sha256 (hex) of ``obj`` as canonical JSON (sorted keys; numpy values as lists)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_plain).encode()).hexdigest()


def target_identity(row: dict) -> str:
    """A hash of a target's skeleton row (everything but where it was read from)."""
    return stable_hash({k: v for k, v in row.items() if k != "source_path"})[:16]


def part_name(rows: Sequence[tuple], method: str, checkpoint: str) -> str:
    """``part-<hash>.parquet`` for a task's rows ((character, clip, clip sha, target, target identity))."""
    return part_file_name(stable_hash({"rows": [list(r) for r in rows], "method": method,
                                       "checkpoint": checkpoint})[:16])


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


def embed_source_names(dataset: Dataset, encoder_id: str, encoder_spec: str | None) -> int:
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


def target_name_embeddings(rigs: list[Rig], dataset: Dataset, encoder_id: str, dim: int,
                           encoder_spec: str | None = None, use_role_names: bool = False) -> dict[str, np.ndarray]:
    """(J, dim) name embeddings per target: the dataset's cache where it has them, else computed
    with the checkpoint's encoder (the dataset is not modified). ``use_role_names``: each role
    joint under its Mixamo name (:func:`pipeline.rig.roles.role_names`)."""
    from pipeline.rig.roles import role_names

    cache = NameEmbeddingCache(cache_path(dataset.root))
    names_of = {rig.name: role_names(rig.skeleton) if use_role_names else list(rig.joint_names) for rig in rigs}
    needed = list(dict.fromkeys(n for rig in rigs for n in names_of[rig.name]))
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
        emb = np.stack([vectors[n] for n in names_of[rig.name]]).astype(np.float32)
        if emb.shape[1] != dim:
            raise RetargetError(f"target {rig.name!r}: name embeddings of {encoder_id!r} have dim {emb.shape[1]}, "
                                f"the checkpoint expects {dim}")
        out[rig.name] = emb
    return out


def select_rows(dataset: Dataset, rigs: list[Rig], characters, clips_glob, pairs, exclude_clips=()):
    """Ordered plan rows [(character, clip, target)] and the clip table indexed by (character, clip).
    ``exclude_clips``: globs of clip names left out (after ``clips_glob``)."""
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
                and (clips_glob is None or fnmatch.fnmatchcase(clip, clips_glob))
                and not any(fnmatch.fnmatchcase(clip, glob) for glob in exclude_clips))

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


def plan_tasks(rows, by_key, rigs, batch_clips, common: dict) -> list[RetargetTask]:
    """The plan ``rows`` (:func:`select_rows`) cut into tasks of ``batch_clips`` clips x their
    targets, each named by a hash of its rows (:func:`part_name`); ``common``: the other
    RetargetTask fields."""
    identities = {r.name: target_identity(r.row()) for r in rigs}
    items: "collections.OrderedDict[tuple, ClipItem]" = collections.OrderedDict()
    for character, clip, target in rows:
        key = (character, clip)
        if key not in items:
            items[key] = ClipItem(character, clip, str(by_key[key].shard), [], int(by_key[key].frames))
        items[key].targets.append(target)
    ordered = list(items.values())
    tasks = []
    for index, first in enumerate(range(0, len(ordered), batch_clips)):
        chunk = ordered[first:first + batch_clips]
        hashed = [(i.character, i.clip, str(by_key[(i.character, i.clip)].source_sha256), t, identities[t])
                  for i in chunk for t in i.targets]
        method = (common["method"] + ("+foot-lock" if common.get("foot_lock") else "")
                  + ("+t-pose" if common.get("t_pose") else "")
                  + ("+role-names" if common.get("role_names") else ""))  # another output, another plan
        tasks.append(RetargetTask(index=index, part=part_name(hashed, method, common["checkpoint_id"]),
                                  clips=chunk, **common))
    return tasks


def task_cost(task: RetargetTask) -> int:
    """What a task costs, in output frames: every clip's frames times its targets."""
    return sum(item.frames * len(item.targets) for item in task.clips)


def longest_first(tasks: list[RetargetTask]) -> list[RetargetTask]:
    """``tasks`` by :func:`task_cost`, largest first (ties in plan order): handed out to workers
    in that order, the last task to finish is a short one. Each task writes its own part, so the
    results do not depend on the order."""
    return sorted(tasks, key=lambda task: (-task_cost(task), task.index))
