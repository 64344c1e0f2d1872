"""Armatures (Blender's bones) <-> BVH-like skeletons and motions, in numpy alone (no bpy).

Blender gives a bone's rest frame as ``matrix_local`` (4x4, armature space: the bone's head is
its translation, its Y axis points along the bone) and its posed frame as ``matrix`` (the pose
bone, armature space). The project's rigs are BVH-like: joint frames world-aligned at rest
(identity rest rotations), offsets from the parent's joint, column vectors (docs/CONVENTIONS.md).
The conversion is Blender's own BVH exporter's (io_anim_bvh): positions and offsets in armature
space, a joint's global rotation ``G = R_pose @ R_rest^T`` (the bone's rotation away from its rest
frame, so every rest rotation is the identity), local rotations ``L = G_parent^T @ G``, local
translations ``G_parent^T (P - P_parent)`` (the rest offset for a bone that does not move
against its parent).

:func:`pose_matrices` is the inverse (a motion -> each bone's posed ``matrix``) and
:func:`pose_basis` turns those into the bones' animated channels (``matrix_basis``: location and
rotation relative to the rest, as actions key them).
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.skeleton import Motion, Skeleton, forward_kinematics

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def depth_first(parents: list[int], order: list[int] | None = None) -> list[int]:
    """Bone indices in pre-order (parents before children, each bone's children in ``order``,
    default index order): the order Blender's BVH exporter writes them in."""
    rank = {b: k for k, b in enumerate(order if order is not None else range(len(parents)))}
    kids: dict[int, list[int]] = {}
    for b, p in enumerate(parents):
        kids.setdefault(p, []).append(b)
    out: list[int] = []
    todo = sorted(kids.get(-1, []), key=rank.__getitem__, reverse=True)
    while todo:
        b = todo.pop()
        out.append(b)
        todo.extend(sorted(kids.get(b, []), key=rank.__getitem__, reverse=True))
    return out


def orthonormal(matrices: np.ndarray) -> np.ndarray:
    """The nearest rotations (polar decomposition, via SVD) to (..., 3, 3) matrices that are rotations
    up to float32 rounding or a uniform scale."""
    u, _, vt = np.linalg.svd(matrices)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    if np.any(flip):
        u[flip, :, -1] *= -1
        r = u @ vt
    return r


def skeleton_from_rest(names: list[str], parents: list[int], rest: np.ndarray, tails: np.ndarray,
                       moving: np.ndarray | None = None) -> Skeleton:
    """A BVH-like skeleton from bones in pre-order (``parents[j] < j``): ``rest`` (J, 4, 4) the bones'
    ``matrix_local``, ``tails`` (J, 3) their tails (a leaf's End Site). ``moving`` (J,) bool: bones
    that translate against their parent in some frame get position channels (the root always does)."""
    rest = np.asarray(rest, dtype=np.float64)
    heads = rest[:, :3, 3]
    offsets = heads.copy()
    for j in range(1, len(names)):
        offsets[j] = heads[j] - heads[parents[j]]
    channels = [ROOT_CHANNELS if j == 0 or (moving is not None and moving[j]) else JOINT_CHANNELS
                for j in range(len(names))]
    has_child = set(parents[1:])
    ends = {j: np.asarray(tails[j], dtype=np.float64) - heads[j] for j in range(len(names)) if j not in has_child}
    return Skeleton(list(names), np.array(parents), offsets, channels, ends)


def motion_from_pose(skeleton: Skeleton, rest: np.ndarray, pose: np.ndarray, frame_time: float,
                     tolerance: float = 1e-6) -> tuple[Motion, np.ndarray]:
    """(the motion, (J,) bool: the joints that translate against their parent) from the bones'
    posed ``matrix`` (F, J, 4, 4) and rest ``matrix_local`` (J, 4, 4), both in armature space.
    A joint whose local translation is its rest offset to ``tolerance`` of the rig's size in every
    frame gets the offset itself (as a BVH joint without position channels)."""
    rest = np.asarray(rest, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    parents = skeleton.parents
    global_rot = orthonormal(pose[:, :, :3, :3]) @ np.swapaxes(orthonormal(rest[:, :3, :3]), -1, -2)
    positions = pose[:, :, :3, 3]
    local = global_rot.copy()
    local[:, 1:] = np.swapaxes(global_rot[:, parents[1:]], -1, -2) @ global_rot[:, 1:]
    trans = np.empty_like(positions)
    trans[:, 0] = positions[:, 0]
    step = (positions[:, 1:] - positions[:, parents[1:]])[..., None]
    trans[:, 1:] = (np.swapaxes(global_rot[:, parents[1:]], -1, -2) @ step)[..., 0]
    size = max(float(np.ptp(skeleton.rest_positions(), axis=0).max()), 1e-12)
    moving = np.zeros(skeleton.num_joints, dtype=bool)
    if len(trans):
        moving[1:] = np.abs(trans[:, 1:] - skeleton.offsets[1:]).max(axis=(0, 2)) > tolerance * size
    still = ~moving
    still[0] = False
    trans[:, still] = skeleton.offsets[still]
    return Motion(local, trans, float(frame_time)), moving


def pose_matrices(skeleton: Skeleton, motion: Motion, rest: np.ndarray) -> np.ndarray:
    """The inverse of :func:`motion_from_pose`: each bone's posed ``matrix`` (F, J, 4, 4) in armature
    space, for a motion on the skeleton :func:`skeleton_from_rest` made of bones with rest ``rest``."""
    positions, global_rot = forward_kinematics(skeleton.parents, motion.rotations, motion.translations)
    frames, joints = positions.shape[:2]
    out = np.zeros((frames, joints, 4, 4))
    out[..., :3, :3] = global_rot @ orthonormal(np.asarray(rest, dtype=np.float64)[:, :3, :3])
    out[..., :3, 3] = positions
    out[..., 3, 3] = 1.0
    return out


def pose_basis(parents: np.ndarray, rest: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The bones' ``matrix_basis`` (F, J, 4, 4), their animated location and rotation, for posed
    ``matrix`` ``pose`` (F, J, 4, 4): Blender poses a bone as ``pose_parent @ (rest_parent^-1 @ rest)
    @ basis`` (the root: ``rest @ basis``), bones inheriting rotation and location, unscaled."""
    rest = np.asarray(rest, dtype=np.float64)
    inv_rest = np.linalg.inv(rest)
    basis = np.empty_like(pose)
    basis[:, 0] = inv_rest[0] @ pose[:, 0]
    p = np.asarray(parents)[1:]
    relative = inv_rest[p] @ rest[1:]  # a bone's rest frame in its parent's
    basis[:, 1:] = np.linalg.inv(relative) @ np.linalg.inv(pose[:, p]) @ pose[:, 1:]
    return basis


def matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z), w >= 0, of (..., 3, 3) rotation matrices."""
    m = np.asarray(matrices, dtype=np.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
    ], -2)  # (..., 4, 4): each row 4x a quaternion scaled by one of its components
    diag = np.stack([1 + trace, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                     1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def bone_tails(skeleton: Skeleton, length: float | None = None) -> np.ndarray:
    """(J, 3) rest tails for building bones from a skeleton: a joint's first child's head (or its End
    Site); a joint whose child sits on it, or without either, points up its parent's direction."""
    heads = skeleton.rest_positions()
    kids = skeleton.children()
    size = float(np.ptp(heads, axis=0).max()) if skeleton.num_joints > 1 else 1.0
    length = length or 0.05 * max(size, 1e-6)
    tails = np.empty_like(heads)
    for j in range(skeleton.num_joints):
        step = None
        for k in kids[j]:
            if np.linalg.norm(skeleton.offsets[k]) > 1e-6 * size:
                step = skeleton.offsets[k]
                break
        if step is None and j in skeleton.end_sites and np.linalg.norm(skeleton.end_sites[j]) > 1e-6 * size:
            step = skeleton.end_sites[j]
        if step is None:
            p = skeleton.parents[j]
            direction = skeleton.offsets[j] if p >= 0 and np.linalg.norm(skeleton.offsets[j]) > 1e-6 * size \
                else np.array([0.0, 1.0, 0.0])
            step = direction / np.linalg.norm(direction) * length
        tails[j] = heads[j] + step
    return tails
