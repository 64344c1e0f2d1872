"""Rig augmentation for paired training: other rest poses and other joint names, exact ground truth.

Config ``augment_rest_degrees`` / ``augment_rename_prob`` / ``augment_rig_prob``. Each side
(source, target) of a paired sample is, with probability ``prob``, re-posed: each arm root
(the upper arm, :func:`pipeline.rig.repose.limb_roots`) turns in its rest pose about a uniformly
random axis by an angle uniform in [-rest_degrees, rest_degrees], each leg root by a third of
that (:func:`pipeline.rig.repose.random_rest_rotations`). The rest offsets are rotated and the
window's local rotations conjugated (:func:`pipeline.rig.repose.repose_arrays`), so every global
joint position, and with it the paired ground truth, is unchanged; the rest root height
follows the legs. Independently, with probability ``rename_prob``, the side takes the joint
names of another convention (UE4/UE5 Mannequin or Blender Rigify DEF- bones, the tables of
:mod:`pipeline.rig.repose`; joints a table lacks keep their names) through the run's name encoder.
So the model learns to read roles and rest geometry, not Mixamo spellings and T-poses.
Rotations: (T, J, 6) in the 6D layout of :mod:`pipeline.rig.rotations` (first two columns).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.rig.rename import RENAME_TABLES, ReposeError, rename_joints
from pipeline.rig.repose import global_rest_rotations, random_rest_rotations, repose_arrays
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton

from palum.model.rest_pose import with_rest_offsets
from palum.model.skeleton_batch import SkeletonInput

ARM_LIMBS = ("left_arm", "right_arm")
LEG_LIMBS = ("left_leg", "right_leg")


def renamed_embeddings(skeletons: dict[str, Skeleton], encoder) -> dict[str, list[np.ndarray]]:
    """Character -> the (J, E) name embeddings of its joints renamed by each built-in table (a
    table that renames none of its joints, or would give two joints one name, is left out)."""
    out: dict[str, list[np.ndarray]] = {}
    for character, skeleton in skeletons.items():
        out[character] = []
        for table in RENAME_TABLES.values():
            try:
                names = rename_joints(skeleton, table, strict=False).names
            except ReposeError:
                continue
            out[character].append(np.asarray(encoder.encode(names), dtype=np.float32))
    return out


@dataclass
class RigAugment:
    """Random rest poses and joint names for paired samples (module docstring)."""

    skeletons: dict[str, Skeleton]            # character -> its kept skeleton (names for limbs, renaming)
    rest_degrees: float = 0.0
    rename_prob: float = 0.0
    prob: float = 0.5
    renamed: dict[str, list[np.ndarray]] = field(default_factory=dict)  # :func:`renamed_embeddings`
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed + 104729)

    def draw(self, character: str, skeleton: SkeletonInput, rotation_6d: np.ndarray
             ) -> tuple[SkeletonInput, np.ndarray] | None:
        """(changed skeleton, the window's rotations (T, J, 6) on it), or None (this side stays)."""
        repose = self.rest_degrees > 0 and self.rng.random() < self.prob
        choices = self.renamed.get(character, [])
        rename = bool(choices) and self.rng.random() < self.rename_prob
        if not (repose or rename):
            return None
        if repose:
            skeleton, rotation_6d = repose_window(self.skeletons[character], skeleton, rotation_6d,
                                                  self.rng, self.rest_degrees)
        if rename:
            skeleton = replace(skeleton, name_emb=choices[int(self.rng.integers(len(choices)))])
        return skeleton, rotation_6d


def repose_window(named: Skeleton, skeleton: SkeletonInput, rotation_6d: np.ndarray, rng: np.random.Generator,
                  rest_degrees: float) -> tuple[SkeletonInput, np.ndarray]:
    """``skeleton`` and a window's local rotations (T, J, 6) on a random rest pose of the arms
    (+-rest_degrees) and legs (+-rest_degrees / 3); global positions unchanged. ``named`` is the
    same rig as a :class:`Skeleton` (names and parents), for finding the limb roots."""
    rest = {**random_rest_rotations(named, rng, rest_degrees, ARM_LIMBS),
            **random_rest_rotations(named, rng, rest_degrees / 3.0, LEG_LIMBS)}
    accumulated = global_rest_rotations(named, rest)
    offsets, rotations = repose_arrays(skeleton.parents, skeleton.offsets,
                                       rotation_6d_to_matrix(rotation_6d), accumulated)
    return with_rest_offsets(skeleton, offsets), matrix_to_rotation_6d(rotations).astype(np.float32)
