"""Per-frame features, rest-pose quantities and resampling (SPEC.md, "Features").

Root, 12-D: global position (3), 6D global rotation (6), velocity (3).
Other joints, 9-D: position relative to the root in world axes (3, from FK),
6D local rotation (6). Positions in BVH units; 6D is the first two columns of
the rotation matrix (docs/CONVENTIONS.md). Velocity is the per-frame position
difference; the first frame repeats the second's.
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.groups import body_part_groups
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.skeleton import Motion, Skeleton, forward_kinematics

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


def root_rest_height(skeleton: Skeleton, up: np.ndarray | None = None) -> float:
    """Height of the root above the lowest joint (or End Site) of the rest pose, along ``up``
    ((3,) unit vector of the rig's world; None: +Y, the Y-up convention, computed exactly as
    before there was a choice).

    The paper normalises root translation by the source's and de-normalises by
    the target's; this is that scale, in BVH units. :meth:`pipeline.rig.character.Rig.from_skeletons`
    passes the up axis found from the body (:func:`pipeline.rig.world.body_frame`)."""
    rest = skeleton.rest_positions()
    tips = [rest[j] + off for j, off in skeleton.end_sites.items()]
    if up is None:
        lowest = min(np.min(rest[:, 1]), min((t[1] for t in tips), default=np.inf))
    else:
        up = np.asarray(up, dtype=np.float64)
        lowest = min(float(np.min(rest @ up)), min((float(t @ up) for t in tips), default=np.inf))
    height = float(-lowest)
    if not height > 0:
        raise ValueError("rest pose has no joint below the root along its up axis "
                         f"({'+Y' if up is None else np.round(up, 3).tolist()})")
    return height


def chain_height(parents, offsets, groups, end_sites=None) -> float:
    """SAN's ``get_height`` on plain arrays: rest bone lengths from the head group's deepest
    joint down to the root plus from the root to the left leg group's deepest joint (ties:
    the lower index); an End Site (``end_sites``: joint -> offset) at the end of either chain
    counts as its last bone. parents (J,), offsets (J, 3), groups in GROUP_NAMES order."""
    parents = [int(p) for p in parents]
    depth = [0] * len(parents)
    for j in range(1, len(parents)):  # parents come before children
        depth[j] = depth[parents[j]] + 1
    end_sites = end_sites or {}
    total = 0.0
    for group in (groups[5], groups[1]):  # head, left leg
        tip = max(group, key=lambda j: (depth[j], -j))
        length, j = 0.0, tip
        while parents[j] >= 0:
            length += float(np.linalg.norm(offsets[j]))
            j = parents[j]
        total += length
        if tip in end_sites:
            total += float(np.linalg.norm(end_sites[tip]))
    return total


def skeleton_height(skeleton: Skeleton, groups: list[list[int]] | None = None) -> float:
    """SAN's ``get_height`` (:func:`chain_height`) of a skeleton, its End Sites included."""
    groups = groups or body_part_groups(skeleton)
    return chain_height(skeleton.parents, skeleton.offsets, groups, skeleton.end_sites)


def resample_index(motion: Motion, target_fps: float | None) -> tuple[np.ndarray | None, float]:
    """(source frame of each output frame, output frame time) of :func:`resample`; the index is
    None when the native rate is kept."""
    return frame_index(motion.num_frames, motion.frame_time, target_fps)


def frame_index(frames: int, frame_time: float, target_fps: float | None) -> tuple[np.ndarray | None, float]:
    """:func:`resample_index` of a clip of ``frames`` frames ``frame_time`` seconds apart (for
    per-frame arrays that are no Motion, e.g. FK positions read from another tool's file)."""
    fps = 1.0 / frame_time
    if not target_fps or target_fps >= fps * 0.999:
        return None, frame_time
    ratio = fps / target_fps
    if abs(ratio - round(ratio)) < 1e-3:
        step = int(round(ratio))
        return np.arange(0, frames, step), frame_time * step
    count = max(1, int(np.floor((frames - 1) / ratio)) + 1)
    index = np.minimum(np.round(np.arange(count) * ratio).astype(np.int64), frames - 1)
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
