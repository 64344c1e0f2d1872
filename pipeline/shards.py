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
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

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
    ("features", FLOAT_LIST),             # (frames, 12 + 9 (joints - 1)) see pipeline.features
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


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    with open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode("utf-8"))


def atomic_write_table(path: Path, table: pa.Table, float_columns: list[str] | None = None) -> None:
    """Write ``table`` as zstd Parquet at ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    float_columns = [c for c in (float_columns or []) if c.split(".")[0] in table.column_names]
    string_like = [f.name for f in table.schema if pa.types.is_string(f.type)]
    pq.write_table(
        table, tmp, compression="zstd",
        use_dictionary=string_like or False,
        use_byte_stream_split=float_columns or False,
    )
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_clip_shard(dataset: Path, rows: list[dict]) -> Path:
    """Write clip rows as a new shard ``clips/part-<content hash>.parquet``."""
    table = pa.Table.from_pylist(rows, schema=CLIP_SCHEMA)
    key = sha256_bytes("\n".join(sorted(f"{r['character']}/{r['clip']}/{r['source_sha256']}" for r in rows)).encode())
    path = Path(dataset) / "clips" / f"part-{key[:16]}.parquet"
    atomic_write_table(path, table, _FLOAT_COLUMNS)
    return path


def write_reject_shard(dataset: Path, rows: list[dict]) -> Path:
    table = pa.Table.from_pylist(rows, schema=REJECT_SCHEMA)
    key = sha256_bytes("\n".join(sorted(f"{r['path']}/{r['source_sha256']}" for r in rows)).encode())
    path = Path(dataset) / "rejects" / f"part-{key[:16]}.parquet"
    atomic_write_table(path, table)
    return path


def remove_stale_temporaries(dataset: Path) -> int:
    """Delete temporaries a killed run left behind; returns how many."""
    count = 0
    for tmp in Path(dataset).rglob(".*.tmp"):
        tmp.unlink(missing_ok=True)
        count += 1
    return count


def shard_paths(dataset: Path, kind: str) -> list[Path]:
    return sorted((Path(dataset) / kind).glob("part-*.parquet"))


def read_columns(dataset: Path, kind: str, columns: list[str], schema: pa.Schema) -> pa.Table:
    """Concatenate ``columns`` of every shard of ``kind`` (an empty table when none)."""
    tables = [pq.read_table(p, columns=columns) for p in shard_paths(dataset, kind)]
    if not tables:
        return pa.Table.from_pylist([], schema=pa.schema([schema.field(c) for c in columns]))
    return pa.concat_tables(tables)


def as_float32_list(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
