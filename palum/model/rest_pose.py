"""The model sees every rig in a T-pose: rigs resting otherwise are re-posed exactly on the way in
and the output is put back onto the target's own rest pose on the way out.

The shipped model learned from Mixamo rigs, which all rest in a T-pose; an A-posed target or a
CMU source (arms hanging down, legs apart) is outside what it saw. The rest pose is data
(:mod:`pipeline.rig.repose`): :func:`pipeline.rig.repose.t_pose_rotations` turns each limb resting more
than ``min_degrees`` away from the T-pose onto it, the offsets are rotated and the local
rotations conjugated, so every global joint position stays what it was. So the source clip is
the same motion on a T-posed source rig, the model retargets T-pose to T-pose, and the output's
local rotations are conjugated back: the same global positions on the target's own rig. Rigs
within ``min_degrees`` of the T-pose (every Mixamo rig: at most 4 degrees) pass through
untouched, bit for bit.

Rotations: (F, J, 6) in the 6D layout of :mod:`pipeline.rig.rotations` (first two columns);
offsets in BVH units; Y up.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.rig.rename import ReposeError
from pipeline.rig.repose import global_rest_rotations, repose_arrays, restore_rotations, t_pose_rotations
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton

from palum.model.skeleton_batch import SkeletonInput

MIN_DEGREES = 15.0


@dataclass
class TPosed:
    """A rig as the model sees it: ``input`` on the T-pose, and ``accumulated`` (J, 3, 3), the
    global rest rotations that took its own rest pose there (None: it was a T-pose already)."""

    input: SkeletonInput
    accumulated: np.ndarray | None = None

    def to_model(self, rotation_6d: np.ndarray) -> np.ndarray:
        """Local rotations (F, J, 6) on the rig's own rest pose -> on the T-pose (same motion)."""
        if self.accumulated is None:
            return rotation_6d
        _, moved = repose_arrays(self.input.parents, self.input.offsets, rotation_6d_to_matrix(rotation_6d),
                                 self.accumulated)
        return matrix_to_rotation_6d(moved).astype(np.asarray(rotation_6d).dtype)

    def from_model(self, rotation_6d: np.ndarray) -> np.ndarray:
        """Local rotations (F, J, 6) on the T-pose -> on the rig's own rest pose (same motion)."""
        if self.accumulated is None:
            return rotation_6d
        back = restore_rotations(self.input.parents, rotation_6d_to_matrix(rotation_6d), self.accumulated)
        return matrix_to_rotation_6d(back).astype(np.asarray(rotation_6d).dtype)


def t_posed(named: Skeleton, skeleton_input: SkeletonInput, min_degrees: float = MIN_DEGREES) -> TPosed:
    """``skeleton_input`` (the same rig as ``named``, which gives the names for finding limbs) on
    the T-pose. Its rest root height follows the legs (straightened legs lift the hips); its SAN
    height, a sum of bone lengths, is unchanged. A rig whose limbs cannot be found is passed
    through as it is (the model then sees its own rest pose)."""
    try:
        rest = t_pose_rotations(named, min_degrees)
    except ReposeError:
        return TPosed(skeleton_input)
    if not rest:
        return TPosed(skeleton_input)
    accumulated = global_rest_rotations(named, rest)
    offsets, _ = repose_arrays(skeleton_input.parents, skeleton_input.offsets, None, accumulated)
    return TPosed(with_rest_offsets(skeleton_input, offsets), accumulated)


def with_rest_offsets(skeleton_input: SkeletonInput, offsets: np.ndarray) -> SkeletonInput:
    """``skeleton_input`` on another rest pose of the same bones (``offsets`` (J, 3), BVH units):
    the rest root height follows the legs' drop, the SAN height (a sum of bone lengths) stays."""
    moved = replace(skeleton_input, offsets=offsets)
    legs = sorted({j for g in (1, 2) for j in skeleton_input.groups[g]})
    old_drop = -skeleton_input.rest_positions()[legs, 1].min()
    new_drop = -moved.rest_positions()[legs, 1].min()
    root_height = skeleton_input.root_height * (new_drop / old_drop if old_drop > 0 and new_drop > 0 else 1.0)
    return replace(moved, root_height=float(root_height), height=skeleton_input.body_height())
