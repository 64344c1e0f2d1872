"""The per-rig half of ingest's work on one file, done once per rig and policy.

A library's clips share a few rigs, so what depends only on the rig and the joint policy (the
joints a policy keeps and their ancestors, the reduced skeleton, its body-part groups, the
skeleton row, and where each kept joint's values are in the frame table) is computed once, by
the same functions as before, and kept in a small cache (:func:`rig_plan`) keyed on the whole
skeleton (names, parents, offsets, channels, End Sites) and the policy.

:func:`kept_motion` then turns one file's (F, C) channel values into the kept joints' Motion at
the source rate, the same numbers :func:`pipeline.bvh.read.motion_of_joints` followed by
:func:`pipeline.rig.policy.reduce_motion` give (Euler angles in degrees, in channel order: a
``Zrotation Xrotation Yrotation`` joint has local rotation ``Rz @ Rx @ Ry``; a removed joint's
rotation composed into its kept children), without building the motion of the joints the policy
removes. :func:`policy_fk_error` is :func:`pipeline.rig.policy.removal_fk_error` of that motion.
Every float is produced by the same numpy operation on the same operands as before, so every
value is bit for bit the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.rig import rotations
from pipeline.bvh.read import channel_layout, motion_of_joints
from pipeline.rig.groups import body_part_groups
from pipeline.rig.policy import (
    TURNED, apply_policy, below_removed, reduce_skeleton, removal_fk_error, still_turned_offset, with_ancestors,
)
from pipeline.rig.skeleton import Motion, Skeleton, fk_positions
from pipeline.rig.world import NoPoseError

_PLANS: dict = {}  # (policy, skeleton key) -> RigPlan
_PLANS_KEPT = 32


@dataclass(frozen=True)
class RigPlan:
    """What ingest needs of one rig under one policy. Indices: ``needed`` (sorted) into the file's
    skeleton; ``kept_sub`` into ``sub_skel`` (the skeleton of ``needed``); ``kept_index`` into the
    file's skeleton. ``row``: the skeleton row's fields after its five per-file ones (None for a rig
    whose rest pose is no pose: its row takes a bind pose from each file's frames, pipeline.rig.bind)."""
    needed: np.ndarray
    sub_skel: Skeleton
    kept_skel: Skeleton
    kept_sub: np.ndarray
    kept_index: np.ndarray
    groups: list
    row: dict
    rot_joints: tuple     # the kept joints (sub indices) then the removed ones that a chain composes
    rot_groups: tuple     # ((Euler order, positions in rot_joints (Rg,), value columns (Rg, 3)), ...)
    full_rotations: bool  # one group, all of rot_joints in order: its matrices are the rotations
    pos_kept: np.ndarray  # kept positions with position channels
    pos_cols: np.ndarray  # (len(pos_kept), 3) their X/Y/Z value columns
    pos_delta: np.ndarray  # (len(pos_kept), 3) reduced offset - own offset (removed ancestors' offsets)
    first_columns: np.ndarray  # each joint of the file's skeleton: its first column in the (F, C) values
    chains: tuple         # ((kept position, (removed sub index, ...) nearest first), ...)
    error_needed: np.ndarray    # sub indices of the kept joints below a removed joint, and their ancestors
    error_parents: np.ndarray   # parents within error_needed
    error_before: np.ndarray    # positions in error_needed of the compared kept joints
    error_after: np.ndarray     # their kept positions
    # A floor root dropped above the pelvis (pipeline.rig.world.floor_joints): the new root's removed
    # ancestors, nearest first, as (sub index, X/Y/Z value columns or None, rest offset (3,)), and its
    # own position columns (or None). Empty for every rig whose root is its pelvis.
    root_chain: tuple = ()
    root_columns: np.ndarray | None = None


def skeleton_key(skeleton: Skeleton) -> tuple:
    """Everything of a skeleton that the plan depends on, exactly (offsets as their bytes)."""
    return (tuple(skeleton.names), skeleton.parents.tobytes(), skeleton.offsets.tobytes(),
            tuple(skeleton.channels),
            tuple((j, np.asarray(v, dtype=np.float64).tobytes()) for j, v in sorted(skeleton.end_sites.items())))


def rig_plan(skeleton: Skeleton, needed: np.ndarray, policy, skeleton_row, groups_of=body_part_groups) -> RigPlan:
    """The plan of ``skeleton`` under ``policy`` (``needed``: the joints the policy keeps and their
    ancestors, as ingest selected them before the frames were read); cached per rig, policy and the
    two functions that make the skeleton row (``skeleton_row``, ``groups_of``: ingest passes its own).
    Raises what :func:`pipeline.rig.policy.apply_policy`, ``groups_of`` and ``skeleton_row`` raise, in
    that order (nothing is cached then)."""
    try:
        key = (policy, skeleton_key(skeleton), skeleton_row, groups_of)
        hash(key)
    except TypeError:  # a policy built with lists: not cacheable
        key = None
    plan = _PLANS.get(key) if key is not None else None
    if plan is not None and np.array_equal(plan.needed, needed):
        return plan
    plan = _build(skeleton, np.asarray(needed, dtype=np.int64), policy, skeleton_row, groups_of)
    if key is not None:
        if len(_PLANS) >= _PLANS_KEPT:  # drop the oldest (tolerant of another thread doing so)
            _PLANS.pop(next(iter(_PLANS), None), None)
        _PLANS[key] = plan
    return plan


def _build(skeleton: Skeleton, needed: np.ndarray, policy, skeleton_row, groups_of) -> RigPlan:
    from pipeline.rig.world import without_floor_joints

    sub_skel = skeleton.subset(needed)
    kept_skel, _, kept_sub = apply_policy(sub_skel, None, policy)
    body = without_floor_joints(sub_skel, kept_sub, kept_skel)
    if len(body) < len(kept_sub):  # the body's root is the pelvis: floor joints above it go, composed exactly
        kept_sub, kept_skel = body, reduce_skeleton(sub_skel, body)
    kept_index = needed[kept_sub]
    groups = groups_of(kept_skel)
    try:
        row = skeleton_row("", "", "", "", "", kept_skel, kept_index, skeleton, groups)
        row = {k: v for k, v in row.items()
               if k not in ("character", "variant", "base_character", "source_path", "source_sha256")}
    except NoPoseError:  # the rest pose is no pose: each file's row needs its frames (pipeline.rig.bind)
        row = None

    first = np.cumsum([0] + [len(c) for c in skeleton.channels[:-1]]).astype(np.int64)
    kept_list = [int(j) for j in kept_sub]
    kept_set = set(kept_list)

    def columns(sub_joints):
        """((order, positions in sub_joints, value columns) per Euler order, in first-seen order)."""
        by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
        for k, j in enumerate(sub_joints):
            original = int(needed[j])
            order, rot_k, _ = channel_layout(skeleton.channels[original])
            if rot_k:
                members, cols = by_order.setdefault(order, ([], []))
                members.append(k)
                cols.append([int(first[original]) + c for c in rot_k])
        return tuple((order, np.array(m, dtype=np.int64), np.array(c, dtype=np.int64).reshape(-1, 3))
                     for order, (m, c) in by_order.items())

    pos_kept, pos_cols, pos_delta = [], [], []
    chains = []
    for k, j in enumerate(kept_list):
        original = int(needed[j])
        _, _, pos_k = channel_layout(skeleton.channels[original])
        if pos_k:
            pos_kept.append(k)
            pos_cols.append([int(first[original]) + c for c in pos_k])
            pos_delta.append(kept_skel.offsets[k] - sub_skel.offsets[j])
        chain, a = [], int(sub_skel.parents[j])
        while a >= 0 and a not in kept_set:
            chain.append(a)
            a = int(sub_skel.parents[a])
        if chain:
            chains.append((k, tuple(chain)))
    # One Euler conversion for the kept joints and the removed ones between them (elementwise, so
    # the same numbers as a conversion of each alone).
    root_chain, root_columns = (), None
    if kept_list[0] != 0:
        def value_columns(sub_index):
            _, _, pos_k = channel_layout(sub_skel.channels[sub_index])
            first_column = int(first[int(needed[sub_index])])
            return np.array([first_column + c for c in pos_k], dtype=np.int64) if pos_k else None

        root_columns = value_columns(kept_list[0])
        root_chain = tuple((a, value_columns(a), sub_skel.offsets[a].copy()) for a in dict(chains)[0])
    rot_joints = tuple(kept_list + sorted({a for _, chain in chains for a in chain}))
    rot_groups = columns(rot_joints)
    full_rotations = len(rot_groups) == 1 and np.array_equal(rot_groups[0][1], np.arange(len(rot_joints)))

    # The kept joints below a removed joint, and their ancestors: the FK before the removal.
    under = below_removed(sub_skel, kept_set)
    below = [k for k, j in enumerate(kept_list) if under[j]]
    error_needed = with_ancestors(sub_skel, [kept_list[k] for k in below])
    position = {int(j): i for i, j in enumerate(error_needed)}
    error_parents = (sub_skel.subset(error_needed).parents.astype(np.int64) if len(error_needed)
                     else np.zeros(0, dtype=np.int64))  # no kept joint below a removed one
    return RigPlan(
        needed=needed, sub_skel=sub_skel, kept_skel=kept_skel, kept_sub=kept_sub, kept_index=kept_index,
        groups=groups, row=row, rot_joints=rot_joints, rot_groups=rot_groups, full_rotations=bool(full_rotations),
        pos_kept=np.array(pos_kept, dtype=np.int64), pos_cols=np.array(pos_cols, dtype=np.int64).reshape(-1, 3),
        pos_delta=np.array(pos_delta, dtype=np.float64).reshape(-1, 3), first_columns=first, chains=tuple(chains),
        error_needed=error_needed, error_parents=error_parents,
        error_before=np.array([position[kept_list[k]] for k in below], dtype=np.int64),
        error_after=np.array(below, dtype=np.int64), root_chain=root_chain, root_columns=root_columns)


def skeleton_row_of(plan: RigPlan, character: str, variant: str, base: str, source_path: str, sha: str) -> dict:
    """The skeleton row of a file of ``plan``'s rig: its own lists (copies of the plan's)."""
    row = {"character": character, "variant": variant, "base_character": base, "source_path": source_path,
           "source_sha256": sha}
    for k, v in plan.row.items():
        row[k] = [list(g) for g in v] if k == "groups" else list(v) if isinstance(v, list) else v
    return row


@dataclass
class KeptMotion:
    """The kept joints' Motion at the source rate, and what :func:`policy_fk_error` needs of the
    motion before the removal (None when no kept joint is below a removed one)."""
    motion: Motion
    before_rotations: np.ndarray | None  # (F, len(error_needed), 3, 3) local, before composing
    before_translations: np.ndarray | None
    # kept position -> exact offset below still, turned removed joints (pipeline.rig.policy.still_turns):
    # the file's kept skeleton takes these offsets (:meth:`kept_skeleton`); empty for most rigs
    turns: dict | None = None

    def kept_skeleton(self, plan: RigPlan) -> Skeleton:
        """The plan's kept skeleton with this file's exact offsets (the plan's own when there are none)."""
        if not self.turns:
            return plan.kept_skel
        skeleton = plan.kept_skel.copy()
        for k, offset in self.turns.items():
            skeleton.offsets[k] = offset
        return skeleton


def kept_motion(plan: RigPlan, values: np.ndarray, frame_time: float) -> KeptMotion:
    """The kept joints' Motion from the file's (F, C) channel values (Euler angles in degrees, in
    channel order): what ``reduce_motion(sub_skel, motion_of_joints(...), kept_sub, kept_skel)``
    gives, value for value, converting only the kept joints and the removed joints between them."""
    num_frames = values.shape[0]
    kept_count = plan.kept_skel.num_joints
    removed = {}  # removed sub index -> (F, 3, 3) local rotation (those with rotation channels)
    if plan.full_rotations:
        order, _, cols = plan.rot_groups[0]
        matrices = rotations.euler_to_matrix(values[:, cols], order)
        rot = matrices[:, :kept_count]
        for i in range(kept_count, len(plan.rot_joints)):
            removed[plan.rot_joints[i]] = matrices[:, i]
    else:
        rot = rotations.identity((num_frames, kept_count))
        for order, members, cols in plan.rot_groups:
            matrices = rotations.euler_to_matrix(values[:, cols], order)
            kept = members < kept_count
            rot[:, members[kept]] = matrices[:, kept]
            for i in np.flatnonzero(~kept):
                removed[plan.rot_joints[members[i]]] = matrices[:, i]
    trans = np.broadcast_to(plan.kept_skel.offsets, (num_frames, kept_count, 3)).copy()
    if len(plan.pos_kept):
        trans[:, plan.pos_kept] = values[:, plan.pos_cols] + plan.pos_delta
    if plan.root_chain:  # the pelvis under dropped floor joints: P = P_a + R_a @ (... t), nearest first
        own = (values[:, plan.root_columns] if plan.root_columns is not None
               else np.broadcast_to(plan.sub_skel.offsets[plan.kept_sub[0]], (num_frames, 3)))
        placed = np.array(own, dtype=np.float64)
        for a, columns, offset in plan.root_chain:
            turn = removed.get(a)
            if turn is not None:
                placed = np.einsum("fab,fb->fa", turn, placed)
            placed = placed + (values[:, columns] if columns is not None else offset)
        trans[:, 0] = placed
    turns = _still_turns(plan, values, removed, trans) if plan.chains else {}
    before_rot = before_trans = None
    if plan.chains:
        identity = rotations.identity((num_frames,))  # a removed joint without rotation channels
        before_rot, before_trans = _before(plan, values, rot, removed, identity)
        for k, chain in plan.chains:  # nearest first: L' = L_far @ ... @ L_near @ L_j
            for a in chain:
                rot[:, k] = removed.get(a, identity) @ rot[:, k]
    return KeptMotion(Motion(rot, trans, float(frame_time)), before_rot, before_trans, turns)


def _still_turns(plan: RigPlan, values: np.ndarray, removed: dict, trans: np.ndarray) -> dict[int, np.ndarray]:
    """:func:`pipeline.rig.policy.still_turns` of the file: kept position -> exact offset for each kept
    joint (not the root) below still, turned removed joints; ``trans`` gets those offsets."""
    out = {}
    for k, chain in plan.chains:
        if k == 0 or not any(a in removed and np.abs(removed[a] - np.eye(3)).max() > TURNED for a in chain):
            continue
        j = int(plan.kept_sub[k])
        chain_values = [(removed.get(a, rotations.identity((len(values),))), _translation(plan, values, a))
                        for a in chain]
        offset = still_turned_offset(_translation(plan, values, j), chain_values)
        if offset is not None:
            out[k] = offset
            trans[:, k] = offset
    return out


def _translation(plan: RigPlan, values: np.ndarray, sub_index: int) -> np.ndarray:
    """(F, 3) a joint's own translation: its position channels' values, else its rest offset."""
    _, _, pos_k = channel_layout(plan.sub_skel.channels[sub_index])
    if not pos_k:
        return np.broadcast_to(plan.sub_skel.offsets[sub_index], (len(values), 3))
    first = int(plan.first_columns[int(plan.needed[sub_index])])
    return values[:, [first + c for c in pos_k]]


def _before(plan: RigPlan, values: np.ndarray, rot: np.ndarray, removed: dict, identity: np.ndarray):
    """Local rotations and translations of ``plan.error_needed`` before the removal (the kept
    joints' rotations not yet composed): ``motion_of_joints``'s values of those joints."""
    num_frames = values.shape[0]
    sub = plan.sub_skel
    kept_position = {int(j): k for k, j in enumerate(plan.kept_sub)}
    count = len(plan.error_needed)
    before_rot = np.empty((num_frames, count, 3, 3))
    before_trans = np.broadcast_to(sub.offsets[plan.error_needed], (num_frames, count, 3)).copy()
    for i, j in enumerate(int(j) for j in plan.error_needed):
        before_rot[:, i] = rot[:, kept_position[j]] if j in kept_position else removed.get(j, identity)
        _, _, pos_k = channel_layout(sub.channels[j])
        if pos_k:
            first = int(plan.first_columns[int(plan.needed[j])])
            before_trans[:, i] = values[:, [first + c for c in pos_k]]
    return before_rot, before_trans


def policy_fk_error(plan: RigPlan, kept: KeptMotion, after: np.ndarray, skeleton: Skeleton,
                    values: np.ndarray) -> float:
    """:func:`pipeline.rig.policy.removal_fk_error` of the file: the largest distance (BVH units) between
    a kept joint's FK position before and after the removal, over all frames. ``after``: the kept
    motion's FK positions (F, K, 3) at the source rate; ``skeleton``, ``values``: the file's."""
    if not np.isfinite(after).all():  # the general computation, which gives NaN or inf its way
        motion = motion_of_joints(skeleton, values, kept.motion.frame_time, plan.needed)
        return removal_fk_error(plan.sub_skel, motion, plan.kept_sub, plan.kept_skel, kept.motion, after=after)
    if not len(plan.error_after):
        return 0.0
    before = fk_positions(plan.error_parents, kept.before_rotations, kept.before_translations)
    before = before[:, plan.error_before]
    return float(np.abs(before - after[:, plan.error_after]).max()) if before.size else 0.0
