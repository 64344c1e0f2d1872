"""What the review page shows, as plain data: one :class:`ReviewRow` per result row, with its
table fields and a lazy loader of the two stick figures (source and output) the player draws.

Figures are in a display world: Y up, +Z forward (the canonical world of pipeline.rig.world),
BVH units of their own rig; each figure's ``height`` scales it on screen.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["ReviewFigure", "ReviewRow"]


@dataclass
class ReviewFigure:
    """One stick figure: ``parents`` (J,) (-1 for the root), ``positions`` (F, J, 3) float in the
    display world (Y up, +Z forward), ``height`` its rig's height in the same units, ``name``."""

    name: str
    parents: np.ndarray
    positions: np.ndarray
    height: float


@dataclass
class ReviewRow:
    """One row of the review table.

    row_id:  a stable id, unique in the page (used for marks and asset names)
    fields:  column -> value: ``source_character``, ``clip``, ``target``, ``verdict``
             ("ok" | "review" | "bad" | "error"), ``flags`` (list[str]) and one float per signal
             (NaN where it does not apply)
    fps:     frames per second of both figures
    load:    () -> (source figure, output figure), called once, when the page's assets are written;
             None for a row with no motion to show (an error row)
    """

    row_id: str
    fields: dict
    fps: float
    load: Callable[[], tuple[ReviewFigure, ReviewFigure]] | None = field(default=None, repr=False)
