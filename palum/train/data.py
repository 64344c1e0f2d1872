"""Training data: 64-frame windows streamed from the Parquet shards.

The loader never holds the whole library: it visits shards in a shuffled
order, reads only the training clips' ``root_position`` and ``rotation_6d``
columns of ``shards_in_memory`` shards at a time, cuts random windows and
shuffles them within that buffer.

Window conventions (also used by inference, palum/retarget/infer.py):
- a window's root x/z are relative to its first frame (y, the height, is
  kept), so where a clip happens to start on the floor does not matter;
- a clip shorter than the window is padded by holding its last frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from pipeline.store.dataset import Dataset, open_dataset
from pipeline.names import NameEmbeddingCache, cache_path, embed_dataset_names
from pipeline.store.shards import read_table, shard_paths

from palum.model.skeleton_batch import SkeletonBatch, SkeletonInput, TrainingBatch

IDENTITY_6D = np.array([1, 0, 0, 0, 1, 0], dtype=np.float32)


def ensure_name_embeddings(dataset_dir: str | Path, encoder_spec: str = "builtin",
                           allow_download: bool = False) -> tuple[str, int]:
    """Fill the dataset's name-embedding cache for ``encoder_spec`` (only what is missing).
    Returns (encoder_id, dim)."""
    summary = embed_dataset_names(dataset_dir, encoder_spec, allow_download=allow_download)
    return summary["encoder_id"], int(summary["dim"])


@dataclass
class CharacterBank:
    """The model's view of each character: character name -> its SkeletonInput
    (:meth:`SkeletonInput.from_rig` of the dataset's rig and its cached name embeddings),
    built once per run."""

    inputs: dict[str, SkeletonInput]
    encoder_id: str
    name_dim: int

    @classmethod
    def from_dataset(cls, dataset: Dataset, encoder_id: str,
                     characters: Iterable[str] | None = None) -> "CharacterBank":
        """The bank of ``characters`` (default: every character of the dataset), their joint names
        embedded with ``encoder_id`` from the dataset's name cache."""
        cache = NameEmbeddingCache(cache_path(dataset.root))
        inputs, dim = {}, None
        for name in (characters if characters is not None else dataset.characters):
            rig = dataset.character(name)
            embeddings = cache.get(encoder_id, rig.joint_names)
            dim = embeddings.shape[1]
            inputs[name] = SkeletonInput.from_rig(rig, embeddings)
        if dim is None:
            raise ValueError(f"{dataset.root}: no characters to build a character bank from")
        return cls(inputs, encoder_id, int(dim))

    def batch(self, names: Sequence[str]) -> SkeletonBatch:
        return SkeletonBatch.from_skeletons([self.inputs[n] for n in names])


def relative_root(root_position: np.ndarray) -> np.ndarray:
    """(T, 3) root positions with x/z relative to the first frame."""
    out = root_position.copy()
    out[:, [0, 2]] -= root_position[:1, [0, 2]]
    return out


def pad_frames(array: np.ndarray, length: int) -> np.ndarray:
    """Pad the first axis to ``length`` by repeating the last frame."""
    if len(array) >= length:
        return array
    return np.concatenate([array, np.repeat(array[-1:], length - len(array), axis=0)], axis=0)


@dataclass
class Window:
    character: str
    clip: str
    start: int
    root_position: np.ndarray  # (T, 3) BVH units, x/z relative to the first frame
    rotation_6d: np.ndarray    # (T, J, 6)


class WindowStream(torch.utils.data.IterableDataset):
    """An endless stream of random training windows.

    clips: the (character, clip) pairs to train on (the split manifest's training clips).
    rank / world_size: each DDP process reads a disjoint subset of shards.
    """

    def __init__(self, dataset_dir: str | Path, clips: Iterable[tuple[str, str]], window: int = 64,
                 seed: int = 0, shards_in_memory: int = 8, rank: int = 0, world_size: int = 1):
        self.dataset_dir = Path(dataset_dir)
        self.clips = sorted(set(map(tuple, clips)))
        self.window = window
        self.seed = seed
        self.shards_in_memory = max(1, shards_in_memory)
        self.rank, self.world_size = rank, world_size
        wanted = {f"{c}\x00{k}" for c, k in self.clips}
        self.shards = []
        for shard in shard_paths(self.dataset_dir, "clips"):
            keys = read_table(shard, columns=["character", "clip"])
            joined = pc.binary_join_element_wise(keys["character"], keys["clip"], "\x00")
            if any(k in wanted for k in joined.to_pylist()):
                self.shards.append(shard)
        if not self.shards:
            raise ValueError(f"{self.dataset_dir}: none of the {len(self.clips)} training clips are in the dataset")
        self.shards = self.shards[rank::world_size] or self.shards[:1]
        self._wanted = wanted

    def _read(self, shard: Path) -> list[dict]:
        table = read_table(shard, columns=["character", "clip", "frames", "joints", "root_position",
                                              "rotation_6d"])
        joined = pc.binary_join_element_wise(table["character"], table["clip"], "\x00")
        table = table.filter(pc.is_in(joined, value_set=pa.array(sorted(self._wanted))))
        return table.to_pylist()

    def _windows(self, row: dict, rng: np.random.Generator) -> list[Window]:
        frames, joints = int(row["frames"]), int(row["joints"])
        root = np.asarray(row["root_position"], dtype=np.float32).reshape(frames, 3)
        rot = np.asarray(row["rotation_6d"], dtype=np.float32).reshape(frames, joints, 6)
        count = max(1, frames // (self.window // 2))
        out = []
        for _ in range(count):
            start = int(rng.integers(0, max(1, frames - self.window + 1)))
            stop = start + self.window
            out.append(Window(row["character"], row["clip"], start,
                              relative_root(pad_frames(root[start:stop], self.window)),
                              pad_frames(rot[start:stop], self.window)))
        return out

    def __iter__(self) -> Iterator[Window]:
        worker = torch.utils.data.get_worker_info()
        seed = self.seed + 1000 * self.rank + (worker.id if worker else 0)
        rng = np.random.default_rng(seed)
        while True:
            order = rng.permutation(len(self.shards))
            for first in range(0, len(order), self.shards_in_memory):
                buffer: list[Window] = []
                for k in order[first:first + self.shards_in_memory]:
                    for row in self._read(self.shards[k]):
                        buffer.extend(self._windows(row, rng))
                for i in rng.permutation(len(buffer)):
                    yield buffer[i]


def stack_rotations(windows: Sequence[Window]) -> np.ndarray:
    """(B, T, J, 6) the windows' rotations, padded to the largest joint count with identity."""
    max_joints = max(w.rotation_6d.shape[1] for w in windows)
    length = windows[0].rotation_6d.shape[0]
    rot = np.broadcast_to(IDENTITY_6D, (len(windows), length, max_joints, 6)).copy()
    for b, w in enumerate(windows):
        rot[b, :, : w.rotation_6d.shape[1]] = w.rotation_6d
    return rot


def collate_windows(windows: Sequence[Window], bank: CharacterBank, targets: Sequence[str]) -> TrainingBatch:
    """Pad windows to one joint count (identity rotations) and pair each with a target skeleton."""
    rot = stack_rotations(windows)
    root = np.stack([w.root_position for w in windows])
    return TrainingBatch(torch.from_numpy(root), torch.from_numpy(rot),
                         bank.batch([w.character for w in windows]), bank.batch(targets))


def training_batches(stream: WindowStream, bank: CharacterBank, batch_size: int, target_characters: Sequence[str],
                     seed: int = 0) -> Iterator[TrainingBatch]:
    """Endless TrainingBatches; each sample's target skeleton B is drawn uniformly from
    ``target_characters`` (the training characters: no paired data is used)."""
    rng = np.random.default_rng(seed + 7919 * stream.rank)
    targets = sorted(target_characters)
    batch: list[Window] = []
    for window in stream:
        batch.append(window)
        if len(batch) == batch_size:
            yield collate_windows(batch, bank, [targets[i] for i in rng.integers(0, len(targets), batch_size)])
            batch = []


def open_training_data(dataset_dir: str | Path, encoder_spec: str = "builtin", allow_download: bool = False):
    """(dataset, encoder_id, dim) with the name cache filled for ``encoder_spec``."""
    encoder_id, dim = ensure_name_embeddings(dataset_dir, encoder_spec, allow_download)
    return open_dataset(dataset_dir), encoder_id, dim

