"""Per-frame features, rest-pose quantities and resampling (SPEC.md, "Features").

Root, 12-D: global position (3), 6D global rotation (6), velocity (3).
Other joints, 9-D: position relative to the root in world axes (3, from FK),
6D local rotation (6). Positions in BVH units; 6D is the first two columns of
the rotation matrix (docs/CONVENTIONS.md). Velocity is the per-frame position
difference; the first frame repeats the second's.
"""

from __future__ import annotations

import numpy as np

from .groups import body_part_groups
from .rotations import matrix_to_rotation_6d
from .skeleton import Motion, Skeleton, forward_kinematics

ROOT_FEATURES = 12
JOINT_FEATURES = 9


def motion_features(skeleton: Skeleton, motion: Motion, positions: np.ndarray | None = None,
                    rot6d: np.ndarray | None = None) -> np.ndarray:
    """(F, 12 + 9 (J - 1)) float32: the root's 12-D features then every other joint's 9-D.
    ``positions`` (F, J, 3): the motion's FK positions, and ``rot6d`` (F, J, 6): its local
    rotations in 6D, when the caller has them."""
    if positions is None:
        positions, _ = forward_kinematics(skeleton.parents, motion.rotations, motion.translations)
    root = positions[:, 0]
    velocity = np.diff(root, axis=0, prepend=root[:1])
    if len(root) > 1:
        velocity[0] = velocity[1]
    if rot6d is None:
        rot6d = matrix_to_rotation_6d(motion.rotations)  # (F, J, 6); the root's local = global
    root_features = np.concatenate([root, rot6d[:, 0], velocity], axis=1)  # (F, 12)
    relative = positions[:, 1:] - root[:, None]  # (F, J-1, 3)
    joint_features = np.concatenate([relative, rot6d[:, 1:]], axis=2).reshape(len(root), -1)
    return np.concatenate([root_features, joint_features], axis=1).astype(np.float32)


def tpose_positions(skeleton: Skeleton) -> np.ndarray:
    """(J, 3) rest-pose (T-pose) joint positions relative to the root."""
    return skeleton.rest_positions()


def root_rest_height(skeleton: Skeleton) -> float:
    """Height of the root above the lowest joint (or End Site) of the rest pose.

    The paper normalises root translation by the source's and de-normalises by
    the target's; this is that scale, in BVH units (Y up)."""
    rest = skeleton.rest_positions()
    tips = [rest[j] + off for j, off in skeleton.end_sites.items()]
    lowest = min(np.min(rest[:, 1]), min((t[1] for t in tips), default=np.inf))
    height = float(-lowest)
    if not height > 0:
        raise ValueError("rest pose has no joint below the root (is the rig Y-up?)")
    return height


def _chain_length(skeleton: Skeleton, tip: int) -> float:
    length = 0.0
    j = tip
    while skeleton.parents[j] >= 0:
        length += float(np.linalg.norm(skeleton.offsets[j]))
        j = skeleton.parents[j]
    return length


def skeleton_height(skeleton: Skeleton, groups: list[list[int]] | None = None) -> float:
    """SAN's ``get_height``: rest bone lengths from the head's end joint down to the
    root plus from the root down to the left toe's end; an End Site at the end of
    either chain counts as its last bone."""
    groups = groups or body_part_groups(skeleton)
    depth = _depths(skeleton)
    total = 0.0
    for group in (groups[5], groups[1]):  # head, left leg
        tip = max(group, key=lambda j: (depth[j], -j))
        total += _chain_length(skeleton, tip)
        if tip in skeleton.end_sites:
            total += float(np.linalg.norm(skeleton.end_sites[tip]))
    return total


def _depths(skeleton: Skeleton) -> list[int]:
    """Depth of every joint (root 0), in one pass: parents come before children.
    (Walking up from each joint instead is quadratic on a deep chain.)"""
    depth = [0] * skeleton.num_joints
    parents = skeleton.parents.tolist()
    for j in range(1, skeleton.num_joints):
        depth[j] = depth[parents[j]] + 1
    return depth


def resample_index(motion: Motion, target_fps: float | None) -> tuple[np.ndarray | None, float]:
    """(source frame of each output frame, output frame time) of :func:`resample`; the index is
    None when the native rate is kept."""
    if not target_fps or target_fps >= motion.fps * 0.999:
        return None, motion.frame_time
    ratio = motion.fps / target_fps
    if abs(ratio - round(ratio)) < 1e-3:
        step = int(round(ratio))
        return np.arange(0, motion.num_frames, step), motion.frame_time * step
    count = max(1, int(np.floor((motion.num_frames - 1) / ratio)) + 1)
    index = np.minimum(np.round(np.arange(count) * ratio).astype(np.int64), motion.num_frames - 1)
    return index, 1.0 / target_fps


def resample(motion: Motion, target_fps: float | None) -> Motion:
    """Resample to ``target_fps`` (None or 0 keeps the native rate).

    An integer ratio keeps every k-th frame (60 -> 30 fps keeps every second,
    as SAN and the paper do); any other ratio takes the nearest source frame.
    Never upsamples: a target above the native rate keeps the native rate.
    Per-frame quantities (FK positions) resample with :func:`resample_index`'s index.
    """
    index, frame_time = resample_index(motion, target_fps)
    if index is None:
        return motion
    return Motion(motion.rotations[index], motion.translations[index], frame_time)
