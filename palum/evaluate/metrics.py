"""Metric kernels of the evaluation (pure numpy, no torch): SAN's position error, end-effector
joints, foot sliding on the ground truth's contacts (foot joints and the contact rule live in
pipeline.quality.contact, shared with the quality signals), FK positions from a results row.

The formulas and the averaging order above them: palum.evaluate.run's module docstring.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pipeline.quality.contact import foot_contacts, foot_joints, horizontal_speed
from pipeline.rig.joint_words import GROUP_NAMES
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


def foot_sliding(pred: np.ndarray, gt: np.ndarray, feet: Sequence[int], fps: float, height: float,
                 options: EvalOptions = EvalOptions()) -> tuple[float, float, int]:
    """(predicted sliding, ground-truth sliding, contact samples) in target heights per second,
    on the ground truth's contact frames (pipeline.quality.contact.foot_contacts).

    NaN sliding when the ground truth has no contact frame.
    """
    contact = foot_contacts(gt, feet, fps, height, options)
    n = int(contact.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    feet = list(feet)
    pred_speed = horizontal_speed(np.asarray(pred)[:, feet], fps, height, options.up_axis)
    gt_speed = horizontal_speed(np.asarray(gt)[:, feet], fps, height, options.up_axis)
    return float(pred_speed[contact].mean()), float(gt_speed[contact].mean()), n


def clip_positions(skeleton: Skeleton, root_position: np.ndarray, rotation_6d: np.ndarray) -> np.ndarray:
    """(F, J, 3) global positions from a root trajectory and local 6D rotations on ``skeleton``."""
    rot = rotation_6d_to_matrix(np.asarray(rotation_6d, dtype=np.float64))
    frames = rot.shape[0]
    trans = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    trans[:, 0] = np.asarray(root_position, dtype=np.float64).reshape(frames, 3)
    return forward_kinematics(skeleton.parents, rot, trans)[0]
