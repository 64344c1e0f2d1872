"""The copy-rotation baseline (SPEC.md, Evaluation).

Copy each joint's local rotation from the source joint with the same
namespace-stripped name; joints with no match stay at rest (identity); the
root translation is scaled by the ratio of rest root heights (target /
source). On Mixamo, where every character was exported with the same
motion, this is a strong baseline.
"""

from __future__ import annotations

import numpy as np

from pipeline.skeleton import strip_namespace

IDENTITY_6D = np.array([1, 0, 0, 0, 1, 0], dtype=np.float32)


def copy_rotation_mapping(source_names: list[str], target_names: list[str]) -> np.ndarray:
    """(J_target,) index of the source joint with the same stripped name, -1 where none."""
    index = {strip_namespace(n): k for k, n in enumerate(source_names)}
    return np.array([index.get(strip_namespace(n), -1) for n in target_names], dtype=np.int64)


def copy_rotation_retarget(source_names: list[str], target_names: list[str], root_position: np.ndarray,
                           rotation_6d: np.ndarray, source_root_height: float, target_root_height: float):
    """Source motion (root (F, 3), rot6d (F, J_s, 6)) -> target (root (F, 3), rot6d (F, J_t, 6))."""
    mapping = copy_rotation_mapping(source_names, target_names)
    frames = root_position.shape[0]
    rot = np.broadcast_to(IDENTITY_6D, (frames, len(target_names), 6)).copy()
    matched = mapping >= 0
    rot[:, matched] = rotation_6d[:, mapping[matched]]
    root = np.asarray(root_position, dtype=np.float32) * np.float32(target_root_height / source_root_height)
    return root.astype(np.float32), rot.astype(np.float32)
