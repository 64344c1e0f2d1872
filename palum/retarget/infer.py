"""Inference on clips of any length: sliding windows, batched, blended seams.

A clip of F frames is cut into windows of ``window`` frames that start every
``window - overlap`` frames, the last one aligned with the clip's end (a
clip shorter than a window is padded by holding its last frame, and the
output cropped). Each window's root x/z are taken relative to its first
frame, as in training (palum/train/data.py); the output adds back that start,
scaled by :func:`palum.model.network.horizontal_root_scale` (the ratio of rest root
heights, target / source, unless the config weights in the SAN heights). Where two
windows overlap, their outputs are cross-faded linearly: root positions
directly, rotations in 6D followed by Gram-Schmidt, so seams do not jump.

Windows of many clips are batched together (``batch_size`` windows per
forward pass); every window's decoder noise comes from one seed, so
results do not depend on how clips are batched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from palum.train.data import IDENTITY_6D, pad_frames
from palum.model.kinematics import FEATURE_DIM, matrix_to_rotation_6d, rotation_6d_to_matrix
from palum.model.network import PalumModel, horizontal_root_scale
from palum.model.skeleton_batch import SkeletonBatch, SkeletonInput

NOISE_JOINTS = 128


@dataclass
class RetargetJob:
    """One clip to retarget: source motion (BVH units of the source) and the two skeletons."""

    source: SkeletonInput
    target: SkeletonInput
    root_position: np.ndarray  # (F, 3)
    rotation_6d: np.ndarray    # (F, J_source, 6)


@dataclass
class RetargetResult:
    root_position: np.ndarray  # (F, 3) BVH units of the target
    rotation_6d: np.ndarray    # (F, J_target, 6) local rotations


def window_starts(frames: int, window: int, overlap: int) -> list[int]:
    """Start frames of the windows covering ``frames`` frames (last one flush with the end)."""
    if frames <= window:
        return [0]
    hop = max(1, window - overlap)
    starts = list(range(0, frames - window + 1, hop))
    if starts[-1] != frames - window:
        starts.append(frames - window)
    return starts


def blend_weights(window: int, overlap: int, first: bool, last: bool) -> np.ndarray:
    """(window,) cross-fade weights: ramps up over ``overlap`` frames unless first, down unless last."""
    weights = np.ones(window, dtype=np.float64)
    ramp = np.linspace(0.0, 1.0, overlap + 2)[1:-1] if overlap > 0 else np.zeros(0)
    if not first and overlap:
        weights[:overlap] = ramp
    if not last and overlap:
        weights[-overlap:] = ramp[::-1]
    return weights


def _pad_joints(rot6d: np.ndarray, joints: int) -> np.ndarray:
    out = np.broadcast_to(IDENTITY_6D, rot6d.shape[:-2] + (joints, 6)).copy()
    out[..., : rot6d.shape[-2], :] = rot6d
    return out


def retarget_clips(model: PalumModel, jobs: list[RetargetJob], window: int | None = None, overlap: int = 16,
                   batch_size: int = 32, seed: int = 0, device: str | torch.device = "cpu") -> list[RetargetResult]:
    """Retarget every job's clip; returns one RetargetResult per job, in order."""
    window = window or model.config.window
    overlap = min(overlap, window // 2)
    pieces = []  # (job index, start, frames in clip)
    for k, job in enumerate(jobs):
        if job.root_position.shape[0] == 0:
            raise ValueError(f"job {k}: the clip has no frames")
        for start in window_starts(job.root_position.shape[0], window, overlap):
            pieces.append((k, start))
    outputs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    model.eval()
    for first in range(0, len(pieces), batch_size):
        chunk = pieces[first:first + batch_size]
        # A clip sent to several targets is encoded once: windows are keyed by their source.
        keys = [(id(jobs[k].source), id(jobs[k].root_position), id(jobs[k].rotation_6d), start)
                for k, start in chunk]
        unique = {key: piece for key, piece in zip(keys, chunk)}  # first piece of each source window
        position = {key: i for i, key in enumerate(unique)}
        sources = [jobs[k].source for k, _ in unique.values()]
        max_joints = max(s.num_joints for s in sources)
        roots, rots, starts_xz = [], [], {}
        for key, (k, start) in unique.items():
            root = pad_frames(jobs[k].root_position[start:start + window], window).astype(np.float32)
            rot = pad_frames(jobs[k].rotation_6d[start:start + window], window).astype(np.float32)
            start_xz = root[0, [0, 2]].copy()
            root = root.copy()
            root[:, [0, 2]] -= start_xz
            roots.append(root)
            rots.append(_pad_joints(rot, max_joints))
            starts_xz[key] = start_xz
        src = SkeletonBatch.from_skeletons(sources).to(device)
        tgt = SkeletonBatch.from_skeletons([jobs[k].target for k, _ in chunk]).to(device)
        root_pred, rot_pred = _retarget_batch(model, torch.from_numpy(np.stack(roots)).to(device),
                                              torch.from_numpy(np.stack(rots)).to(device), src, tgt,
                                              [position[key] for key in keys], seed)
        root_out = root_pred.float().cpu().numpy().astype(np.float64)
        rot_out = rot_pred.float().cpu().numpy().astype(np.float64)
        for i, ((k, start), key) in enumerate(zip(chunk, keys)):
            source, target = jobs[k].source, jobs[k].target
            scale = horizontal_root_scale(model.config.root_scale_height_weight, source.root_height,
                                          source.body_height(), target.root_height, target.body_height())
            root_i = root_out[i].copy()
            root_i[:, [0, 2]] += starts_xz[key] * scale
            outputs[(k, start)] = (root_i, rot_out[i, :, : jobs[k].target.num_joints])
    return [_stitch(job, k, outputs, window, overlap) for k, job in enumerate(jobs)]


def _retarget_batch(model, root, rot, src, tgt, source_of, seed):
    """Encode the u source windows once, decode each of the b target slots from its source's H.

    root (u, t, 3), rot (u, t, j, 6) on ``src``; ``source_of`` (b,) source window of each target
    slot of ``tgt``. The decoder noise is drawn from ``seed`` at a fixed joint count, so a
    window's output does not depend on its batch neighbours or the batch's padding.
    Returns root positions (b, t, 3) in BVH units of the targets and 6D rotations (b, t, j, 6).
    """
    t = root.shape[1]
    generator = torch.Generator(device="cpu").manual_seed(seed)
    joints = max(NOISE_JOINTS, tgt.max_joints)
    noise_one = torch.rand(1, t, joints, FEATURE_DIM, generator=generator)[:, :, : tgt.max_joints]
    noise = noise_one.expand(len(source_of), -1, -1, -1).to(root.device)
    with torch.no_grad():  # Figure 2c: E once per source window, D once per target slot
        out = model(root, rot, src, tgt, noise=noise, source_index=torch.as_tensor(source_of, device=root.device),
                    with_positions=False)
    return out["root_pos"], out["rot6d"]


def _stitch(job: RetargetJob, k: int, outputs, window: int, overlap: int) -> RetargetResult:
    frames = job.root_position.shape[0]
    starts = window_starts(frames, window, overlap)
    joints = job.target.num_joints
    root_sum = np.zeros((max(frames, window), 3))
    rot_sum = np.zeros((max(frames, window), joints, 6))
    weight_sum = np.zeros(max(frames, window))
    for n, start in enumerate(starts):
        root, rot = outputs[(k, start)]
        w = blend_weights(window, overlap, first=n == 0, last=n == len(starts) - 1)
        root_sum[start:start + window] += w[:, None] * root
        rot_sum[start:start + window] += w[:, None, None] * rot
        weight_sum[start:start + window] += w
    weight_sum = np.maximum(weight_sum, 1e-12)
    root = (root_sum / weight_sum[:, None])[:frames]
    rot = rot_sum / weight_sum[:, None, None]
    rot = matrix_to_rotation_6d(rotation_6d_to_matrix(torch.from_numpy(rot))).numpy()[:frames]
    return RetargetResult(root.astype(np.float32), rot.astype(np.float32))
