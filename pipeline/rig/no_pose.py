"""Rigs whose rest pose is no pose, made exactly from any rig: the MotionBuilder / Vicon layout
(issue 17, item 6; ``palum-batch repose --rest none``).

What such exports look like (and several public research mocap datasets ship):

* a floor joint ``joint_Root`` is the BVH root, above the pelvis. It either stands still (the
  pelvis's own translation channels carry the whole path) or carries the ground path (the pelvis's
  translation is then relative to it);
* every joint has 6 channels, ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``;
* at rest every bone lies along its parent's local X axis (-X on the right side), so the OFFSETs
  read like a straight line and the pose exists only in the frames; each joint frame has whatever
  twist about its bone the exporter gave it.

:func:`no_pose_layout` rewrites a rig and its motion into that layout with the re-pose of
:mod:`pipeline.rig.repose` (global rest rotations ``A[j]``: each takes joint j's bone to its first child
onto +-X, then turns it about X by a random twist), so every global joint and End Site position is
unchanged in every frame: the original clip stays exact ground truth for the rewritten one.
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.joint_words import joint_side
from pipeline.rig.rename import ReposeError
from pipeline.rig.repose import axis_angle_matrix, repose, smallest_rotation
from pipeline.rig.skeleton import Motion, Skeleton

SIX_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
FLOOR_NAME = "joint_Root"


def line_rest_rotations(skeleton: Skeleton, rng: np.random.Generator | None = None,
                        max_twist: float = 180.0) -> dict[int, np.ndarray]:
    """Local rest rotations (for :func:`pipeline.rig.repose.repose`, keyed by joint index) that lay every
    bone along its parent's X axis (-X for joints named on the right side), each joint frame then
    turned about its bone by a random twist (uniform in [-max_twist, max_twist] degrees; none
    without ``rng``)."""
    rest = skeleton.rest_positions()
    children = skeleton.children()
    turn = np.broadcast_to(np.eye(3), (skeleton.num_joints, 3, 3)).copy()  # global rest rotations A[j]
    for j in range(skeleton.num_joints):
        sign = -1.0 if joint_side(skeleton.names[j]) == "right" else 1.0
        if children[j]:
            bone = rest[children[j][0]] - rest[j]
            norm = np.linalg.norm(bone)
            if norm > 1e-9:
                turn[j] = smallest_rotation(bone / norm, np.array([sign, 0.0, 0.0]))
        if rng is not None:
            turn[j] = axis_angle_matrix([1.0, 0.0, 0.0], rng.uniform(-max_twist, max_twist)) @ turn[j]
    return {j: (turn[skeleton.parents[j]].T if j else np.eye(3)) @ turn[j] for j in range(skeleton.num_joints)}


def with_floor_root(skeleton: Skeleton, motion: Motion, moving: bool, up: np.ndarray) -> tuple[Skeleton, Motion]:
    """A floor joint (:data:`FLOOR_NAME`, at the origin, no rotation) added above the root. Still:
    the old root's translation carries the whole path. Moving: the floor joint carries the path on
    the floor (the root's position less its height along ``up``) and the old root's translation is
    the rest. Global positions are unchanged either way."""
    if skeleton.names[0] == FLOOR_NAME:
        raise ReposeError(f"the rig already has a floor joint {FLOOR_NAME!r} at its root")
    up = np.asarray(up, dtype=np.float64)
    names = [FLOOR_NAME] + list(skeleton.names)
    parents = np.concatenate([[-1], skeleton.parents + 1])
    parents[1] = 0
    offsets = np.concatenate([np.zeros((1, 3)), skeleton.offsets])
    channels = [SIX_CHANNELS] + list(skeleton.channels)
    end_sites = {j + 1: off.copy() for j, off in skeleton.end_sites.items()}
    frames = motion.num_frames
    rotations = np.concatenate([np.broadcast_to(np.eye(3), (frames, 1, 3, 3)), motion.rotations], axis=1)
    translations = np.concatenate([np.zeros((frames, 1, 3)), motion.translations], axis=1)
    if moving:
        root = motion.translations[:, 0]
        floor = root - (root @ up)[:, None] * up
        translations[:, 0] = floor
        translations[:, 1] = root - floor
    return (Skeleton(names, parents, offsets, channels, end_sites),
            Motion(rotations, translations, motion.frame_time))


def no_pose_layout(skeleton: Skeleton, motion: Motion, floor: str = "still", twist_seed: int | None = 0,
                   up: np.ndarray | None = None) -> tuple[Skeleton, Motion]:
    """``skeleton`` and ``motion`` in the MotionBuilder layout of the module docstring: a floor root
    (``floor`` "still" or "moving"; "none" adds none), 6 channels on every joint, every bone along
    its parent's X axis at rest, a random twist per joint (``twist_seed``; None: no twist). ``up``:
    the rig's up axis for the moving floor's path (default: found from the body, pipeline.rig.world).
    Every global joint and End Site position is unchanged."""
    if floor not in ("still", "moving", "none"):
        raise ReposeError(f"floor root must be 'still', 'moving' or 'none', got {floor!r}")
    rng = None if twist_seed is None else np.random.default_rng(twist_seed)
    lined, lined_motion = repose(skeleton, motion, line_rest_rotations(skeleton, rng))
    if floor != "none":
        if up is None:
            from pipeline.rig.world import body_frame

            up = body_frame(skeleton, motion.rotations, motion.translations).up
        lined, lined_motion = with_floor_root(lined, lined_motion, floor == "moving", up)
    lined.channels = [SIX_CHANNELS] * lined.num_joints  # the translations of joints without channels are their offsets
    return lined, lined_motion
