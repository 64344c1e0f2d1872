"""Paired training windows: the same clip, the same frames, on two training characters.

Mixamo-style libraries hold each clip exported for every character, so the clip
of character B is the ground truth of retargeting character A's clip onto B.
The paired objective (palum/losses.py ``paired_losses``) compares D(E(M_A), S_B)
with that real M_B. Pairs are drawn among the split manifest's training clips
only: both characters are training characters and the clip is a training
(seen, non-validation) motion, so no test character, unseen motion or
validation motion is read.

The training clips (~100 MB of float32 for the shared Mixamo library) are held in
memory; windows are cut on the fly. Window conventions are palum/data.py's: root
x/z relative to the window's first frame, clips shorter than the window padded by
holding their last frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import torch

from pipeline.dataset import open_dataset

from .data import CharacterBank, Window, pad_frames, relative_root, stack_rotations
from .skeleton_batch import TrainingBatch


@dataclass
class ClipArrays:
    root_position: np.ndarray  # (F, 3) BVH units
    rotation_6d: np.ndarray    # (F, J, 6) local rotations


def load_training_clips(dataset_dir: str | Path, clips: Iterable[tuple[str, str]]) -> dict[tuple[str, str], ClipArrays]:
    """The (character, clip) pairs ``clips`` from the dataset, in memory; nothing else is kept.

    Raises ValueError naming the pairs the dataset lacks.
    """
    wanted = set(map(tuple, clips))
    dataset = open_dataset(dataset_dir)
    characters = sorted({c for c, _ in wanted})
    names = sorted({k for _, k in wanted})
    out: dict[tuple[str, str], ClipArrays] = {}
    for clip in dataset.iter_clips(characters, names, columns=["root_position", "rotation_6d"]):
        key = (clip.character, clip.clip)
        if key in wanted:
            out[key] = ClipArrays(clip.root_position.astype(np.float32), clip.rotation_6d.astype(np.float32))
    missing = sorted(wanted - set(out))
    if missing:
        shown = ", ".join(f"{c}/{k}" for c, k in missing[:5])
        raise ValueError(f"{dataset_dir}: {len(missing)} training clip(s) are not in the dataset: {shown}")
    return out


class PairedWindowStream:
    """An endless, seeded stream of (window on A, same window on B) pairs.

    For each window of a training clip (character A), B is drawn uniformly from the
    training characters that hold the same clip with the same frame count; with
    probability ``self_prob`` B is A itself (plain reconstruction). A character's
    split variant (Aj / Aj_m) is a valid partner in training: the same motion on
    another joint layout. ``rank`` / ``world_size`` give each DDP process a disjoint
    share of the source clips.
    """

    def __init__(self, library: dict[tuple[str, str], ClipArrays], window: int = 64, seed: int = 0,
                 self_prob: float = 0.0, rank: int = 0, world_size: int = 1):
        if not library:
            raise ValueError("no training clips to draw pairs from")
        self.library = library
        self.window = window
        self.seed = seed
        self.self_prob = self_prob
        self.rank, self.world_size = rank, world_size
        by_clip: dict[tuple[str, int], list[str]] = {}
        for (character, clip), arrays in library.items():
            by_clip.setdefault((clip, len(arrays.root_position)), []).append(character)
        self.partners = {key: sorted(chars) for key, chars in by_clip.items()}
        keys = sorted(library)
        self.sources = keys[rank::world_size] or keys[:1]

    def _cut(self, character: str, clip: str, start: int) -> Window:
        arrays = self.library[(character, clip)]
        stop = start + self.window
        return Window(character, clip, start, relative_root(pad_frames(arrays.root_position[start:stop], self.window)),
                      pad_frames(arrays.rotation_6d[start:stop], self.window))

    def __iter__(self) -> Iterator[tuple[Window, Window]]:
        rng = np.random.default_rng(self.seed + 1000 * self.rank)
        while True:
            draws = []  # (source index, start) for one pass over every source clip
            for index, key in enumerate(self.sources):
                frames = len(self.library[key].root_position)
                for _ in range(max(1, frames // (self.window // 2))):
                    draws.append((index, int(rng.integers(0, max(1, frames - self.window + 1)))))
            for i in rng.permutation(len(draws)):
                index, start = draws[i]
                character, clip = self.sources[index]
                frames = len(self.library[(character, clip)].root_position)
                others = [c for c in self.partners[(clip, frames)] if c != character]
                if not others or rng.random() < self.self_prob:
                    partner = character
                else:
                    partner = others[int(rng.integers(0, len(others)))]
                yield self._cut(character, clip, start), self._cut(partner, clip, start)


def collate_pairs(pairs: Sequence[tuple[Window, Window]], bank: CharacterBank) -> TrainingBatch:
    """A TrainingBatch whose targets carry the paired ground truth."""
    sources = [a for a, _ in pairs]
    targets = [b for _, b in pairs]
    return TrainingBatch(
        torch.from_numpy(np.stack([w.root_position for w in sources])), torch.from_numpy(stack_rotations(sources)),
        bank.batch([w.character for w in sources]), bank.batch([w.character for w in targets]),
        target_root_pos=torch.from_numpy(np.stack([w.root_position for w in targets])),
        target_rot6d=torch.from_numpy(stack_rotations(targets)))


def paired_batches(stream: PairedWindowStream, bank: CharacterBank, batch_size: int) -> Iterator[TrainingBatch]:
    """Endless paired TrainingBatches of ``batch_size`` samples."""
    batch: list[tuple[Window, Window]] = []
    for pair in stream:
        batch.append(pair)
        if len(batch) == batch_size:
            yield collate_pairs(batch, bank)
            batch = []
