"""The copy-rotation baseline (SPEC.md, Evaluation; issue 9, item 4): an analytic retargeter.

Matching joints
---------------
Each target joint takes the motion of the source joint with the same body *role*
(:func:`pipeline.rig.roles.find_roles`: Mixamo ``LeftArm``, UE ``upperarm_l`` and Rigify
``DEF-upper_arm.L`` are all ``left_upper_arm``). Spines of different lengths (Mixamo's 3, SAN's
split 4, UE5's 5) match top to top (the joint the arms branch from) and the rest bottom up
(``spine_k`` to ``spine_k``), so the longer spine's extra joints just below its top have no
role partner and fall back to their names like any other. A target joint without a role,
or whose role the source lacks, falls back to the source joint with the same
namespace-stripped name (the rule of the baseline before roles) unless that source joint is
already some role's partner (no source rotation is applied twice); joints matched by neither
stay at rest. When the roles of either rig cannot be found (a rig that is not a humanoid, a rig
missing an arm), the whole pair falls back to names and equal rest poses, i.e. exactly the
baseline before roles, with a :class:`RoleFallbackWarning` that names the rig and the missing
roles. On two Mixamo-named rigs, role matching plus the name fallback gives the same joint
pairs as names alone.

Rest-pose-relative transfer
---------------------------
Conventions as everywhere (docs/CONVENTIONS.md, pipeline/rig/repose.py): column vectors,
``G[j] = G[p] @ L[j]``, local rotations ``L`` relative to the rig's BVH rest pose (where every
joint frame is world-aligned), rotations as 6D = the first two columns of the matrix.

Each rig has *rest frames* ``F[j]``: the global rotations that pose a canonical T-pose version of
the rig into the rig's own rest pose (exactly pipeline/rig/repose.py's ``A[j]`` when the rig was made
by :func:`pipeline.rig.repose.repose` from that T-pose). Re-posing maps globals as ``G = Gc @ F^-1``
(``Gc`` the global rotations on the canonical rig), i.e. locals as

    Lc[j] = F[p]^-1 @ L[j] @ F[j]     (to the canonical rest; root: Lc[0] = L[0] @ F[0])
    L[j]  = F[p] @ Lc[j] @ F[j]^-1    (back; root: L[0] = Lc[0] @ F[0]^-1)

The copy takes the source motion to its canonical rest (with the source's ``F_A``), copies local
rotations between the two canonical rigs joint by joint (matched as above; unmatched target joints
get the identity there, i.e. they keep their rest relative to the parent), and takes the result to
the target's own rest (with the target's ``F_B``). Where the matched joints' parents match too,
this is ``G_B[j] = G_A[j] @ F_A[j] @ F_B[j]^-1`` for every matched joint. When both rigs have
identity rest frames (two rigs resting in the same pose, e.g. every Mixamo pair), both
conversions are skipped and the result is bit for bit the plain local copy.

Rest frames of a general rig (:func:`estimate_rest_frames`): a rig straight out of a BVH file
says nothing about its "canonical T-pose", only its rest geometry. The canonical pose taken here
has the arms straight out sideways: per side, the upper arm (upper arm -> forearm) and the forearm
(forearm -> hand) along the body's lateral axis (``+left`` for the left arm, ``-left`` for the
right; ``up`` and ``left`` from the spine top above the hips and the right-to-left upper arm
vector, each snapped to the nearest coordinate axis when within 25 degrees, as
:func:`pipeline.rig.repose.body_axes`). A bone whose rest direction ``d`` is within
:data:`REST_TOLERANCE_DEGREES` of that axis ``k`` gets ``F = I`` (a T-pose arm; every real Mixamo
character's arms lie exactly along X); otherwise ``F`` is the smallest rotation taking ``k`` to
``d`` (about ``k x d``; an arm pointing exactly against ``k`` turns about the forward axis). The
joints between the upper arm and the forearm take the upper arm's frame, the hand and every joint
below it the forearm's; every other joint gets ``F = I``. Limits:

* only the arms are estimated: the legs, spine, clavicles and head of the common conventions all
  rest the same way (legs down, spine up), and their per-character differences (Mixamo knees and
  clavicles differ by up to 28 degrees) are proportions, not another rest pose, which the plain
  copy already handles; legs resting apart are :func:`leg_rest_frames`' case (below), a spine
  resting otherwise needs explicit rest frames;
* the smallest rotation cannot see a twist about the bone: it is exact for a rest pose that turns
  the arm about an axis perpendicular to it (the A-pose of :func:`pipeline.rig.repose.a_pose_rotations`
  on a rig whose arms are along the lateral axis), and for any other only the bone's direction is
  right, so a hand's own orientation (and anything below the hand) may be off by the twist;
* a rig whose T-pose arms were not along the lateral axis (tilted by ``t`` degrees > tolerance)
  has them moved to the axis: the arm then follows the source's direction, not the local copy.

Legs resting more than 15 degrees from straight down take the frames of the re-pose that
:mod:`palum.model.rest_pose` shows the model (:func:`leg_rest_frames`: ``F[j] = A[j]^T`` on the leg's
joints, for ``A`` the global rest rotations of :func:`pipeline.rig.repose.t_pose_rotations`, which
turns such a leg at the thigh straight down): CMU's legs rest 20 degrees apart, and with the
arms-only estimate the copy crossed them. The arms keep the estimate (bone by bone, so a bent
elbow at rest is followed; the re-pose turns the whole arm at the shoulder). Every Mixamo rig's
legs are within 4 degrees, so nothing changes for them, bit for bit.

Explicit rest frames (``source_rest`` / ``target_rest``, (J, 3, 3)), e.g. from
:func:`pipeline.rig.repose.global_rest_rotations`, replace the estimate and make the transfer exact for
any re-pose of any joint.

Root: the root translation is scaled by the ratio of the root heights the caller gives (target /
source). ``retarget --method copy`` and training's validation give the heights above each rig's
floor (pipeline.rig.character.floor_root_height): on the 182 validation pairs that fits Mixamo's
own retargeting better than the height above the lowest joint (mean error 0.000626 against
0.000674, better on 71% of the pairs; benchmarks/root_height_check.py, issue 21 item 11).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from pipeline.rig.rename import ReposeError
from pipeline.rig.repose import global_rest_rotations, limb_roots, snap_to_axis, t_pose_rotations
from pipeline.rig.roles import SIDES, RoleError, RoleMap, find_roles
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton, strip_namespace

IDENTITY_6D = np.array([1, 0, 0, 0, 1, 0], dtype=np.float32)
#: A rest bone within this many degrees of the canonical T-pose direction counts as canonical.
REST_TOLERANCE_DEGREES = 1.0


class RoleFallbackWarning(UserWarning):
    """The roles of a rig could not be found: copy matches its joints by name, rest poses equal."""


@dataclass(frozen=True)
class CopyPlan:
    """How :func:`copy_rotation_retarget` maps one source rig onto one target rig.

    mapping:      (J_target,) source joint index per target joint, -1 where none
    source_rest:  (J_source, 3, 3) source rest frames, or None where all are the identity
    target_rest:  (J_target, 3, 3) target rest frames, or None where all are the identity
    by_role:      whether the joints were matched by role (False: names only, see the warning)
    """

    mapping: np.ndarray
    source_rest: np.ndarray | None
    target_rest: np.ndarray | None
    by_role: bool


def _check_skeleton(skeleton, what: str) -> Skeleton:
    if not isinstance(skeleton, Skeleton):
        raise TypeError(f"copy needs the {what} rig as a pipeline.rig.skeleton.Skeleton (roles need the hierarchy "
                        f"and rest offsets), got {type(skeleton).__name__}")
    return skeleton


def _roles_or_warn(skeleton: Skeleton, what: str) -> RoleMap | None:
    try:
        return find_roles(skeleton)
    except RoleError as error:
        warnings.warn(f"copy: cannot find the body roles of the {what} rig (root {skeleton.names[0]!r}, "
                      f"{skeleton.num_joints} joints): {error}; matching joints by name and assuming both rigs "
                      f"rest in the same pose", RoleFallbackWarning, stacklevel=3)
        return None


def _name_mapping(source: Skeleton, target: Skeleton) -> np.ndarray:
    index = {strip_namespace(n): k for k, n in enumerate(source.names)}
    return np.array([index.get(strip_namespace(n), -1) for n in target.names], dtype=np.int64)


def _role_mapping(source_roles: RoleMap, target_roles: RoleMap, by_name: np.ndarray) -> np.ndarray:
    by_role = {}
    for role, j in target_roles.roles.items():
        if not role.startswith("spine_") and role in source_roles.roles:
            by_role[j] = source_roles.roles[role]
    source_spine, target_spine = source_roles.spine, target_roles.spine
    by_role[target_spine[-1]] = source_spine[-1]  # the spine tops, where the arms branch
    for k in range(min(len(source_spine), len(target_spine)) - 1):  # the rest bottom up
        by_role[target_spine[k]] = source_spine[k]
    taken = set(by_role.values())
    mapping = np.array([by_role.get(j, -1 if k in taken else k) for j, k in enumerate(by_name)], dtype=np.int64)
    return mapping


def copy_rotation_mapping(source: Skeleton, target: Skeleton) -> np.ndarray:
    """(J_target,) index of the source joint each target joint copies, -1 where none: by role,
    else by namespace-stripped name (module docstring); by names alone, with a
    :class:`RoleFallbackWarning`, when either rig's roles cannot be found."""
    return copy_rotation_plan(source, target).mapping


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if n < 1e-9 else v / n


def _smallest_rotation(a: np.ndarray, b: np.ndarray, fallback_axis: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``a`` to unit ``b`` (about ``fallback_axis`` when opposite)."""
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis, s, c = fallback_axis, 0.0, -1.0
    else:
        axis = axis / s
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def estimate_rest_frames(skeleton: Skeleton, roles: RoleMap | None = None,
                         tolerance_degrees: float = REST_TOLERANCE_DEGREES) -> np.ndarray:
    """(J, 3, 3) estimated rest frames of ``skeleton`` relative to its canonical T-pose (module
    docstring: the arms from their rest bone directions, every other joint the identity).
    ``roles`` defaults to :func:`pipeline.rig.roles.find_roles` (a :class:`pipeline.rig.roles.RoleError`
    when they cannot be found)."""
    roles = find_roles(skeleton) if roles is None else roles
    r = roles.roles
    rest = skeleton.rest_positions()
    frames = np.broadcast_to(np.eye(3), (skeleton.num_joints, 3, 3)).copy()
    top = int(skeleton.parents[r["left_clavicle"]])
    up = _unit(rest[top] - rest[r["hips"]])
    left = _unit(rest[r["left_upper_arm"]] - rest[r["right_upper_arm"]])
    if up is None or left is None:
        return frames
    up = snap_to_axis(up)
    left = _unit(left - (left @ up) * up)
    if left is None:
        return frames
    left = snap_to_axis(left)
    left = left - (left @ up) * up
    left = left / np.linalg.norm(left)
    forward = np.cross(left, up)
    cos_tol = np.cos(np.deg2rad(tolerance_degrees))
    children = skeleton.children()

    def path_down(start: int, end: int) -> list[int]:  # start .. end's parent
        out, j = [], int(skeleton.parents[end])
        while j >= 0 and j != start:
            out.append(j)
            j = int(skeleton.parents[j])
        return [start] + out[::-1] if j == start else [start]

    def bone_frame(a: int, b: int, axis: np.ndarray) -> np.ndarray:
        d = _unit(rest[b] - rest[a])
        if d is None or d @ axis >= cos_tol:
            return np.eye(3)
        return _smallest_rotation(axis, d, forward)

    for side in SIDES:
        lateral = left if side == "left" else -left
        upper, fore, hand = (r[f"{side}_{x}"] for x in ("upper_arm", "forearm", "hand"))
        f_upper = bone_frame(upper, fore, lateral)
        f_fore = bone_frame(fore, hand, lateral)
        for j in path_down(upper, fore):
            frames[j] = f_upper
        for j in path_down(fore, hand):
            frames[j] = f_fore
        todo = [hand]
        while todo:
            j = todo.pop()
            frames[j] = f_fore
            todo.extend(children[j])
    return frames


def leg_rest_frames(skeleton: Skeleton) -> np.ndarray | None:
    """(J, 3, 3) rest frames of a rig whose legs rest more than 15 degrees from straight down
    (module docstring): ``F[j] = A[j]^T`` on each such leg's thigh and every joint below it, for
    ``A`` the global rest rotations that :func:`pipeline.rig.repose.t_pose_rotations` turns that thigh
    with; the identity elsewhere. None when no leg is that far off (every Mixamo rig) or the
    limbs cannot be found."""
    try:
        turns, roots = t_pose_rotations(skeleton), limb_roots(skeleton)
    except ReposeError:
        return None
    thighs = {skeleton.names[roots[leg]] for leg in ("left_leg", "right_leg")}
    turns = {name: rotation for name, rotation in turns.items() if name in thighs}
    if not turns:
        return None
    return np.swapaxes(global_rest_rotations(skeleton, turns), -1, -2)


def _check_rest(rest, skeleton: Skeleton, what: str) -> np.ndarray | None:
    rest = np.asarray(rest, dtype=np.float64)
    if rest.shape != (skeleton.num_joints, 3, 3):
        raise ValueError(f"{what} rest frames: expected shape ({skeleton.num_joints}, 3, 3) for its "
                         f"{skeleton.num_joints} joints, got {rest.shape}")
    if not np.all(np.isfinite(rest)) or np.abs(rest @ np.swapaxes(rest, -1, -2) - np.eye(3)).max() > 1e-6:
        raise ValueError(f"{what} rest frames must be finite rotation matrices")
    return None if np.array_equal(rest, np.broadcast_to(np.eye(3), rest.shape)) else rest


def copy_rotation_plan(source: Skeleton, target: Skeleton, source_rest=None, target_rest=None) -> CopyPlan:
    """The joint mapping and rest frames :func:`copy_rotation_retarget` uses for this rig pair.

    ``source_rest`` / ``target_rest``: (J, 3, 3) rest frames (module docstring); None estimates
    them (:func:`estimate_rest_frames`, with :func:`leg_rest_frames` on legs resting apart), or
    takes the identity where that rig's roles cannot be found.
    """
    source, target = _check_skeleton(source, "source"), _check_skeleton(target, "target")
    by_name = _name_mapping(source, target)
    source_roles = _roles_or_warn(source, "source")
    target_roles = _roles_or_warn(target, "target") if source_roles is not None else None
    by_role = source_roles is not None and target_roles is not None
    mapping = _role_mapping(source_roles, target_roles, by_name) if by_role else by_name
    rests = []
    for rest, skeleton, roles, what in ((source_rest, source, source_roles, "source"),
                                        (target_rest, target, target_roles, "target")):
        if rest is not None:
            rests.append(_check_rest(rest, skeleton, what))
        elif by_role:
            frames = estimate_rest_frames(skeleton, roles)
            legs = leg_rest_frames(skeleton)
            if legs is not None:  # the identity but on the legs, where the estimate is the identity
                frames = frames @ legs
            rests.append(_check_rest(frames, skeleton, what))
        else:
            rests.append(None)
    return CopyPlan(mapping, rests[0], rests[1], by_role)


def _to_canonical(parents: np.ndarray, local: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Lc[j] = F[p]^-1 L[j] F[j] (root L[0] F[0]); local (F, J, 3, 3)."""
    parent_rest = np.concatenate([np.eye(3)[None], rest[parents[1:]]], axis=0)
    return np.swapaxes(parent_rest, -1, -2) @ local @ rest


def _from_canonical(parents: np.ndarray, local: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """L[j] = F[p] Lc[j] F[j]^-1 (root Lc[0] F[0]^-1); local (F, J, 3, 3)."""
    parent_rest = np.concatenate([np.eye(3)[None], rest[parents[1:]]], axis=0)
    return parent_rest @ local @ np.swapaxes(rest, -1, -2)


def copy_rotation_retarget(source: Skeleton, target: Skeleton, root_position: np.ndarray,
                           rotation_6d: np.ndarray, source_root_height: float, target_root_height: float,
                           source_rest=None, target_rest=None, plan: CopyPlan | None = None):
    """Source motion (root (F, 3), local rot6d (F, J_s, 6), BVH units) -> target motion (root
    (F, 3), local rot6d (F, J_t, 6)), float32: joints matched by role, rotations transferred
    relative to each rig's rest frames (module docstring), root translation scaled by
    ``target_root_height / source_root_height``. ``plan`` (:func:`copy_rotation_plan` of the same
    rigs) saves recomputing the mapping for every clip; it replaces ``source_rest`` / ``target_rest``."""
    if plan is None:
        plan = copy_rotation_plan(source, target, source_rest, target_rest)
    rotation_6d = np.asarray(rotation_6d)
    frames = root_position.shape[0]
    if rotation_6d.shape[:2] != (frames, source.num_joints) or rotation_6d.shape[-1] != 6:
        raise ValueError(f"source rotations: expected shape ({frames}, {source.num_joints}, 6), "
                         f"got {rotation_6d.shape}")
    mapping = plan.mapping
    matched = mapping >= 0
    if plan.source_rest is not None:
        local = _to_canonical(source.parents, rotation_6d_to_matrix(rotation_6d), plan.source_rest)
        rotation_6d = matrix_to_rotation_6d(local)
    exact = plan.source_rest is None and plan.target_rest is None  # the plain local copy, bit for bit
    rot = np.broadcast_to(IDENTITY_6D if exact else IDENTITY_6D.astype(np.float64),
                          (frames, target.num_joints, 6)).copy()
    rot[:, matched] = rotation_6d[:, mapping[matched]]
    if plan.target_rest is not None:
        rot = matrix_to_rotation_6d(_from_canonical(target.parents, rotation_6d_to_matrix(rot), plan.target_rest))
    root = np.asarray(root_position, dtype=np.float32) * np.float32(target_root_height / source_root_height)
    return root.astype(np.float32), rot.astype(np.float32)
