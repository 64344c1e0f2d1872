"""Rotations, forward kinematics and the per-joint motion features (torch).

Conventions (docs/CONVENTIONS.md):

- rotation matrices act on column vectors, ``p_world = R @ p_local``;
- 6D rotation = the first two *columns* of the matrix, ``[R00, R10, R20, R01, R11, R21]``,
  mapped back to a matrix by Gram-Schmidt (Zhou et al. 2019);
- ``G[j] = G[parent[j]] @ L[j]`` and ``P[j] = P[parent[j]] + G[parent[j]] @ offset[j]``;
  the root's local rotation is its global rotation and ``P[0]`` is the root position;
- joints are ordered parents-before-children; a padded joint has parent 0 and a zero offset.

Feature layout of one joint (12 numbers, see :func:`motion_features`)::

    [0:3]  position   root: global position; other joints: position relative to the root,
                      in world axes (from FK); all in units of the rest root height
    [3:9]  rotation   6D local rotation (the root's is global)
    [9:12] velocity   root only: position difference to the previous frame; zeros elsewhere
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

if TYPE_CHECKING:
    from palum.model.skeleton_batch import SkeletonBatch

FEATURE_DIM = 12
JOINT_FEATURE_DIM = 9
POSITION = slice(0, 3)
ROTATION = slice(3, 9)
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def rotation_6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """6D rotations (..., 6) -> rotation matrices (..., 3, 3) by Gram-Schmidt.

    The two 3-vectors are the (unnormalised) first and second columns. A zero input
    gives a zero matrix rather than NaN (normalisation uses an epsilon), so padded
    joints never poison gradients.
    """
    if rot6d.shape[-1] != 6:
        raise ValueError(f"expected 6D rotations of shape (..., 6), got {tuple(rot6d.shape)}")
    column0, column1 = rot6d[..., :3], rot6d[..., 3:]
    basis0 = F.normalize(column0, dim=-1)
    basis1 = F.normalize(column1 - (basis0 * column1).sum(-1, keepdim=True) * basis0, dim=-1)
    basis2 = torch.linalg.cross(basis0, basis1, dim=-1)
    return torch.stack((basis0, basis1, basis2), dim=-1)


def matrix_to_rotation_6d(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> 6D rotations (..., 6): ``[R00, R10, R20, R01, R11, R21]``."""
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"expected rotation matrices of shape (..., 3, 3), got {tuple(matrix.shape)}")
    return torch.cat((matrix[..., :, 0], matrix[..., :, 1]), dim=-1)


def forward_kinematics(
    local_rot: torch.Tensor, root_pos: torch.Tensor, offsets: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Global joint positions and rotations of a batch of skeletons.

    Args:
        local_rot: (B, T, J, 3, 3) local rotations; joint 0's is the root's global rotation.
        root_pos: (B, T, 3) root positions.
        offsets: (B, J, 3) rest offsets to the parent, in the unit of ``root_pos``
            (joint 0's offset is not used).
        parents: (B, J) long parent indices, parents before children; ``parents[:, 0]``
            is ignored (-1 for the root).

    Returns:
        global_pos (B, T, J, 3) and global_rot (B, T, J, 3, 3).
    """
    num_joints = local_rot.shape[2]
    rotations = local_rot.unbind(dim=2)  # J tensors (B, T, 3, 3): one unbind, not J selects
    offset_list = offsets.unbind(dim=1)  # J tensors (B, 3)
    parents_cpu = parents.detach().cpu()
    global_rot = [rotations[0]]
    global_pos = [root_pos]
    # Each sample has its own topology; batches hold few distinct skeletons, so joint j's
    # parent is picked per distinct parent index with torch.where (cheap forward and backward).
    for j in range(1, num_joints):
        column = parents_cpu[:, j]
        distinct = torch.unique(column).tolist()
        parent_rot, parent_pos = global_rot[distinct[0]], global_pos[distinct[0]]
        for p in distinct[1:]:
            pick = (column == p).to(local_rot.device)
            parent_rot = torch.where(pick[:, None, None, None], global_rot[p], parent_rot)
            parent_pos = torch.where(pick[:, None, None], global_pos[p], parent_pos)
        bone = (parent_rot @ offset_list[j][:, None, :, None]).squeeze(-1)  # (B, T, 3)
        global_pos.append(parent_pos + bone)
        global_rot.append(parent_rot @ rotations[j])
    return torch.stack(global_pos, dim=2), torch.stack(global_rot, dim=2)


def root_velocity(root_pos: torch.Tensor) -> torch.Tensor:
    """(B, T, 3) positions -> (B, T, 3) difference to the previous frame (frame 0 copies frame 1)."""
    if root_pos.shape[1] < 2:
        return torch.zeros_like(root_pos)
    step = root_pos[:, 1:] - root_pos[:, :-1]
    return torch.cat((step[:, :1], step), dim=1)


def motion_features(root_pos: torch.Tensor, rot6d: torch.Tensor, skeleton: "SkeletonBatch") -> torch.Tensor:
    """Per-joint input features of a motion (paper, Spatial Space Attention).

    Args:
        root_pos: (B, T, 3) root positions in the BVH units of ``skeleton``.
        rot6d: (B, T, J, 6) 6D local rotations (the root's is global).
        skeleton: the motion's skeletons, J joints after padding.

    Returns:
        (B, T, J, 12) features in the layout of this module's docstring, positions in units
        of each skeleton's rest root height; zero at padded joints.
    """
    root_pos = root_pos / skeleton.root_height[:, None, None]  # (B, T, 3) root-height units
    positions, _ = forward_kinematics(rotation_6d_to_matrix(rot6d), root_pos, skeleton.offsets, skeleton.parents)
    relative_pos = positions - positions[:, :, :1]  # (B, T, J, 3), world axes
    root = torch.cat((root_pos, rot6d[:, :, 0], root_velocity(root_pos)), dim=-1)  # (B, T, 12)
    joints = torch.cat(
        (relative_pos[:, :, 1:], rot6d[:, :, 1:], torch.zeros_like(relative_pos[:, :, 1:])), dim=-1
    )  # (B, T, J-1, 12)
    features = torch.cat((root[:, :, None], joints), dim=2)
    return torch.where(skeleton.joint_mask[:, None, :, None], features, torch.zeros_like(features))
