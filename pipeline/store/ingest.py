"""The ingest stage: BVH library -> Parquet dataset.

``process_file`` is the plain, picklable function a Dask worker runs on one
input file: read, apply the joint policy, optionally add the SAN-split
variant, resample, compute features. It never raises for bad input: it
returns a reject with a reason a person can act on.

``ingest`` drives it over a library (serially, on a local Dask cluster, or on
an existing scheduler), consumes the results in input order (so the outcome
does not depend on which worker finished first), and lands shards
atomically. On Dask, each worker task (:func:`process_chunk`) converts a chunk
of files and writes its clip rows to a staged shard, a hidden temporary in the
dataset's ``clips/``; only the rows' keys travel back. The driver records each
file as the serial run would and lands the staged shard by a rename (or a
rewrite without the rows it rejected, e.g. a copy of a file already ingested);
staged shards that never land are removed (by this run, or by the next one
after a kill), so a reader only ever sees landed shards. Bad-input policy: every input file ends up as exactly one clip
row (plus its ``_m`` variant row with ``split="san"``) or one reject row.
Re-running skips files already recorded (same path and content hash), so an
interrupted run is completed by the next one, and nothing is duplicated.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import importlib.util
import json
import os
import platform
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pyarrow as pa

from pipeline import __version__
from pipeline.rig.bone_split import can_san_split, san_split
from pipeline.scene.read import INSTALL_HINT, BlenderMissing, is_scene_file
from pipeline.bvh.read import BvhError, read_bvh_values
from pipeline.store.discover import FileTask, IngestError, discover_library, recorded_name
from pipeline.store.distributed import map_in_order
from pipeline.scene.clips import scene_clips
from pipeline.rig.features import (
    motion_features,
    resample,
    resample_index,
)
from pipeline.rig.groups import GroupingError, body_part_groups
from pipeline.store.ingest_notes import archive_note, characters_of, folder_notes, options_difference
from pipeline.store.ingest_plan import kept_motion, policy_fk_error, rig_plan, skeleton_row_of
from pipeline.rig.policy import (
    JointPolicy,
    PolicyError,
    policy_from_dict,
    select_joints,
    with_ancestors,
)
from pipeline.store.skeleton_rows import bound_row, skeleton_row, split_row
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.store.shards import (
    CLIP_SCHEMA, FolderBusy, FolderLock, REJECT_SCHEMA, SKELETON_SCHEMA, as_float32_list, atomic_write_json, atomic_write_table, land_staged_clip_shard, read_columns, read_table, remove_stale_temporaries, sha256_bytes, stage_clip_shard, staged_clip_path, write_clip_shard, write_reject_shard,
)
from pipeline.rig.skeleton import Skeleton, fk_positions

SKELETON_TOLERANCE = 1e-3  # BVH units: clips of one character must share rest offsets to this


@dataclass(frozen=True)
class IngestOptions:
    policy: dict                     # JointPolicy.to_dict()
    fps: float = 30.0                # 0 keeps the native rate
    split: str = "none"              # "none" or "san"
    character_from: str = "folder"   # "folder": parent folder name; "file": the file name
    bind_frame: int | None = None    # the ingested frame every rig's bind pose is taken from (pipeline.rig.bind)

    def comparable(self) -> dict:
        """The options as the manifest records them (``bind_frame`` only when given, so datasets
        made without it keep their ids)."""
        out = dataclasses.asdict(self)
        if out["bind_frame"] is None:
            del out["bind_frame"]
        return out


@dataclass
class FileResult:
    path: str
    sha256: str
    clips: list[dict] = field(default_factory=list)      # clip rows
    skeletons: list[dict] = field(default_factory=list)  # skeleton rows, parallel to clips
    reject: str | None = None
    # A rig whose rest pose is no pose and whose body stands in none of this file's frames: its row's
    # root height is NaN. Fine for a character an earlier file defined; a reject if this file would.
    bind_problem: str | None = None


# ---------------------------------------------------------------- one file

def _clip_row(task_path, character, clip, variant, sha, source_fps, source_frames, skel, motion, fk_error,
              positions=None) -> dict:
    """One clips.parquet row; ``positions``: the motion's FK positions, when the caller has them."""
    if positions is None:
        positions = fk_positions(skel.parents, motion.rotations, motion.translations)
    rot6d = matrix_to_rotation_6d(motion.rotations)
    return {
        "character": character, "clip": clip, "variant": variant,
        "source_path": task_path, "source_sha256": sha,
        "source_fps": source_fps, "source_frames": source_frames,
        "fps": motion.fps, "frame_time": motion.frame_time,
        "frames": motion.num_frames, "joints": skel.num_joints,
        "root_position": as_float32_list(motion.root_position),
        "rotation_6d": as_float32_list(rot6d),
        "positions": as_float32_list(positions),
        "features": as_float32_list(motion_features(skel, motion, positions, rot6d)),
        "policy_fk_error": fk_error,
    }


def process_file(task: FileTask, options: IngestOptions, bound_rows: dict | None = None) -> FileResult:
    """Read one BVH (or FBX / glTF) file into clip rows (and skeleton rows), or a reject. ``bound_rows``:
    a dict the files of one serial run or one Dask chunk share, so a rig whose rest pose is no pose
    takes its bind pose once per character there (:func:`pipeline.store.skeleton_rows.bound_row`);
    None takes it for every file."""
    try:
        data = Path(task.file).read_bytes()
    except OSError as error:
        why = error.strerror or str(error)
        if os.path.islink(task.file):
            try:
                why += f" (a symbolic link to {recorded_name(os.readlink(task.file))})"
            except OSError:
                why += " (a symbolic link)"
        return FileResult(task.path, "", reject=f"{task.path}: cannot read: {why}")
    sha = sha256_bytes(data)
    result = FileResult(task.path, sha)
    try:
        policy = policy_from_dict(options.policy)
        # Only the joints the policy keeps, and their ancestors, are ever looked at: the motion is
        # built for those alone (the policy keeps the same joints of that sub-skeleton).
        needed_of = lambda skel: with_ancestors(skel, select_joints(skel, policy))  # noqa: E731
        if is_scene_file(task.file):  # FBX / glTF through Blender: one clip per action (pipeline.scene.clips)
            clips = scene_clips(task)
        else:
            clips = [(task.clip, *read_bvh_values(data, task.path, after_hierarchy=needed_of))]
        for clip, skeleton, values, frame_time, needed in clips:
            if needed is None:
                needed = needed_of(skeleton)
            _add_clip(result, task, clip, sha, skeleton, values, frame_time, needed, policy, options, bound_rows)
    except BlenderMissing:  # a worker without bpy: the run stops (the driver checked its own)
        raise
    except (BvhError, PolicyError, GroupingError, ValueError) as error:
        message = str(error)
        if not message.startswith(task.path):
            message = f"{task.path}: {message}"
        return FileResult(task.path, sha, reject=message)
    except (RecursionError, MemoryError) as error:  # defensive: never take the run down
        return FileResult(task.path, sha, reject=f"{task.path}: {type(error).__name__} while reading")
    except Exception as error:  # a bug, not bad input: still one reject row, and the run goes on
        return FileResult(task.path, sha, reject=f"{task.path}: internal error while ingesting "
                                                 f"({type(error).__name__}: {error}); please report it")
    return result


def _add_clip(result: FileResult, task: FileTask, clip: str, sha: str, skeleton: Skeleton, values: np.ndarray,
              frame_time: float, needed, policy, options: IngestOptions, bound_rows: dict | None) -> None:
    """One clip of a file (its (F, C) channel ``values`` on ``skeleton``, the ``needed`` joints) as clip
    and skeleton rows of ``result``, its SAN-split variant too; checked for non-finite values."""
    plan, first_row = rig_plan(skeleton, needed, policy, skeleton_row, body_part_groups), len(result.clips)
    kept = kept_motion(plan, values, frame_time)
    kept_skel, source_motion = kept.kept_skeleton(plan), kept.motion
    # One FK pass of the kept joints at the source rate: the policy's error check and the
    # clip's positions (FK is per frame, so resampling its result equals FK of the resampled).
    positions = fk_positions(kept_skel.parents, source_motion.rotations, source_motion.translations)
    fk_error = policy_fk_error(plan, kept, positions, skeleton, values)
    out_motion = resample(source_motion, options.fps)
    index, _ = resample_index(source_motion, options.fps)
    out_positions = positions if index is None else positions[index]
    own_row = plan.row is None or options.bind_frame is not None or bool(kept.turns)
    if own_row:  # the bind pose comes from this file's frames, or its offsets are its own
        row, problem = bound_row(plan, task.character, task.path, sha, skeleton, out_motion, out_positions,
                                 bound_rows, options.bind_frame, kept_skel)
        result.bind_problem = result.bind_problem or problem
        result.skeletons.append(row)
    else:
        result.skeletons.append(skeleton_row_of(plan, task.character, "", "", task.path, sha))
    result.clips.append(_clip_row(task.path, task.character, clip, "", sha, source_motion.fps,
                                  source_motion.num_frames, kept_skel, out_motion, fk_error, out_positions))
    if options.split == "san" and can_san_split(kept_skel):
        split_skel, split_motion = san_split(kept_skel.copy(), out_motion)
        split_groups = body_part_groups(split_skel)
        name = f"{task.character}_m"
        result.skeletons.append(split_row(name, task.character, task.path, sha, split_skel, split_motion,
                                          split_groups, own_row, options.bind_frame))
        result.clips.append(_clip_row(task.path, name, clip, "san_split", sha, source_motion.fps,
                                      source_motion.num_frames, split_skel, split_motion, fk_error))
    _check_finite(result.clips[first_row:], skeleton, values)  # this clip's rows (and its _m split's)


def _check_finite(rows: list[dict], skeleton: Skeleton, values: np.ndarray) -> None:
    """Huge but finite BVH values (an OFFSET of 1e39) overflow FK or float32 into
    inf; reject them rather than store non-finite features. ``rows``: clip rows of ``skeleton``,
    ``values``: the file's (F, C) channels."""
    for row in rows:
        bad = [c for c in ("root_position", "rotation_6d", "positions", "features", "policy_fk_error")
               if not np.isfinite(row[c]).all()]
        if bad:
            offsets = np.abs(skeleton.offsets).max(axis=1)
            j = int(np.argmax(offsets))
            first = np.cumsum([0] + [len(c) for c in skeleton.channels])
            columns = [first[k] + i for k, chans in enumerate(skeleton.channels)
                       for i, c in enumerate(chans) if c.lower().endswith("position")]
            largest = float(np.abs(values[:, columns]).max()) if columns else 0.0
            raise ValueError(
                f"values too large: the clip's {', '.join(bad)} overflow float32 (largest |OFFSET| "
                f"{offsets[j]:.3g} at joint {skeleton.names[j]!r}, largest |position channel| {largest:.3g}); "
                "expected BVH units such as centimetres")


# ---------------------------------------------------------------- recording results

_ARRAY_COLUMNS = ("root_position", "rotation_6d", "positions", "features")


class _Recorder:
    """The driver's bookkeeping: every result, in input order, becomes clip rows or one reject row,
    checked against what the dataset (and this run so far) holds; shards land atomically."""

    def __init__(self, dataset: Path, summary: IngestSummary, clip_keys, contents, skeletons, shard_size: int):
        self.dataset, self.summary, self.shard_size = dataset, summary, shard_size
        self.clip_keys, self.contents, self.skeletons = clip_keys, contents, skeletons
        self.clip_buffer: list[dict] = []
        self.reject_buffer: list[dict] = []
        self.skeletons_dirty = False
        self.other_skeleton: collections.Counter = collections.Counter()  # character -> files of another rig
        self.longest_clip: dict[str, int] = {}  # character -> its longest clip written (source frames)

    def reason(self, result: FileResult) -> str | None:
        """Why ``result`` cannot go in (its own reject, or a clash with what is recorded), or None."""
        reason = result.reject
        contents, skeletons, clip_keys = self.contents, self.skeletons, self.clip_keys
        if reason is None and contents.get(result.sha256, result.path) != result.path:
            reason = (f"{result.path}: same file contents as {contents[result.sha256]}, which is already in the "
                      "dataset; a copy would duplicate its clips")
        if reason is None:
            for clip_row, skel_row in zip(result.clips, result.skeletons):
                known = skeletons.get(clip_row["character"])
                if known is None and result.bind_problem is not None:
                    reason = (f"{result.path}: {result.bind_problem}; it cannot define character "
                              f"{clip_row['character']!r} (a clip of it in which the body stands can, and this "
                              "one then joins it)")
                    break
                if known is not None:
                    mismatch = _skeletons_match(known, skel_row)
                    if mismatch:
                        self.other_skeleton[clip_row["character"]] += 1
                        reason = (f"{result.path}: skeleton differs from the one character "
                                  f"{clip_row['character']!r} was ingested with ({known['source_path']}): {mismatch}")
                        break
                previous = clip_keys.get((clip_row["character"], clip_row["clip"]))
                if previous is not None:
                    what = "the same file contents" if previous[0] == result.sha256 else "other file contents"
                    reason = (f"{result.path}: clip {clip_row['clip']!r} of {clip_row['character']!r} is already in "
                              f"the dataset from {what} ({previous[1]}); rename the clip, or ingest changed files "
                              "into a new --out")
                    break
        return reason

    def record(self, result: FileResult, progress, strict: bool, buffer_clips: bool = True) -> bool:
        """Admit or reject one result; True when the run stops here (``strict`` and a reject).
        ``buffer_clips=False``: the accepted clip rows are landed by the caller (a staged shard)."""
        reason = self.reason(result)
        summary = self.summary
        if reason is None:
            for clip_row, skel_row in zip(result.clips, result.skeletons):
                if clip_row["character"] not in self.skeletons:
                    self.skeletons[clip_row["character"]] = skel_row
                    self.skeletons_dirty = True
                self.clip_keys[(clip_row["character"], clip_row["clip"])] = (result.sha256, result.path)
                self.contents.setdefault(result.sha256, result.path)
                if buffer_clips:
                    self.clip_buffer.append(clip_row)
                if not clip_row["variant"]:
                    character, frames = clip_row["character"], int(clip_row["source_frames"])
                    self.longest_clip[character] = max(self.longest_clip.get(character, 0), frames)
            summary.clips_written += len(result.clips)
        else:
            self.reject_buffer.append({"path": result.path, "source_sha256": result.sha256, "reason": reason})
            summary.rejects_written += 1
        result.reject = reason
        if progress is not None:
            progress(result, summary)
        if reason is not None and strict:
            summary.stopped_early = True
            return True
        return False

    def write_skeletons(self) -> None:
        if self.skeletons_dirty:  # before any clip shard of a new character lands
            rows = [self.skeletons[c] for c in sorted(self.skeletons)]
            atomic_write_table(self.dataset / "skeletons.parquet", pa.Table.from_pylist(rows, schema=SKELETON_SCHEMA))
            self.skeletons_dirty = False

    def flush(self) -> None:
        self.write_skeletons()
        if self.clip_buffer:
            write_clip_shard(self.dataset, self.clip_buffer)
            self.clip_buffer.clear()
        if self.reject_buffer:
            write_reject_shard(self.dataset, self.reject_buffer)
            self.reject_buffer.clear()


# ---------------------------------------------------------------- workers that write their own shards

@dataclass
class ChunkResult:
    """What a worker sends back for a chunk of files: the results without their arrays, and the
    staged shard holding every clip row of the chunk, in order (None: the rows travel here instead,
    arrays included, when the worker could not write into the dataset folder)."""
    results: list[FileResult]
    staged: str | None = None


def process_chunk(item: tuple[str | None, list[FileTask]], options: IngestOptions) -> ChunkResult:
    """A worker's task: ``process_file`` on each file of a chunk, then its clip rows written to the
    staged shard ``item[0]`` (a hidden temporary in the dataset's ``clips/``): only the rows' keys
    travel back to the driver, which checks them and lands or drops the shard."""
    stage, tasks = item
    bound_rows: dict = {}
    results = [process_file(task, options, bound_rows) for task in tasks]
    rows = [row for result in results for row in result.clips]
    if stage is None or not rows:
        return ChunkResult(results)
    try:
        stage_clip_shard(Path(stage), rows)
    except OSError:
        return ChunkResult(results)  # e.g. no shared file system, a full disk: the driver writes them
    for result in results:
        result.clips = [{k: v for k, v in row.items() if k not in _ARRAY_COLUMNS} for row in result.clips]
    return ChunkResult(results, stage)


def chunk_size(files: int, workers: int, shard_size: int) -> int:
    """Files per worker task: about four tasks per worker (so the load evens out), at most a shard."""
    return max(1, min(shard_size, -(-files // (4 * max(workers, 1)))))


def _ingest_on_workers(recorder: _Recorder, todo: list[FileTask], options: IngestOptions, *, workers: int,
                       scheduler: str | None, progress, strict: bool) -> None:
    """Workers read, convert and stage the clip shards of chunks of files; the driver consumes the
    chunks in input order, records each file as it would serially, and lands a chunk's staged shard
    (a rename, or a rewrite without the rows it rejected) after the skeletons it needs."""
    dataset = recorder.dataset
    run = uuid.uuid4().hex[:12]
    size = chunk_size(len(todo), workers if scheduler is None else 2, recorder.shard_size)
    chunks = [(str(staged_clip_path(dataset, run, k)), todo[i:i + size])
              for k, i in enumerate(range(0, len(todo), size))]
    stopped = False
    results = map_in_order(process_chunk, chunks, options, workers=workers, scheduler=scheduler,
                           window=4 * max(workers, 2), stop=lambda: stopped)
    try:
        for (_, tasks), chunk in zip(chunks, results):
            if stopped:  # a strict stop: the chunks already handed out are dropped as they come
                if chunk.staged is not None:
                    Path(chunk.staged).unlink(missing_ok=True)
                continue
            if chunk.staged is not None and not os.path.exists(chunk.staged):
                # A worker on another machine staged it where this process cannot see: redo it here.
                chunk = process_chunk((None, tasks), options)
            keep, keys, row = [], [], 0
            for result in chunk.results:
                first_row = row
                row += len(result.clips)
                stopped = recorder.record(result, progress, strict, buffer_clips=chunk.staged is None)
                if result.reject is None:
                    keep.extend(range(first_row, row))
                    keys.extend((c["character"], c["clip"], c["source_sha256"]) for c in result.clips)
                if stopped:
                    break
            recorder.write_skeletons()
            if chunk.staged is not None:
                staged_rows = sum(len(r.clips) for r in chunk.results)  # all of them, also after a stop
                land_staged_clip_shard(dataset, Path(chunk.staged), staged_rows, keep, keys)
            if stopped or len(recorder.clip_buffer) >= recorder.shard_size \
                    or len(recorder.reject_buffer) >= recorder.shard_size:
                recorder.flush()
    finally:
        results.close()  # stops a local cluster's workers before the leftovers are removed
        for path in (dataset / "clips").glob(f".stage-{run}-*"):  # after an error: chunks not landed
            path.unlink(missing_ok=True)

# ---------------------------------------------------------------- the run

def _skeletons_match(a: dict, b: dict) -> str | None:
    """None when two skeleton rows describe the same rig, else what differs."""
    if a["joint_names"] != b["joint_names"] or a["parents"] != b["parents"]:
        return "joint names or hierarchy"
    # The root's own offset only places the rest pose in the world (its position channels, or the
    # dropped floor joints above a pelvis, give its place in every frame): not part of the rig's shape.
    diff = np.abs(np.array(a["offsets"]) - np.array(b["offsets"]))[3:]
    if diff.size and diff.max() > SKELETON_TOLERANCE:
        j = 1 + int(np.argmax(diff)) // 3
        return f"rest offset of joint {a['joint_names'][j]!r} (by {diff.max():.4g})"
    return None


@dataclass
class IngestSummary:
    dataset: str
    files_seen: int = 0
    files_skipped: int = 0      # already in the dataset
    clips_written: int = 0
    rejects_written: int = 0
    rejects_earlier: int = 0    # inputs skipped because an earlier run rejected them (they count as rejects)
    escaped_names: int = 0      # inputs whose file name is not UTF-8, recorded with \xNN escapes
    characters: list[str] = field(default_factory=list)
    stopped_early: bool = False
    seconds: float = 0.0
    archives: list[str] = field(default_factory=list)  # archives found and skipped (ingest reads .bvh files)
    notes: list[str] = field(default_factory=list)     # what the user should know: archives, odd folders

    @property
    def rejected_inputs(self) -> int:
        """The inputs of this run that are reject rows, written now or by an earlier run (exit status 3)."""
        return self.rejects_written + self.rejects_earlier

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _load_existing(dataset: Path):
    """What the dataset already records: (path, sha) done, (character, clip) -> (sha, path),
    sha -> path of ingested contents, (path, sha) rejected, character -> skeleton row."""
    done: set[tuple[str, str]] = set()
    clip_keys: dict[tuple[str, str], tuple[str, str]] = {}  # (character, clip) -> (sha256, path)
    contents: dict[str, str] = {}  # sha256 -> path it was ingested from
    rejected: set[tuple[str, str]] = set()
    clips = read_columns(dataset, "clips", ["character", "clip", "source_path", "source_sha256"], CLIP_SCHEMA)
    for character, clip, path, sha in zip(*(clips.column(c).to_pylist() for c in clips.column_names)):
        done.add((path, sha))
        clip_keys[(character, clip)] = (sha, path)
        contents.setdefault(sha, path)
    rejects = read_columns(dataset, "rejects", ["path", "source_sha256"], REJECT_SCHEMA)
    for path, sha in zip(rejects.column("path").to_pylist(), rejects.column("source_sha256").to_pylist()):
        done.add((path, sha))
        rejected.add((path, sha))
    skeletons: dict[str, dict] = {}
    skel_path = dataset / "skeletons.parquet"
    if skel_path.exists():
        for row in read_table(skel_path).to_pylist():
            skeletons[row["character"]] = row
    return done, clip_keys, contents, rejected, skeletons


def _versions() -> dict:
    import numpy
    import pandas
    return {"palum_batch": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "pyarrow": pa.__version__, "pandas": pandas.__version__}


def ingest(libraries: Iterable[str | Path], out: str | Path, policy: JointPolicy, *, fps: float = 30.0,
           split: str = "none", character_from: str = "folder", workers: int = 1, scheduler: str | None = None,
           strict: bool = False, shard_size: int = 64,
           progress: Callable[[FileResult, IngestSummary], None] | None = None,
           bind_frame: int | None = None) -> IngestSummary:
    """Ingest BVH libraries into the dataset at ``out`` (created or extended). ``bind_frame``: take
    every rig's bind pose from that ingested frame of the clip that defines its character (a
    library whose files start with a calibration T-pose: 0), rest pose a stance or not
    (pipeline.rig.bind); None takes one only where the rest pose is no pose, from a standing frame."""
    if split not in ("none", "san"):
        raise IngestError(f"--split must be 'none' or 'san', got {split!r}")
    if not (fps is None or (np.isfinite(fps) and fps >= 0)):
        raise IngestError(f"--fps must be 0 (keep the native rate) or a positive rate, got {fps!r}")
    started = time.perf_counter()
    dataset = Path(out)
    if bind_frame is not None and (isinstance(bind_frame, bool) or not isinstance(bind_frame, int) or bind_frame < 0):
        raise IngestError(f"--bind-frame must be a frame index (0 or more), got {bind_frame!r}")
    options = IngestOptions(policy=policy.to_dict(), fps=float(fps or 0), split=split, character_from=character_from,
                            bind_frame=bind_frame)
    libraries = list(libraries)
    tasks, archives = discover_library(libraries, character_from)
    if not tasks:
        raise IngestError(f"no BVH files in {', '.join(recorded_name(str(l)) for l in libraries)} (nor FBX or glTF; "
                          "folders are searched recursively, following symbolic links, for *.bvh, *.fbx, *.glb, "
                          "*.gltf); nothing was ingested" + (f"; {archive_note(archives)}" if archives else ""))
    if any(is_scene_file(t.file) for t in tasks) and importlib.util.find_spec("bpy") is None:
        raise IngestError(f"the library holds FBX or glTF files: {INSTALL_HINT}")
    try:
        dataset.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise IngestError(f"{dataset}: cannot create the dataset folder: {error.strerror or error}") from None
    try:
        lock = FolderLock(dataset, "ingest").acquire()  # one writer per dataset, for the whole run
    except FolderBusy as error:
        raise IngestError(str(error)) from None
    try:
        summary = _ingest_locked(dataset, tasks, options, started, workers=workers, scheduler=scheduler,
                                 strict=strict, shard_size=shard_size, progress=progress)
        summary.archives = archives
        summary.notes = [n for n in [archive_note(archives)] if n] + summary.notes
        return summary
    finally:
        lock.release()


def _ingest_locked(dataset: Path, tasks: list[FileTask], options: IngestOptions, started: float, *, workers: int,
                   scheduler: str | None, strict: bool, shard_size: int,
                   progress: Callable[[FileResult, IngestSummary], None] | None) -> IngestSummary:
    manifest_path = dataset / "manifest.json"
    if manifest_path.exists():
        try:
            previous = json.loads(manifest_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise IngestError(f"{manifest_path}: not a palum-batch dataset manifest ({error})") from None
        if not isinstance(previous, dict) or previous.get("options") != options.comparable():
            recorded = previous.get("options") if isinstance(previous, dict) else previous
            raise IngestError(f"{manifest_path}: the dataset was ingested with other options "
                              f"({options_difference(recorded, options.comparable())}); repeat the dataset's "
                              "options, or ingest into a new --out")
    remove_stale_temporaries(dataset)
    done, clip_keys, contents, rejected, skeletons = _load_existing(dataset)
    manifest = {"format": 1, "options": options.comparable(), "versions": _versions()}
    if not manifest_path.exists():
        atomic_write_json(manifest_path, {**manifest, "complete": False})

    summary = IngestSummary(dataset=str(dataset), files_seen=len(tasks),
                            escaped_names=sum(1 for t in tasks if t.read_path))
    todo = []
    done_paths = {p for p, _ in done}  # a set: checking each task against a list is quadratic
    for task in tasks:
        try:
            sha = sha256_bytes(Path(task.file).read_bytes()) if task.path in done_paths else None
        except OSError:
            sha = ""  # still unreadable: skipped when it was already rejected as unreadable (sha "")
        if sha is not None and (task.path, sha) in done:
            summary.files_skipped += 1
            summary.rejects_earlier += (task.path, sha) in rejected
        else:
            todo.append(task)

    recorder = _Recorder(dataset, summary, clip_keys, contents, skeletons, shard_size)
    if scheduler is None and workers <= 1:
        for result in map_in_order(functools.partial(process_file, bound_rows={}), todo, options):
            if recorder.record(result, progress, strict):
                break
            if len(recorder.clip_buffer) >= shard_size or len(recorder.reject_buffer) >= shard_size:
                recorder.flush()
    else:
        _ingest_on_workers(recorder, todo, options, workers=workers, scheduler=scheduler, progress=progress,
                           strict=strict)
    recorder.flush()

    summary.characters = sorted(skeletons)
    summary.notes = folder_notes(characters_of(tasks), recorder.other_skeleton, recorder.longest_clip,
                                 options.character_from)
    summary.seconds = time.perf_counter() - started
    _write_manifest(dataset, manifest, complete=not summary.stopped_early)
    return summary


def _write_manifest(dataset: Path, manifest: dict, complete: bool) -> None:
    clips = read_columns(dataset, "clips", ["character", "clip", "source_path", "source_sha256", "frames"], CLIP_SCHEMA)
    rejects = read_columns(dataset, "rejects", ["path", "source_sha256"], REJECT_SCHEMA)
    per_character = collections.Counter(clips.column("character").to_pylist())
    inputs = {p: s for p, s in zip(clips.column("source_path").to_pylist(), clips.column("source_sha256").to_pylist())}
    inputs.update(zip(rejects.column("path").to_pylist(), rejects.column("source_sha256").to_pylist()))
    keys = sorted(f"{c}/{k}/{s}" for c, k, s in zip(clips.column("character").to_pylist(),
                                                   clips.column("clip").to_pylist(),
                                                   clips.column("source_sha256").to_pylist()))
    identity = json.dumps({"options": manifest["options"], "clips": keys}, sort_keys=True).encode()
    manifest = {
        **manifest,
        "complete": complete,
        "dataset_id": sha256_bytes(identity)[:16],
        "counts": {"clips": clips.num_rows, "rejects": rejects.num_rows, "characters": len(per_character),
                   "clips_per_character": dict(sorted(per_character.items())),
                   "frames": int(sum(clips.column("frames").to_pylist()))},
        "inputs": dict(sorted(inputs.items())),
    }
    atomic_write_json(dataset / "manifest.json", manifest)
