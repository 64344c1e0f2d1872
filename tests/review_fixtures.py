"""Review-page rows made from the procedural rigs (pipeline.rig.synthetic): a source character
walking and an output on a taller, longer-limbed rig doing the same walk, as ReviewRows with the
fields pipeline.quality.review_rows describes. tests/test_review*.py and benchmarks/review_page.py
use them."""

from __future__ import annotations

import math

import numpy as np

from pipeline.quality.review_rows import ReviewFigure, ReviewRow
from pipeline.rig.features import skeleton_height
from pipeline.rig.skeleton import fk_positions
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

SIGNALS = [("foot_skate", "foot sliding while in contact, target heights per second"),
           ("penetration", "deepest foot below the floor, fraction of the target's height"),
           ("jitter", "mean joint jerk, heights per second cubed")]
VERDICTS = ("ok", "review", "bad")


def _figure(name: str, frames: int, fps: float, turn: float, **rig) -> ReviewFigure:
    skeleton = humanoid_skeleton(**rig)
    motion = procedural_motion(skeleton, frames=frames, fps=fps, turn=turn)
    positions = fk_positions(skeleton.parents, motion.rotations, motion.translations)
    return ReviewFigure(name, np.asarray(skeleton.parents), positions, skeleton_height(skeleton))


def synthetic_rows(count: int, frames: int = 120, fps: float = 60.0, errors: int = 1,
                   shared: bool = False) -> list[ReviewRow]:
    """``count`` rows, the last ``errors`` of them error rows (no motion). Every source is the Robo
    rig (22 joints) and every output the taller, longer-limbed Stretch rig (24 joints: a hat and a
    sleeve), each named after the row's characters, walking with k-dependent turning;
    ``shared``: every row loads the same two figures (fast, for 10,000-row pages)."""
    cache: dict[float, tuple[ReviewFigure, ReviewFigure]] = {}

    def loader(turn: float, source: str, target: str):
        def load():
            if turn not in cache:
                cache[turn] = (_figure("Robo", frames, fps, turn, fingers=False, accessories=False, spine_joints=3),
                               _figure("Stretch", frames, fps, turn, scale=1.15, limb_scale=1.25, fingers=False,
                                       accessories=True))
            a, b = cache[turn]  # the same arrays under the row's own names
            return (ReviewFigure(source, a.parents, a.positions, a.height),
                    ReviewFigure(target, b.parents, b.positions, b.height))
        return load

    targets, sources = ("Stretch", "Twin_m", "Giant"), ("Robo", "Walker")
    rows = []
    for k in range(count):
        error = k >= count - errors
        turn = 0.0 if shared else float((k * 7) % 50 - 25)
        fields = {"source_character": sources[k % 2], "clip": f"Walk {k:05d}", "target": targets[k % 3],
                  "verdict": "error" if error else VERDICTS[(k * 5) % 3],
                  "flags": [] if error or k % 4 else ["foot_skate"]}
        for s, (name, _) in enumerate(SIGNALS):
            fields[name] = math.nan if error or (k + s) % 9 == 0 else round(((k * 37 + s * 11) % 101) / 40.0, 4)
        rows.append(ReviewRow(f"{fields['target']}::{fields['source_character']}::{fields['clip']}", fields, fps,
                              None if error else loader(turn, fields["source_character"], fields["target"])))
    return rows
