"""Parquet schema and atomic writes for a dataset directory.

Layout (README, "Dataset schema"):

    DATASET/manifest.json           options, policy, versions, counts, input hashes
    DATASET/skeletons.parquet       one row per character
    DATASET/clips/part-*.parquet    one row per clip
    DATASET/rejects/part-*.parquet  one row per rejected input file

Every file is written to a hidden temporary name in the same directory and
renamed into place (``os.replace``), so a reader (or a run killed with
SIGKILL) never sees a half-written file; leftover temporaries are removed by
the next run. Array columns are ``list<float32>`` flattened in C order, with
their shape given by the row's ``frames`` and ``joints``.

One writer at a time: every command that writes into a dataset or a results
folder holds :class:`FolderLock` (an exclusive ``fcntl.flock`` on
``FOLDER/.lock``) for the whole run; a second writer is refused with
:class:`FolderBusy` naming the holder's pid. The kernel drops the lock when
its process dies, so a killed run never leaves a lock that blocks the next.
"""

from __future__ import annotations

import fcntl
import glob
import hashlib
import json
import os
import threading
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.store.atomic import atomic_path, atomic_write_bytes, fsync_file

FLOAT_LIST = pa.list_(pa.field("element", pa.float32()))
DOUBLE_LIST = pa.list_(pa.field("element", pa.float64()))
INT_LIST = pa.list_(pa.field("element", pa.int32()))
STRING_LIST = pa.list_(pa.field("element", pa.string()))

CLIP_SCHEMA = pa.schema([
    ("character", pa.string()),
    ("clip", pa.string()),
    ("variant", pa.string()),             # "" for a file's own rig, "san_split" for a derived _m rig
    ("source_path", pa.string()),
    ("source_sha256", pa.string()),
    ("source_fps", pa.float64()),
    ("source_frames", pa.int64()),
    ("fps", pa.float64()),
    ("frame_time", pa.float64()),         # seconds, as ingested (after resampling)
    ("frames", pa.int32()),
    ("joints", pa.int32()),
    ("root_position", FLOAT_LIST),        # (frames, 3) BVH units
    ("rotation_6d", FLOAT_LIST),          # (frames, joints, 6) local rotations, 6D = first two columns
    ("positions", FLOAT_LIST),            # (frames, joints, 3) global FK positions, BVH units
    ("features", FLOAT_LIST),             # (frames, 12 + 9 (joints - 1)) see pipeline.rig.features
    ("policy_fk_error", pa.float64()),    # largest FK change of a kept joint from removing joints, BVH units
])

SKELETON_SCHEMA = pa.schema([
    ("character", pa.string()),
    ("variant", pa.string()),
    ("base_character", pa.string()),      # the character a variant was derived from ("" otherwise)
    ("source_path", pa.string()),         # the clip whose hierarchy defined the skeleton
    ("source_sha256", pa.string()),
    ("joint_names", STRING_LIST),         # kept joints, raw names
    ("parents", INT_LIST),
    ("offsets", DOUBLE_LIST),             # (J, 3)
    ("channels", STRING_LIST),            # per kept joint, channel names joined by spaces
    ("end_site_joints", INT_LIST),
    ("end_site_offsets", DOUBLE_LIST),    # (len(end_site_joints), 3)
    ("tpose", DOUBLE_LIST),               # (J, 3) rest positions relative to the root
    ("height", pa.float64()),             # SAN height, BVH units
    ("root_height", pa.float64()),        # rest root height above the lowest joint, BVH units
    ("groups", pa.list_(pa.field("element", INT_LIST))),  # six lists of kept joint indices
    ("topology", pa.string()),
    ("kept_index", INT_LIST),             # kept joint -> index in the original rig
    ("original_names", STRING_LIST),      # the full rig, for BVH export
    ("original_parents", INT_LIST),
    ("original_offsets", DOUBLE_LIST),
    ("original_channels", STRING_LIST),
    ("original_end_site_joints", INT_LIST),
    ("original_end_site_offsets", DOUBLE_LIST),
])

REJECT_SCHEMA = pa.schema([
    ("path", pa.string()),
    ("source_sha256", pa.string()),
    ("reason", pa.string()),
])

_FLOAT_COLUMNS = [f"{name}.list.element" for name in ("root_position", "rotation_6d", "positions", "features")]


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode("utf-8"))


def _write_parquet(table: pa.Table, path: Path, float_columns: list[str] | None = None) -> None:
    """zstd Parquet at ``path`` (not atomic by itself: :func:`atomic_write_table`)."""
    float_columns = [c for c in (float_columns or []) if c.split(".")[0] in table.column_names]
    string_like = [f.name for f in table.schema if pa.types.is_string(f.type)]
    pq.write_table(
        table, path, compression="zstd",
        use_dictionary=string_like or False,
        use_byte_stream_split=float_columns or False,
    )


def atomic_write_table(path: Path, table: pa.Table, float_columns: list[str] | None = None) -> None:
    """Write ``table`` as zstd Parquet at ``path`` atomically."""
    with atomic_path(path) as tmp:
        _write_parquet(table, tmp, float_columns)


def clip_shard_path(dataset: Path, keys: list[tuple[str, str, str]]) -> Path:
    """``clips/part-<hash>.parquet`` for the rows with these (character, clip, source_sha256) keys:
    the name depends on the rows only, not on who wrote them or in which order."""
    key = sha256_bytes("\n".join(sorted(f"{c}/{k}/{s}" for c, k, s in keys)).encode())
    return Path(dataset) / "clips" / f"part-{key[:16]}.parquet"


def write_clip_shard(dataset: Path, rows: list[dict]) -> Path:
    """Write clip rows as a new shard ``clips/part-<content hash>.parquet``."""
    table = pa.Table.from_pylist(rows, schema=CLIP_SCHEMA)
    path = clip_shard_path(dataset, [(r["character"], r["clip"], r["source_sha256"]) for r in rows])
    atomic_write_table(path, table, _FLOAT_COLUMNS)
    return path


def staged_clip_path(dataset: Path, run: str, index: int) -> Path:
    """Where an ingest worker stages the clip rows of its ``index``-th chunk of run ``run``: a hidden
    temporary in ``clips/`` (no reader sees it; the next run removes what a killed run left)."""
    return Path(dataset) / "clips" / f".stage-{run}-{index:06d}.parquet.tmp"


def stage_clip_shard(path: Path, rows: list[dict]) -> None:
    """Write clip rows to a staged (hidden, not yet landed) shard; removed again if the write fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        _write_parquet(pa.Table.from_pylist(rows, schema=CLIP_SCHEMA), path, _FLOAT_COLUMNS)
        fsync_file(path)
    except BaseException:
        path.unlink(missing_ok=True)
        raise


def land_staged_clip_shard(dataset: Path, staged: Path, rows: int, keep: list[int],
                           keys: list[tuple[str, str, str]]) -> Path | None:
    """Land the rows ``keep`` (indices, in order) of a staged shard of ``rows`` rows as
    ``clips/part-<hash>.parquet``: a rename when every row is kept (atomic; the common case, which
    never reads the shard), else an atomic write of those rows; the staged file is gone afterwards.
    ``keys``: the kept rows' (character, clip, source_sha256). None when none is kept."""
    staged = Path(staged)
    if not keep:
        staged.unlink(missing_ok=True)
        return None
    path = clip_shard_path(dataset, keys)
    if len(keep) == rows:
        os.replace(staged, path)
    else:
        table = read_table(staged)
        atomic_write_table(path, table.take(pa.array(keep, pa.int64())), _FLOAT_COLUMNS)
        staged.unlink(missing_ok=True)
    return path


def write_reject_shard(dataset: Path, rows: list[dict]) -> Path:
    table = pa.Table.from_pylist(rows, schema=REJECT_SCHEMA)
    key = sha256_bytes("\n".join(sorted(f"{r['path']}/{r['source_sha256']}" for r in rows)).encode())
    path = Path(dataset) / "rejects" / f"part-{key[:16]}.parquet"
    atomic_write_table(path, table)
    return path


LOCK_FILENAME = ".lock"


class FolderBusy(RuntimeError):
    """Another process holds the folder's write lock."""


class FolderLock:
    """An exclusive, non-blocking ``flock`` on ``FOLDER/.lock``, held by the one process that
    writes the folder (a dataset or a results folder) for the whole of its run.

        with FolderLock(dataset, "ingest"):   # raises FolderBusy while another process holds it
            ...

    The file keeps the holder's pid (for the message a second writer gets); the lock itself
    is the kernel's, released when the holder closes it or dies, so a stale ``.lock`` file
    left by a killed run never blocks. Re-entrant within one process (a nested use of one
    folder does not refuse itself); the folder stays locked until the outermost release.
    """

    _held: dict[tuple[int, int], int] = {}
    _fds: dict[tuple[int, int], int] = {}  # the descriptor that holds each lock
    _guard = threading.Lock()

    def __init__(self, folder: str | os.PathLike, command: str = "palum-batch"):
        self.folder = Path(folder)
        self.command = command
        self._fd: int | None = None
        self._key: tuple[int, int] | None = None

    def acquire(self) -> "FolderLock":
        path = self.folder / LOCK_FILENAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            stat = os.fstat(fd)
            key = (stat.st_dev, stat.st_ino)
            with self._guard:
                if key in self._held:  # this process holds it already
                    self._held[key] += 1
                    self._key = key
                    os.close(fd)
                    return self
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    holder = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
                    pid = holder[0] if holder and holder[0].isdigit() else "unknown"
                    what = f", {' '.join(holder[1:])}" if len(holder) > 1 else ""
                    raise FolderBusy(
                        f"{self.folder} is being written by another palum-batch process (pid {pid}{what}); "
                        "wait for it to finish, or write into another folder") from None
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()} {self.command}\n".encode(), 0)
                self._held[key] = 1
                self._fds[key] = fd
                self._key, self._fd = key, fd
                return self
        except BaseException:
            if self._fd is None:
                os.close(fd)
            raise

    def release(self) -> None:
        if self._key is None:
            return
        with self._guard:
            self._held[self._key] -= 1
            if self._held[self._key] == 0:
                del self._held[self._key]
                self._fds.pop(self._key, None)
                if self._fd is not None:
                    os.close(self._fd)  # drops the flock
            self._fd, self._key = None, None

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    @classmethod
    def _forget_in_child(cls) -> None:
        """After a fork (e.g. a local Dask worker, pipeline.store.distributed): the child closes its
        copies of the lock descriptors, so a worker that outlives a killed driver cannot keep
        the folder locked, and the child holds no lock it did not take. Closing a copy leaves
        the parent's flock in place (it goes only with the last descriptor or LOCK_UN)."""
        for fd in cls._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        cls._fds.clear()
        cls._held.clear()
        cls._guard = threading.Lock()  # a lock another thread held at the fork stays held in the child


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=FolderLock._forget_in_child)


DATASET_FILES = ("manifest.json", "skeletons.parquet", "clips", "rejects")  # what `ingest` writes


def remove_stale_temporaries(dataset: Path, owned: tuple[str, ...] | list[str] = DATASET_FILES) -> int:
    """Delete the temporaries a killed run left behind; returns how many. Only those of the
    files and folders the caller writes (``owned``: top-level file names, and folders whose
    temporaries are all its own), never another writer's (the name-embedding cache's), and only
    while holding the folder's :class:`FolderLock` (a live writer's temporary is not stale)."""
    root = Path(dataset)
    stale: list[Path] = []
    for name in owned:
        if (root / name).is_dir():
            stale.extend((root / name).rglob(".*.tmp"))
        else:
            stale.extend(root.glob(f".{glob.escape(name)}.*.tmp"))
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return len(stale)


def read_table(path: str | Path, columns: list[str] | None = None, filters=None) -> pa.Table:
    """One Parquet file of a dataset or a results folder (a clip or reject shard, skeletons.parquet,
    targets.parquet, a results part): ``columns`` only (None: all), the rows matching ``filters``
    (pyarrow's DNF form, e.g. ``[("character", "in", [...])]``). The one place the project reads
    them (tests/test_structure.py); the name cache reads its own file (pipeline.names.cache)."""
    return pq.read_table(path, columns=columns, filters=filters)


def read_schema(path: str | Path) -> pa.Schema:
    """The schema of such a file, read from its footer alone."""
    return pq.read_schema(path)


def row_count(path: str | Path) -> int:
    """The number of rows of such a file, read from its footer alone."""
    return pq.read_metadata(path).num_rows


def shard_paths(dataset: Path, kind: str) -> list[Path]:
    return sorted((Path(dataset) / kind).glob("part-*.parquet"))


def read_columns(dataset: Path, kind: str, columns: list[str], schema: pa.Schema) -> pa.Table:
    """Concatenate ``columns`` of every shard of ``kind`` (an empty table when none)."""
    tables = [read_table(p, columns=columns) for p in shard_paths(dataset, kind)]
    if not tables:
        return pa.Table.from_pylist([], schema=pa.schema([schema.field(c) for c in columns]))
    return pa.concat_tables(tables)


def as_float32_list(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
