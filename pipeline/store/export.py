"""BVH export of retargeting results (``palum-batch export-bvh RESULTS --out DIR``).

One BVH per ok result row, ``DIR/<target>/<source_character>__<clip>.bvh``, on the target's
*full original* rig (RESULTS/targets.parquet, the ``original_*`` columns): every joint keeps its
name, channel layout and Euler order; the joints the joint policy removed (fingers,
accessories) come back at their rest pose (identity rotation); the frame time is the row's
(as ingested).

Why this is exact: the policy composes a removed joint's rotation into its kept children and
adds its rest offset to theirs (pipeline.rig.policy). With every removed joint at identity, a kept
joint's original local rotation is its kept local rotation, and FK through the removed joints'
original offsets adds up to the kept offset, so FK of the exported file gives the result's
positions (to the six decimals BVH text keeps). A removed joint that stood still but turned (a
MotionBuilder layout's ``Pelvis``, whose rest frame is the exporter's; pipeline.rig.policy.still_turns
folds it into its kept children's offsets) gets that constant rotation back, recovered from those
offsets (:func:`still_turns_of`), and its kept children's rotations lose it, so FK is exact there
too. Non-root joints with position channels get
their rest offsets; the root's position channels get ``root_position``. Where the body's root is a
pelvis below a floor joint (MotionBuilder's ``joint_Root``), the floor joint stays at rest and the
pelvis's own position channels get the path (or, without any, the file root's).

Error rows have no motion: they are skipped and reported.

File names are unique within an export: when two rows would get the same file (names that differ
only in what :func:`safe_file_name` changes, ``Walk`` and ``Walk ``; ``A`` + ``B__C`` and ``A__B``
+ ``C``; or only in letter case, which some file systems do not tell apart), the first in plan
order keeps the plain name and every later one gets ``~<hash>`` (8 hex digits of its exact
target, source character and clip) before ``.bvh``, so no file overwrites another.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

from pipeline.bvh.write import write_bvh
from pipeline.store.results import TARGETS_FILE, iter_results, read_targets
from pipeline.rig.character import Rig
from pipeline.rig.rotations import identity, rotation_6d_to_matrix
from pipeline.rig.skeleton import Motion, Skeleton


class ExportError(ValueError):
    """A results folder (or row) that cannot be exported."""


_UNSAFE = re.compile(r"[\\/\x00-\x1f]")


def safe_file_name(name: str) -> str:
    """A name usable as one path component (separators and control characters -> '_')."""
    cleaned = _UNSAFE.sub("_", str(name)).strip()
    return "_" if cleaned in ("", ".", "..") else cleaned


def export_file_name(target: str, source_character: str, clip: str, taken: set[str] | None = None) -> Path:
    """``<target>/<source_character>__<clip>.bvh``, made unique against ``taken`` (relative paths
    already used, compared case-insensitively; the chosen one is added to it)."""
    folder = safe_file_name(target)
    stem = f"{safe_file_name(source_character)}__{safe_file_name(clip)}"
    path = f"{folder}/{stem}.bvh"
    if taken is not None:
        if path.casefold() in taken:
            key = json.dumps([str(target), str(source_character), str(clip)], ensure_ascii=False)
            path = f"{folder}/{stem}~{hashlib.sha256(key.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}.bvh"
            if path.casefold() in taken:  # one row twice (results do not repeat rows): never overwrite
                raise ExportError(f"{target}/{source_character}/{clip}: two result rows for one clip x target")
        taken.add(path.casefold())
    return Path(path)


def still_turns_of(original: Skeleton, kept: Skeleton, kept_index) -> dict[int, tuple[np.ndarray, list[int]]]:
    """Removed joint of ``original`` -> (its constant rotation (3, 3), its kept children), for each
    removed joint right below a kept one whose kept children's offsets show it turned (the kept
    offset ``o[r] + C o[c]`` of pipeline.rig.policy.still_turns, not the plain sum ``o[r] + o[c]``): the
    rotation ``C`` that takes its kept children's own offsets onto theirs (the Kabsch fit; exact, since
    the fold keeps lengths). Empty for rigs whose removed joints rest at the identity."""
    kept_index = [int(j) for j in kept_index]
    kept_set = set(kept_index)
    pairs: dict[int, list] = {}
    for k, j in enumerate(kept_index):
        removed = int(original.parents[j]) if k else -1
        if removed < 0 or removed in kept_set or int(original.parents[removed]) not in kept_set:
            continue  # a chain of one removed joint between kept ones
        turned = kept.offsets[k] - original.offsets[removed]
        scale = max(1.0, float(np.abs(turned).max()))
        if np.abs(turned - original.offsets[j]).max() > 1e-6 * scale:
            pairs.setdefault(removed, []).append((j, original.offsets[j], turned))
    out = {}
    for removed, found in pairs.items():
        own = np.stack([a for _, a, _ in found])
        turned = np.stack([b for _, _, b in found])
        u, _, vt = np.linalg.svd(own.T @ turned)  # C = V diag(1, 1, d) U^T minimises |C a - b|
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        turn = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        out[removed] = (turn, [j for j, _, _ in found])
    return out


def result_to_bvh(row: dict, target: Rig) -> tuple[Skeleton, Motion]:
    """(the target's full original Skeleton, the Motion on it) for an ok result row."""
    if row.get("status") != "ok":
        raise ExportError(f"{row.get('source_character')}/{row.get('clip')} -> {row.get('target')}: "
                          f"an error row has no motion ({row.get('error')})")
    original, kept_index = target.original, target.kept_index
    frames, joints = int(row["frames"]), int(row["joints"])
    if joints != len(kept_index):
        raise ExportError(f"result row for target {row['target']!r} has {joints} joints, the target's kept "
                          f"skeleton {len(kept_index)}")
    frame_time = float(row["frame_time"])
    if not frame_time > 0:
        raise ExportError(f"result row {row['source_character']}/{row['clip']}: frame_time {frame_time} is not positive")
    root = np.asarray(row["root_position"], dtype=np.float64).reshape(frames, 3)
    rot6d = np.asarray(row["rotation_6d"], dtype=np.float64).reshape(frames, joints, 6)
    rotations = identity((frames, original.num_joints))
    rotations[:, kept_index] = rotation_6d_to_matrix(rot6d)
    for removed, (turn, children) in still_turns_of(original, target.skeleton, kept_index).items():
        rotations[:, removed] = turn  # its constant rotation back; its kept children's without it
        rotations[:, children] = turn.T @ rotations[:, children]
    translations = np.broadcast_to(original.offsets, (frames, original.num_joints, 3)).copy()
    body_root = int(kept_index[0])
    if body_root == 0:
        translations[:, 0] = root
    else:  # the body's root is a pelvis below floor joints, which stay at rest (pipeline.rig.world.floor_joints)
        above = original.offsets[0] + original.rest_positions()[int(original.parents[body_root])]
        if original.has_position_channels(body_root):  # its own channels carry the path, as in the file
            translations[:, body_root] = root - above
        else:  # the file's root carries it
            translations[:, 0] = root - original.rest_positions()[body_root]
    if not (np.isfinite(rotations).all() and np.isfinite(translations).all()):
        raise ExportError(f"result row {row['source_character']}/{row['clip']} -> {row['target']}: NaN in the motion")
    return original, Motion(rotations, translations, frame_time)


def export_results(results_dir: str | Path, out_dir: str | Path, skipped: list | None = None) -> list[Path]:
    """Write one BVH per ok row; returns the paths written. Error rows (and rows whose target is not
    in targets.parquet) are skipped; when ``skipped`` is a list, one dict per skipped row
    (source_character, clip, target, reason) is appended to it."""
    results = Path(results_dir)
    targets_path = results / TARGETS_FILE
    target_rows = read_targets(results)
    if target_rows is None:
        raise ExportError(f"{results}: not a retargeting results folder (no targets.parquet); "
                          "run `palum-batch retarget` first")
    targets = {row["character"]: Rig.from_row(row) for row in target_rows}
    out = Path(out_dir)
    written: list[Path] = []
    taken: set[str] = set()
    for row in iter_results(results):
        key = {k: row[k] for k in ("source_character", "clip", "target")}
        if row["status"] != "ok":
            if skipped is not None:
                skipped.append({**key, "reason": row["error"]})
            continue
        target = targets.get(row["target"])
        if target is None:
            if skipped is not None:
                skipped.append({**key, "reason": f"target {row['target']!r} is not in {targets_path}"})
            continue
        skeleton, motion = result_to_bvh(row, target)
        path = out / export_file_name(row["target"], row["source_character"], row["clip"], taken)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bvh(path, skeleton, motion)
        written.append(path)
    return written
