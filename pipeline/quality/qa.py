"""Scoring retargeted BVH files made by any tool against their source BVH files, with no ground
truth (``palum-batch qa SOURCES OUTPUTS --out QA``, issue 18 item 5).

**Pairing** (:func:`pair_outputs`). SOURCES is a folder of source BVH files (searched recursively)
or one file; OUTPUTS a folder of output BVH files (recursively) or one file. An output named
``X__CLIP.bvh`` (as ``export-bvh`` writes ``<target>/<SOURCE>__<CLIP>.bvh``; a trailing
``~<8 hex>`` of a name clash is ignored) pairs with the source file whose stem is ``CLIP``, and
its source character is ``X``; when several sources have that stem, the one whose parent folder
is named ``X`` wins. Any other output pairs with the source of the same stem (where several
have it: the one at the same relative folder, else in a folder of the same name), and its source
character is that source's parent folder name. Where several candidates remain, the first by
path is taken and the row's ``note`` says so. An output's target is its parent folder's name
(export-bvh's ``<target>/``), or its own stem when it lies directly in OUTPUTS. An output with
no source is an error row saying "no source named ..."; sources with no output are counted
and listed in the summary (not rows).

**Scoring** (:func:`score_pair`). Each file becomes a :class:`pipeline.rig.character.Rig` by the
automatic role policy (pipeline.store.targets.rig_and_motion_from_bvh, as ``retarget --to
FILE`` reads a target; a rig whose rest is no pose gets its bind pose from its own motion) and
FK positions of its kept joints in its own world. Where the frame rates differ (by over 0.1%),
the faster clip is resampled to the slower one's rate as ingest resamples (every k-th frame, else
the nearest frame: pipeline.rig.features.frame_index); where the frame
counts then differ, the common length (the first frames) is scored, and by over one frame the
``note`` says so. Then :func:`pipeline.quality.signals.clip_signals` in each rig's canonical world
(pipeline.quality.score) and the verdict of the thresholds (pipeline.quality.verdict). A pair
that cannot be read or scored becomes an error row whose ``error`` names the file (and line,
where the BVH reader gives one); the run goes on.

**The QA folder** (:func:`run_qa`), a results folder (pipeline.store.results) readable by
``read_results`` / ``read_result_rows``::

    QA/parts/part-NNNNNN.parquet   rows of QA_SCHEMA (RESULT_SCHEMA, whose quality columns hold every
                                   signal, verdict and flags, then source_path, output_path, note), method "qa";
                                   the arrays are the output's as read (its own frames, fps and world)
    QA/targets.parquet             the output rigs, SKELETON_SCHEMA, one per target name (the first file's)
    QA/sources.parquet             the source rigs, one per source character (the first file's)
    QA/manifest.json               method "qa", folders, thresholds file and digest, counts by
                                   verdict, unpaired sources, parts in order

An earlier QA folder given again is replaced (its parts removed first; until the run ends its
manifest says ``"complete": false`` and lists no parts); a folder holding anything else is
refused. Needs numpy and pyarrow only (no torch).
"""

from __future__ import annotations

import functools
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pyarrow as pa

from pipeline.quality.score import scoring_rig
from pipeline.quality.signals import clip_signals, nan_signals
from pipeline.quality.summary import quality_summary, verdict_of
from pipeline.quality.verdict import Thresholds, load_thresholds, verdict
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.skeleton import forward_kinematics
from pipeline.store.results import (ARRAY_COLUMNS, MANIFEST_FILE, PARTS_DIR, PART_GLOB, RESULT_SCHEMA, RESULTS_FORMAT,
                                    TARGETS_FILE, part_file_name, read_manifest, rows_to_table, write_manifest,
                                    write_targets)
from pipeline.store.shards import SKELETON_SCHEMA, atomic_write_table

__all__ = ["QA_METHOD", "SOURCES_FILE", "QA_COLUMNS", "QA_SCHEMA", "QaError", "Pair", "bvh_files", "pair_outputs",
           "common_timeline", "score_pair", "error_row", "qa_table", "run_qa"]

QA_METHOD = "qa"
SOURCES_FILE = "sources.parquet"
QA_FILES = (MANIFEST_FILE, TARGETS_FILE, SOURCES_FILE, PARTS_DIR)  # what a qa run writes into QA
PART_ROWS = 256                 # rows per part file
FPS_TOLERANCE = 1e-3            # relative: frame rates closer than this are the same
_CLASH = re.compile(r"~[0-9a-f]{8}$")  # export-bvh's suffix of a clashing name

#: The columns after RESULT_SCHEMA's (which holds the signals, verdict and flags of every
#: results row: pipeline.store.results.QUALITY_FIELDS): the files and the note.
QA_COLUMNS = pa.schema([
    ("source_path", pa.string()),      # the source BVH file ("" where none pairs)
    ("output_path", pa.string()),      # the output BVH file
    ("note", pa.string()),             # how the pair was made or scored when not plainly ("" otherwise)
])
QA_SCHEMA = pa.schema([*RESULT_SCHEMA, *QA_COLUMNS])
"""A qa row: a results row (RESULT_SCHEMA: method "qa", checkpoint_id "") plus :data:`QA_COLUMNS`."""

_FLOAT_COLUMNS = [f"{c}.list.element" for c in ARRAY_COLUMNS]


class QaError(ValueError):
    """A qa run that cannot start (no outputs, a missing folder, a QA folder of something else)."""


@dataclass
class Pair:
    """One output and what it is scored against. ``source``: None when no source pairs (then
    ``error`` says why); ``note``: how it was paired when there was a choice."""

    output: Path
    source: Path | None
    source_character: str
    clip: str
    target: str
    note: str = ""
    error: str = ""


# ---------------------------------------------------------------- pairing


def bvh_files(root: str | os.PathLike) -> list[Path]:
    """``root`` itself when it is a file, else every ``*.bvh`` under it (any letter case,
    recursively, hidden files and folders left out), sorted by path."""
    root = Path(root)
    if root.is_file():
        return [root]
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() == ".bvh"
                  and not any(part.startswith(".") for part in p.relative_to(root).parts))


def _relative_folder(path: Path, root: Path) -> Path:
    return Path(".") if root.is_file() else path.relative_to(root).parent


def pair_outputs(sources: str | os.PathLike, outputs: str | os.PathLike) -> tuple[list[Pair], list[Path]]:
    """(one :class:`Pair` per output BVH, in path order; the source files no output pairs with)
    by the rules of the module docstring. Raises :class:`QaError` when a folder is missing or
    OUTPUTS holds no BVH file."""
    sources, outputs = Path(sources), Path(outputs)
    for what, root in (("SOURCES", sources), ("OUTPUTS", outputs)):
        if not root.exists():
            raise QaError(f"{what} {root} does not exist")
    source_files, output_files = bvh_files(sources), bvh_files(outputs)
    if not output_files:
        raise QaError(f"OUTPUTS {outputs} holds no .bvh files (searched recursively): nothing to score")
    by_stem: dict[str, list[Path]] = {}
    for path in source_files:
        by_stem.setdefault(path.stem, []).append(path)
    pairs, used = [], set()
    for output in output_files:
        pair = _pair_one(output, outputs, sources, by_stem)
        if pair.source is not None:
            used.add(pair.source)
        pairs.append(pair)
    return pairs, [p for p in source_files if p not in used]


def _pair_one(output: Path, outputs: Path, sources: Path, by_stem: dict[str, list[Path]]) -> Pair:
    stem = _CLASH.sub("", output.stem)
    flat = outputs.is_file() or output.parent == outputs
    target = output.stem if flat else output.parent.name
    splits = [(stem[:m.start()], stem[m.start() + 2:]) for m in re.finditer(r"(?=__)", stem)]
    splits = [(x, clip) for x, clip in splits if x and clip]
    named = [(x, clip) for x, clip in splits if clip in by_stem]
    if named:
        for x, clip in named:  # a split whose X is a source's folder
            chosen = [p for p in by_stem[clip] if p.parent.name == x]
            if chosen:
                return Pair(output, chosen[0], x, clip, target, _several(chosen, clip))
        x, clip = named[0]
        return Pair(output, by_stem[clip][0], x, clip, target, _several(by_stem[clip], clip))
    if stem in by_stem:
        candidates = by_stem[stem]
        here = _relative_folder(output, outputs)
        chosen = ([p for p in candidates if _relative_folder(p, sources) == here]
                  or [p for p in candidates if p.parent.name == output.parent.name] or candidates)
        return Pair(output, chosen[0], chosen[0].parent.name, stem, target, _several(chosen, stem))
    if splits:
        x, clip = splits[0]
        reason = f"no source named {clip}.bvh (the clip of {output.name}) nor {stem}.bvh under {sources}"
        return Pair(output, None, x, clip, target, error=f"{output}: {reason}")
    return Pair(output, None, "", stem, target, error=f"{output}: no source named {stem}.bvh under {sources}")


def _several(chosen: Sequence[Path], clip: str) -> str:
    return f"{len(chosen)} sources named {clip}.bvh; took {chosen[0]}" if len(chosen) > 1 else ""


# ---------------------------------------------------------------- scoring one pair


@functools.lru_cache(maxsize=1)
def _auto_policy():
    from pipeline.rig.policy import load_policy

    return load_policy("auto")


@dataclass
class _Clip:
    """A file read for scoring: its rig, kept motion, FK positions (F, J, 3) in its own world."""

    rig: object
    motion: object
    positions: np.ndarray

    @functools.cached_property
    def scoring(self):
        return scoring_rig(self.rig)


def _read_clip(path: Path, name: str, what: str) -> _Clip:
    from pipeline.store.targets import rig_and_motion_from_bvh

    rig, motion = rig_and_motion_from_bvh(path, _auto_policy(), name=name, what=what)
    positions = forward_kinematics(rig.skeleton.parents, motion.rotations, motion.translations)[0]
    return _Clip(rig, motion, positions)


def _resample(positions: np.ndarray, fps: float, new_fps: float) -> np.ndarray:
    """(F', J, 3) ``positions`` at ``new_fps``, as ingest resamples (pipeline.rig.features.resample:
    every k-th frame for an integer ratio, else the nearest frame)."""
    from pipeline.rig.features import frame_index

    index, _ = frame_index(positions.shape[0], 1.0 / fps, new_fps)
    return positions if index is None else positions[index]


def common_timeline(source: np.ndarray, source_fps: float, output: np.ndarray, output_fps: float):
    """(source positions, output positions, fps, note): both at the slower frame rate (the faster
    one resampled as ingest does, :func:`_resample`) and cut to their common length; ``note`` says what was
    done ("" when the rates agree and the counts differ by at most one frame)."""
    notes = []
    fps = source_fps
    if abs(source_fps - output_fps) > FPS_TOLERANCE * max(source_fps, output_fps):
        if output_fps > source_fps:
            output = _resample(output, output_fps, source_fps)
            notes.append(f"output resampled from {output_fps:g} to {source_fps:g} fps")
        else:
            source = _resample(source, source_fps, output_fps)
            fps = output_fps
            notes.append(f"source resampled from {source_fps:g} to {output_fps:g} fps")
    frames = min(source.shape[0], output.shape[0])
    if abs(source.shape[0] - output.shape[0]) > 1:
        notes.append(f"scored the common {frames} frames (source {source.shape[0]}, output {output.shape[0]}"
                     f"{f' at {fps:g} fps' if notes else ''})")
    return source[:frames], output[:frames], fps, "; ".join(notes)


def error_row(pair: Pair, error: str) -> dict:
    """The row of a pair that could not be scored: no motion, no signals, verdict "error"."""
    return {"source_character": pair.source_character, "clip": pair.clip, "target": pair.target,
            "method": QA_METHOD, "checkpoint_id": "", "status": "error", "error": error, "frames": 0, "joints": 0,
            "fps": 0.0, "frame_time": 0.0, "root_position": None, "rotation_6d": None, "positions": None,
            "source_path": str(pair.source or ""), "output_path": str(pair.output), "note": pair.note,
            **nan_signals(), "verdict": "error", "flags": []}


def _reason(path: Path, error: Exception) -> str:
    message = str(error) or type(error).__name__
    return message if str(path) in message else f"{path}: {message}"


def score_pair(pair: Pair, thresholds: Thresholds, source: _Clip | Exception | None = None):
    """(row dict, output :class:`_Clip` or None) for ``pair``: its QA_SCHEMA row (arrays as numpy)
    and the output read. ``source``: the pair's source already read (or the error reading it
    raised), else it is read here. Never raises for a bad file: such a pair is an
    :func:`error_row`."""
    if pair.source is None:
        return error_row(pair, pair.error), None
    if source is None:
        source = _try_read(pair.source, pair.source_character, "source")
    if isinstance(source, Exception):
        return error_row(pair, _reason(pair.source, source)), None
    output = _try_read(pair.output, pair.target, "output")
    if isinstance(output, Exception):
        return error_row(pair, _reason(pair.output, output)), None
    try:
        fps_s, fps_o = source.motion.fps, output.motion.fps
        src, out, fps, note = common_timeline(source.positions, fps_s, output.positions, fps_o)
        if src.shape[0] < 2:
            raise ValueError(f"{src.shape[0]} frames in common: nothing to score")
        root = output.motion.translations[:, 0]
        rot6d = matrix_to_rotation_6d(output.motion.rotations)
        extra = int((~np.isfinite(root)).sum() + (~np.isfinite(rot6d)).sum())
        signals = clip_signals(source.scoring.motion(src, fps), output.scoring.motion(out, fps),
                               extra_non_finite=extra)
    except Exception as error:  # a body whose limbs cannot be found, a clip too short
        return error_row(pair, _reason(pair.output, error)), output
    level, flags = verdict(signals, thresholds)
    row = {"source_character": pair.source_character, "clip": pair.clip, "target": pair.target,
           "method": QA_METHOD, "checkpoint_id": "", "status": "ok", "error": "",
           "frames": int(output.positions.shape[0]), "joints": int(output.rig.skeleton.num_joints),
           "fps": float(fps_o), "frame_time": float(output.motion.frame_time),
           "root_position": root, "rotation_6d": rot6d, "positions": output.positions,
           "source_path": str(pair.source), "output_path": str(pair.output),
           "note": "; ".join(n for n in (pair.note, note) if n), **signals, "verdict": level, "flags": flags}
    return row, output


def _try_read(path: Path, name: str, what: str) -> _Clip | Exception:
    """The file read and its scoring rig made (errors returned, not raised)."""
    try:
        clip = _read_clip(path, name, what)
        clip.scoring  # noqa: B018  (a body without limbs fails here, naming this file)
        return clip
    except Exception as error:
        return error


# ---------------------------------------------------------------- the QA folder


def qa_table(rows: list[dict]) -> pa.Table:
    """QA_SCHEMA rows (arrays as numpy arrays of any shape, None for none) as a table."""
    clean = [{**r, **{c: np.zeros(0, np.float32) if r[c] is None else r[c] for c in ARRAY_COLUMNS}} for r in rows]
    table = rows_to_table(clean)
    for field in QA_COLUMNS:
        table = table.append_column(field, pa.array([r[field.name] for r in rows], field.type))
    return table


def _prepare(out: Path) -> None:
    """Make ``out`` ready: new, empty, or an earlier QA folder (whose files are removed)."""
    if out.exists() and not out.is_dir():
        raise QaError(f"--out {out} is a file, not a folder")
    if not out.is_dir() or not any(out.iterdir()):
        out.mkdir(parents=True, exist_ok=True)
        return
    try:
        manifest = read_manifest(out, strict=True)
    except (OSError, ValueError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("method") != QA_METHOD:
        raise QaError(f"--out {out} holds files that are not an earlier qa run's; give a new or empty folder")
    others = sorted(p.name for p in out.iterdir() if p.name not in QA_FILES and not p.name.startswith("."))
    if others:
        raise QaError(f"--out {out} holds {', '.join(others[:5])} beside an earlier qa run; give a new or empty folder")
    for path in (out / PARTS_DIR).glob(PART_GLOB) if (out / PARTS_DIR).is_dir() else ():
        path.unlink()


def _light(row: dict) -> dict:
    """The row without its arrays (what the summary and the caller keep)."""
    return {k: v for k, v in row.items() if k not in ARRAY_COLUMNS}


def run_qa(sources: str | os.PathLike, outputs: str | os.PathLike, out: str | os.PathLike,
           thresholds: str | os.PathLike | None = None,
           progress: Callable[[dict], None] | None = None) -> dict:
    """Pair, score and write the QA folder ``out`` (module docstring). ``thresholds``: a
    thresholds file (default data_manifests/quality.toml). ``progress``: called after each output
    with ``{"done", "total", "errors", "bad", "review"}``.

    Returns ``{"qa": path, "rows": [row dicts without arrays], "counts": {verdict: n},
    "unpaired_sources": [paths], "summary": quality_summary line, "seconds": float}``. Raises
    :class:`QaError` (nothing to score, an unusable --out) or
    :class:`pipeline.quality.verdict.QualityError` (a bad thresholds file) before writing."""
    started = time.monotonic()
    rules = load_thresholds(thresholds)
    pairs, unpaired = pair_outputs(sources, outputs)
    out = Path(out)
    _prepare(out)
    # until the run ends the manifest lists no parts: a killed run is a qa folder, re-run into it
    write_manifest(out, {"format": RESULTS_FORMAT, "method": QA_METHOD, "checkpoint_id": "", "complete": False,
                         "parts": []})
    order = sorted(range(len(pairs)), key=lambda i: (pairs[i].source is None, str(pairs[i].source or ""),
                                                     str(pairs[i].output)))
    rows: list[dict] = []
    pending: list[dict] = []
    parts: list[str] = []
    targets: dict[str, dict] = {}
    source_rigs: dict[str, dict] = {}
    counts = {"errors": 0, "bad": 0, "review": 0}
    current: tuple[Path | None, object] = (None, None)

    def flush():
        if pending:
            name = part_file_name(f"{len(parts):06d}")
            atomic_write_table(out / PARTS_DIR / name, qa_table(pending), _FLOAT_COLUMNS)
            parts.append(name)
            pending.clear()

    for done, i in enumerate(order, 1):
        pair = pairs[i]
        if pair.source is not None and current[0] != pair.source:
            current = (pair.source, _try_read(pair.source, pair.source_character, "source"))
        row, output = score_pair(pair, rules, current[1] if pair.source is not None else None)
        source = current[1]
        if row["status"] == "ok":
            targets.setdefault(pair.target, output.rig.row())
            source_rigs.setdefault(pair.source_character, source.rig.row())
        level = verdict_of(row)
        key = "errors" if level == "error" else level
        counts[key] = counts.get(key, 0) + 1
        rows.append(_light(row))
        pending.append(row)
        if len(pending) >= PART_ROWS:
            flush()
        if progress is not None:
            progress({"done": done, "total": len(order), "errors": counts["errors"], "bad": counts["bad"],
                      "review": counts["review"]})
    flush()
    write_targets(out, list(targets.values()))
    atomic_write_table(out / SOURCES_FILE, pa.Table.from_pylist(list(source_rigs.values()), schema=SKELETON_SCHEMA))
    by_verdict = {level: sum(1 for r in rows if verdict_of(r) == level) for level in ("ok", "review", "bad", "error")}
    summary = quality_summary(rows)
    write_manifest(out, {
        "format": RESULTS_FORMAT, "method": QA_METHOD, "checkpoint_id": "",
        "sources": str(Path(sources).resolve()), "outputs": str(Path(outputs).resolve()),
        "thresholds": {"path": rules.source, "digest": rules.digest},
        "counts": {"rows": len(rows), **by_verdict, "unpaired_sources": len(unpaired)},
        "targets": sorted(targets), "source_characters": sorted(source_rigs),
        "unpaired_sources": [str(p) for p in unpaired], "summary": summary, "parts": parts, "complete": True,
    })
    return {"qa": str(out), "rows": rows, "counts": by_verdict, "unpaired_sources": [str(p) for p in unpaired],
            "summary": summary, "seconds": time.monotonic() - started}
