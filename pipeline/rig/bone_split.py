"""SAN-style joint splitting (SPEC.md, "SAN-style joint split").

SAN (Aberman et al. 2020) made its ``_m`` characters by inserting a
``<name>_split`` child under Spine1, LeftShoulder and RightShoulder: the joint
keeps its rotation and half of its offset, the new child gets the identity
rotation and the other half, and the joint's children hang from the new
child. The three spine offsets Spine1, Spine1_split, Spine2 are then each set
to a third of (offset[Spine1] + offset[Spine2]). SAN's ``_m`` rigs also carry
``HeadTop_End``, ``LeftToe_End`` and ``RightToe_End`` as joints and list the
torso before the legs; :func:`san_split` reproduces all of it, so splitting a
22-joint Mixamo character gives the 28-joint ``_m`` layout joint for joint.

:func:`split_bone` is the general operation for any named joint.
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.groups import group_sort_key
from pipeline.rig.skeleton import Motion, Skeleton, strip_namespace

SAN_SPLIT_JOINTS = ("Spine1", "LeftShoulder", "RightShoulder")
# (end joint to add, the joint it hangs from); its offset is that joint's End Site
# when it has one, else zero (the rig has no information about where the tip is).
SAN_END_JOINTS = (("HeadTop_End", "Head"), ("LeftToe_End", "LeftToeBase"), ("RightToe_End", "RightToeBase"))
_ROTATION_ONLY = ("Xrotation", "Yrotation", "Zrotation")


def _namespace_of(name: str) -> str:
    return name[: len(name) - len(strip_namespace(name))]


def insert_child(skeleton: Skeleton, motion: Motion | None, parent: int, name: str,
                 offset: np.ndarray, adopt_children: bool) -> tuple[Skeleton, Motion | None, int]:
    """Insert a joint with identity rotation under ``parent``, right after it in
    the joint order. With ``adopt_children`` it takes over the parent's children.
    Returns (skeleton, motion, index of the new joint)."""
    new = parent + 1
    old_to_new = np.array([j if j <= parent else j + 1 for j in range(skeleton.num_joints)])
    parents = [int(old_to_new[p]) if p >= 0 else -1 for p in skeleton.parents]
    if adopt_children:
        parents = [new if p == parent else p for p in parents]
    parents.insert(new, parent)
    names = list(skeleton.names)
    names.insert(new, name)
    offsets = np.insert(skeleton.offsets, new, offset, axis=0)
    channels = list(skeleton.channels)
    channels.insert(new, _ROTATION_ONLY)
    end_sites = {int(old_to_new[j]): v for j, v in skeleton.end_sites.items()}
    if adopt_children and new - 1 in end_sites:
        end_sites[new] = end_sites.pop(new - 1)
    out = Skeleton(names, np.array(parents), offsets, channels, end_sites)
    if motion is None:
        return out, None, new
    rot = np.insert(motion.rotations, new, np.eye(3), axis=1)
    trans = np.insert(motion.translations, new, offset, axis=1)
    return out, Motion(rot, trans, motion.frame_time), new


def split_bone(skeleton: Skeleton, motion: Motion | None, joint_name: str, suffix: str = "_split"):
    """Split joint ``joint_name`` (stripped name) SAN's way: it keeps its rotation
    and half its offset, a new child ``<name><suffix>`` with identity rotation
    takes the other half and the joint's children."""
    j = skeleton.index(joint_name)
    half = skeleton.offsets[j] / 2
    skeleton = skeleton.copy()
    skeleton.offsets[j] = half
    if motion is not None:
        motion = motion.copy()
        if not skeleton.has_position_channels(j):
            motion.translations[:, j] = half
    return insert_child(skeleton, motion, j, skeleton.names[j] + suffix, half, adopt_children=True)[:2]


def reorder_joints(skeleton: Skeleton, motion: Motion | None, child_rank: np.ndarray):
    """Depth-first order with each joint's children sorted by ``child_rank``
    (stable). Returns (skeleton, motion, permutation new -> old)."""
    children = skeleton.children()
    order: list[int] = []
    todo = [0]
    while todo:
        j = todo.pop()
        order.append(j)
        kids = sorted(children[j], key=lambda c: (child_rank[c], c))
        todo.extend(reversed(kids))
    perm = np.array(order)
    old_to_new = np.empty_like(perm)
    old_to_new[perm] = np.arange(len(perm))
    parents = [int(old_to_new[skeleton.parents[j]]) if skeleton.parents[j] >= 0 else -1 for j in perm]
    out = Skeleton([skeleton.names[j] for j in perm], np.array(parents), skeleton.offsets[perm],
                   [skeleton.channels[j] for j in perm],
                   {int(old_to_new[j]): v for j, v in skeleton.end_sites.items()})
    if motion is None:
        return out, None, perm
    return out, Motion(motion.rotations[:, perm], motion.translations[:, perm], motion.frame_time), perm


def can_san_split(skeleton: Skeleton) -> bool:
    """True for an unsplit Mixamo-style rig (has Spine1 and both shoulders, no ``*_split``)."""
    names = skeleton.stripped_names
    return all(n in names for n in SAN_SPLIT_JOINTS) and not any(n.endswith("_split") for n in names)


def san_split(skeleton: Skeleton, motion: Motion | None):
    """SAN's ``_m`` variant of a (policy-reduced) Mixamo skeleton and its motion."""
    if not can_san_split(skeleton):
        raise ValueError(
            "SAN split needs joints Spine1, LeftShoulder and RightShoulder and no existing *_split joints; "
            f"got {', '.join(skeleton.stripped_names)}"
        )
    names = skeleton.stripped_names
    spine1 = skeleton.index("Spine1")
    spine2_candidates = [c for c in skeleton.children()[spine1]]
    if len(spine2_candidates) != 1:
        raise ValueError(f"SAN split expects Spine1 to have one child, it has {len(spine2_candidates)}")
    spine_sum = skeleton.offsets[spine1] + skeleton.offsets[spine2_candidates[0]]
    spine2_name = names[spine2_candidates[0]]

    # End joints first (identity rotation, End Site offset or zero).
    for end_name, parent_name in SAN_END_JOINTS:
        if end_name in skeleton.stripped_names or parent_name not in skeleton.stripped_names:
            continue
        parent = skeleton.index(parent_name)
        offset = skeleton.end_sites.get(parent, np.zeros(3))
        skeleton = skeleton.copy()
        skeleton.end_sites.pop(parent, None)
        skeleton, motion, new = insert_child(
            skeleton, motion, parent, _namespace_of(skeleton.names[parent]) + end_name, offset, adopt_children=False)
        skeleton.end_sites[new] = np.zeros(3)
    for joint in SAN_SPLIT_JOINTS:
        skeleton, motion = split_bone(skeleton, motion, joint)
    third = spine_sum / 3
    skeleton = skeleton.copy()
    for name in ("Spine1", "Spine1_split", spine2_name):
        j = skeleton.index(name)
        skeleton.offsets[j] = third
        if motion is not None and not skeleton.has_position_channels(j):
            motion.translations[:, j] = third
    skeleton, motion, _ = reorder_joints(skeleton, motion, group_sort_key(skeleton))
    return skeleton, motion

