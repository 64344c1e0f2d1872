"""Foot joints and foot contacts: the evaluation's contact rule (palum.evaluate.metrics uses it on
the ground truth, pipeline.quality.signals on the source of a retargeted clip), in one place.

A foot joint is in contact on frame t (for the step t -> t+1) when it is within
``contact_height`` x height above its own lowest point in the clip and moves slower than
``contact_speed`` heights per second. Positions are (F, J, 3) in the rig's world with
``up_axis`` up (1: Y, the canonical world and the BVH default). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pipeline.rig.joint_words import GROUP_NAMES, name_tokens

__all__ = ["ContactRule", "foot_joints", "foot_contacts", "horizontal_speed"]


@dataclass(frozen=True)
class ContactRule:
    """The contact thresholds (fractions of the rig's height, heights per second) and the up axis."""

    contact_height: float = 0.02   # foot within 2 % of the height above its lowest point in the clip
    contact_speed: float = 0.15    # and moving slower than 0.15 heights/s
    up_axis: int = 1               # Y-up (Mixamo, BVH default, the canonical world)


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for j in range(1, len(parents)):
        kids[int(parents[j])].append(j)
    return kids


_FOOT_WORDS = {"foot", "ankle", "toe", "toebase", "ball", "toes"}


def foot_joints(names: Sequence[str], parents: np.ndarray, groups: Sequence[Sequence[int]],
                sides: Sequence[str] = ("left_leg", "right_leg")) -> list[int]:
    """Foot joints of the legs ``sides``: leg-group joints named foot/ankle/toe/ball, else each
    leg's leaf and its parent. Sorted joint indices."""
    kids = _children(np.asarray(parents))
    out: set[int] = set()
    for g in (GROUP_NAMES.index(side) for side in sides):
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


def foot_contacts(positions: np.ndarray, feet: Sequence[int], fps: float, height: float,
                  rule: ContactRule = ContactRule()) -> np.ndarray:
    """(F - 1, len(feet)) bool: contact of each foot joint on frame t (for the step t -> t+1).
    ``rule``: a :class:`ContactRule` or anything with its three fields (palum's EvalOptions)."""
    positions = np.asarray(positions, dtype=np.float64)[:, list(feet)]
    if positions.shape[0] < 2 or not len(feet):
        return np.zeros((max(positions.shape[0] - 1, 0), len(feet)), dtype=bool)
    up = positions[..., rule.up_axis]
    low = up.min(axis=0, keepdims=True)
    near = (up[:-1] - low) <= rule.contact_height * height
    speed = np.linalg.norm(np.diff(positions, axis=0), axis=-1) * fps / height
    return near & (speed <= rule.contact_speed)


def horizontal_speed(positions: np.ndarray, fps: float, height: float, up_axis: int = 1) -> np.ndarray:
    """(F - 1, ...) speed across the floor (the up axis left out), in heights per second."""
    step = np.diff(np.asarray(positions, dtype=np.float64), axis=0)
    keep = [a for a in range(3) if a != up_axis]
    return np.linalg.norm(step[..., keep], axis=-1) * fps / height
