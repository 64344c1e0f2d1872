"""A rig and its motion made ready for the signals (pipeline.quality.signals): the rig's canonical
world and body parts once per rig (:class:`ScoringRig`), then each motion's positions turned into
that world (:meth:`ScoringRig.motion`).

Positions given to :meth:`ScoringRig.motion` are global FK positions (F, J, 3) of the rig's kept
skeleton **in the rig's own world** (as results rows and BVH files hold them); the world rotation
is the rig's body frame (pipeline.rig.world), its bind pose where its rest is no pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.quality.signals import BodyParts, Motion, body_parts
from pipeline.rig.character import Rig

__all__ = ["ScoringRig", "scoring_rig"]


@dataclass(frozen=True)
class ScoringRig:
    """``world`` (3, 3): the rig's world -> canonical (p' = world @ p); ``parts`` on the kept
    skeleton; ``height`` and ``root_height`` in the rig's units."""

    name: str
    world: np.ndarray
    parts: BodyParts
    height: float
    root_height: float

    def motion(self, positions: np.ndarray, fps: float) -> Motion:
        """A :class:`pipeline.quality.signals.Motion` of own-world ``positions`` (F, J, 3)."""
        positions = np.asarray(positions, dtype=np.float64)
        if not np.array_equal(self.world, np.eye(3)):
            positions = positions @ self.world.T
        return Motion(positions, self.parts, self.height, self.root_height, float(fps))


def scoring_rig(rig: Rig, canonical: tuple | None = None) -> ScoringRig:
    """The :class:`ScoringRig` of ``rig``; ``canonical``: ``rig.canonical()`` when the caller has it
    (it is the costly part for a rig whose rest is no pose). Raises
    pipeline.rig.world.BodyFrameError where the body's limbs cannot be found."""
    canon_rig, canon = canonical if canonical is not None else rig.canonical()
    return ScoringRig(name=rig.name, world=np.asarray(canon.frame.world, dtype=np.float64),
                      parts=body_parts(canon_rig.skeleton), height=float(rig.height),
                      root_height=float(canon_rig.root_height))
