"""The retargeting results folder: the one place that knows its layout (docs/CONVENTIONS.md,
"Retargeting results on disk"). ``palum-batch retarget`` writes it (palum.retarget.library); evaluate,
render and export-bvh read it (palum.evaluate.run, palum.evaluate.render, pipeline.store.export)::

    RESULTS/manifest.json              the run: method, checkpoint, dataset, targets, its parts
                                       in plan order, counts (:func:`read_manifest`, :func:`write_manifest`)
    RESULTS/targets.parquet            one row per target character, SKELETON_SCHEMA
                                       (:func:`read_targets`, :func:`write_targets`)
    RESULTS/parts/part-<id>.parquet    result rows, :data:`RESULT_SCHEMA`, each part written atomically

Which files are parts: every ``*.parquet`` in parts/ (:data:`PART_GLOB`, :func:`part_files`).
``retarget`` names its parts ``part-<hash>.parquet`` (:func:`part_file_name`); tools and tests
that write rows with :func:`write_result_rows` may choose other names, and those stay readable.
:func:`result_parts` is the run's parts in plan order: the manifest's list when it has one,
else every part by name.

``palum-batch qa`` writes the same layout (pipeline.quality.qa: method "qa", rows of a superset of
:data:`RESULT_SCHEMA` with the quality signals, verdict and flags, plus QA/sources.parquet); every
reader here reads it as it reads a retarget run.

Reading rows: :func:`iter_results` / :func:`read_results` (every row, plan order, as flat lists) and
:func:`read_result_rows` (the chosen row per (source, clip, target) key, last ok row wins, arrays
as float32). Needs numpy and pyarrow only (no torch).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.quality.signals import SIGNALS, nan_signals
from pipeline.store.shards import FLOAT_LIST, SKELETON_SCHEMA, atomic_write_json, atomic_write_table, read_schema, read_table
from pipeline.store.atomic import atomic_path

__all__ = [
    "RESULTS_FORMAT", "QUALITY_FIELDS", "QUALITY_COLUMNS", "unscored", "RESULTS_FILES", "MANIFEST_FILE", "TARGETS_FILE", "PARTS_DIR", "PART_GLOB", "RESULT_SCHEMA",
    "ARRAY_COLUMNS", "ResultsError", "part_file_name", "part_files", "result_parts", "is_results_folder",
    "read_manifest", "write_manifest", "recorded_dataset", "recorded_method", "read_targets", "write_targets",
    "rows_to_table", "write_part", "write_result_rows", "iter_results", "read_results", "result_arrays", "index_results",
    "load_rows", "read_result_rows",
]

RESULTS_FORMAT = 1

#: The quality columns of a results row: every signal of pipeline.quality.signals.SIGNALS (its
#: dtype), ``verdict`` ("ok" | "review" | "bad"; "error" on error rows; "" where not scored) and
#: ``flags`` (the rules of pipeline.quality.verdict that fired).
QUALITY_FIELDS = [pa.field(name, pa.int32() if dtype == "int32" else pa.float64()) for name, (dtype, _) in SIGNALS.items()]
QUALITY_FIELDS += [pa.field("verdict", pa.string()), pa.field("flags", pa.list_(pa.string()))]
QUALITY_COLUMNS = tuple(f.name for f in QUALITY_FIELDS)


def unscored() -> dict:
    """The quality columns of a row that was not scored (NaN signals, no verdict, no flags)."""
    return {**nan_signals(), "verdict": "", "flags": []}
MANIFEST_FILE = "manifest.json"
TARGETS_FILE = "targets.parquet"
PARTS_DIR = "parts"
RESULTS_FILES = (MANIFEST_FILE, TARGETS_FILE, PARTS_DIR)  # what a run writes into RESULTS
PART_GLOB = "*.parquet"  # the files of parts/ that are parts

RESULT_SCHEMA = pa.schema([
    ("source_character", pa.string()),
    ("clip", pa.string()),
    ("target", pa.string()),
    ("method", pa.string()),           # "palum" | "copy"
    ("checkpoint_id", pa.string()),    # sha256[:16] of the checkpoint file, or "copy"
    ("status", pa.string()),           # "ok" | "error"
    ("error", pa.string()),            # the reason, "" when ok
    ("frames", pa.int32()),            # 0 on error rows (their arrays are empty)
    ("joints", pa.int32()),            # the target's kept joints
    ("fps", pa.float64()),
    ("frame_time", pa.float64()),      # seconds, as ingested
    ("root_position", FLOAT_LIST),     # (frames, 3) BVH units of the target
    ("rotation_6d", FLOAT_LIST),       # (frames, joints, 6) local rotations on the target's kept skeleton
    ("positions", FLOAT_LIST),         # (frames, joints, 3) global FK positions on the target's kept skeleton
    *QUALITY_FIELDS,                   # the row's quality signals, verdict and flags (pipeline.quality)
])
"""A results row. Readers (:func:`read_result_rows`) accept any superset and integer/float widths
other than these, and parts written before the quality columns existed (issue 18)."""

ARRAY_COLUMNS = ("root_position", "rotation_6d", "positions")
_FLOAT_COLUMNS = [f"{c}.list.element" for c in ARRAY_COLUMNS]
_EMPTY = np.zeros(0, dtype=np.float32)


class ResultsError(ValueError):
    """A results folder that cannot be read (e.g. a part that lacks the key columns)."""


# ---------------------------------------------------------------- the folder and its parts


def part_file_name(key: str) -> str:
    """``part-<key>.parquet``."""
    return f"part-{key}.parquet"


def part_files(results_dir: str | os.PathLike) -> list[Path]:
    """Every part in RESULTS/parts, by name (whether the manifest lists it or not)."""
    return sorted((Path(results_dir) / PARTS_DIR).glob(PART_GLOB))


def result_parts(results_dir: str | os.PathLike) -> list[Path]:
    """The run's parts in plan order: the manifest's list (the listed parts that exist) when it
    has one, else :func:`part_files`."""
    results = Path(results_dir)
    manifest = read_manifest(results, strict=True)
    if manifest is not None:
        listed = manifest.get("parts")
        if listed is not None:
            return [results / PARTS_DIR / p for p in listed if (results / PARTS_DIR / p).exists()]
    return part_files(results)


def is_results_folder(root: str | os.PathLike) -> bool:
    """Whether ``root`` looks like a results folder (it has parts/ or targets.parquet)."""
    root = Path(root)
    return (root / PARTS_DIR).is_dir() or (root / TARGETS_FILE).is_file()


# ---------------------------------------------------------------- manifest.json


def read_manifest(results_dir: str | os.PathLike, *, strict: bool = False):
    """RESULTS/manifest.json, or None when there is none. Unreadable or not a JSON object: None,
    or with ``strict`` the parsed value as it is / the error raised."""
    path = Path(results_dir) / MANIFEST_FILE
    if not path.is_file():
        return None
    if strict:
        return json.loads(path.read_text())
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return info if isinstance(info, dict) else None


def write_manifest(results_dir: str | os.PathLike, manifest: dict) -> Path:
    """Write RESULTS/manifest.json atomically."""
    path = Path(results_dir) / MANIFEST_FILE
    atomic_write_json(path, manifest)
    return path


def recorded_dataset(results_dir: str | os.PathLike) -> Path | None:
    """The dataset the manifest records (relative paths: against RESULTS when that exists), or None."""
    root = Path(results_dir)
    info = read_manifest(root)
    if info is None:
        return None
    value = info.get("dataset")
    if isinstance(value, dict):
        value = value.get("path")
    if not isinstance(value, str) or not value:
        return None
    path = Path(value)
    if not path.is_absolute() and not path.exists() and (root / path).exists():
        path = root / path
    return path


def recorded_method(results_dir: str | os.PathLike) -> str | None:
    """The method the manifest records ("copy" also for a manifest whose checkpoint is "copy"), or None."""
    info = read_manifest(results_dir)
    if info is None:
        return None
    method = info.get("method")
    if isinstance(method, str):
        return method
    if info.get("checkpoint") == "copy" or info.get("checkpoint_id") == "copy":
        return "copy"
    return None


# ---------------------------------------------------------------- targets.parquet


def read_targets(results_dir: str | os.PathLike) -> list[dict] | None:
    """The rows of RESULTS/targets.parquet (SKELETON_SCHEMA), or None when there is none."""
    path = Path(results_dir) / TARGETS_FILE
    if not path.is_file():
        return None
    return read_table(path).to_pylist()


def write_targets(results_dir: str | os.PathLike, rows: list[dict]) -> Path:
    """Write RESULTS/targets.parquet (one SKELETON_SCHEMA row per target) atomically."""
    path = Path(results_dir) / TARGETS_FILE
    atomic_write_table(path, pa.Table.from_pylist(rows, schema=SKELETON_SCHEMA))
    return path


# ---------------------------------------------------------------- writing rows


def _float_lists(arrays: list[np.ndarray]) -> pa.Array:
    """list<float32> column from flat float32 arrays, without going through Python lists."""
    offsets = np.zeros(len(arrays) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([a.size for a in arrays])
    if offsets[-1] > np.iinfo(np.int32).max:
        raise ValueError("a result part holds more than 2**31 values; use a smaller batch_clips")
    values = np.concatenate(arrays).astype(np.float32) if arrays else _EMPTY
    return pa.ListArray.from_arrays(pa.array(offsets.astype(np.int32)), pa.array(values, pa.float32()),
                                    type=FLOAT_LIST)


def rows_to_table(rows: list[dict]) -> pa.Table:
    """Result rows (arrays as numpy arrays of any shape, flattened) as a :data:`RESULT_SCHEMA` table."""
    columns = {}
    rows = [r if all(c in r for c in QUALITY_COLUMNS) else {**unscored(), **r} for r in rows]
    for f in RESULT_SCHEMA:
        if f.name in ARRAY_COLUMNS:
            columns[f.name] = _float_lists([np.asarray(r[f.name], dtype=np.float32).reshape(-1) for r in rows])
        else:
            columns[f.name] = pa.array([r[f.name] for r in rows], f.type)
    return pa.Table.from_pydict(columns, schema=RESULT_SCHEMA)


def write_part(path: Path, rows: list[dict]) -> Path:
    """Write a task's rows as one Parquet part, atomically (what ``retarget`` writes)."""
    atomic_write_table(Path(path), rows_to_table(rows), _FLOAT_COLUMNS)
    return Path(path)


def write_result_rows(results_dir: str | os.PathLike, rows: list[dict], name: str | None = None) -> Path:
    """Write results rows (CONVENTIONS schema) as one part file, atomically. Arrays may be numpy
    arrays of any shape (flattened); checkpoint_id, status and error default to "", "ok", "".
    ``name``: the part's file name (default ``part-<6-digit count of parts>.parquet``). Used by
    tests and tools that produce results outside ``retarget_library``."""
    parts = Path(results_dir) / PARTS_DIR
    parts.mkdir(parents=True, exist_ok=True)
    clean = []
    for row in rows:
        r = dict(row)
        for col in ARRAY_COLUMNS:
            value = r.get(col)
            r[col] = [] if value is None else np.asarray(value, dtype=np.float32).reshape(-1)
        r.setdefault("checkpoint_id", "")
        r.setdefault("status", "ok")
        r.setdefault("error", "")
        clean.append({**unscored(), **r})
    table = pa.Table.from_pylist(clean, schema=RESULT_SCHEMA)
    path = parts / (name or part_file_name(f"{len(part_files(results_dir)):06d}"))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return path


# ---------------------------------------------------------------- reading rows


def iter_results(results_dir: str | os.PathLike, columns: Sequence[str] | None = None, *,
                 missing_ok: bool = False) -> Iterator[dict]:
    """Every result row of the run, in plan order (:func:`result_parts`), arrays as flat lists;
    one part in memory at a time. ``missing_ok``: ``columns`` a part lacks (one written before
    the quality columns) are left out of its rows instead of raising."""
    for part in result_parts(results_dir):
        if part.exists():
            wanted = list(columns) if columns else None
            if wanted and missing_ok:
                names = set(read_schema(part).names)
                wanted = [c for c in wanted if c in names]
            yield from read_table(part, columns=wanted).to_pylist()


def read_results(results_dir: str | os.PathLike, columns: Sequence[str] | None = None, *,
                 missing_ok: bool = False) -> list[dict]:
    """Every result row of the run, in plan order (:func:`result_parts`), arrays as flat lists."""
    return list(iter_results(results_dir, columns, missing_ok=missing_ok))


def result_arrays(row: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root_position (F, 3), rotation_6d (F, J, 6), positions (F, J, 3)) of a result row."""
    frames, joints = int(row["frames"]), int(row["joints"])
    return (np.asarray(row["root_position"], dtype=np.float32).reshape(frames, 3),
            np.asarray(row["rotation_6d"], dtype=np.float32).reshape(frames, joints, 6),
            np.asarray(row["positions"], dtype=np.float32).reshape(frames, joints, 3))


def index_results(results_dir: str | os.PathLike, wanted: set[tuple[str, str, str]] | None, method: str | None,
                  checkpoint: str | None) -> tuple[dict, int]:
    """{(src, clip, tgt): (part, row, method, status, reason, checkpoint_id)} choosing, per key, the
    last ok row (else the last row) of the right method/checkpoint over every part (:func:`part_files`,
    by name); and how many rows were skipped for another checkpoint."""
    chosen: dict[tuple[str, str, str], tuple] = {}
    skipped = 0
    for part in part_files(results_dir):
        schema = read_schema(part)
        cols = [c for c in ("source_character", "clip", "target", "method", "checkpoint_id", "status", "error")
                if c in schema.names]
        missing = {"source_character", "clip", "target"} - set(cols)
        if missing:
            raise ResultsError(f"{part}: not a results part (lacks column(s) {', '.join(sorted(missing))})")
        table = read_table(part, columns=cols).to_pydict()
        n = len(table["clip"])
        for i in range(n):
            key = (table["source_character"][i], table["clip"][i], table["target"][i])
            if wanted is not None and key not in wanted:
                continue
            row_method = table["method"][i] if "method" in table else (method or "")
            if method is not None and row_method and row_method != method:
                continue
            ckpt = table["checkpoint_id"][i] if "checkpoint_id" in table else ""
            if checkpoint is not None and ckpt and ckpt != checkpoint:
                skipped += 1
                continue
            status = table["status"][i] if "status" in table else "ok"
            reason = table["error"][i] if "error" in table else ""
            entry = (part, i, row_method, status or "ok", reason or "", ckpt or "")
            previous = chosen.get(key)
            if previous is None or entry[3] == "ok" or previous[3] != "ok":
                chosen[key] = entry
    return chosen, skipped


def load_rows(chosen: dict, columns: Sequence[str]) -> dict:
    """{key: row dict} for the entries of :func:`index_results`: the metadata columns plus ``columns``
    (as flat float32 arrays)."""
    by_part: dict[Path, list[tuple]] = {}
    for key, entry in chosen.items():
        by_part.setdefault(entry[0], []).append((key, entry))
    out = {}
    for part, entries in by_part.items():
        schema = read_schema(part)
        cols = [c for c in ("frames", "joints", "fps", "frame_time", *columns) if c in schema.names]
        table = read_table(part, columns=cols)
        taken = table.take(pa.array([e[1] for _, e in entries], type=pa.int64())).to_pydict()
        for k, (key, entry) in enumerate(entries):
            row = {"source_character": key[0], "clip": key[1], "target": key[2], "method": entry[2],
                   "status": entry[3], "error": entry[4], "checkpoint_id": entry[5]}
            for c in cols:
                value = taken[c][k]
                row[c] = np.asarray(value if value is not None else [], dtype=np.float32) if c in columns else value
            out[key] = row
    return out


def read_result_rows(results_dir: str | os.PathLike, keys: Iterable[tuple[str, str, str]] | None = None,
                     method: str | None = None, columns: Sequence[str] = ("positions",)) -> dict:
    """{(source_character, clip, target): row dict} for the chosen row of each key (last ok row wins).

    Row dicts hold the metadata columns plus ``columns`` (as flat float32 arrays)."""
    wanted = set(keys) if keys is not None else None
    chosen, _ = index_results(Path(results_dir), wanted, method, None)
    return load_rows(chosen, columns)
