"""Paired training windows: the same clip, the same frames, on two training characters.

Mixamo-style libraries hold each clip exported for every character, so the clip
of character B is the ground truth of retargeting character A's clip onto B.
The paired objective (palum/model/losses.py ``paired_losses``) compares D(E(M_A), S_B)
with that real M_B. Pairs are drawn among the split manifest's training clips
only: both characters are training characters and the clip is a training
(seen, non-validation) motion, so no test character, unseen motion or
validation motion is read.

Proportion augmentation (``ProportionAugment``, config ``augment_proportions``) makes
new characters out of the training ones: a sample's source and/or target skeleton gets
its legs, arms, torso and head scaled (each limb pair by one factor, so the body stays
symmetric), its rest root height and SAN height follow the legs and chains, and the
root path follows :func:`palum.model.network.horizontal_root_scale` (x/z) and the root-height
ratio (y). Local rotations stay as they are: the same motion on other proportions.

The training clips (~100 MB of float32 for the shared Mixamo library) are held in
memory; windows are cut on the fly. Window conventions are palum/train/data.py's: root
x/z relative to the window's first frame, clips shorter than the window padded by
holding their last frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import torch

from pipeline.store.dataset import open_dataset

from palum.train.data import CharacterBank, Window, pad_frames, relative_root, stack_rotations
from palum.model.network import horizontal_root_scale
from palum.model.skeleton_batch import SkeletonBatch, SkeletonInput, TrainingBatch

# Groups whose bones share one scale factor: torso, legs (left + right), arms, head (GROUP_NAMES order).
_LIMB_OF_GROUP = (0, 1, 1, 2, 2, 3)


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


def scale_proportions(skeleton: SkeletonInput, limb_scales: Sequence[float]) -> SkeletonInput:
    """The skeleton with each joint's offset scaled by its limb's factor (torso, legs, arms, head:
    ``limb_scales`` (4,)); a joint in several groups (the root, the spine top) takes the torso's.
    The rest root height follows the legs' drop below the root, the SAN height the change of the
    head + left-leg chains (:meth:`SkeletonInput.body_height` without a given height)."""
    factor = np.ones(skeleton.num_joints)
    for group in reversed(range(len(skeleton.groups))):  # the torso (group 0) is applied last and wins
        factor[list(skeleton.groups[group])] = limb_scales[_LIMB_OF_GROUP[group]]
    offsets = skeleton.offsets * factor[:, None]
    scaled = replace(skeleton, offsets=offsets, height=0.0)
    legs = sorted({j for g in (1, 2) for j in skeleton.groups[g]})
    old_drop = -skeleton.rest_positions()[legs, 1].min()
    new_drop = -scaled.rest_positions()[legs, 1].min()
    root_height = skeleton.root_height * (new_drop / old_drop if old_drop > 0 and new_drop > 0 else 1.0)
    chains = replace(skeleton, height=0.0).body_height()
    height = skeleton.body_height() * (scaled.body_height() / chains if chains > 0 else 1.0)
    return replace(skeleton, offsets=offsets, root_height=float(root_height), height=float(height))


def rescale_root_path(root_position: np.ndarray, before: SkeletonInput, after: SkeletonInput,
                      height_weight: float) -> np.ndarray:
    """A window's root path (T, 3) on ``before`` moved onto ``after``: x/z by
    :func:`horizontal_root_scale`, y by the ratio of rest root heights."""
    out = root_position.copy()
    out[:, [0, 2]] *= horizontal_root_scale(height_weight, before.root_height, before.body_height(),
                                            after.root_height, after.body_height())
    out[:, 1] *= after.root_height / before.root_height
    return out


@dataclass
class ProportionAugment:
    """Random proportions for paired training samples (config ``augment_proportions``).

    Each side (source, target) of a sample is re-proportioned with probability ``prob``:
    four log-uniform factors in [1 / (1 + spread), 1 + spread] for the torso, legs, arms and head.
    """

    spread: float
    prob: float = 0.5
    height_weight: float = 0.0  # config.root_scale_height_weight, for the root path
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed + 7919)

    def draw(self, skeleton: SkeletonInput) -> SkeletonInput | None:
        """A re-proportioned copy of ``skeleton``, or None (this side stays as it is)."""
        if self.spread <= 0 or self.rng.random() >= self.prob:
            return None
        bound = np.log1p(self.spread)
        return scale_proportions(skeleton, np.exp(self.rng.uniform(-bound, bound, size=4)))


def collate_pairs(pairs: Sequence[tuple[Window, Window]], bank: CharacterBank,
                  augment: ProportionAugment | None = None, rig_augment=None) -> TrainingBatch:
    """A TrainingBatch whose targets carry the paired ground truth, with other rest poses and
    names by ``rig_augment`` (palum/train/rig_augment.py) and other proportions by ``augment``."""
    sources = [a for a, _ in pairs]
    targets = [b for _, b in pairs]
    source_roots = [w.root_position for w in sources]
    target_roots = [w.root_position for w in targets]
    if augment is None and rig_augment is None:
        source_skeletons = bank.batch([w.character for w in sources])
        target_skeletons = bank.batch([w.character for w in targets])
    else:
        inputs = [[], []]
        for side, (windows, roots) in enumerate(((sources, source_roots), (targets, target_roots))):
            for k, window in enumerate(windows):
                original = bank.inputs[window.character]
                skeleton = original
                if rig_augment is not None:
                    drawn = rig_augment.draw(window.character, original, window.rotation_6d)
                    if drawn is not None:  # global positions unchanged: the root path stays
                        skeleton = drawn[0]
                        windows[k] = replace(window, rotation_6d=drawn[1])
                changed = augment.draw(skeleton) if augment is not None else None
                if changed is not None:
                    roots[k] = rescale_root_path(roots[k], skeleton, changed, augment.height_weight)
                inputs[side].append(changed or skeleton)
        source_skeletons, target_skeletons = (SkeletonBatch.from_skeletons(x) for x in inputs)
    return TrainingBatch(
        torch.from_numpy(np.stack(source_roots)), torch.from_numpy(stack_rotations(sources)),
        source_skeletons, target_skeletons,
        target_root_pos=torch.from_numpy(np.stack(target_roots)),
        target_rot6d=torch.from_numpy(stack_rotations(targets)))


def paired_batches(stream: PairedWindowStream, bank: CharacterBank, batch_size: int,
                   augment: ProportionAugment | None = None, rig_augment=None) -> Iterator[TrainingBatch]:
    """Endless paired TrainingBatches of ``batch_size`` samples."""
    batch: list[tuple[Window, Window]] = []
    for pair in stream:
        batch.append(pair)
        if len(batch) == batch_size:
            yield collate_pairs(batch, bank, augment, rig_augment)
            batch = []
