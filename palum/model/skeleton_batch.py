"""Padded batches of skeletons and motions, the model's inputs.

A batch holds skeletons with different joint counts. Joints are padded to the largest
count J; a padded joint has parent 0, a zero offset, a zero name embedding and
``joint_mask`` False. Each of the six body-part groups is a list of joint indices padded
to the largest group size G with index 0 and ``group_mask`` False. Padding never changes
what the model computes for the real joints.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Sequence

import numpy as np
import torch

# Body-part groups, always in this order (docs/CONVENTIONS.md); defined in pipeline.rig.groups.
from pipeline.rig.features import chain_height
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.rig.character import Rig

NUM_GROUPS = len(GROUP_NAMES)


@dataclass
class SkeletonInput:
    """One skeleton as the model takes it: a rig's arrays and its joint-name embeddings
    (:meth:`from_rig`; the batcher pads these, :class:`SkeletonBatch`).

    Attributes:
        parents: (J,) int parent indices, parents before children, ``parents[0] == -1``.
        offsets: (J, 3) float rest offsets to the parent, BVH units (the root's is unused).
        name_emb: (J, E) float joint-name embeddings.
        groups: six lists of joint indices in GROUP_NAMES order; shared joints (root,
            topmost spine joint) appear in several groups. Every joint is in some group.
        root_height: rest height of the root above the lowest joint, BVH units.
        height: SAN height (pipeline.rig.features.skeleton_height), BVH units; 0 = estimate it
            from the bones (:meth:`body_height`).
    """

    parents: np.ndarray
    offsets: np.ndarray
    name_emb: np.ndarray
    groups: Sequence[Sequence[int]]
    root_height: float
    height: float = 0.0

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        self.name_emb = np.asarray(self.name_emb, dtype=np.float32)
        num_joints = len(self.parents)
        if num_joints == 0 or self.parents[0] != -1:
            raise ValueError("parents[0] must be -1 (the root)")
        bad = [j for j in range(1, num_joints) if not 0 <= self.parents[j] < j]
        if bad:
            raise ValueError(f"joints {bad} do not have a parent listed before them")
        if self.offsets.shape != (num_joints, 3):
            raise ValueError(f"offsets must have shape ({num_joints}, 3), got {self.offsets.shape}")
        if self.name_emb.ndim != 2 or len(self.name_emb) != num_joints:
            raise ValueError(f"name_emb must have shape ({num_joints}, E), got {self.name_emb.shape}")
        if len(self.groups) != NUM_GROUPS:
            raise ValueError(f"expected {NUM_GROUPS} groups {GROUP_NAMES}, got {len(self.groups)}")
        for name, group in zip(GROUP_NAMES, self.groups):
            if not group:
                raise ValueError(f"group {name!r} is empty")
            outside = [j for j in group if not 0 <= j < num_joints]
            if outside:
                raise ValueError(f"group {name!r} holds joint indices {outside} outside 0..{num_joints - 1}")
        ungrouped = sorted(set(range(num_joints)) - {j for group in self.groups for j in group})
        if ungrouped:
            raise ValueError(f"joints {ungrouped} belong to no group")
        if not self.root_height > 0:
            raise ValueError(f"root_height must be positive, got {self.root_height}")

    @classmethod
    def from_rig(cls, rig: Rig, name_emb: np.ndarray) -> "SkeletonInput":
        """The model's input for ``rig`` (its kept skeleton, groups and heights; the arrays copied)
        with ``name_emb`` (J, E), the embeddings of its joint names."""
        return cls(parents=rig.skeleton.parents.copy(), offsets=rig.skeleton.offsets.copy(), name_emb=name_emb,
                   groups=[list(g) for g in rig.groups], root_height=float(rig.root_height), height=float(rig.height))

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    def body_height(self) -> float:
        """The SAN height in BVH units: ``height`` when given, otherwise estimated as the rest bone
        lengths from the deepest head joint down to the root plus from the root to the deepest
        left-leg joint (SAN's height without End Sites)."""
        if self.height > 0:
            return float(self.height)
        total = chain_height(self.parents, self.offsets, self.groups)
        return total if total > 0 else self.root_height

    def rest_positions(self) -> np.ndarray:
        """(J, 3) root-relative joint positions of the rest pose (FK of identity rotations), BVH units."""
        positions = np.zeros((self.num_joints, 3))
        for j in range(1, self.num_joints):
            positions[j] = positions[self.parents[j]] + self.offsets[j]
        return positions


@dataclass
class SkeletonBatch:
    """B padded skeletons (J joints, G slots per group, E-dimensional name embeddings).

    Attributes:
        parents: (B, J) long, -1 at the root, 0 at padded joints.
        offsets: (B, J, 3) rest offsets in units of the rest root height.
        tpose: (B, J, 3) root-relative rest positions in units of the rest root height.
        name_emb: (B, J, E) joint-name embeddings, zero at padded joints.
        joint_mask: (B, J) bool, True at real joints.
        group_index: (B, 6, G) long joint index of each group slot, 0 at padded slots.
        group_mask: (B, 6, G) bool, True at real slots.
        root_height: (B,) rest root height in BVH units.
        body_height: (B,) :meth:`SkeletonInput.body_height` in BVH units.
    """

    parents: torch.Tensor
    offsets: torch.Tensor
    tpose: torch.Tensor
    name_emb: torch.Tensor
    joint_mask: torch.Tensor
    group_index: torch.Tensor
    group_mask: torch.Tensor
    root_height: torch.Tensor
    body_height: torch.Tensor

    @classmethod
    def from_skeletons(cls, skeletons: Sequence[SkeletonInput]) -> "SkeletonBatch":
        """Pads and stacks skeletons; offsets and T-pose are divided by each root height."""
        if not skeletons:
            raise ValueError("cannot batch an empty list of skeletons")
        emb_dims = {s.name_emb.shape[1] for s in skeletons}
        if len(emb_dims) != 1:
            raise ValueError(f"all skeletons need name embeddings of one size, got sizes {sorted(emb_dims)}")
        batch, emb_dim = len(skeletons), emb_dims.pop()
        num_joints = max(s.num_joints for s in skeletons)
        group_size = max(len(group) for s in skeletons for group in s.groups)

        parents = np.zeros((batch, num_joints), dtype=np.int64)
        offsets = np.zeros((batch, num_joints, 3), dtype=np.float32)
        tpose = np.zeros((batch, num_joints, 3), dtype=np.float32)
        name_emb = np.zeros((batch, num_joints, emb_dim), dtype=np.float32)
        joint_mask = np.zeros((batch, num_joints), dtype=bool)
        group_index = np.zeros((batch, NUM_GROUPS, group_size), dtype=np.int64)
        group_mask = np.zeros((batch, NUM_GROUPS, group_size), dtype=bool)
        root_height = np.array([s.root_height for s in skeletons], dtype=np.float32)
        body_height = np.array([s.body_height() for s in skeletons], dtype=np.float32)
        for b, skeleton in enumerate(skeletons):
            n = skeleton.num_joints
            parents[b, :n] = skeleton.parents
            offsets[b, :n] = skeleton.offsets / skeleton.root_height
            tpose[b, :n] = skeleton.rest_positions() / skeleton.root_height
            name_emb[b, :n] = skeleton.name_emb
            joint_mask[b, :n] = True
            for g, group in enumerate(skeleton.groups):
                group_index[b, g, : len(group)] = group
                group_mask[b, g, : len(group)] = True
        return cls(*(torch.from_numpy(a) for a in
                     (parents, offsets, tpose, name_emb, joint_mask, group_index, group_mask, root_height,
                      body_height)))

    @property
    def batch_size(self) -> int:
        return self.parents.shape[0]

    @property
    def max_joints(self) -> int:
        return self.parents.shape[1]

    def offsets_bvh(self) -> torch.Tensor:
        """(B, J, 3) rest offsets in BVH units."""
        return self.offsets * self.root_height[:, None, None]

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "SkeletonBatch":
        """Moves every tensor to ``device``; ``dtype`` converts the floating-point ones only."""
        return replace(self, **{f.name: _move(getattr(self, f.name), device, dtype) for f in fields(self)})

    def index_select(self, index: torch.Tensor | Sequence[int]) -> "SkeletonBatch":
        """The skeletons at ``index`` (K,), in that order (e.g. random targets from a pool)."""
        index = torch.as_tensor(index, dtype=torch.long, device=self.parents.device)
        return replace(self, **{f.name: getattr(self, f.name).index_select(0, index) for f in fields(self)})

    def group_slots(self, shared_joints: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint index (B, 6, G) and validity (B, 6, G) of every group slot.

        With ``shared_joints=False`` (the disjoint-groups ablation) a joint is kept only in
        the first group that holds it, so the shared root and spine top stay in the torso.
        """
        if shared_joints:
            return self.group_index, self.group_mask
        batch, num_groups, group_size = self.group_index.shape
        membership = torch.zeros(batch, num_groups, self.max_joints, device=self.group_index.device)
        membership.scatter_add_(2, self.group_index, self.group_mask.float())  # (B, 6, J) slot counts
        first_group = (membership > 0).float().argmax(dim=1)  # (B, J); argmax returns the first maximum
        slot_first_group = first_group.gather(1, self.group_index.flatten(1)).view(batch, num_groups, group_size)
        group_id = torch.arange(num_groups, device=self.group_index.device)[None, :, None]
        return self.group_index, self.group_mask & (slot_first_group == group_id)


@dataclass
class TrainingBatch:
    """Source motions and the skeletons to retarget them to (optionally with the paired truth).

    Attributes:
        root_pos: (B, T, 3) source root positions, BVH units of the source skeleton.
        rot6d: (B, T, J, 6) source 6D local rotations (identity at padded joints).
        source: the skeletons the motions belong to (J joints).
        target: the randomly drawn target skeletons B, one per sample.
        noise_target: optional (B, T, J_target, 12) decoder noise for the retargeting
            pass A -> B; None draws it uniformly inside the training step.
        noise_source: optional (B, T, J, 12) decoder noise for the reconstruction pass
            A -> A; None draws it inside. Fixed noise makes a step reproducible, e.g. a
            DistributedDataParallel step comparable to one process on the whole batch.
    """

    root_pos: torch.Tensor
    rot6d: torch.Tensor
    source: SkeletonBatch
    target: SkeletonBatch
    noise_target: torch.Tensor | None = None
    noise_source: torch.Tensor | None = None
    # Paired supervision (palum/train/paired.py): the same clip and frames as performed by the
    # target character, (B, T, 3) root positions in the target's BVH units (x/z relative
    # to the window's first frame) and (B, T, J_target, 6) local rotations. None: unpaired.
    target_root_pos: torch.Tensor | None = None
    target_rot6d: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if (self.target_root_pos is None) != (self.target_rot6d is None):
            raise ValueError("target_root_pos and target_rot6d come together (paired) or not at all")
        if self.target_rot6d is not None:
            expected = (self.rot6d.shape[0], self.rot6d.shape[1], self.target.max_joints, 6)
            if tuple(self.target_rot6d.shape) != expected:
                raise ValueError(f"target_rot6d must have shape {expected}, got {tuple(self.target_rot6d.shape)}")
        batch, frames = self.rot6d.shape[:2]
        for name, skeleton in (("noise_target", self.target), ("noise_source", self.source)):
            noise = getattr(self, name)
            expected = (batch, frames, skeleton.max_joints, 12)
            if noise is not None and tuple(noise.shape) != expected:
                raise ValueError(f"{name} must have shape {expected}, got {tuple(noise.shape)}")

    @property
    def batch_size(self) -> int:
        return self.rot6d.shape[0]

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "TrainingBatch":
        """Moves every tensor to ``device``; ``dtype`` converts the floating-point ones only."""
        return TrainingBatch(_move(self.root_pos, device, dtype), _move(self.rot6d, device, dtype),
                             self.source.to(device, dtype), self.target.to(device, dtype),
                             _move_optional(self.noise_target, device, dtype),
                             _move_optional(self.noise_source, device, dtype),
                             _move_optional(self.target_root_pos, device, dtype),
                             _move_optional(self.target_rot6d, device, dtype))

    def index_select(self, index: torch.Tensor | Sequence[int]) -> "TrainingBatch":
        """The samples at ``index`` (K,), in that order (e.g. one DDP rank's share of a batch).
        Joint padding stays as in the whole batch."""
        index = torch.as_tensor(index, dtype=torch.long, device=self.rot6d.device)

        def pick(tensor):
            return None if tensor is None else tensor.index_select(0, index)

        return TrainingBatch(pick(self.root_pos), pick(self.rot6d), self.source.index_select(index),
                             self.target.index_select(index), pick(self.noise_target), pick(self.noise_source),
                             pick(self.target_root_pos), pick(self.target_rot6d))

    @property
    def paired(self) -> bool:
        return self.target_rot6d is not None


def _move(tensor: torch.Tensor, device: torch.device | str | None, dtype: torch.dtype | None) -> torch.Tensor:
    return tensor.to(device=device, dtype=dtype if tensor.is_floating_point() else None)


def _move_optional(tensor: torch.Tensor | None, device, dtype) -> torch.Tensor | None:
    return None if tensor is None else _move(tensor, device, dtype)
