"""PALUM: part-based attention for unified motion retargeting (paper, Figure 2).

Dimension key:
    b  batch                    t  time (frames)
    j  joints (padded)          n  body-part groups (6)
    g  slots per group (padded) s  decoder slots per frame (real group slots, packed)
    m  queries per group        M  part tokens per frame, n * m
    d  model width              12 per-joint feature size (kinematics.py layout)

    E (MotionEncoder):       motion (b, t, j, 12) + skeleton A -> H (b, t, M, d)
    D (RetargetingDecoder):  H (b, t, M, d) + skeleton B + noise (b, t, j, 12) -> motion on B

Positions inside the model are in units of each skeleton's rest root height; motions
enter and leave in BVH units (a root position is divided by the source's root height on
the way in and multiplied by the target's on the way out).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from palum.model import losses
from palum.model.config import PalumConfig
from palum.model.kinematics import (
    FEATURE_DIM,
    POSITION,
    forward_kinematics,
    motion_features,
    rotation_6d_to_matrix,
)
from palum.model.modules import (
    MLP,
    AttentionPooling,
    DecoderBlock,
    FactorisedSpaceTimeBlock,
    JointFeatureLift,
    MotionHead,
    PackedSlots,
    SkeletonEmbedding,
    SpaceTimeBlock,
    gather_joints,
    pack_slots,
    scatter_to_joints,
    sinusoidal_encoding,
)
from palum.model.skeleton_batch import NUM_GROUPS, SkeletonBatch, TrainingBatch


def mask_random_joints(tokens: torch.Tensor, prob: float) -> torch.Tensor:
    """Zeroes the tokens (b, t, j, d) of random non-root joints, one draw per sample and joint."""
    b, _, j, _ = tokens.shape
    keep = torch.rand(b, 1, j, 1, device=tokens.device) >= prob
    keep[:, :, 0] = True  # the root carries the trajectory
    return tokens * keep.to(tokens.dtype)


def without_joint_positions(features: torch.Tensor) -> torch.Tensor:
    """Features (b, t, j, 12) with the root-relative positions of non-root joints zeroed."""
    features = features.clone()
    features[:, :, 1:, POSITION] = 0.0
    return features


def horizontal_root_scale(height_weight: float, source_root_height, source_height, target_root_height,
                          target_height):
    """Factor from the source's horizontal root displacement to the target's, in BVH units:
    (H_B / H_A)^w * (R_B / R_A)^(1 - w) with H the SAN heights, R the rest root heights and
    w = ``height_weight`` (config.root_scale_height_weight; 0 = the rest root height ratio).
    Floats or tensors of one shape."""
    ratio = target_root_height / source_root_height
    if height_weight == 0:
        return ratio
    return (target_height / source_height) ** height_weight * ratio ** (1.0 - height_weight)


class SourceContext(NamedTuple):
    """What the decoder may read of the source besides H (config switches, both off in the paper).

    joint_tokens: (b, t, j_A, d) the encoder's joint tokens before pooling (``decoder_joint_memory``);
    joint_mask: (b, j_A) real source joints;
    root: (b, t, 3) source root positions in units of the source's rest root height
    (``root_residual``);
    root_height, height: (b,) the source's rest root height and SAN height, BVH units
    (``root_residual``; for :func:`horizontal_root_scale`).
    """

    joint_tokens: torch.Tensor | None
    joint_mask: torch.Tensor | None
    root: torch.Tensor | None
    root_height: torch.Tensor | None = None
    height: torch.Tensor | None = None

    def select(self, index: torch.Tensor) -> "SourceContext":
        """The contexts at ``index`` (b',) along the batch (one source window, many targets)."""
        return SourceContext(*(None if x is None else x[index] for x in self))


class MotionEncoder(nn.Module):
    """E: skeleton-agnostic motion representation H (paper, Figure 2a left).

    Spatial attention pools each body part's joints into m tokens per frame; a temporal
    transformer then mixes the M = 6m part tokens over time and parts.
    """

    def __init__(self, config: PalumConfig):
        super().__init__()
        self.config = config
        d = config.d_model
        self.lift = JointFeatureLift(d)
        self.skeleton_embedding = SkeletonEmbedding(config.name_emb_dim, d)
        self.pooling = AttentionPooling(d, NUM_GROUPS, config.queries_per_group, config.n_heads)
        # Tells the temporal transformer which part query a token came from.
        self.part_embedding = nn.Parameter(torch.randn(config.part_tokens, d) * 0.02)
        block = SpaceTimeBlock if config.attention == "joint" else FactorisedSpaceTimeBlock
        self.blocks = nn.ModuleList(
            block(d, config.n_heads, config.ff_dim, config.dropout) for _ in range(config.encoder_layers))
        self.norm = nn.LayerNorm(d)

    def forward(self, features: torch.Tensor, skeleton: SkeletonBatch) -> torch.Tensor:
        """Features (b, t, j, 12) of a motion on ``skeleton`` -> H (b, t, M, d)."""
        return self.encode(features, skeleton)[0]

    def encode(self, features: torch.Tensor, skeleton: SkeletonBatch) -> tuple[torch.Tensor, SourceContext]:
        """H (b, t, M, d) and the :class:`SourceContext` the config lets the decoder read."""
        tokens = self.joint_tokens(features, skeleton)  # (b, t, j, d)
        H = self.temporal(self.pool_parts(tokens, skeleton))
        memory, residual = self.config.decoder_joint_memory, self.config.root_residual
        context = SourceContext(
            tokens if memory else None, skeleton.joint_mask if memory else None,
            features[:, :, 0, POSITION] if residual else None,
            skeleton.root_height if residual else None, skeleton.body_height if residual else None)
        return H, context

    def temporal(self, x: torch.Tensor) -> torch.Tensor:
        """Part tokens (b, t, M, d) + time encoding -> the temporal transformer -> H (b, t, M, d)."""
        time = sinusoidal_encoding(torch.arange(x.shape[1], device=x.device), x.shape[3], x.dtype)  # (t, d)
        x = x + time[:, None]
        for block in self.blocks:
            x = block(x)
        return self.norm(x)  # (b, t, M, d)

    def joint_tokens(self, features: torch.Tensor, skeleton: SkeletonBatch) -> torch.Tensor:
        """Lifted motion (with the ablations applied) + name and T-pose embeddings, (b, t, j, d)."""
        if not self.config.use_position_features:
            features = without_joint_positions(features)
        motion = self.lift(features)  # (b, t, j, d)
        if self.training and self.config.joint_mask_prob > 0:
            motion = mask_random_joints(motion, self.config.joint_mask_prob)
        return motion + self.skeleton_embedding(skeleton)[:, None]

    def pool_parts(self, tokens: torch.Tensor, skeleton: SkeletonBatch) -> torch.Tensor:
        """Joint tokens (b, t, j, d) -> M = 6m part tokens per frame (b, t, M, d)."""
        group_index, group_mask = skeleton.group_slots(self.config.shared_joints)  # (b, n, g)
        b, t, _, d = tokens.shape
        n, g = group_index.shape[1:]
        slots = gather_joints(tokens, group_index.flatten(1)).view(b, t, n, g, d)  # (b, t, n, g, d)
        slots = slots + sinusoidal_encoding(torch.arange(g, device=slots.device), d, slots.dtype)  # position in group
        parts = self.pooling(slots, group_mask)  # (b, t, n, m, d)
        return parts.flatten(2, 3) + self.part_embedding


class RetargetingDecoder(nn.Module):
    """D: motion on a target skeleton from H and uniform noise (paper, Figure 2a right).

    Each target joint starts as uniform noise in [0, 1) plus what it is (name, T-pose);
    tokens are the real slots of all six groups (a shared joint has one per group), plus
    where the slot sits in its group and which group it is. Each block lets a frame's slots
    attend to each other and cross-attend to the same frame's M memory tokens MLP(H).
    Attention stays within a frame (t * s queries over t * M keys would be too slow on
    CPU); temporal context comes from H, whose encoder sees all frames. The slots of a
    shared joint are averaged back into one joint before the output head.
    """

    def __init__(self, config: PalumConfig):
        super().__init__()
        self.config = config
        d = config.d_model
        self.lift = JointFeatureLift(d)
        self.skeleton_embedding = SkeletonEmbedding(config.name_emb_dim, d)
        # Tells slots of different groups apart (a shared joint has a slot in each).
        self.group_embedding = nn.Parameter(torch.randn(NUM_GROUPS, d) * 0.02)
        self.memory = MLP(d, config.ff_dim, d)
        # Optional second memory: the source's joint tokens (config.decoder_joint_memory).
        self.joint_memory = MLP(d, config.ff_dim, d) if config.decoder_joint_memory else None
        self.blocks = nn.ModuleList(
            DecoderBlock(d, config.n_heads, config.ff_dim, config.dropout) for _ in range(config.decoder_layers))
        self.head = MotionHead(d)

    def forward(self, H: torch.Tensor, skeleton: SkeletonBatch, noise: torch.Tensor | None = None,
                generator: torch.Generator | None = None,
                source: SourceContext | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """H (b, t, M, d) -> root positions (b, t, 3) in BVH units of ``skeleton`` and 6D local rotations (b, t, j, 6).

        ``noise`` (b, t, j, 12) replaces the uniform draw; otherwise it is drawn with
        ``generator`` (seed one for deterministic inference). Like features, the root's
        noise uses all 12 numbers and every other joint's the first 9.
        """
        b, t = H.shape[:2]
        if noise is None:
            noise = torch.rand(b, t, skeleton.max_joints, FEATURE_DIM, generator=generator,
                               device=H.device, dtype=H.dtype)
        if self.config.decoder_noise_scale != 1.0:
            noise = noise * self.config.decoder_noise_scale
        tokens = self.lift(noise) + self.skeleton_embedding(skeleton)[:, None]  # (b, t, j, d)
        slots = pack_slots(*skeleton.group_slots(self.config.shared_joints))  # (b, s) slot layout
        x = gather_joints(tokens, slots.joint) + self.slot_embedding(slots)[:, None]  # (b, t, s, d)
        memory, memory_mask = self.memory(H), None  # (b, t, M, d)
        if self.joint_memory is not None:
            if source is None or source.joint_tokens is None:
                raise ValueError("decoder_joint_memory needs the source's joint tokens (MotionEncoder.encode)")
            memory = torch.cat((memory, self.joint_memory(source.joint_tokens)), dim=2)  # (b, t, M + j_A, d)
            memory_mask = torch.cat((source.joint_mask.new_ones(b, H.shape[2]), source.joint_mask), dim=1)
        x = self.attend(x, slots.mask, memory, memory_mask)  # (b, t, s, d)
        joints = scatter_to_joints(x, slots.joint, slots.mask, skeleton.max_joints)  # (b, t, j, d)
        root_pos, rot6d = self.head(joints, skeleton.joint_mask)
        if self.config.root_residual:
            if source is None or source.root is None:
                raise ValueError("root_residual needs the source's root (MotionEncoder.encode)")
            root_pos = root_pos + self.base_root_path(source, skeleton)  # a displacement from it, root heights
        return root_pos * skeleton.root_height[:, None, None], rot6d

    def base_root_path(self, source: SourceContext, skeleton: SkeletonBatch) -> torch.Tensor:
        """The source's root path (b, t, 3) in the target's root heights: heights as they are (both
        in root-height units), x/z by :func:`horizontal_root_scale` (converted to root heights)."""
        weight = self.config.root_scale_height_weight
        if weight == 0:
            return source.root
        if source.root_height is None or source.height is None:
            raise ValueError("root_scale_height_weight needs the source's heights (MotionEncoder.encode)")
        scale = horizontal_root_scale(weight, source.root_height, source.height, skeleton.root_height,
                                      skeleton.body_height)  # (b,) BVH units
        factor = scale * source.root_height / skeleton.root_height  # (b,) root heights A -> B
        one = torch.ones_like(factor)
        return source.root * torch.stack((factor, one, factor), dim=-1)[:, None, :]

    def slot_embedding(self, slots: PackedSlots) -> torch.Tensor:
        """(b, s, d): sinusoidal position within the group + learned group embedding."""
        group = self.group_embedding[slots.group]
        return sinusoidal_encoding(slots.position, group.shape[-1], group.dtype) + group

    def attend(self, x: torch.Tensor, slot_mask: torch.Tensor, memory: torch.Tensor,
               memory_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Decoder blocks, frame by frame: slots x (b, t, s, d), slot_mask (b, s), memory (b, t, K, d),
        memory_mask (b, K) or None (every memory token real)."""
        b, t, s, d = x.shape
        frame_mask = slot_mask[:, None].expand(b, t, s).reshape(b * t, s)
        frame_memory = memory.reshape(b * t, memory.shape[2], d)
        frame_memory_mask = (None if memory_mask is None else
                             memory_mask[:, None].expand(b, t, memory.shape[2]).reshape(b * t, memory.shape[2]))
        x = x.reshape(b * t, s, d)
        for block in self.blocks:
            x = block(x, frame_mask, frame_memory, frame_memory_mask)
        return x.view(b, t, s, d)


class PalumModel(nn.Module):
    """E and D with the training objective of Figure 2b and the inference path of Figure 2c."""

    def __init__(self, config: PalumConfig):
        super().__init__()
        self.config = config
        self.encoder = MotionEncoder(config)
        self.decoder = RetargetingDecoder(config)

    def forward(self, src_root_pos: torch.Tensor, src_rot6d: torch.Tensor, src_skel: SkeletonBatch,
                tgt_skel: SkeletonBatch, noise: torch.Tensor | None = None,
                generator: torch.Generator | None = None, source_index: torch.Tensor | None = None,
                with_positions: bool = True) -> dict[str, torch.Tensor]:
        """Retargets motions on ``src_skel`` to ``tgt_skel`` (Figure 2c); production inference
        (palum/retarget/infer.py) runs this.

        Args:
            src_root_pos: (u, t, 3) root positions, BVH units of the source.
            src_rot6d: (u, t, j_A, 6) 6D local rotations on the source.
            source_index: (b,) long, the source row each of the b targets decodes (one motion
                encoded once, sent to many targets); None = row k to target k (u == b).
            noise, generator: see :meth:`RetargetingDecoder.forward`; noise is (b, t, j_B, 12).
            with_positions: False skips the target's forward kinematics (``global_pos``).

        Returns:
            ``H_A`` (u, t, M, d); ``root_pos`` (b, t, 3) and ``global_pos`` (b, t, j_B, 3) in
            BVH units of the target; ``rot6d`` (b, t, j_B, 6) 6D local rotations.
        """
        H_A, context = self.encoder.encode(motion_features(src_root_pos, src_rot6d, src_skel), src_skel)
        H, source = H_A, context
        if source_index is not None:
            H, source = H_A[source_index], context.select(source_index)
        root_pos, rot6d = self.decoder(H, tgt_skel, noise=noise, generator=generator, source=source)
        out = {"H_A": H_A, "root_pos": root_pos, "rot6d": rot6d}
        if with_positions:
            out["global_pos"], _ = forward_kinematics(rotation_6d_to_matrix(rot6d), root_pos, tgt_skel.offsets_bvh(),
                                                      tgt_skel.parents)
        return out

    @torch.no_grad()
    def retarget(self, src_root_pos: torch.Tensor, src_rot6d: torch.Tensor, src_skel: SkeletonBatch,
                 tgt_skel: SkeletonBatch, seed: int = 0) -> dict[str, torch.Tensor]:
        """Deterministic inference: eval mode, no gradients, decoder noise drawn from ``seed``.

        Returns the same dictionary as :meth:`forward`; the module's train/eval mode is restored.
        """
        was_training = self.training
        self.eval()
        try:
            generator = torch.Generator(device=src_root_pos.device).manual_seed(seed)
            return self(src_root_pos, src_rot6d, src_skel, tgt_skel, generator=generator)
        finally:
            self.train(was_training)

    def training_step(self, batch: TrainingBatch, cyc_scale: float = 1.0) -> dict[str, torch.Tensor]:
        """The training losses (scalars): ``total`` plus every term the config weights.

        Figure 2b (the paper's unpaired objective, ``rec``, ``cyc``, ``root``):
        H_A = E(M_A, S_A); M_B = D(H_A, S_B); H_B = E(M_B, S_B); M_A' = D(H_A, S_A).
        With paired data (``batch.paired``) and a paired weight, M_B is also compared with
        the target character's own take of the clip (``pos``, ``rot``, ``vel``; see
        :func:`palum.model.losses.paired_losses`). Passes no weighted term needs are skipped.
        ``cyc_scale`` multiplies lambda_cyc (its warm-up). The decoder passes use
        ``batch.noise_target`` / ``batch.noise_source`` when given, otherwise uniform noise.
        """
        config = self.config
        source, target = batch.source, batch.target
        features_A = motion_features(batch.root_pos, batch.rot6d, source)  # (b, t, j_A, 12)
        H_A, context = self.encoder.encode(features_A, source)
        root_pos_B, rot6d_B = self.decoder(H_A, target, noise=batch.noise_target, source=context)  # A -> B
        terms: dict[str, torch.Tensor] = {}
        total = H_A.new_zeros(())
        if config.unpaired_terms:
            H_B = self.encoder(motion_features(root_pos_B, rot6d_B, target), target)
            root_pos_A, rot6d_A = self.decoder(H_A, source, noise=batch.noise_source, source=context)  # A -> A
            features_A_rec = motion_features(root_pos_A, rot6d_A, source)
            H_A_cyc = H_A.detach() if config.cyc_stop_gradient else H_A
            unpaired = losses.palum_losses(features_A_rec, features_A, source.joint_mask, H_A_cyc, H_B, config)
            terms.update({k: unpaired[k] for k in ("rec", "cyc", "root")})
            total = total + (config.lambda_rec * terms["rec"] + config.lambda_cyc * cyc_scale * terms["cyc"]
                             + config.lambda_root * terms["root"])
        if config.paired and batch.paired:
            paired = losses.paired_losses(root_pos_B, rot6d_B, batch.target_root_pos, batch.target_rot6d, target)
            terms.update(paired)
            total = total + (config.lambda_paired * paired["pos"] + config.lambda_paired_rot * paired["rot"]
                             + config.lambda_paired_vel * paired["vel"]
                             + config.lambda_paired_contact * paired["contact"])
        terms["total"] = total
        return terms
