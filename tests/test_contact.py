"""The paired foot-contact term (palum/model/losses.py)."""

from __future__ import annotations

import torch

from palum.model.kinematics import IDENTITY_6D
from palum.model.losses import contact_frames, foot_joint_mask, paired_losses
from palum.model.skeleton_batch import SkeletonBatch
from tests.test_model import LEFT_LEG, RIGHT_LEG, humanoid


def test_foot_joints_are_each_legs_last_two_joints():
    skeleton = humanoid(0, leg=4)
    feet = foot_joint_mask(SkeletonBatch.from_skeletons([skeleton]))[0]
    expected = set(skeleton.groups[LEFT_LEG][-2:]) | set(skeleton.groups[RIGHT_LEG][-2:])
    assert set(torch.nonzero(feet).flatten().tolist()) == expected


def test_contact_needs_a_low_and_slow_foot():
    # (1, 3 frames, 2 joints): joint 0 planted on the floor, joint 1 low but fast
    truth = torch.tensor([[[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                           [[0.001, 0.0, 0.0], [0.5, 0.0, 0.0]],
                           [[0.002, 0.0, 0.0], [1.0, 0.0, 0.0]]]])
    planted = contact_frames(truth, torch.tensor([[True, True]]), torch.tensor([2.0]))
    assert planted[0, :, 0].all() and not planted[0, :, 1].any()
    none = contact_frames(truth, torch.tensor([[False, True]]), torch.tensor([2.0]))
    assert not none.any()


def test_contact_term_is_zero_on_the_truth_and_grows_with_sliding():
    skeleton = SkeletonBatch.from_skeletons([humanoid(0, leg=3)])
    frames, joints = 8, skeleton.max_joints
    rot6d = torch.tensor(IDENTITY_6D).expand(1, frames, joints, 6).clone()
    root = torch.zeros(1, frames, 3)
    root[..., 1] = skeleton.root_height  # standing still: every foot planted
    exact = paired_losses(root, rot6d, root, rot6d, skeleton)
    assert exact["contact"].item() == 0.0
    sliding = root.clone()
    sliding[..., 0] = torch.linspace(0, 20, frames)  # the whole body slides along x
    slid = paired_losses(sliding, rot6d, root, rot6d, skeleton)
    assert slid["contact"].item() > 0
    assert slid["contact"].item() > slid["vel"].item()  # only planted feet count, horizontally
