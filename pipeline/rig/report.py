"""What the ``auto`` joint policy makes of one rig: the report of ``palum-batch rig`` (issue 9, item 2)."""

from __future__ import annotations

import numpy as np

from pipeline.rig.features import skeleton_height
from pipeline.rig.groups import GroupingError, name_groups
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.rig.policy import reduce, reduce_skeleton
from pipeline.rig.character import Rig, rest_root_height, stands_at_rest
from pipeline.rig.roles import find_roles
from pipeline.rig.skeleton import Motion, Skeleton
from pipeline.rig.world import BodyFrameError, body_frame, without_floor_joints


def world_report(skeleton: Skeleton, motion: Motion | None = None) -> dict:
    """The rig's world convention (:func:`pipeline.rig.world.body_frame`: up, forward and left axes, the
    rest-pose verdict, where each came from), or ``{"error": ...}`` saying why it cannot be told."""
    try:
        frame = body_frame(skeleton, None if motion is None else motion.rotations,
                           None if motion is None else motion.translations)
    except BodyFrameError as error:
        return {"error": str(error)}
    return frame.describe()


def describe_rig_by_names(skeleton: Skeleton, motion: Motion | None, role_error: str) -> dict:
    """What retargeting makes of a rig whose roles cannot all be found (no clavicles, no toes, a
    single spine joint): a ``--to FILE.bvh`` target falls back on a joint policy that keeps joints by
    name (the built-in ``mixamo``, else ``cmu``) and groups them by names; the report has the same
    keys as :func:`describe_rig`, no roles, and ``notes`` with the missing roles. Raises the first
    policy's error (a :class:`pipeline.rig.policy.PolicyError` or :class:`GroupingError`) when neither
    reads it."""
    from pipeline.rig.groups import body_part_groups
    from pipeline.rig.policy import PolicyError, apply_policy, load_policy

    first_error = None
    for name in ("mixamo", "cmu"):
        try:
            kept_skeleton, kept_motion, kept = apply_policy(skeleton, motion, load_policy(name))
            groups = body_part_groups(kept_skeleton)
            break
        except (PolicyError, GroupingError, ValueError) as error:
            first_error = first_error or error
    else:
        raise first_error
    member: dict[int, list[str]] = {}
    for group_name, group in zip(GROUP_NAMES, groups):
        for k in group:
            member.setdefault(int(kept[k]), []).append(group_name)
    position = {int(j): k for k, j in enumerate(kept)}
    joints = []
    for j, joint in enumerate(skeleton.names):
        parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else None
        joints.append({"index": j, "name": joint, "parent": parent, "role": None, "kept": j in position,
                       "groups": member.get(j, []), "between": j in position,
                       "dropped": None if j in position else f"not kept by the {name} policy's names"})
    try:
        root_height, height_error = Rig.from_skeletons("rig", kept_skeleton, kept, skeleton, groups,
                                                       motion=kept_motion).root_height, None
    except ValueError as error:
        root_height, height_error = None, str(error)
    return {
        "root": skeleton.names[0], "joints": skeleton.num_joints, "kept": len(kept), "roles": {},
        "joint_table": joints, "san_height": skeleton_height(kept_skeleton, groups), "root_rest_height": root_height,
        "height_error": height_error, "name_grouping": {"ok": True, "agrees": True, "error": None},
        "world": world_report(skeleton, motion), "policy": name,
        "notes": [f"roles not found, so a --to target reads this rig with the {name} policy's names and "
                  f"groups, as listed: {role_error.split(' To use this rig anyway')[0]}"],
    }


def describe_rig(skeleton: Skeleton, motion: Motion | None = None) -> dict:
    """What the ``auto`` policy makes of ``skeleton``: per joint its role, its body-part groups (kept
    joints; shared joints are in several) or why it is dropped; the heights of the kept rig (BVH
    units: SAN's height, :func:`pipeline.rig.features.skeleton_height`, and the root's rest height
    above the lowest joint along the rig's up axis, :func:`pipeline.rig.character.rest_root_height`, both as
    ingest records them); the world convention (:func:`world_report`, from ``motion``'s frames where
    the rest pose is no pose);
    and whether grouping by names alone (:func:`pipeline.rig.groups.name_groups`; where it fails,
    :func:`pipeline.rig.groups.body_part_groups`, which ingest and retarget use, takes the roles' groups)
    finds the same groups. Raises :class:`pipeline.rig.roles.RoleError` naming missing roles."""
    found = find_roles(skeleton)
    role_of = found.role_of()
    groups = found.groups(skeleton)
    kept = np.array(found.kept, dtype=np.int64)
    dropped = dict(found.dropped)
    body = without_floor_joints(skeleton, kept)
    if len(body) < len(kept):  # as ingest and retarget keep the rig: the body's root is the pelvis
        for j in kept[:len(kept) - len(body)]:
            dropped[int(j)] = "a floor joint above the pelvis: the body's root, path and heights are the pelvis's"
        kept = body
        groups = [[j for j in group if j in set(kept.tolist())] for group in groups]
    member: dict[int, list[str]] = {}
    for name, group in zip(GROUP_NAMES, groups):
        for j in group:
            member.setdefault(j, []).append(name)
    reduced = reduce_skeleton(skeleton, kept)
    position = {int(j): k for k, j in enumerate(kept)}
    reduced_groups = [[position[j] for j in group] for group in groups]
    joints = []
    for j, name in enumerate(skeleton.names):
        parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else None
        entry = {"index": j, "name": name, "parent": parent, "role": role_of.get(j),
                 "kept": j in position, "groups": member.get(j, []), "dropped": dropped.get(j)}
        entry["between"] = entry["kept"] and entry["role"] is None  # kept: it lies between role joints
        joints.append(entry)
    try:
        by_names = name_groups(reduced)
        name_grouping = {"ok": True, "agrees": [sorted(g) for g in by_names] == reduced_groups, "error": None}
    except GroupingError as error:
        name_grouping = {"ok": False, "agrees": False, "error": str(error)}
    try:
        if motion is not None and not stands_at_rest(reduced):  # the bind pose from the frames, as ingest
            from pipeline.rig.bind import bind_rotations, bound_skeleton

            reduced, reduced_motion = reduce(skeleton, motion, kept)
            bind = bind_rotations(reduced, reduced_motion.rotations, reduced_motion.translations)
            root_height = rest_root_height(bound_skeleton(reduced, bind))
        else:
            root_height = rest_root_height(reduced)
    except ValueError as error:
        root_height, height_error = None, str(error)
    else:
        height_error = None
    return {
        "root": skeleton.names[0], "joints": skeleton.num_joints, "kept": len(kept),
        "roles": {role: skeleton.names[j] for role, j in found.roles.items()},
        "joint_table": joints,
        "san_height": skeleton_height(reduced, reduced_groups), "root_rest_height": root_height,
        "height_error": height_error, "name_grouping": name_grouping, "world": world_report(skeleton, motion),
        "policy": "auto", "notes": [],
    }
