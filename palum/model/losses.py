"""Training objective (paper, Training objective): L = L_rec + lambda_cyc L_cyc + lambda_root L_root.

Motions are compared as per-joint features (kinematics.py layout, positions in units of
the rest root height), so L_rec sees rotations and FK positions together.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from palum.model.config import PalumConfig
from palum.model.kinematics import FEATURE_DIM, JOINT_FEATURE_DIM, POSITION, ROTATION, forward_kinematics, rotation_6d_to_matrix


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the elements where ``mask`` (bool, broadcastable) is True."""
    mask = mask.expand_as(prediction)
    squared = torch.where(mask, (prediction - target) ** 2, torch.zeros_like(prediction))
    return squared.sum() / mask.sum().clamp(min=1)


def feature_mask(joint_mask: torch.Tensor) -> torch.Tensor:
    """(b, j) real joints -> (b, 1, j, 12) real feature elements: all 12 at the root, 9 elsewhere."""
    per_joint_dims = torch.full((joint_mask.shape[1],), JOINT_FEATURE_DIM, device=joint_mask.device)
    per_joint_dims[0] = FEATURE_DIM
    used = torch.arange(FEATURE_DIM, device=joint_mask.device) < per_joint_dims[:, None]  # (j, 12)
    return (joint_mask[:, :, None] & used)[:, None]


def reconstruction_loss(features_rec: torch.Tensor, features: torch.Tensor, joint_mask: torch.Tensor) -> torch.Tensor:
    """L_rec: MSE between M_A' and M_A over every real feature element, features (b, t, j, 12)."""
    return masked_mse(features_rec, features, feature_mask(joint_mask))


def cycle_loss(H_A: torch.Tensor, H_B: torch.Tensor) -> torch.Tensor:
    """L_cyc: MSE between the representations (b, t, M, d) of A and of its retargeting to B."""
    return F.mse_loss(H_B, H_A)


def root_loss(features_rec: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """L_root: MSE of the root position plus MSE of the root 6D rotation, features (b, t, j, 12)."""
    root_rec, root = features_rec[:, :, 0], features[:, :, 0]  # (b, t, 12)
    position = F.mse_loss(root_rec[..., POSITION], root[..., POSITION])
    rotation = F.mse_loss(root_rec[..., ROTATION], root[..., ROTATION])
    return position + rotation


def palum_losses(features_rec: torch.Tensor, features: torch.Tensor, joint_mask: torch.Tensor,
                 H_A: torch.Tensor, H_B: torch.Tensor, config: PalumConfig) -> dict[str, torch.Tensor]:
    """All terms and their weighted ``total``.

    Args:
        features_rec: (b, t, j, 12) features of the reconstruction M_A' = D(H_A, S_A).
        features: (b, t, j, 12) features of the source motion M_A.
        joint_mask: (b, j) real joints of S_A.
        H_A, H_B: (b, t, M, d) representations of M_A and of M_B = D(H_A, S_B).
    """
    terms = {
        "rec": reconstruction_loss(features_rec, features, joint_mask),
        "cyc": cycle_loss(H_A, H_B),
        "root": root_loss(features_rec, features),
    }
    terms["total"] = (config.lambda_rec * terms["rec"] + config.lambda_cyc * terms["cyc"]
                      + config.lambda_root * terms["root"])
    return terms


def positions_in_root_heights(root_pos: torch.Tensor, rot6d: torch.Tensor, skeleton) -> torch.Tensor:
    """(b, t, j, 3) FK positions in units of each skeleton's rest root height.

    root_pos (b, t, 3) in BVH units of ``skeleton``, rot6d (b, t, j, 6) local rotations.
    """
    root = root_pos / skeleton.root_height[:, None, None]
    positions, _ = forward_kinematics(rotation_6d_to_matrix(rot6d), root, skeleton.offsets, skeleton.parents)
    return positions


def foot_joint_mask(skeleton) -> torch.Tensor:
    """(b, j) bool: each leg group's leaf joints and their parents (toe and foot on a Mixamo rig)."""
    b, j = skeleton.joint_mask.shape
    real_child = skeleton.joint_mask.clone()
    real_child[:, 0] = False  # the root is nobody's child
    has_child = torch.zeros(b, j, dtype=torch.bool, device=skeleton.parents.device)
    has_child.scatter_(1, skeleton.parents.clamp(min=0), real_child)
    legs = skeleton.group_index[:, 1:3].flatten(1)  # (b, 2g) left + right leg slots
    in_leg = torch.zeros(b, j, dtype=torch.bool, device=legs.device)
    in_leg.scatter_(1, legs, skeleton.group_mask[:, 1:3].flatten(1))
    in_leg[:, 0] = False
    leaf = in_leg & ~has_child & skeleton.joint_mask
    parent_of_leaf = torch.zeros_like(leaf)
    parent_of_leaf.scatter_(1, torch.where(leaf, skeleton.parents, 0), leaf)
    parent_of_leaf[:, 0] = False
    return leaf | parent_of_leaf


def contact_frames(truth: torch.Tensor, feet: torch.Tensor, height: torch.Tensor,
                   contact_height: float = 0.02, contact_speed_per_frame: float = 0.005) -> torch.Tensor:
    """(b, t-1, j) bool: ground-truth foot contact for the step t -> t+1, as the evaluation's
    foot-sliding metric defines it (palum/evaluate/metrics.py ``foot_contacts``) within one window.

    truth: (b, t, j, 3) positions in root heights; feet: (b, j) the joints to test; height: (b,)
    the SAN height in root heights. Thresholds are in SAN heights (0.02) and SAN heights per
    frame (0.005 = 0.15 heights/s at 30 fps).
    """
    up = truth[..., 1]  # (b, t, j)
    near = (up[:, :-1] - up.min(dim=1, keepdim=True).values) <= contact_height * height[:, None, None]
    speed = (truth[:, 1:] - truth[:, :-1]).norm(dim=-1)
    slow = speed <= contact_speed_per_frame * height[:, None, None]
    return near & slow & feet[:, None, :]


def paired_losses(root_pos: torch.Tensor, rot6d: torch.Tensor, true_root_pos: torch.Tensor,
                  true_rot6d: torch.Tensor, skeleton) -> dict[str, torch.Tensor]:
    """The paired terms: the retargeted motion against the target character's own take.

    Args:
        root_pos, rot6d: (b, t, 3) BVH units and (b, t, j, 6) predicted on ``skeleton`` (B).
        true_root_pos, true_rot6d: the same clip and frames as performed by B.

    Returns ``pos`` (MSE of global joint positions in B's rest-root-height units, what the
    evaluation error measures up to the height convention), ``rot`` (MSE of the 6D local
    rotations), ``vel`` (MSE of the frame-to-frame joint displacements, against jitter
    and foot sliding), each over real joints only, and ``contact`` (the horizontal
    frame-to-frame displacement error of the foot joints on the frames where B's own foot
    is planted, :func:`contact_frames`; 0 in a batch without contact).
    """
    mask = skeleton.joint_mask[:, None, :, None]  # (b, 1, j, 1)
    predicted = positions_in_root_heights(root_pos, rot6d, skeleton)
    truth = positions_in_root_heights(true_root_pos, true_rot6d, skeleton)
    step_error = (predicted[:, 1:] - predicted[:, :-1]) - (truth[:, 1:] - truth[:, :-1])  # (b, t-1, j, 3)
    velocity = masked_mse(step_error, torch.zeros_like(step_error), mask)
    planted = contact_frames(truth, foot_joint_mask(skeleton), skeleton.body_height / skeleton.root_height)
    weight = planted.to(step_error.dtype)
    horizontal = step_error[..., 0] ** 2 + step_error[..., 2] ** 2  # (b, t-1, j)
    contact = (horizontal * weight).sum() / weight.sum().clamp(min=1.0)
    return {"pos": masked_mse(predicted, truth, mask), "rot": masked_mse(rot6d, true_rot6d, mask), "vel": velocity,
            "contact": contact}
