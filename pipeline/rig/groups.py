"""Body-part groups (paper, Joint Groups; SPEC.md "Body parts").

Six groups, in the order of :data:`GROUP_NAMES`. The legs share the root with
the torso; the arms and the head share the topmost spine joint (the lowest
common ancestor of the two arms and the head) with the torso.

Assignment uses names and topology together, so rigs named in other
conventions (CMU ``LeftHip``/``LeftCollar``, SMPL ``left_shoulder``,
``L_Clavicle``, Blender ``upper_arm.L``) group too:

1. every leaf joint is classified from its name (or its nearest classifiable
   ancestor's): side (left / right / centre) and part (leg, arm, head);
2. a group is the chain from its anchor (root for legs, spine top for arms
   and head) down to its leaves;
3. joints on no such chain (accessories) join their parent's group, the torso
   when the parent is shared.

Where names alone do not find every group (Rigify's head ``DEF-spine.006`` says
nothing), the groups come from the body roles (:mod:`pipeline.rig.roles`: names,
hierarchy and rest geometry) with the same sharing; a rig neither finds is an error.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.rig.joint_words import GROUP_NAMES, joint_side, name_tokens
from pipeline.rig.skeleton import Skeleton

_LEG_WORDS = {"upleg", "leg", "knee", "foot", "toe", "toebase", "ankle", "thigh", "shin", "calf", "hip",
              "femur", "tibia", "ball"}
_ARM_WORDS = {"arm", "forearm", "hand", "wrist", "elbow", "shoulder", "collar", "clavicle", "palm", "shldr",
              "humerus", "radius", "ulna"}
_HEAD_WORDS = {"head", "neck", "skull", "jaw", "nose", "eye", "headtop"}


class GroupingError(ValueError):
    """A skeleton whose body parts cannot be found."""


def joint_part(name: str) -> str | None:
    """'leg', 'arm', 'head' or None from a joint name (side words ignored)."""
    tokens = name_tokens(name)
    joined = "".join(tokens)
    words = set(tokens) | {joined}
    # Compound words such as "upperarm", "lowerleg", "forearm".
    if words & _HEAD_WORDS or "head" in joined or "neck" in joined:
        return "head"
    if words & _ARM_WORDS or any(w in joined for w in ("arm", "hand", "wrist", "elbow", "shoulder", "collar", "clavicle")):
        return "arm"
    if words & _LEG_WORDS or any(w in joined for w in ("leg", "knee", "foot", "toe", "ankle", "thigh")):
        return "leg"
    return None


def _leaf_class(skeleton: Skeleton, leaf: int) -> str | None:
    """Group name for a leaf's chain, from the leaf's name or its nearest ancestor's."""
    j = leaf
    while j > 0:
        part = joint_part(skeleton.names[j])
        if part is not None:
            side = joint_side(skeleton.names[j])
            if part == "head":
                return "head" if side == "centre" else None
            if side == "centre":
                return None
            return f"{side}_{part}"
        j = skeleton.parents[j]
    return None


def _ancestors(skeleton: Skeleton, j: int) -> list[int]:
    """Path from the root to j, inclusive, root first."""
    path = []
    while j >= 0:
        path.append(j)
        j = skeleton.parents[j]
    return path[::-1]


def body_part_groups(skeleton: Skeleton, shared_joints: bool = True) -> list[list[int]]:
    """Joint indices of the six groups, in GROUP_NAMES order, each sorted.

    With ``shared_joints=False`` (the paper's "w/o share" ablation) the root and
    the spine top belong to the torso only.
    Raises GroupingError naming what is missing.
    (Groups depend on the names and parents only; they are cached on those, as a
    library's clips share rigs, and each call gets its own lists.)
    """
    try:
        groups = _groups(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents), shared_joints)
    except GroupingError as error:
        groups = _groups_from_roles(skeleton, shared_joints)
        if groups is None:
            raise error from None
    return [list(g) for g in groups]


def name_groups(skeleton: Skeleton, shared_joints: bool = True) -> list[list[int]]:
    """:func:`body_part_groups` from names and topology alone (no fallback to the roles); raises
    :class:`GroupingError`."""
    groups = _groups(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents), shared_joints)
    return [list(g) for g in groups]


def _groups_from_roles(skeleton: Skeleton, shared_joints: bool) -> list[list[int]] | None:
    """When names alone do not find the groups (Rigify's head is ``DEF-spine.006``): the groups of
    the body roles (:meth:`pipeline.rig.roles.RoleMap.groups`, from names, hierarchy and rest geometry);
    a dropped joint on one group's chain (CMU ``LHipJoint``) joins that group (on several, the
    torso) and any other joint its parent's (the torso when the parent is shared), as in the
    name-based grouping. None when the roles cannot all be found either."""
    from pipeline.rig.roles import RoleError, find_roles

    try:
        roles = find_roles(skeleton)
    except RoleError:
        return None
    groups = [set(g) for g in roles.groups(skeleton)]
    spine_top = int(skeleton.parents[roles.roles["left_clavicle"]])
    owner: dict[int, int] = {}
    for k in range(len(GROUP_NAMES) - 1, -1, -1):  # torso last, so it wins for shared joints
        for j in groups[k]:
            owner[j] = k
    # Dropped joints on one group's chain (CMU LHipJoint) join it; on several (a pelvis above both
    # thighs) the torso.
    chains: dict[int, set[int]] = {}
    for k in range(1, len(GROUP_NAMES)):
        for j in groups[k]:
            a = int(skeleton.parents[j])
            while a > 0 and a not in owner:
                chains.setdefault(a, set()).add(k)
                a = int(skeleton.parents[a])
    for a, members in chains.items():
        owner[a] = members.pop() if len(members) == 1 else 0
        groups[owner[a]].add(a)
    for j in range(1, skeleton.num_joints):
        if j not in owner:
            owner[j] = owner[int(skeleton.parents[j])]
            groups[owner[j]].add(j)
    if not shared_joints:
        for k in range(1, len(GROUP_NAMES)):
            groups[k].discard(0)
            groups[k].discard(spine_top)
    return [sorted(g) for g in groups]


class _Rig:
    """What grouping looks at: names and parents (a stand-in for a Skeleton, for the cache)."""

    def __init__(self, names: tuple[str, ...], parents: tuple[int, ...]):
        self.names = list(names)
        self.parents = np.array(parents, dtype=np.int64)
        self.num_joints = len(names)

    def children(self) -> list[list[int]]:
        kids: list[list[int]] = [[] for _ in range(self.num_joints)]
        for j in range(1, self.num_joints):
            kids[self.parents[j]].append(j)
        return kids


@functools.lru_cache(maxsize=256)
def _groups(names: tuple[str, ...], parents: tuple[int, ...], shared_joints: bool) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(g) for g in _compute_groups(_Rig(names, parents), shared_joints))


def _compute_groups(skeleton, shared_joints: bool) -> list[list[int]]:
    children = skeleton.children()
    leaves = [j for j in range(1, skeleton.num_joints) if not children[j]]
    chains: dict[str, list[list[int]]] = {g: [] for g in GROUP_NAMES[1:]}
    for leaf in leaves:
        cls = _leaf_class(skeleton, leaf)
        if cls is not None:
            chains[cls].append(_ancestors(skeleton, leaf))
    missing = [g for g, paths in chains.items() if not paths]
    if missing:
        raise GroupingError(
            f"cannot find the {', '.join(g.replace('_', ' ') for g in missing)} of skeleton with root "
            f"{skeleton.names[0]!r} ({skeleton.num_joints} joints): no leaf joint named like "
            + "; ".join(_EXAMPLES[g] for g in missing)
        )

    def common_prefix(paths: list[list[int]]) -> list[int]:
        prefix = paths[0]
        for p in paths[1:]:
            n = 0
            while n < min(len(prefix), len(p)) and prefix[n] == p[n]:
                n += 1
            prefix = prefix[:n]
        return prefix

    upper_paths = chains["left_arm"] + chains["right_arm"] + chains["head"]
    upper_trunk = common_prefix(upper_paths)
    spine_top = upper_trunk[-1]
    if spine_top == 0:
        raise GroupingError(
            f"skeleton with root {skeleton.names[0]!r}: the arms and the head do not share a spine joint"
        )
    assignment: dict[str, set[int]] = {g: set() for g in GROUP_NAMES}
    assignment["torso"].update(upper_trunk)
    for group in ("left_arm", "right_arm", "head"):
        assignment[group].add(spine_top)
        for path in chains[group]:
            assignment[group].update(path[len(upper_trunk):])
    # Joints above both legs other than the root (a pelvis) belong to the torso.
    leg_trunk = common_prefix(chains["left_leg"] + chains["right_leg"])
    assignment["torso"].update(leg_trunk)
    for group in ("left_leg", "right_leg"):
        assignment[group].add(0)
        for path in chains[group]:
            assignment[group].update(j for j in path[len(leg_trunk):] if j not in assignment["torso"])
    assignment["torso"].add(0)
    # Accessories: the group of the parent (the torso when the parent is shared).
    owner: dict[int, str] = {}
    for group in GROUP_NAMES[::-1]:  # torso last, so it wins for shared joints
        for j in assignment[group]:
            owner[j] = group
    for j in range(1, skeleton.num_joints):
        if j not in owner:
            owner[j] = owner[skeleton.parents[j]]
            assignment[owner[j]].add(j)
    if not shared_joints:
        for group in GROUP_NAMES[1:]:
            assignment[group].discard(0)
            assignment[group].discard(spine_top)
    return [sorted(assignment[g]) for g in GROUP_NAMES]


_EXAMPLES = {
    "left_leg": "LeftToeBase / LeftFoot / left_ankle / L_Toe",
    "right_leg": "RightToeBase / RightFoot / right_ankle / R_Toe",
    "left_arm": "LeftHand / LeftWrist / left_wrist / L_Hand",
    "right_arm": "RightHand / RightWrist / right_wrist / R_Hand",
    "head": "Head / HeadTop_End / head",
}


def spine_top(groups: list[list[int]]) -> int:
    """The joint shared by the torso and the head group."""
    shared = set(groups[0]) & set(groups[5])
    return max(shared) if shared else groups[5][0]


def group_sort_key(skeleton: Skeleton) -> np.ndarray:
    """Per joint rank for a canonical child order: torso joints 0, then head 1,
    left arm 2, right arm 3, left leg 4, right leg 5."""
    groups = body_part_groups(skeleton)
    rank = np.zeros(skeleton.num_joints, dtype=np.int64)
    members = [set(g) for g in groups]
    order = {"head": 1, "left_arm": 2, "right_arm": 3, "left_leg": 4, "right_leg": 5}
    for j in range(skeleton.num_joints):
        in_groups = [GROUP_NAMES[i] for i, m in enumerate(members) if j in m and i > 0]
        rank[j] = order[in_groups[0]] if len(in_groups) == 1 and j not in members[0] else 0
    return rank


#: Body-part colours (RGB), one per group of GROUP_NAMES: what `render`'s GIFs and the review page
#: draw each group's bones in.
GROUP_COLOURS = {
    "torso": (90, 90, 90),
    "left_leg": (31, 119, 180),
    "right_leg": (214, 39, 40),
    "left_arm": (44, 160, 44),
    "right_arm": (255, 127, 14),
    "head": (148, 103, 189),
}


def joint_group_ids(groups, num_joints: int):
    """(J,) int64 group id per joint (index into GROUP_NAMES) from six member lists; a shared joint
    (root, spine top) gets the lowest group id, i.e. the torso."""
    ids = np.zeros(num_joints, dtype=np.int64)
    assigned = np.zeros(num_joints, dtype=bool)
    for g, members in enumerate(groups):
        for j in members:
            if 0 <= j < num_joints and not assigned[j]:
                ids[j] = g
                assigned[j] = True
    return ids
