"""Reading API for an ingested dataset (what training, retargeting and
evaluation use).

    ds = open_dataset("data/mixamo")
    ds.characters                       # ["Aj", "Aj_m", ...]
    rig = ds.character("Aj")            # pipeline.rig.character.Rig: kept skeleton, groups, heights, original rig
    ds.clip_table()                     # pandas DataFrame, one row per clip, no arrays
    for clip in ds.iter_clips(characters=["Aj"]):   # one shard in memory at a time
        clip.rotation_6d                # (F, J, 6) float32
    ds.load_clip("Aj", "Box Turn")

Arrays are float32 in BVH units; shapes are in :class:`Clip`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.rig.character import Rig, stands_at_rest
from pipeline.store.shards import read_table, shard_paths

_ARRAY_COLUMNS = ("root_position", "rotation_6d", "positions", "features")


class DatasetError(ValueError):
    """A dataset directory that is missing or incomplete."""


@dataclass
class Clip:
    """One clip's arrays. F frames, J kept joints."""

    character: str
    clip: str
    fps: float
    frame_time: float
    root_position: np.ndarray   # (F, 3)
    rotation_6d: np.ndarray     # (F, J, 6) local rotations
    positions: np.ndarray       # (F, J, 3) global FK positions
    features: np.ndarray        # (F, 12 + 9 (J - 1))
    source_path: str = ""

    @property
    def frames(self) -> int:
        return int(self.root_position.shape[0])


def clip_motion(skeleton, clip: Clip):
    """The :class:`pipeline.rig.skeleton.Motion` of a stored clip on its kept ``skeleton``: local
    rotations from the 6D columns, the root's position channels, every other joint at its offset."""
    from pipeline.rig.rotations import rotation_6d_to_matrix
    from pipeline.rig.skeleton import Motion

    frames = clip.frames
    rotations = rotation_6d_to_matrix(clip.rotation_6d.astype(np.float64))
    translations = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    translations[:, 0] = clip.root_position.astype(np.float64)
    return Motion(rotations, translations, float(clip.frame_time))


def clip_from_row(row: dict) -> Clip:
    """A Clip from a shard row; array columns that were not read come back empty."""
    frames, joints = int(row["frames"]), int(row["joints"])

    def array(name: str, shape: tuple[int, ...]) -> np.ndarray:
        values = row.get(name)
        if values is None:
            return np.zeros((0,), np.float32)
        return np.asarray(values, dtype=np.float32).reshape(shape)

    return Clip(
        character=row["character"], clip=row["clip"], fps=float(row["fps"]), frame_time=float(row["frame_time"]),
        root_position=array("root_position", (frames, 3)),
        rotation_6d=array("rotation_6d", (frames, joints, 6)),
        positions=array("positions", (frames, joints, 3)),
        features=array("features", (frames, -1)),
        source_path=row.get("source_path", ""),
    )



class Dataset:
    """An ingested dataset directory (see README, "Dataset schema")."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / "manifest.json").is_file():
            raise DatasetError(f"{self.root}: not a palum-batch dataset (no manifest.json); run `palum-batch ingest`")
        self.manifest = json.loads((self.root / "manifest.json").read_text())
        self._binds: dict = {}  # character -> its bind rotations (None: its rest pose stands)

    @property
    def dataset_id(self) -> str:
        return self.manifest.get("dataset_id", "")

    @cached_property
    def _skeleton_rows(self) -> dict[str, dict]:
        path = self.root / "skeletons.parquet"
        if not path.is_file():
            return {}
        return {row["character"]: row for row in read_table(path).to_pylist()}

    @property
    def characters(self) -> list[str]:
        return sorted(self._skeleton_rows)

    def skeleton_rows(self) -> dict[str, dict]:
        """Character -> its ``skeletons.parquet`` row (SKELETON_SCHEMA, as stored; a copy of each)."""
        return {name: dict(row) for name, row in self._skeleton_rows.items()}

    def character(self, name: str) -> Rig:
        """The character's rig (its ``skeletons.parquet`` row). A rig whose rest pose is no pose gets
        its bind pose (``Rig.bind``, pipeline.rig.bind) from the clip that defined it, as ingest took it."""
        try:
            row = self._skeleton_rows[name]
        except KeyError:
            raise DatasetError(
                f"{self.root}: no character {name!r} (have: {', '.join(self.characters) or 'none'})") from None
        rig = Rig.from_row(row)
        if name not in self._binds:
            bind_frame = self.manifest.get("options", {}).get("bind_frame")
            self._binds[name] = (None if bind_frame is None and stands_at_rest(rig.skeleton)
                                 else self._bind_of(rig, bind_frame))
        rig.bind = self._binds[name]
        return rig

    def _bind_of(self, rig: Rig, frame: int | None = None):
        """The bind rotations of a rig, from its defining clip (that ``frame``, else a standing frame;
        None when the clip is gone), as ingest took them."""
        from pipeline.rig.bind import bind_rotations

        table = self.clip_table()
        defining = table[(table["character"] == rig.name) & (table["source_path"] == rig.source_path)]
        if defining.empty:
            return None
        clip = self.load_clip(rig.name, str(defining["clip"].iloc[0]), columns=("root_position", "rotation_6d"))
        motion = clip_motion(rig.skeleton, clip)
        return bind_rotations(rig.skeleton, motion.rotations, motion.translations, frame, what=rig.name)

    def clip_table(self) -> pd.DataFrame:
        """One row per clip: character, clip, variant, frames, joints, fps, source, shard."""
        columns = ["character", "clip", "variant", "frames", "joints", "fps", "frame_time", "source_path",
                   "source_sha256", "policy_fk_error"]
        frames = []
        for shard in shard_paths(self.root, "clips"):
            table = read_table(shard, columns=columns).to_pandas()
            table["shard"] = shard.name
            frames.append(table)
        if not frames:
            return pd.DataFrame(columns=columns + ["shard"])
        return pd.concat(frames, ignore_index=True).sort_values(["character", "clip"], ignore_index=True)

    def rejects(self) -> pd.DataFrame:
        frames = [read_table(p).to_pandas() for p in shard_paths(self.root, "rejects")]
        if not frames:
            return pd.DataFrame(columns=["path", "source_sha256", "reason"])
        return pd.concat(frames, ignore_index=True).sort_values("path", ignore_index=True)

    def iter_clips(self, characters: Iterable[str] | None = None, clips: Iterable[str] | None = None,
                   columns: Iterable[str] = _ARRAY_COLUMNS) -> Iterator[Clip]:
        """Clips shard by shard (only one shard's rows in memory), filtered by character / clip name."""
        wanted_chars = set(characters) if characters is not None else None
        wanted_clips = set(clips) if clips is not None else None
        needed = ["character", "clip", "frames", "joints", "fps", "frame_time", "source_path", *columns]
        for shard in shard_paths(self.root, "clips"):
            table = read_table(shard, columns=needed)
            mask = None
            if wanted_chars is not None:
                mask = pc.is_in(table["character"], value_set=pa.array(sorted(wanted_chars)))
            if wanted_clips is not None:
                m2 = pc.is_in(table["clip"], value_set=pa.array(sorted(wanted_clips)))
                mask = m2 if mask is None else pc.and_(mask, m2)
            if mask is not None:
                table = table.filter(mask)
            for row in table.to_pylist():
                yield clip_from_row(row)

    @cached_property
    def _shard_of(self) -> dict[tuple[str, str], str]:
        table = self.clip_table()
        return {(c, k): shard for c, k, shard in zip(table["character"], table["clip"], table["shard"])}

    def load_clip(self, character: str, clip: str, columns: Iterable[str] = _ARRAY_COLUMNS) -> Clip:
        """One clip, reading only the shard that holds it."""
        shard = self._shard_of.get((character, clip))
        if shard is None:
            raise DatasetError(f"{self.root}: no clip {clip!r} of character {character!r}")
        needed = ["character", "clip", "frames", "joints", "fps", "frame_time", "source_path", *columns]
        table = read_table(self.root / "clips" / shard, columns=needed,
                              filters=[("character", "=", character), ("clip", "=", clip)])
        return clip_from_row(table.to_pylist()[0])


def open_dataset(path: str | Path) -> Dataset:
    return Dataset(path)


def dataset_summary(path: str) -> dict:
    """A dataset as plain data (what `palum-batch inspect DATASET --json` prints): clips, each
    character's joints, heights, groups and frames, the rejects with their reasons, the manifest
    (without its input list). Raises :class:`DatasetError` for a folder that is no dataset."""
    from pipeline.rig.joint_words import GROUP_NAMES

    ds = open_dataset(path)
    table = ds.clip_table()
    counts = table.groupby("character").size().to_dict() if len(table) else {}
    characters = {}
    for name in ds.characters:
        info = ds.character(name)
        characters[name] = {
            "clips": int(counts.get(name, 0)),
            "joints": list(info.skeleton.names),
            "joint_count": info.skeleton.num_joints,
            "original_joint_count": info.original.num_joints,
            "height": info.height,
            "root_height": info.root_height,
            "variant": info.variant,
            "groups": {g: [info.skeleton.names[j] for j in idx] for g, idx in zip(GROUP_NAMES, info.groups)},
            "frames": int(table.loc[table.character == name, "frames"].sum()) if len(table) else 0,
        }
    rejects = [{"path": r.path, "reason": r.reason} for r in ds.rejects().itertuples()]
    manifest = {k: v for k, v in ds.manifest.items() if k != "inputs"}
    return {"dataset": str(ds.root), "clips": int(len(table)), "characters": characters, "rejects": rejects,
            "manifest": manifest}
