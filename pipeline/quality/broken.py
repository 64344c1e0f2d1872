"""Deliberately broken outputs: the failures the quality verdicts must catch, made from a good
motion (issue 18's calibration; benchmarks/quality_calibration.py, tests/test_quality.py).

Each maker takes a motion on a rig (root (F, 3) in the rig's units and world, local rotations
(F, J, 6) in the 6D layout of pipeline.rig.rotations, the rig's kept skeleton and body-part groups)
and returns the broken (root, rotations), the input untouched. :data:`BREAKAGES` names them:

- ``world_rotated``: the whole motion turned 90 degrees about the body's left axis (a rig read in
  the wrong world: the body lies on its back or front);
- ``sides_swapped``: every left joint's rotation given to its right twin and back (a left/right
  mapping bug);
- ``root_scaled``: the root's translation times 3 (a unit or scale bug);
- ``limb_frozen``: the limb whose joints move most held at its first frame (a limb whose channels are
  lost);
- ``frames_shuffled``: the frames in a random order (seeded);
- ``legs_of_another_clip``: both legs' rotations taken from ``other`` (another clip's rotations on
  the same rig, looped or cut to length).
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.groups import GROUP_NAMES
from pipeline.rig.rotations import rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton

__all__ = ["BREAKAGES", "break_motion", "side_twins"]

BREAKAGES = ("world_rotated", "sides_swapped", "root_scaled", "limb_frozen", "frames_shuffled",
             "legs_of_another_clip")

_LEFT, _RIGHT = ("left_leg", "left_arm"), ("right_leg", "right_arm")


def side_twins(skeleton: Skeleton, groups) -> list[tuple[int, int]]:
    """(left joint, right joint) pairs: each left limb group's joints matched with the right
    group's in depth-first order (the groups of pipeline.rig.groups hold the same chain on both
    sides)."""
    pairs = []
    for left_name, right_name in zip(_LEFT, _RIGHT):
        left = sorted(groups[GROUP_NAMES.index(left_name)])
        right = sorted(groups[GROUP_NAMES.index(right_name)])
        pairs += list(zip(left, right))
    return pairs


def _limb_swing(skeleton: Skeleton, root: np.ndarray, rotations: np.ndarray, joints: list[int]) -> float:
    """How far ``joints`` move over the clip: the RMS distance of their positions, relative to the
    limb's first joint, from their clip mean (the rig's units)."""
    from pipeline.rig.skeleton import forward_kinematics

    if rotations.shape[0] < 2 or not joints:
        return 0.0
    frames = rotations.shape[0]
    trans = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    trans[:, 0] = 0.0
    positions = forward_kinematics(skeleton.parents, rotation_6d_to_matrix(rotations), trans)[0]
    local = positions[:, joints] - positions[:, joints[:1]]
    return float(np.sqrt(np.mean(np.sum((local - local.mean(axis=0)) ** 2, axis=-1))))


def break_motion(kind: str, skeleton: Skeleton, groups, root: np.ndarray, rotations: np.ndarray, *,
                 other: np.ndarray | None = None, seed: int = 0, left: np.ndarray | None = None):
    """(root, rotations) broken the way ``kind`` (:data:`BREAKAGES`) says. ``left``: the rig's world
    left (its body frame's; default +X), the axis ``world_rotated`` turns about."""
    root = np.array(root, dtype=np.float64, copy=True)
    rot = np.array(rotations, dtype=np.float64, copy=True)
    frames = root.shape[0]
    if kind == "world_rotated":  # the root's global rotation and path turned: the body turns as a whole
        from pipeline.rig.repose import axis_angle_matrix
        from pipeline.rig.rotations import matrix_to_rotation_6d

        turn = axis_angle_matrix(left if left is not None else (1.0, 0.0, 0.0), 90.0)
        rot[:, 0] = matrix_to_rotation_6d(turn @ rotation_6d_to_matrix(rot[:, 0]))
        return root @ turn.T, rot
    if kind == "sides_swapped":
        for a, b in side_twins(skeleton, groups):
            rot[:, [a, b]] = rot[:, [b, a]]
        return root, rot
    if kind == "root_scaled":
        return root * 3.0, rot
    if kind == "limb_frozen":
        limbs = [sorted(groups[GROUP_NAMES.index(name)]) for name in (*_LEFT, *_RIGHT)]
        joints = max(limbs, key=lambda js: _limb_swing(skeleton, root, rot, js))
        rot[:, joints] = rot[:1, joints]
        return root, rot
    if kind == "frames_shuffled":
        order = np.random.default_rng(seed).permutation(frames)
        return root[order], rot[order]
    if kind == "legs_of_another_clip":
        if other is None or len(other) == 0:
            raise ValueError("legs_of_another_clip needs another clip's rotations (other=)")
        legs = sorted(groups[GROUP_NAMES.index("left_leg")]) + sorted(groups[GROUP_NAMES.index("right_leg")])
        index = np.arange(frames) % len(other)
        rot[:, legs] = np.asarray(other, dtype=np.float64)[index][:, legs]
        return root, rot
    raise ValueError(f"unknown breakage {kind!r}; known: {', '.join(BREAKAGES)}")
