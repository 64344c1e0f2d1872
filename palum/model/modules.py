"""Building blocks of the PALUM encoder and decoder.

Dimension key: b batch, t time, j joints, n groups (6), g slots per group, m queries per
group, M = 6m part tokens per frame, s packed decoder slots per frame, d model width;
(N, L, d) is any flattened batch of token sequences.
All sublayers are pre-norm residual (``x + f(norm(x))``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from palum.model.kinematics import FEATURE_DIM, IDENTITY_6D, JOINT_FEATURE_DIM, matrix_to_rotation_6d, rotation_6d_to_matrix
from palum.model.skeleton_batch import SkeletonBatch


def sinusoidal_encoding(positions: torch.Tensor, dim: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Sinusoidal encoding (Vaswani et al.) of integer positions (...,) -> (..., dim).

    Channel 2i is sin(p / 10000^(2i/dim)), channel 2i+1 the matching cos.
    """
    frequency = torch.exp(torch.arange(0, dim, 2, device=positions.device) * (-math.log(10000.0) / dim))
    angle = positions.to(torch.float32)[..., None] * frequency  # (..., dim/2)
    return torch.stack((torch.sin(angle), torch.cos(angle)), dim=-1).flatten(-2).to(dtype)


class MLP(nn.Sequential):
    """Linear -> GELU -> Linear."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int):
        super().__init__(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))


class JointFeatureLift(nn.Module):
    """Per-joint 12-D vectors (b, t, j, 12) -> tokens (b, t, j, d).

    Joint 0 (root) uses all 12 numbers and its own MLP; every other joint uses the first 9
    (position, 6D rotation) and a shared joint MLP.
    """

    def __init__(self, d_model: int):
        super().__init__()
        self.root_mlp = MLP(FEATURE_DIM, d_model, d_model)
        self.joint_mlp = MLP(JOINT_FEATURE_DIM, d_model, d_model)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        root = self.root_mlp(features[:, :, :1])  # (b, t, 1, d)
        joints = self.joint_mlp(features[:, :, 1:, :JOINT_FEATURE_DIM])  # (b, t, j-1, d)
        return torch.cat((root, joints), dim=2)


class SkeletonEmbedding(nn.Module):
    """What each joint is and where it rests: Linear(name embedding) + MLP(T-pose position), (b, j, d)."""

    def __init__(self, name_emb_dim: int, d_model: int):
        super().__init__()
        self.name = nn.Linear(name_emb_dim, d_model)
        self.tpose = MLP(3, d_model, d_model)

    def forward(self, skeleton: SkeletonBatch) -> torch.Tensor:
        return self.name(skeleton.name_emb) + self.tpose(skeleton.tpose)


def gather_joints(tokens: torch.Tensor, joint_index: torch.Tensor) -> torch.Tensor:
    """Joint tokens (b, t, j, d) -> the tokens (b, t, L, d) of the joints ``joint_index`` (b, L)."""
    b, t, _, d = tokens.shape
    return tokens.gather(2, joint_index[:, None, :, None].expand(b, t, joint_index.shape[1], d))


def scatter_to_joints(tokens: torch.Tensor, joint_index: torch.Tensor, mask: torch.Tensor,
                      num_joints: int) -> torch.Tensor:
    """Slot tokens (b, t, L, d) of joints ``joint_index`` (b, L) -> joint tokens (b, t, j, d).

    A joint with several real slots (a shared joint) gets their mean; a joint without
    any (padding) gets zeros. ``mask`` (b, L) marks the real slots.
    """
    b, t, length, d = tokens.shape
    weight = mask.to(tokens.dtype)  # (b, L)
    summed = tokens.new_zeros(b, t, num_joints, d).scatter_add(
        2, joint_index[:, None, :, None].expand(b, t, length, d), tokens * weight[:, None, :, None])
    count = tokens.new_zeros(b, num_joints).scatter_add(1, joint_index, weight)  # (b, j)
    return summed / count.clamp(min=1.0)[:, None, :, None]


class PackedSlots(NamedTuple):
    """The real group slots of each skeleton, in group order, packed to the front (b, s).

    Groups padded to a common size G waste slots (one long arm pads all six groups);
    the decoder runs on packed slots instead, s = most real slots in the batch.
    """

    joint: torch.Tensor  # (b, s) long joint index
    group: torch.Tensor  # (b, s) long group index, 0..5
    position: torch.Tensor  # (b, s) long position within the group
    mask: torch.Tensor  # (b, s) bool, True at real slots


def pack_slots(group_index: torch.Tensor, group_mask: torch.Tensor) -> PackedSlots:
    """Packs (b, n, g) group slots into :class:`PackedSlots` (b, s), keeping their order."""
    b, n, g = group_index.shape
    mask = group_mask.reshape(b, n * g)
    num_slots = int(mask.sum(dim=1).max())
    order = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)[:, :num_slots]  # real slots first
    return PackedSlots(joint=group_index.reshape(b, n * g).gather(1, order), group=order // g,
                       position=order % g, mask=mask.gather(1, order))


class MultiHeadAttention(nn.Module):
    """Scaled dot-product attention of queries (N, Lq, d) over keys/values (N, Lk, d).

    ``key_mask`` (N, Lk) bool marks the keys that may be attended to; masked keys get
    exactly zero weight, so their values never matter. Every row needs one real key.
    No dropout on the attention weights (it forces PyTorch's slow unfused kernel on
    CPU); the residual sublayers apply dropout to the attention output instead.
    """

    def __init__(self, d_model: int, n_heads: int):
        super().__init__()
        self.n_heads = n_heads
        self.query = nn.Linear(d_model, d_model)
        self.key_value = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor, context: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        n, lq, d = x.shape
        lk, head_dim = context.shape[1], d // self.n_heads
        query = self.query(x).view(n, lq, self.n_heads, head_dim).transpose(1, 2)  # (N, h, Lq, d/h)
        key, value = self.key_value(context).view(n, lk, 2, self.n_heads, head_dim).permute(2, 0, 3, 1, 4)
        attn_mask = None if key_mask is None else key_mask[:, None, None, :]  # (N, 1, 1, Lk)
        y = F.scaled_dot_product_attention(query, key, value, attn_mask=attn_mask)
        return self.out(y.transpose(1, 2).reshape(n, lq, d))


class SelfAttention(nn.Module):
    """Pre-norm residual self-attention over (N, L, d)."""

    def __init__(self, d_model: int, n_heads: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.attention = MultiHeadAttention(d_model, n_heads)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norm(x)
        return x + self.drop(self.attention(h, h, key_mask))


class CrossAttention(nn.Module):
    """Pre-norm residual attention of (N, L, d) over a memory (N, K, d)."""

    def __init__(self, d_model: int, n_heads: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.attention = MultiHeadAttention(d_model, n_heads)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, memory_mask: torch.Tensor | None = None) -> torch.Tensor:
        return x + self.drop(self.attention(self.norm(x), memory, memory_mask))


class FeedForward(nn.Module):
    """Pre-norm residual MLP over (..., d)."""

    def __init__(self, d_model: int, ff_dim: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.mlp = MLP(d_model, ff_dim, d_model)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.drop(self.mlp(self.norm(x)))


class AttentionPooling(nn.Module):
    """Pools each group's slots (b, t, n, g, d) into m tokens (b, t, n, m, d).

    Every group has its own m learnable queries, initialised uniformly at random
    (paper, Preliminary; in [-1, 1], so the m queries of a group point in different
    directions from the start). Padded slots are masked keys. A group left without real
    slots (possible in the disjoint-groups ablation) pools to zeros.
    """

    def __init__(self, d_model: int, num_groups: int, queries_per_group: int, n_heads: int):
        super().__init__()
        self.queries = nn.Parameter(torch.empty(num_groups, queries_per_group, d_model))
        nn.init.uniform_(self.queries, -1.0, 1.0)
        self.norm = nn.LayerNorm(d_model)
        self.attention = MultiHeadAttention(d_model, n_heads)

    def forward(self, slots: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
        b, t, n, g, d = slots.shape
        m = self.queries.shape[1]
        has_joint = slot_mask.any(dim=-1)  # (b, n)
        key_mask = slot_mask | ~has_joint[..., None]  # an empty group attends to its padding; zeroed below
        queries = self.queries.expand(b, t, n, m, d).reshape(b * t * n, m, d)
        keys = self.norm(slots).reshape(b * t * n, g, d)
        key_mask = key_mask[:, None].expand(b, t, n, g).reshape(b * t * n, g)
        pooled = self.attention(queries, keys, key_mask).view(b, t, n, m, d)
        return pooled * has_joint[:, None, :, None, None].to(pooled.dtype)


class SpaceTimeBlock(nn.Module):
    """Joint attention: every part token attends to all t * M tokens of its sequence, (b, t, M, d)."""

    def __init__(self, d_model: int, n_heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.attention = SelfAttention(d_model, n_heads, dropout)
        self.feed_forward = FeedForward(d_model, ff_dim, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, num_tokens, d = x.shape
        x = self.attention(x.reshape(b, t * num_tokens, d)).view(b, t, num_tokens, d)
        return self.feed_forward(x)


class FactorisedSpaceTimeBlock(nn.Module):
    """Time attention per part token, then part attention per frame, then MLP, (b, t, M, d)."""

    def __init__(self, d_model: int, n_heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.time_attention = SelfAttention(d_model, n_heads, dropout)
        self.part_attention = SelfAttention(d_model, n_heads, dropout)
        self.feed_forward = FeedForward(d_model, ff_dim, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, num_tokens, d = x.shape
        per_token = x.transpose(1, 2).reshape(b * num_tokens, t, d)  # (b*M, t, d)
        x = self.time_attention(per_token).view(b, num_tokens, t, d).transpose(1, 2)  # (b, t, M, d)
        x = self.part_attention(x.reshape(b * t, num_tokens, d)).view(b, t, num_tokens, d)
        return self.feed_forward(x)


class DecoderBlock(nn.Module):
    """Self-attention among a frame's target slots, cross-attention to that frame's memory, MLP.

    x (N, s, d) with slot_mask (N, s); memory (N, M, d); N = b * t frames.
    """

    def __init__(self, d_model: int, n_heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.self_attention = SelfAttention(d_model, n_heads, dropout)
        self.cross_attention = CrossAttention(d_model, n_heads, dropout)
        self.feed_forward = FeedForward(d_model, ff_dim, dropout)

    def forward(self, x: torch.Tensor, slot_mask: torch.Tensor, memory: torch.Tensor,
                memory_mask: torch.Tensor | None = None) -> torch.Tensor:
        x = self.self_attention(x, slot_mask)
        x = self.cross_attention(x, memory, memory_mask)
        return self.feed_forward(x)


class MotionHead(nn.Module):
    """Joint tokens (b, t, j, d) -> root position (b, t, 3) and 6D local rotations (b, t, j, 6).

    The root head predicts position (in units of the rest root height) and 6D rotation;
    its velocity is not predicted, features derive it from the positions. Rotations are
    projected onto rotation matrices by Gram-Schmidt and set to identity at padded joints.
    An untrained model outputs near-rest poses at the origin: rotation biases start at the
    identity and the root position weights at zero (a random initial trajectory would only
    have to be unlearnt first; with it, fitting a batch takes markedly fewer steps).
    """

    def __init__(self, d_model: int):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.root = nn.Linear(d_model, 9)  # position (3), 6D rotation (6)
        self.joint = nn.Linear(d_model, 6)
        with torch.no_grad():
            self.root.weight[:3] = 0.0
            self.root.bias[:3] = 0.0
            self.root.bias[3:] = torch.tensor(IDENTITY_6D)
            self.joint.bias.copy_(torch.tensor(IDENTITY_6D))

    def forward(self, joints: torch.Tensor, joint_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        joints = self.norm(joints)
        root = self.root(joints[:, :, 0])  # (b, t, 9)
        raw_rot6d = torch.cat((root[:, :, None, 3:], self.joint(joints[:, :, 1:])), dim=2)  # (b, t, j, 6)
        rot6d = matrix_to_rotation_6d(rotation_6d_to_matrix(raw_rot6d))
        identity = rot6d.new_tensor(IDENTITY_6D).expand_as(rot6d)
        return root[..., :3], torch.where(joint_mask[:, None, :, None], rot6d, identity)
