"""Foot locking: a retargeted foot stays where it was planted.

A post-process on a retargeted clip (root trajectory + local rotations of the
target); the root is never moved, only the legs bend. Conventions: Y up,
positions in BVH units of the target, rotations as 3x3 matrices or the 6D
layout of :mod:`pipeline.rig.rotations` (first two columns).

1. Contacts come from the SOURCE clip, with the evaluation's own rule
   (:func:`palum.evaluate.metrics.foot_contacts`: a foot joint near its lowest height
   and slower than ``contact_speed`` source heights per second). The source's
   foot joints are matched to the target's leg by leg, in chain order
   (ankle, toe, toe end), so rigs with more or fewer toe joints still match.
2. Each run of contact frames of a target foot joint gets one lock point: the
   mean of that joint's predicted positions over the run.
3. The leg chain above the joint (leg root .. the joint's parent) bends so
   the joint reaches its lock point: exactly (two-bone IK) for an ankle
   under a knee and a hip, by cyclic coordinate descent (CCD) otherwise. The
   ankle's lock keeps the foot's predicted global orientation (the toes ride
   along); a toe that is planted while the ankle is not may turn the foot
   about the ankle (the heel lifts). The goal slides linearly between the
   predicted position and the lock point over ``blend`` frames either side
   of a run, so nothing pops.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.rig.policy import with_ancestors
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton, forward_kinematics

from palum.evaluate.metrics import foot_contacts, foot_joints
from palum.evaluate.options import EvalOptions

LEG_GROUPS = ("left_leg", "right_leg")


@dataclass(frozen=True)
class FootLockOptions:
    """blend: frames over which a lock fades in before a contact run and out after it.
    iterations: CCD passes over a leg chain that is not hip-knee-ankle (those are solved exactly).
    min_run: shorter contact runs are ignored."""

    blend: int = 2
    iterations: int = 6
    min_run: int = 2


def leg_feet(names: Sequence[str], parents: np.ndarray, groups: Sequence[Sequence[int]]) -> list[list[int]]:
    """[left, right]: each leg's foot joints (the evaluation's :func:`palum.evaluate.metrics.foot_joints`), in
    chain order (ankle first)."""
    feet = set(foot_joints(names, parents, groups))
    return [sorted(j for j in groups[GROUP_NAMES.index(g)] if j in feet) for g in LEG_GROUPS]


def match_feet(source_legs: Sequence[Sequence[int]], target_legs: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """(target joint, source joint) pairs, leg by leg: the i-th of n target foot joints takes the
    source joint at the same relative place in its leg's chain."""
    pairs = []
    for source, target in zip(source_legs, target_legs):
        if not source:
            continue
        for i, joint in enumerate(target):
            k = int(i * (len(source) - 1) / max(len(target) - 1, 1) + 0.5)  # halves round up
            pairs.append((joint, source[k]))
    return pairs


def contact_runs(contact: np.ndarray, min_run: int = 1) -> list[tuple[int, int]]:
    """[start, stop) frame ranges where the (F,) bool ``contact`` is True, at least ``min_run`` long."""
    padded = np.concatenate([[False], np.asarray(contact, dtype=bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_run]


def lock_targets(positions: np.ndarray, contact: np.ndarray, blend: int, min_run: int) -> tuple[np.ndarray, np.ndarray]:
    """(weight (F,), goal (F, 3)) of one joint. Each contact run's lock point is the run's mean
    position; the goal is the lock point on the run's frames and slides linearly back to the
    predicted position over ``blend`` frames either side (weight 1 -> 0; the nearer run where two
    fades meet). ``positions`` (F, 3) the joint's predicted positions, ``contact`` (F,) bool."""
    frames = len(positions)
    weight = np.zeros(frames)
    point = np.zeros((frames, 3))
    distance = np.full(frames, np.inf)  # frames to the run that set this frame's lock point
    for start, stop in contact_runs(contact, min_run):
        lo, hi = max(0, start - blend), min(frames, stop + blend)
        index = np.arange(lo, hi)
        gap = np.maximum(np.maximum(start - index, index - (stop - 1)), 0)  # 0 inside the run
        nearer = gap < distance[lo:hi]
        weight[lo:hi] = np.where(nearer, 1.0 - gap / (blend + 1), weight[lo:hi])
        point[lo:hi] = np.where(nearer[:, None], positions[start:stop].mean(axis=0), point[lo:hi])
        distance[lo:hi] = np.where(nearer, gap, distance[lo:hi])
    goal = weight[:, None] * point + (1.0 - weight[:, None]) * positions
    return weight, goal


def _axis_angle_matrices(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by ``angle`` (F,) radians about unit ``axis`` (F, 3), right-handed (Rodrigues)."""
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def rotation_towards(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations turning direction ``a`` towards ``b`` (both (F, 3)) by ``weight`` (F,) of
    the angle between them; identity where either vector is ~0 or they are parallel."""
    a_norm, b_norm = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (a_norm > 1e-9) & (b_norm > 1e-9)
    ua = a / np.where(ok, a_norm, 1.0)[:, None]
    ub = b / np.where(ok, b_norm, 1.0)[:, None]
    axis = np.cross(ua, ub)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.clip(np.sum(ua * ub, axis=-1), -1.0, 1.0)
    angle = np.arctan2(sin, cos) * np.where(ok & (sin > 1e-12), weight, 0.0)
    return _axis_angle_matrices(axis / np.where(sin > 1e-12, sin, 1.0)[:, None], angle)


def _turn_joint(local: np.ndarray, rotations: np.ndarray, parents: np.ndarray, joint: int, turn: np.ndarray) -> None:
    """Pre-multiply ``joint``'s global rotation by ``turn`` (F, 3, 3), in place in ``local``: with P its
    parent's global rotation, local' = P^T @ turn @ P @ local."""
    parent = rotations[:, int(parents[joint])]
    local[:, joint] = np.swapaxes(parent, -1, -2) @ turn @ parent @ local[:, joint]


def _two_bone(parents: np.ndarray, local: np.ndarray, translations: np.ndarray, joint: int, knee: int, hip: int,
              goal: np.ndarray) -> None:
    """Analytic two-bone IK, in place in ``local``: bend the knee until hip-to-``joint`` has the
    goal's distance (law of cosines, clamped to what the bones reach), then swing the hip onto the
    goal. A straight leg has no bend plane of its own: it bends about the axis the clip's bent
    frames use, taken in the thigh's frame (the knee is a hinge)."""
    positions, rotations = forward_kinematics(parents, local, translations)
    a, b, c = positions[:, hip], positions[:, knee], positions[:, joint]
    thigh, shin = np.linalg.norm(b - a, axis=-1), np.linalg.norm(c - b, axis=-1)
    reach = np.clip(np.linalg.norm(goal - a, axis=-1), np.abs(thigh - shin) + 1e-6, thigh + shin - 1e-6)
    u, v = a - b, c - b
    now = np.arccos(np.clip(np.sum(u * v, -1) / np.maximum(thigh * shin, 1e-12), -1.0, 1.0))
    want = np.arccos(np.clip((thigh ** 2 + shin ** 2 - reach ** 2) / np.maximum(2 * thigh * shin, 1e-12), -1.0, 1.0))
    axis = np.cross(v, u)
    sin = np.linalg.norm(axis, axis=-1)
    bent = sin > 1e-3 * np.maximum(thigh * shin, 1e-12)
    frame = rotations[:, hip]
    in_thigh = np.einsum("fji,fj->fi", frame, axis / np.where(bent, sin, 1.0)[:, None])[bent]
    hinge = in_thigh.sum(axis=0) if bent.any() else np.array([1.0, 0.0, 0.0])
    hinge = hinge / max(np.linalg.norm(hinge), 1e-12)
    axis = np.where(bent[:, None], axis / np.where(bent, sin, 1.0)[:, None], frame @ hinge)
    _turn_joint(local, rotations, parents, knee, _axis_angle_matrices(axis, now - want))  # turns c towards a
    positions, rotations = forward_kinematics(parents, local, translations)
    _turn_joint(local, rotations, parents, hip,
                rotation_towards(positions[:, joint] - positions[:, hip], goal - positions[:, hip],
                                 np.ones(len(goal))))


def _chain(parents: np.ndarray, joint: int, leg: Sequence[int]) -> list[int]:
    """Joints above ``joint`` inside its leg group (nearest first), excluding the shared root."""
    members, out, j = set(leg) - {0}, [], int(parents[joint])
    while j > 0 and j in members:
        out.append(j)
        j = int(parents[j])
    return out


def _reach(parents: np.ndarray, local: np.ndarray, translations: np.ndarray, joint: int, chain: Sequence[int],
           frames: np.ndarray, goal: np.ndarray, iterations: int, keep_orientation: bool) -> None:
    """Bend ``chain`` (in place in ``local`` (F, J, 3, 3)) on ``frames`` so ``joint`` reaches ``goal``
    (len(frames), 3) as nearly as the chain allows."""
    if not len(frames) or not chain:
        return
    sub_local, sub_trans = local[frames], translations[frames]
    full = np.ones(len(frames))
    _, before = forward_kinematics(parents, sub_local, sub_trans)
    if len(chain) == 2:  # knee, hip: exact
        _two_bone(parents, sub_local, sub_trans, joint, chain[0], chain[1], goal)
    else:  # cyclic coordinate descent, nearest joint first
        for _ in range(iterations):
            for j in chain:
                positions, rotations = forward_kinematics(parents, sub_local, sub_trans)
                here = positions[:, j]
                _turn_joint(sub_local, rotations, parents, j,
                            rotation_towards(positions[:, joint] - here, goal - here, full))
    if keep_orientation:  # the planted joint keeps its predicted global orientation
        _, rotations = forward_kinematics(parents, sub_local, sub_trans)
        parent = rotations[:, int(parents[joint])]
        sub_local[:, joint] = np.swapaxes(parent, -1, -2) @ before[:, joint]
    local[frames] = sub_local


def lock_feet(skeleton: Skeleton, groups: Sequence[Sequence[int]], root_position: np.ndarray,
              rotation_6d: np.ndarray, contacts: dict[int, np.ndarray],
              options: FootLockOptions = FootLockOptions()) -> np.ndarray:
    """Local 6D rotations (F, J, 6) of the target with its planted feet locked.

    ``contacts`` maps a target foot joint to its (F,) bool contact frames (see
    :func:`source_contacts`); each leg's joints are handled ankle first. ``root_position`` (F, 3)
    is used as it is.
    """
    rotation_6d = np.asarray(rotation_6d)
    local = rotation_6d_to_matrix(rotation_6d)
    changed = np.zeros(local.shape[:2], dtype=bool)  # (F, J): only these are written back
    frames = local.shape[0]
    translations = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    translations[:, 0] = root_position
    for leg in (groups[GROUP_NAMES.index(g)] for g in LEG_GROUPS):
        feet = sorted(j for j in contacts if j in set(leg))
        if not feet:
            continue
        # The leg's problem alone: its joints and their ancestors (a joint's FK needs no other joint,
        # so every position and rotation below is bit for bit what FK of the whole rig gives).
        needed = with_ancestors(skeleton, leg)
        parents = skeleton.subset(needed).parents
        where = {int(j): k for k, j in enumerate(needed)}
        leg_local, leg_translations = local[:, needed], translations[:, needed]  # (F, J_leg, ...) copies
        leg_members = [where[int(j)] for j in leg]
        for order, joint in enumerate(feet):
            chain = _chain(parents, where[joint], leg_members)
            if order > 0:  # a toe moves only where the joints before it in the foot are free
                free = ~np.any([contacts[f] for f in feet[:order]], axis=0)
                contact = contacts[joint] & free
            else:
                contact = contacts[joint]
            positions = forward_kinematics(parents, leg_local, leg_translations)[0][:, where[joint]]
            weight, goal = lock_targets(positions, contact, options.blend, options.min_run)
            frames_on = np.flatnonzero(weight > 0)
            _reach(parents, leg_local, leg_translations, where[joint], chain, frames_on, goal[frames_on],
                   options.iterations, keep_orientation=order == 0)
            changed[np.ix_(frames_on, [int(needed[k]) for k in chain] + [joint])] = True
        local[:, needed] = leg_local
    out = rotation_6d.copy()
    out[changed] = matrix_to_rotation_6d(local[changed])
    return out


def source_contacts(source: Skeleton, source_groups: Sequence[Sequence[int]], source_positions: np.ndarray,
                    source_height: float, fps: float, target: Skeleton, target_groups: Sequence[Sequence[int]],
                    options: EvalOptions = EvalOptions()) -> dict[int, np.ndarray]:
    """Target foot joint -> (F,) bool contact frames, read off the source clip's FK positions
    (F, J_source, 3) with the evaluation's rule, matched leg by leg (:func:`match_feet`). Frame t's
    frame is planted when the step into it or the step out of it is a contact step (the
    evaluation's contacts are steps t -> t+1: both ends of such a step must hold still)."""
    if len(source_positions) < 2:
        return {}
    source_legs = leg_feet(source.names, source.parents, source_groups)
    target_legs = leg_feet(target.names, target.parents, target_groups)
    pairs = match_feet(source_legs, target_legs)
    feet = sorted({s for _, s in pairs})
    steps = foot_contacts(source_positions, feet, fps, source_height, options)  # (F-1, n)
    per_frame = np.zeros((len(source_positions), len(feet)), dtype=bool)
    per_frame[:-1] |= steps
    per_frame[1:] |= steps
    column = {s: k for k, s in enumerate(feet)}
    return {t: per_frame[:, column[s]] for t, s in pairs}


def lock_retargeted_feet(source: Skeleton, source_groups: Sequence[Sequence[int]], source_height: float,
                         source_positions: np.ndarray, fps: float, target: Skeleton,
                         target_groups: Sequence[Sequence[int]], root_position: np.ndarray,
                         rotation_6d: np.ndarray, options: FootLockOptions = FootLockOptions()) -> np.ndarray:
    """:func:`lock_feet` on a retargeted clip with the contacts of its source clip
    (:func:`source_contacts`): the target's local 6D rotations (F, J_target, 6) with planted feet held."""
    contacts = source_contacts(source, source_groups, source_positions, source_height, fps, target, target_groups)
    return lock_feet(target, target_groups, root_position, rotation_6d, contacts, options)
