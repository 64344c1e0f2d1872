"""What the review page shows, as plain data: one :class:`ReviewRow` per result row, with its
table fields and a lazy loader of the two stick figures (source and output) the player draws;
:func:`review_rows` makes them from a results folder (``retarget``'s, or ``qa``'s).

Figures are in a display world: Y up, +Z forward (the canonical world of pipeline.rig.world),
BVH units of their own rig; each figure's ``height`` scales it on screen.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["ReviewFigure", "ReviewRow", "review_rows"]


@dataclass
class ReviewFigure:
    """One stick figure: ``parents`` (J,) (-1 for the root), ``positions`` (F, J, 3) float in the
    display world (Y up, +Z forward), ``height`` its rig's height in the same units, ``name``."""

    name: str
    parents: np.ndarray
    positions: np.ndarray
    height: float
    groups: np.ndarray | None = None  # (J,) index into pipeline.rig.groups.GROUP_NAMES, or None: guessed


@dataclass
class ReviewRow:
    """One row of the review table.

    row_id:  a stable id, unique in the page (used for marks and asset names)
    fields:  column -> value: ``source_character``, ``clip``, ``target``, ``verdict``
             ("ok" | "review" | "bad" | "error"), ``flags`` (list[str]) and one float per signal
             (NaN where it does not apply)
    fps:     frames per second of both figures
    load:    () -> (source figure, output figure), called once, when the page's assets are written;
             None for a row with no motion to show (an error row)
    """

    row_id: str
    fields: dict
    fps: float
    load: Callable[[], tuple[ReviewFigure, ReviewFigure]] | None = field(default=None, repr=False)


# ---------------------------------------------------------------- from a results folder

_META = ("source_character", "clip", "target", "method", "status", "error", "frames", "joints", "fps")


def _display(rig) -> tuple[np.ndarray, np.ndarray]:
    """(world rotation into the display world (3, 3), group id per kept joint) of a rig; the
    identity where its body frame cannot be read."""
    from pipeline.quality.score import scoring_rig
    from pipeline.rig.groups import joint_group_ids

    ids = joint_group_ids(rig.groups, rig.skeleton.num_joints)
    try:
        world = scoring_rig(rig).world
    except Exception:  # no body frame from the rest (a no-pose rig read back with no bind): from the frames
        world = None
    return world, ids


def _world_of(rig, world: np.ndarray | None, positions: np.ndarray) -> np.ndarray:
    """``world``, or where the rest gave none, the body frame the clip's own frames give
    (pipeline.rig.world.frame_from_positions); the identity where neither can be read."""
    if world is not None:
        return world
    from pipeline.rig.world import frame_from_positions

    try:
        return frame_from_positions(rig.skeleton, positions, what=rig.name).world
    except Exception:
        return np.eye(3)


class _Loader:
    """Loads rows' arrays part by part (one part's positions in memory at a time) and each
    source clip's positions from the dataset or, for qa results, the source BVH file."""

    def __init__(self, results: Path, dataset, targets: dict):
        self.results, self.dataset, self.targets = results, dataset, targets
        self.part: tuple[Path | None, dict] = (None, {})
        self.rigs: dict[str, tuple] = {}

    def _target(self, name: str):
        if ("target", name) not in self.rigs:
            rig = self.targets[name]
            self.rigs[("target", name)] = (rig, *_display(rig))
        return self.rigs[("target", name)]

    def figures(self, part: Path, index: int, row: dict) -> tuple[ReviewFigure, ReviewFigure]:
        from pipeline.store.shards import read_table

        if self.part[0] != part:
            table = read_table(part, columns=["positions"]).column("positions").to_pylist()
            self.part = (part, {"positions": table})
        frames, joints = int(row["frames"]), int(row["joints"])
        positions = np.asarray(self.part[1]["positions"][index], dtype=np.float64).reshape(frames, joints, 3)
        rig, world, ids = self._target(row["target"])
        world = _world_of(rig, world, positions)
        output = ReviewFigure(row["target"], rig.skeleton.parents, positions @ world.T, float(rig.height), ids)
        s_rig, s_world, s_ids, s_positions = self._source_figure(row)
        s_world = _world_of(s_rig, s_world, s_positions)
        source = ReviewFigure(row["source_character"], s_rig.skeleton.parents, s_positions @ s_world.T,
                              float(s_rig.height), s_ids)
        return source, output

    def _source_figure(self, row: dict):
        from pipeline.rig.skeleton import forward_kinematics

        if self.dataset is not None:
            key = ("source", row["source_character"])
            if key not in self.rigs:
                rig = self.dataset.character(row["source_character"])
                self.rigs[key] = (rig, *_display(rig))
            rig, world, ids = self.rigs[key]
            clip = self.dataset.load_clip(row["source_character"], row["clip"])
            return rig, world, ids, np.asarray(clip.positions, dtype=np.float64)
        from pipeline.rig.policy import load_policy
        from pipeline.bvh.read import read_bvh
        from pipeline.store.targets import target_from_any_bvh

        path = row.get("source_path") or ""
        key = ("file", path)
        if key not in self.rigs:
            rig = target_from_any_bvh(path, load_policy("auto"))
            self.rigs[key] = (rig, *_display(rig))
        rig, world, ids = self.rigs[key]
        _, motion = read_bvh(path)
        kept = rig.kept_index
        rotations = motion.rotations[:, kept]
        translations = np.broadcast_to(rig.skeleton.offsets, (motion.num_frames, len(kept), 3)).copy()
        translations[:, 0] = motion.translations[:, 0]
        positions = forward_kinematics(rig.skeleton.parents, rotations, translations)[0]
        return rig, world, ids, positions


def review_rows(results_dir) -> tuple[list[ReviewRow], list[tuple[str, str]]]:
    """(rows, signals) of a results folder for pipeline.quality.review.write_review: every row of
    the run in plan order (error rows without motion), and each signal column with its unit
    (pipeline.quality.signals.SIGNALS). Raises ValueError naming the folder when it is not a
    results folder, or when its dataset (for retarget results) cannot be opened."""
    from pipeline.quality.signals import SIGNALS
    from pipeline.rig.character import Rig
    from pipeline.store.dataset import open_dataset
    from pipeline.store.results import (
        QUALITY_COLUMNS, is_results_folder, read_targets, recorded_dataset, recorded_method, result_parts,
    )
    from pipeline.store.shards import read_schema, read_table

    results = Path(results_dir)
    if not is_results_folder(results):
        raise ValueError(f"{results}: not a results folder (no parts/ and no targets.parquet)")
    targets = {row["character"]: Rig.from_row(row, origin="results") for row in (read_targets(results) or [])}
    dataset = None
    if recorded_method(results) != "qa":
        location = recorded_dataset(results)
        if location is None:
            raise ValueError(f"{results}: its manifest records no dataset to read the source clips from")
        dataset = open_dataset(location)
    loader = _Loader(results, dataset, targets)
    rows: list[ReviewRow] = []
    for part in result_parts(results):
        names = set(read_schema(part).names)
        wanted = [c for c in (*_META, "source_path", *QUALITY_COLUMNS) if c in names]
        for index, row in enumerate(read_table(part, columns=wanted).to_pylist()):
            ok = (row.get("status") or "ok") == "ok" and int(row.get("frames") or 0) > 0
            fields = {k: row.get(k) for k in ("source_character", "clip", "target")}
            fields["verdict"] = "error" if not ok else (row.get("verdict") or "unscored")
            fields["flags"] = list(row.get("flags") or ([row["error"]] if not ok and row.get("error") else []))
            fields.update({name: _number(row.get(name)) for name in SIGNALS})
            load = None
            if ok and row["target"] in targets:
                load = functools.partial(loader.figures, part, index, row)
            rows.append(ReviewRow(f"{row['source_character']}::{row['clip']}::{row['target']}::{len(rows)}",
                                  fields, float(row.get("fps") or 30.0), load))
    return rows, [(name, text) for name, (_, text) in SIGNALS.items()]


def _number(value) -> float:
    try:
        return float(value) if value is not None else float("nan")
    except (TypeError, ValueError):
        return float("nan")
