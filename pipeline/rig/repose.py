"""Rest poses and joint names as data: rewrite a rig onto another rest pose, exactly, or
into another naming convention (issue 9, item 3).

Used to build evaluation variants with exact ground truth (the same motion on an A-pose
or UE5-named copy of a character) and for training augmentation.

Re-posing: the math
-------------------
Conventions as everywhere (docs/CONVENTIONS.md): column vectors, ``G[j] = G[p] @ L[j]``,
``P[j] = P[p] + G[p] @ t[j]`` with ``p = parent[j]``, ``t[j]`` the joint's local
translation (its OFFSET, or its position channels), the root's ``L[0]`` its global
rotation and ``P[0]`` its global position. In a BVH rest pose every ``L`` is the identity,
so every joint frame is aligned with the world axes there.

A new rest pose is given by per-joint **rest rotations** ``R[j]``: local rotations of the
*old* skeleton (in the axes of the parent's frame, which in the old rest pose are the world
axes as long as no ancestor is rotated too), e.g. "LeftArm: 45 degrees about -Z". The new
rest pose is the old skeleton posed with them; its global rest rotations are

    A[j] = A[p] @ R[j]            (A[0] = R[0]; R[j] = I for joints not listed)

In the new rest pose every joint frame is again world-aligned, i.e. joint j's new frame is
its old frame rotated by ``Q[j] = A[j]^-1``. A bone vector from joint p to its child c,
``t[c]`` in p's old frame, is ``A[p] @ t[c]`` in world axes of the new rest pose, so

    t'[c] = A[p] @ t[c] = Q[p]^-1 @ t[c]     (child offsets, per-frame position channels too)
    e'[j] = A[j] @ e[j]                       (End Site offsets)

Every frame, the new global rotations must satisfy ``G'[p] @ t'[c] = G[p] @ t[c]`` for all
bones, hence ``G'[j] = G[j] @ A[j]^-1`` and the local rotations are conjugated:

    L'[j] = G'[p]^-1 @ G'[j] = A[p] @ L[j] @ A[j]^-1 = A[p] @ L[j] @ R[j]^-1 @ A[p]^-1
    L'[0] = L[0] @ A[0]^-1

and then ``P'[j] = P[j]`` for every joint and every End Site in every frame (the root's
position channels are unchanged; a root without them keeps its OFFSET, which is its global
position). In particular the old rest pose, written on the new skeleton, has
``L'[j] = A[p] @ R[j]^-1 @ A[p]^-1``: :func:`inverse_rest_rotations` gives exactly those,
so re-posing the result with them restores the original offsets.

Euler angles: the output keeps every joint's channel layout and order; the new local
matrices are turned back into Euler angles (degrees) in the joint's own order only when
the BVH is written (:func:`pipeline.bvh.read.format_bvh`), 6 decimals, so a written and re-read
re-posed clip keeps global positions to about 1e-6 degrees times the limb length.

Renaming
--------
:mod:`pipeline.rig.rename`: :func:`rename_joints` changes names only (the motion is indexed by joint, so it is
untouched). Built-in tables map Mixamo names to the UE4/UE5 Mannequin (``ue5``) and to
Blender Rigify deform bones (``rigify``); a JSON file can give any other mapping.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping

import numpy as np

from pipeline.rig import rotations
from pipeline.rig.groups import GroupingError, body_part_groups
from pipeline.rig.joint_words import name_tokens
from pipeline.rig.rename import ReposeError, joint_index
from pipeline.rig.skeleton import Motion, Skeleton, forward_kinematics, strip_namespace

# ---------------------------------------------------------------------------------------------
# Rest rotations


def axis_angle_matrix(axis, degrees: float) -> np.ndarray:
    """Rotation of ``degrees`` (right-handed, degrees) about ``axis`` (3,), as a (3, 3) matrix."""
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(axis)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ReposeError(f"rotation axis {axis.tolist()} has no direction")
    x, y, z = axis / norm
    angle = np.deg2rad(float(degrees))
    c, s = np.cos(angle), np.sin(angle)
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return c * np.eye(3) + s * cross + (1 - c) * np.outer([x, y, z], [x, y, z])


def smallest_rotation(a: np.ndarray, b: np.ndarray, fallback_axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit ``a`` onto unit ``b``: the identity when they agree,
    180 degrees about ``fallback_axis`` when they are opposite."""
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.clip(np.dot(a, b), -1.0, 1.0))
    if s < 1e-12:
        return np.eye(3) if c > 0 else axis_angle_matrix(fallback_axis, 180.0)
    return axis_angle_matrix(axis / s, np.degrees(np.arctan2(s, c)))


def _resolve_rest_rotations(skeleton: Skeleton, rest_rotations: Mapping) -> np.ndarray:
    """(J, 3, 3) local rest rotations R, identity where not given; checks every entry."""
    local = rotations.identity((skeleton.num_joints,))
    seen: dict[int, object] = {}
    for key, matrix in rest_rotations.items():
        j = joint_index(skeleton, key)
        if j is None:
            raise ReposeError(f"rest rotation for unknown joint {key!r} (the skeleton has "
                              f"{skeleton.num_joints} joints: {', '.join(skeleton.stripped_names[:6])}, ...)")
        if j in seen:
            raise ReposeError(f"two rest rotations for joint {skeleton.names[j]!r} ({seen[j]!r} and {key!r})")
        seen[j] = key
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise ReposeError(f"rest rotation of {skeleton.names[j]!r} must be a finite 3x3 matrix, "
                              f"got shape {m.shape}")
        if np.abs(m.T @ m - np.eye(3)).max() > 1e-6 or np.linalg.det(m) < 0:
            raise ReposeError(f"rest rotation of {skeleton.names[j]!r} is not a rotation matrix "
                              "(orthonormal, determinant +1)")
        local[j] = m
    return local


def global_rest_rotations(skeleton: Skeleton, rest_rotations: Mapping) -> np.ndarray:
    """(J, 3, 3) ``A[j] = A[parent] @ R[j]``: each joint's global rotation in the new rest
    pose, measured on the old skeleton (see the module docstring)."""
    return accumulate_rest_rotations(skeleton.parents, _resolve_rest_rotations(skeleton, rest_rotations))


def accumulate_rest_rotations(parents: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(J, 3, 3) ``A[j] = A[parent] @ R[j]`` from the (J, 3, 3) local rest rotations ``R``."""
    accumulated = np.empty_like(local)
    accumulated[0] = local[0]
    for j in range(1, len(parents)):
        accumulated[j] = accumulated[parents[j]] @ local[j]
    return accumulated


def repose_arrays(parents: np.ndarray, offsets: np.ndarray, local_rotations: np.ndarray | None,
                  accumulated: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The re-pose on bare arrays: (J, 3) rest offsets and (..., J, 3, 3) local rotations onto
    the rest pose whose global rest rotations are ``accumulated`` (J, 3, 3)
    (:func:`accumulate_rest_rotations`). Offsets: ``o'[j] = A[p] @ o[j]``; rotations:
    ``L'[j] = A[p] @ L[j] @ A[j]^-1`` (the root's A[p] is the identity), so every global
    position is unchanged. ``local_rotations`` may be None (offsets only)."""
    parents = np.asarray(parents)
    parent_rest = np.concatenate([np.eye(3)[None], accumulated[parents[1:]]])  # A[p] (root: I)
    new_offsets = np.asarray(offsets, dtype=np.float64).copy()
    new_offsets[1:] = np.einsum("jab,jb->ja", parent_rest[1:], new_offsets[1:])
    if local_rotations is None:
        return new_offsets, None
    return new_offsets, parent_rest @ local_rotations @ np.swapaxes(accumulated, -1, -2)


def repose(skeleton: Skeleton, motion: Motion | None, rest_rotations: Mapping) -> tuple[Skeleton, Motion | None]:
    """``skeleton`` and ``motion`` rewritten onto the rest pose that ``rest_rotations`` gives.

    ``rest_rotations``: joint (raw name, namespace-stripped name or index) -> (3, 3) local
    rotation of the old skeleton that takes its rest pose to the new one (module docstring);
    joints not listed get the identity (they follow their parents). Returns a new Skeleton
    (offsets and End Sites rotated; names, parents and channel layouts unchanged) and a new
    Motion (local rotations conjugated, non-root translations rotated) with the same global
    joint and End Site positions in every frame. ``motion`` may be None (skeleton only).
    Raises :class:`ReposeError` for an unknown joint or a matrix that is no rotation.
    """
    accumulated = global_rest_rotations(skeleton, rest_rotations)
    parents = skeleton.parents
    parent_rest = np.concatenate([np.eye(3)[None], accumulated[parents[1:]]])  # A[p] (root: I)
    if motion is not None and motion.rotations.shape[1] != skeleton.num_joints:
        raise ReposeError(f"motion has {motion.rotations.shape[1]} joints, skeleton has {skeleton.num_joints}")
    new = skeleton.copy()
    new.offsets, new_rotations = repose_arrays(parents, skeleton.offsets,
                                               None if motion is None else motion.rotations, accumulated)
    new.end_sites = {j: accumulated[j] @ off for j, off in skeleton.end_sites.items()}
    if motion is None:
        return new, None
    new_translations = motion.translations.copy()
    new_translations[:, 1:] = np.einsum("jab,fjb->fja", parent_rest[1:], motion.translations[:, 1:])
    return new, Motion(new_rotations, new_translations, motion.frame_time)


def inverse_rest_rotations(skeleton: Skeleton, rest_rotations: Mapping) -> dict[str, np.ndarray]:
    """The rest rotations that take ``repose(skeleton, ..., rest_rotations)``'s skeleton back to
    ``skeleton``: ``R'[j] = A[p] @ R[j]^-1 @ A[p]^-1``, keyed by raw joint name (joints whose
    ``R[j]`` is the identity need none)."""
    local = _resolve_rest_rotations(skeleton, rest_rotations)
    accumulated = global_rest_rotations(skeleton, rest_rotations)
    out = {}
    for j in range(skeleton.num_joints):
        if np.array_equal(local[j], np.eye(3)):
            continue
        parent = accumulated[skeleton.parents[j]] if j > 0 else np.eye(3)
        out[skeleton.names[j]] = parent @ local[j].T @ parent.T
    return out


# ---------------------------------------------------------------------------------------------
# Limbs and the A-pose

_TWIST = re.compile(r"[._]\d+$")  # Rigify's DEF-forearm.L.001: a segment of the bone above


def _is_segment_helper(name: str) -> bool:
    """A twist / roll / numbered sub-segment bone, which is no joint of the limb on its own."""
    stripped = strip_namespace(name)
    tokens = set(name_tokens(stripped))
    return bool(tokens & {"twist", "roll"}) or bool(_TWIST.search(stripped))


def _limb_root(skeleton: Skeleton, group: list[int], end_words: set[str], what: str) -> tuple[int, int]:
    """(upper arm, hand) or (thigh, foot) of a limb group: the shallowest joint named like a hand
    (foot) and the real joint two above it."""
    members = set(group)
    depth = np.zeros(skeleton.num_joints, dtype=np.int64)
    for j in range(1, skeleton.num_joints):
        depth[j] = depth[skeleton.parents[j]] + 1
    ends = [j for j in group if set(name_tokens(skeleton.names[j])) & end_words]
    if not ends:
        raise ReposeError(f"cannot find the {what.split()[0]} {what.split()[-1]}'s "
                          f"{'/'.join(sorted(end_words))} joint (joints of that group: "
                          f"{', '.join(skeleton.names[j] for j in sorted(group)[:8])})")
    j = end = min(ends, key=lambda k: (depth[k], k))  # LeftHand, not LeftHandIndex1
    found = []
    while len(found) < 2:
        j = int(skeleton.parents[j])
        if j <= 0 or j not in members:
            raise ReposeError(f"cannot find the {what}: fewer than two joints between "
                              f"{skeleton.names[min(ends, key=lambda k: (depth[k], k))]!r} and the trunk")
        if not _is_segment_helper(skeleton.names[j]):
            found.append(j)
    return found[1], end


def limb_roots(skeleton: Skeleton) -> dict[str, int]:
    """Joint indices of the upper arms and thighs, keys ``left_arm``, ``right_arm``,
    ``left_leg``, ``right_leg``: from :func:`pipeline.rig.groups.body_part_groups`, the joint two
    limb joints above the hand / wrist (foot / ankle), twist, roll and numbered segment bones
    (``DEF-forearm.L.001``) skipped. Mixamo ``LeftArm`` / ``LeftUpLeg``, UE5 ``upperarm_l`` /
    ``thigh_l``, CMU ``LeftShoulder`` / ``LeftHip``, SMPL ``left_shoulder`` / ``left_hip``.
    Raises :class:`ReposeError` naming the limb that has none."""
    return {limb: root for limb, (root, _) in limb_chains(skeleton).items()}


def limb_chains(skeleton: Skeleton) -> dict[str, tuple[int, int]]:
    """:func:`limb_roots` with each limb's end: limb -> (upper arm, hand) or (thigh, foot). (Cached
    on the names, parents and rest offsets: the groups may come from roles, which read the rest
    geometry, e.g. the side of a joint whose name has none.)"""
    return dict(_limb_chains(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents),
                             np.ascontiguousarray(skeleton.offsets, dtype=np.float64).tobytes()))


@functools.lru_cache(maxsize=256)
def _limb_chains(names: tuple[str, ...], parents: tuple[int, ...], offsets: bytes) -> tuple:
    skeleton = Skeleton(list(names), np.array(parents), np.frombuffer(offsets).reshape(-1, 3).copy(),
                        [()] * len(names))
    return tuple(_find_limb_chains(skeleton).items())


def _find_limb_chains(skeleton: Skeleton) -> dict[str, tuple[int, int]]:
    try:
        groups = dict(zip(("torso", "left_leg", "right_leg", "left_arm", "right_arm", "head"),
                          body_part_groups(skeleton)))
    except GroupingError as error:
        raise ReposeError(str(error)) from None
    hand, foot = {"hand", "wrist"}, {"foot", "ankle"}
    return {"left_arm": _limb_root(skeleton, groups["left_arm"], hand, "left upper arm"),
            "right_arm": _limb_root(skeleton, groups["right_arm"], hand, "right upper arm"),
            "left_leg": _limb_root(skeleton, groups["left_leg"], foot, "left thigh"),
            "right_leg": _limb_root(skeleton, groups["right_leg"], foot, "right thigh")}


def body_axes(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit (up, left, forward) of the rest pose: up from the root to the spine top (the
    joint the arms branch from), left from the right to the left upper arm made perpendicular
    to up, each snapped to the nearest coordinate axis when within 25 degrees of it (a spine
    leaning forward still has up +Y); forward = left x up (Mixamo's Y-up rigs face +Z: up
    +Y, left +X, forward +Z)."""
    roots = limb_roots(skeleton)
    rest = skeleton.rest_positions()
    left_arm, right_arm = roots["left_arm"], roots["right_arm"]
    # The arms branch from the lowest common ancestor of the two upper arms.
    ancestors = set()
    j = left_arm
    while j >= 0:
        ancestors.add(j)
        j = int(skeleton.parents[j])
    top = right_arm
    while top not in ancestors:
        top = int(skeleton.parents[top])
    up = rest[top] - rest[0]
    left = rest[left_arm] - rest[right_arm]
    if np.linalg.norm(up) < 1e-9 or np.linalg.norm(left) < 1e-9:
        raise ReposeError(f"cannot tell up and left in the rest pose of skeleton with root "
                          f"{skeleton.names[0]!r}: the spine or the shoulders have no length")
    up = snap_to_axis(up / np.linalg.norm(up))
    left = left - (left @ up) * up
    if np.linalg.norm(left) < 1e-9:
        raise ReposeError("the shoulders are above each other in the rest pose; cannot tell left")
    left = snap_to_axis(left / np.linalg.norm(left))
    left = left - (left @ up) * up  # a snapped left stays perpendicular to a snapped up; else re-orthogonalise
    left = left / np.linalg.norm(left)
    return up, left, np.cross(left, up)


_SNAP_COS = np.cos(np.deg2rad(25.0))


def snap_to_axis(direction: np.ndarray) -> np.ndarray:
    """The nearest signed coordinate axis when ``direction`` (unit) is within 25 degrees of it
    (a leaning spine still means +Y), else ``direction`` itself."""
    k = int(np.argmax(np.abs(direction)))
    if abs(direction[k]) < _SNAP_COS:
        return direction
    axis = np.zeros(3)
    axis[k] = np.sign(direction[k])
    return axis


def a_pose_rotations(skeleton: Skeleton, degrees: float = 45.0) -> dict[str, np.ndarray]:
    """Rest rotations (for :func:`repose`) that lower both upper arms by ``degrees`` about the
    forward axis of :func:`body_axes`: the left upper arm turns by ``-degrees`` about forward,
    the right one by ``+degrees`` (forward = left x up, so from a T-pose both go down towards
    an A-pose; negative degrees raise them). Meant for rigs whose arms rest sideways; an arm
    that already hangs down (the CMU rest pose) swings towards the body.

    Keys are the upper arms' raw names (:func:`limb_roots`). Nothing above the upper arms is
    rotated, so the world forward axis is also the axis in the joint's local frame."""
    _, _, forward = body_axes(skeleton)
    roots = limb_roots(skeleton)
    return {skeleton.names[roots["left_arm"]]: axis_angle_matrix(forward, -degrees),
            skeleton.names[roots["right_arm"]]: axis_angle_matrix(forward, degrees)}


def limb_elevation(skeleton: Skeleton, limb: str = "left_arm") -> float:
    """Degrees above the horizontal of a limb's rest direction, from its root to its hand or
    foot (:func:`limb_chains`): about 0 for a T-pose arm, -45 for an A-pose one."""
    up, _, _ = body_axes(skeleton)
    root, end = limb_chains(skeleton)[limb]
    rest = skeleton.rest_positions()
    direction = rest[end] - rest[root]
    if np.linalg.norm(direction) < 1e-12:
        return 0.0
    return float(np.rad2deg(np.arcsin(np.clip(direction @ up / np.linalg.norm(direction), -1, 1))))


def limb_rest_deviation(skeleton: Skeleton) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    """Limb -> (degrees, rest direction, T-pose direction): how far each limb's rest direction
    (limb root to hand / foot, :func:`limb_chains`) is from the T-pose's (arms straight out to the
    body's left / right, legs straight down; :func:`body_axes`)."""
    up, left, _ = body_axes(skeleton)
    rest = skeleton.rest_positions()
    canonical = {"left_arm": left, "right_arm": -left, "left_leg": -up, "right_leg": -up}
    out = {}
    for limb, (root, end) in limb_chains(skeleton).items():
        direction = rest[end] - rest[root]
        norm = np.linalg.norm(direction)
        if norm < 1e-9:
            raise ReposeError(f"the {limb.replace('_', ' ')} of skeleton with root {skeleton.names[0]!r} has no "
                              "length in its rest pose")
        direction = direction / norm
        angle = float(np.degrees(np.arccos(np.clip(direction @ canonical[limb], -1.0, 1.0))))
        out[limb] = (angle, direction, canonical[limb])
    return out


def t_pose_rotations(skeleton: Skeleton, min_degrees: float = 15.0) -> dict[str, np.ndarray]:
    """Rest rotations (for :func:`repose`) that turn every limb resting more than ``min_degrees``
    away from the T-pose (:func:`limb_rest_deviation`) onto it, by the smallest rotation of its
    limb root: an A-pose's or CMU's hanging arms go out sideways, splayed legs straight down.
    Limbs nearer than that are left alone, so a Mixamo rig gets none. Nothing above the limb
    roots turns, so each rotation is the same in the joint's local frame and in the world."""
    out = {}
    roots = limb_roots(skeleton)
    for limb, (angle, direction, want) in limb_rest_deviation(skeleton).items():
        if angle <= min_degrees:
            continue
        axis = np.cross(direction, want)
        if np.linalg.norm(axis) < 1e-9:  # opposite: any perpendicular axis
            axis = np.cross(direction, [0.0, 0.0, 1.0] if abs(direction[2]) < 0.9 else [1.0, 0.0, 0.0])
        out[skeleton.names[roots[limb]]] = axis_angle_matrix(axis, angle)
    return out


def restore_rotations(parents: np.ndarray, local_rotations: np.ndarray, accumulated: np.ndarray) -> np.ndarray:
    """The inverse of :func:`repose_arrays` on rotations: (..., J, 3, 3) local rotations on the
    re-posed rig back onto the original rest pose, ``L[j] = A[p]^-1 @ L'[j] @ A[j]``."""
    parents = np.asarray(parents)
    parent_rest = np.concatenate([np.eye(3)[None], accumulated[parents[1:]]])
    return np.swapaxes(parent_rest, -1, -2) @ local_rotations @ accumulated


def random_rest_rotations(skeleton: Skeleton, rng: np.random.Generator, max_degrees: float = 30.0,
                          limbs=("left_arm", "right_arm", "left_leg", "right_leg")) -> dict[str, np.ndarray]:
    """Random rest rotations for augmentation: each of ``limbs`` (keys of :func:`limb_roots`)
    gets a rotation about a uniformly random axis by an angle uniform in
    [-max_degrees, max_degrees]. Feed them to :func:`repose`."""
    roots = limb_roots(skeleton)
    out = {}
    for limb in limbs:
        if limb not in roots:
            raise ReposeError(f"unknown limb {limb!r} (expected one of {', '.join(roots)})")
        axis = rng.normal(size=3)
        while np.linalg.norm(axis) < 1e-6:
            axis = rng.normal(size=3)
        out[skeleton.names[roots[limb]]] = axis_angle_matrix(axis, rng.uniform(-max_degrees, max_degrees))
    return out


# ---------------------------------------------------------------------------------------------
# The world


def parse_world_rotation(spec: str) -> np.ndarray:
    """(3, 3) rotation of a ``--world-rotate`` spec ``AXIS:DEGREES``: AXIS is ``X``, ``Y``, ``Z``
    (optionally signed, ``-Z``) or three numbers ``x,y,z``; DEGREES right-handed. ``X:90`` turns a
    Y-up rig Z-up (+Y goes to +Z), ``Y:90`` turns a rig facing +Z to face +X. Multiples of 90
    degrees about a coordinate axis are exact (entries 0 and +-1)."""
    text = str(spec).strip()
    axis_text, sep, degrees_text = text.rpartition(":")
    if not sep:
        raise ReposeError(f"world rotation {spec!r}: expected AXIS:DEGREES, e.g. X:90 or 0,1,0:-45")
    try:
        degrees = float(degrees_text)
    except ValueError:
        raise ReposeError(f"world rotation {spec!r}: {degrees_text!r} is not a number of degrees") from None
    if not np.isfinite(degrees):
        raise ReposeError(f"world rotation {spec!r}: the angle must be finite")
    name = axis_text.strip().upper()
    sign = -1.0 if name.startswith("-") else 1.0
    if name.lstrip("+-") in ("X", "Y", "Z"):
        axis = np.zeros(3)
        axis["XYZ".index(name.lstrip("+-"))] = sign
    else:
        try:
            axis = np.array([float(v) for v in axis_text.split(",")], dtype=np.float64)
        except ValueError:
            axis = np.zeros(0)
        if axis.shape != (3,) or not np.isfinite(axis).all():
            raise ReposeError(f"world rotation {spec!r}: the axis must be X, Y, Z or three numbers x,y,z")
    quarter = degrees / 90.0
    if np.count_nonzero(axis) == 1 and quarter == round(quarter):  # exact: no cos(90) = 6e-17
        k, turns = int(np.flatnonzero(axis)[0]), int(round(quarter * np.sign(axis.sum()))) % 4
        matrix = np.eye(3)
        step = np.eye(3)
        a, b = [(1, 2), (2, 0), (0, 1)][k]
        step[a, a] = step[b, b] = 0.0
        step[b, a], step[a, b] = 1.0, -1.0
        for _ in range(turns):
            matrix = step @ matrix
        return matrix
    return axis_angle_matrix(axis, degrees)


def rotate_world(skeleton: Skeleton, motion: Motion | None, world: np.ndarray) -> tuple[Skeleton, Motion | None]:
    """``skeleton`` and ``motion`` with their whole world turned by ``world`` (3, 3): the same rig
    in another world convention (a Z-up or +X-facing rig). Every offset (the root's too), End Site
    and translation channel is turned, every local rotation conjugated, ``L' = W L W^T``, so every
    global joint and End Site position becomes ``W`` times what it was, in every frame; the rest
    pose turns with it. Names, parents and channel layouts are unchanged."""
    world = np.asarray(world, dtype=np.float64)
    if world.shape != (3, 3) or np.abs(world.T @ world - np.eye(3)).max() > 1e-9 or np.linalg.det(world) < 0:
        raise ReposeError("a world rotation must be a 3x3 rotation matrix")
    new = skeleton.copy()
    new.offsets = skeleton.offsets @ world.T
    new.end_sites = {j: world @ off for j, off in skeleton.end_sites.items()}
    if motion is None:
        return new, None
    return new, Motion(world @ motion.rotations @ world.T, motion.translations @ world.T, motion.frame_time)


# ---------------------------------------------------------------------------------------------
# Files


def positions_with_end_sites(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """(F, J + E, 3) global positions of every joint, then every End Site (joint order)."""
    positions, global_rot = forward_kinematics(skeleton.parents, motion.rotations, motion.translations)
    ends = [positions[:, j] + global_rot[:, j] @ skeleton.end_sites[j] for j in sorted(skeleton.end_sites)]
    return np.concatenate([positions] + [e[:, None] for e in ends], axis=1)


def rest_extent(skeleton: Skeleton) -> float:
    """Largest extent along one axis of the rest pose, End Sites included (BVH units; a
    T-posed Mixamo character's arm span)."""
    rest = skeleton.rest_positions()
    ends = [rest[j] + off for j, off in skeleton.end_sites.items()]
    points = np.concatenate([rest, np.reshape(ends, (-1, 3))])
    return float((points.max(0) - points.min(0)).max())
