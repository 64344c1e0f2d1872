"""Metric kernels of the evaluation (pure numpy, no torch): SAN's position error, end-effector and
foot joints, ground-truth foot contacts and foot sliding, FK positions from a results row.

The formulas and the averaging order above them: palum.evaluate.run's module docstring.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pipeline.rig.joint_words import GROUP_NAMES, name_tokens
from pipeline.rig.rotations import rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton, forward_kinematics

from palum.evaluate.options import EvalOptions

__all__ = ["EvalOptions", "clip_error", "end_effector_joints", "foot_joints", "foot_contacts", "foot_sliding",
           "clip_positions"]


def clip_error(pred: np.ndarray, gt: np.ndarray, height: float, joints: Sequence[int] | None = None) -> float:
    """mean over frames, joints and xyz of ((pred - gt) / height)**2 (SAN's error)."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    if joints is not None:
        pred, gt = pred[:, list(joints)], gt[:, list(joints)]
    if pred.size == 0:
        return float("nan")
    return float(np.mean(((pred - gt) / float(height)) ** 2))


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for j in range(1, len(parents)):
        kids[int(parents[j])].append(j)
    return kids


def end_effector_joints(parents: np.ndarray, groups: Sequence[Sequence[int]]) -> list[int]:
    """Leaf joints of the leg, arm and head groups (feet/toes, hands, head end), sorted."""
    kids = _children(np.asarray(parents))
    out: set[int] = set()
    for g in range(1, len(GROUP_NAMES)):
        out.update(j for j in groups[g] if j > 0 and not kids[j])
    return sorted(out)


_FOOT_WORDS = {"foot", "ankle", "toe", "toebase", "ball", "toes"}


def foot_joints(names: Sequence[str], parents: np.ndarray, groups: Sequence[Sequence[int]]) -> list[int]:
    """Foot joints of both legs: leg-group joints named foot/ankle/toe/ball, else each leg's leaf and its parent."""
    kids = _children(np.asarray(parents))
    out: set[int] = set()
    for g in (GROUP_NAMES.index("left_leg"), GROUP_NAMES.index("right_leg")):
        named = [j for j in groups[g] if j > 0 and (set(name_tokens(names[j])) & _FOOT_WORDS
                                                    or any(w in "".join(name_tokens(names[j]))
                                                           for w in ("foot", "ankle", "toe")))]
        if named:
            out.update(named)
        else:
            for leaf in (j for j in groups[g] if j > 0 and not kids[j]):
                out.add(leaf)
                if int(parents[leaf]) > 0:
                    out.add(int(parents[leaf]))
    return sorted(out)


def foot_contacts(gt: np.ndarray, feet: Sequence[int], fps: float, height: float,
                  options: EvalOptions = EvalOptions()) -> np.ndarray:
    """(F - 1, len(feet)) bool: ground-truth contact of each foot joint on frame t (for the step t -> t+1)."""
    gt = np.asarray(gt, dtype=np.float64)[:, list(feet)]
    if gt.shape[0] < 2 or not len(feet):
        return np.zeros((max(gt.shape[0] - 1, 0), len(feet)), dtype=bool)
    up = gt[..., options.up_axis]
    low = up.min(axis=0, keepdims=True)
    near = (up[:-1] - low) <= options.contact_height * height
    speed = np.linalg.norm(np.diff(gt, axis=0), axis=-1) * fps / height
    return near & (speed <= options.contact_speed)


def _horizontal_speed(positions: np.ndarray, fps: float, height: float, up_axis: int) -> np.ndarray:
    step = np.diff(np.asarray(positions, dtype=np.float64), axis=0)
    keep = [a for a in range(3) if a != up_axis]
    return np.linalg.norm(step[..., keep], axis=-1) * fps / height


def foot_sliding(pred: np.ndarray, gt: np.ndarray, feet: Sequence[int], fps: float, height: float,
                 options: EvalOptions = EvalOptions()) -> tuple[float, float, int]:
    """(predicted sliding, ground-truth sliding, contact samples) in target heights per second.

    NaN sliding when the ground truth has no contact frame.
    """
    contact = foot_contacts(gt, feet, fps, height, options)
    n = int(contact.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    feet = list(feet)
    pred_speed = _horizontal_speed(np.asarray(pred)[:, feet], fps, height, options.up_axis)
    gt_speed = _horizontal_speed(np.asarray(gt)[:, feet], fps, height, options.up_axis)
    return float(pred_speed[contact].mean()), float(gt_speed[contact].mean()), n


def clip_positions(skeleton: Skeleton, root_position: np.ndarray, rotation_6d: np.ndarray) -> np.ndarray:
    """(F, J, 3) global positions from a root trajectory and local 6D rotations on ``skeleton``."""
    rot = rotation_6d_to_matrix(np.asarray(rotation_6d, dtype=np.float64))
    frames = rot.shape[0]
    trans = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    trans[:, 0] = np.asarray(root_position, dtype=np.float64).reshape(frames, 3)
    return forward_kinematics(skeleton.parents, rot, trans)[0]
