"""Quality signals of one retargeted clip against its source, with no ground truth (issue 18).

Both motions are global joint positions (F, J, 3) **in the canonical world** of their own rig
(Y up, +Z forward, +X left: pipeline.rig.world), so "up" and "forward" mean the same for source
and output whatever world each rig lives in. Lengths are in heights of the motion's own rig (SAN's
height, pipeline.rig.features), angles in degrees, speeds per second, accelerations per second
squared. A signal that does not apply to a clip (no planted foot, a root that does not travel) is
NaN. :data:`SIGNALS` lists every column with its unit; :func:`clip_signals` computes them.

The body parts the signals read (:class:`BodyParts`): pelvis and spine top, and per limb the upper
joint (thigh / upper arm), the hinge (knee / elbow), the end (foot / hand) and for legs the toe.
Contacts are the evaluation's rule (pipeline.quality.contact) applied to the **source**.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from pipeline.quality.contact import ContactRule, foot_contacts, horizontal_speed
from pipeline.rig.skeleton import Skeleton

__all__ = ["SIGNALS", "SIGNAL_NAMES", "BodyParts", "Motion", "body_parts", "clip_signals", "nan_signals"]

LIMBS = ("left_leg", "right_leg", "left_arm", "right_arm")

#: column -> (dtype, what it measures, with its unit). Output columns first, the source's beside.
SIGNALS: dict[str, tuple[str, str]] = {
    "foot_slide": ("float64", "output feet's speed across the floor on the frames the source's matching foot is "
                              "planted (ankle and toe, the evaluation's contact rule on the source), target heights/s"),
    "source_foot_slide": ("float64", "the source's own feet on those frames, source heights/s"),
    "floor_penetration": ("float64", "how far the lowest foot or toe goes below the floor the clip stands on (the "
                                     "median lowest-foot height on the source's planted frames), target heights"),
    "floor_penetration_frames": ("int32", "frames whose lowest foot or toe is more than 2% of the height below that "
                                          "floor"),
    "source_floor_penetration": ("float64", "the same for the source, source heights"),
    "floor_height": ("float64", "the output's floor above the world's (height 0), minus the source's, each in its "
                                "own heights (a body floating or sunk as a whole); NaN where the source's floor is "
                                "over 0.1 heights from its world's (a clip on a prop)"),
    "prop_height": ("float64", "floor_height where the source's floor is over 0.1 heights from its world's (the "
                               "clip stands on a prop), else NaN"),
    "root_path_corr": ("float64", "cosine of the root's horizontal displacement from frame 0, output against "
                                  "source, over all frames (1: same path shape and heading; NaN when the source's "
                                  "root travels under 0.1 heights)"),
    "stride_ratio": ("float64", "the root's RMS horizontal displacement, output over source, divided by the ratio "
                                "the rigs predict (target over source rest root height); 1: as predicted"),
    "upright_deviation": ("float64", "mean angle between the output's and the source's trunk axis (pelvis to spine "
                                     "top) in the canonical world, degrees (a wrong world frame, a lying or "
                                     "upside-down body)"),
    "pose_deviation": ("float64", "mean angle between matching limb and trunk bones of output and source in the "
                                  "canonical world, degrees"),
    "limb_deviation": ("float64", "the largest of the four limbs' mean bone angle to the source's, degrees (a "
                                  "frozen, swapped or foreign limb)"),
    "limb_sync": ("float64", "the lowest, over limbs whose source bones swing over 5 degrees in the frame of the "
                             "trunk they hang from (hips for legs, chest for arms), cosine between the output's and the source's bone-direction "
                             "swings about their clip means (1: in step; "
                             "0: frozen or unrelated; -1: in antiphase)"),
    "hinge_violations": ("float64", "fraction of frames in which a knee or elbow bends beyond its range or the "
                                    "other way (knees: against the body's left; elbows: against the source's "
                                    "bend, both bent over 20 degrees)"),
    "source_hinge_violations": ("float64", "the same fraction for the source (range only)"),
    "jitter_ratio": ("float64", "RMS joint acceleration of the output over the source's, each in its own heights/s^2"),
    "non_finite": ("int32", "non-finite values in the output's root, rotations or positions"),
}
SIGNAL_NAMES = tuple(SIGNALS)

HINGE_RANGE_DEGREES = 165.0  # a knee or elbow bent further than this (0 = straight) is out of range
_BENT_DEGREES = 20.0         # a hinge bent at least this much has a bend direction worth comparing
_KNEE_REVERSED_DEGREES = 15.0
_ON_THE_FLOOR = 0.1          # heights: a source floor this close to height 0 stands on the world's floor
_MOVES = 0.1                 # heights the source's root must travel for the path signals to apply


@dataclass(frozen=True)
class BodyParts:
    """Joint indices the signals read: ``pelvis``, ``chest`` (where the arms branch), and per limb
    (:data:`LIMBS` order) ``upper``, ``hinge``, ``end``; ``toes`` per leg (-1: none); ``feet``: the
    (ankle, toe) contact channels, left leg first."""

    pelvis: int
    chest: int
    upper: tuple[int, ...]
    hinge: tuple[int, ...]
    end: tuple[int, ...]
    toes: tuple[int, int]
    shoulders: tuple[int, int] = (-1, -1)  # the joints above the upper arms (their positions follow the trunk)

    @property
    def feet(self) -> list[int]:
        return [j for pair in ((self.end[0], self.toes[0]), (self.end[1], self.toes[1])) for j in pair if j >= 0]

    def feet_by_channel(self) -> list[int]:
        """(left ankle, left toe, right ankle, right toe), -1 where a leg has no toe."""
        return [self.end[0], self.toes[0], self.end[1], self.toes[1]]


def _path(parents: np.ndarray, top: int, bottom: int) -> list[int]:
    """Joints strictly between ``top`` and its descendant ``bottom``."""
    out, j = [], int(parents[bottom])
    while j != top and j >= 0:
        out.append(j)
        j = int(parents[j])
    return out[::-1]


def body_parts(skeleton: Skeleton) -> BodyParts:
    """The :class:`BodyParts` of ``skeleton`` (its rest pose's limbs: pipeline.rig.repose.limb_chains;
    the hinge is the joint between the limb's upper joint and end farthest from both at rest, the
    toe the end's deepest descendant). Raises pipeline.rig.world.BodyFrameError naming what is
    missing. Cached on the skeleton's names, parents and offsets."""
    return _body_parts(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents),
                       np.ascontiguousarray(skeleton.offsets, dtype=np.float64).tobytes())


@functools.lru_cache(maxsize=256)
def _body_parts(names: tuple, parents: tuple, offsets: bytes) -> BodyParts:
    from pipeline.rig.repose import limb_chains
    from pipeline.rig.world import body_landmarks

    skeleton = Skeleton(list(names), np.array(parents), np.frombuffer(offsets).reshape(-1, 3).copy(),
                        [()] * len(names))
    marks = body_landmarks(skeleton)
    chains = limb_chains(skeleton)
    rest = skeleton.rest_positions()
    par = skeleton.parents
    upper, hinge, end = [], [], []
    for limb in LIMBS:
        top, bottom = chains[limb]
        between = _path(par, top, bottom)
        mid = max(between, key=lambda j: min(np.linalg.norm(rest[j] - rest[top]),
                                             np.linalg.norm(rest[j] - rest[bottom]))) if between else top
        upper.append(top), hinge.append(mid), end.append(bottom)
    depth = np.zeros(len(par), dtype=np.int64)
    for j in range(1, len(par)):
        depth[j] = depth[par[j]] + 1
    toes = []
    for foot in end[:2]:
        below = [j for j in range(len(par)) if j != foot and foot in _ancestors(par, j)]
        toes.append(max(below, key=lambda j: (depth[j], -j)) if below else -1)
    return BodyParts(pelvis=marks.pelvis, chest=marks.chest, upper=tuple(upper), hinge=tuple(hinge),
                     end=tuple(end), toes=(toes[0], toes[1]),
                     shoulders=(int(par[upper[2]]), int(par[upper[3]])))


def _ancestors(parents: np.ndarray, j: int) -> set[int]:
    out = set()
    j = int(parents[j])
    while j >= 0:
        out.add(j)
        j = int(parents[j])
    return out


@dataclass
class Motion:
    """One side of a comparison: ``positions`` (F, J, 3) in the rig's canonical world, the rig's
    ``parts``, ``height`` (SAN height) and ``root_height`` (rest height of the root above the floor),
    both in the positions' units, and ``fps``."""

    positions: np.ndarray
    parts: BodyParts
    height: float
    root_height: float
    fps: float


def nan_signals() -> dict:
    """Every signal as "does not apply" (NaN floats, 0 counts)."""
    return {name: (0 if dtype == "int32" else float("nan")) for name, (dtype, _) in SIGNALS.items()}


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 1e-12, v / np.maximum(n, 1e-300), np.nan)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between unit vectors (NaN where either is NaN)."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _bones(m: Motion) -> np.ndarray:
    """(F, 9, 3) unit directions: trunk, then upper and lower bone of each limb (:data:`LIMBS`)."""
    p, parts = m.positions, m.parts
    dirs = [p[:, parts.chest] - p[:, parts.pelvis]]
    for k in range(len(LIMBS)):
        dirs += [p[:, parts.hinge[k]] - p[:, parts.upper[k]], p[:, parts.end[k]] - p[:, parts.hinge[k]]]
    return _unit(np.stack(dirs, axis=1))


def _hinges(bones: np.ndarray):
    """(bend degrees (F, 4), bend normals (F, 4, 3) unit) of knees and elbows."""
    upper, lower = bones[:, 1::2], bones[:, 2::2]
    return _angle(upper, lower), _unit(np.cross(upper, lower))


@dataclass
class _Trunk:
    """One motion's per-frame trunk frames, (F, 3, 3) rows (left, up, forward): ``hips`` (left from
    the right thigh to the left one) and ``chest`` (left from shoulder to shoulder), both with up
    from the pelvis to the spine top; ``left`` (F, 3) the hips' left as measured."""

    hips: np.ndarray
    chest: np.ndarray
    left: np.ndarray


def _trunk(m: Motion) -> _Trunk:
    p, parts = m.positions, m.parts
    up = _unit(p[:, parts.chest] - p[:, parts.pelvis])
    left = _left(m)

    def frame(side: np.ndarray) -> np.ndarray:
        side = _unit(side - np.sum(side * up, axis=-1, keepdims=True) * up)
        return np.stack([side, up, np.cross(side, up)], axis=1)

    return _Trunk(hips=frame(left), chest=frame(_unit(p[:, parts.shoulders[0]] - p[:, parts.shoulders[1]])),
                  left=left)


def _in_frame(frame: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """(F, K, 3) world vectors in per-frame ``frame`` (F, 3, 3) rows."""
    return np.matmul(vectors, np.swapaxes(frame, 1, 2))


def _limbs_in_trunk(trunk: _Trunk, bones: np.ndarray) -> np.ndarray:
    """(F, 9, 3) bones with each limb's in the frame of the trunk it hangs from: legs in the hips',
    arms in the chest's; the trunk bone as it is."""
    out = bones.copy()
    out[:, 1:5] = _in_frame(trunk.hips, bones[:, 1:5])
    out[:, 5:9] = _in_frame(trunk.chest, bones[:, 5:9])
    return out


def _left(m: Motion) -> np.ndarray:
    """(F, 3) unit: the body's left, from the right thigh to the left one."""
    return _unit(m.positions[:, m.parts.upper[0]] - m.positions[:, m.parts.upper[1]])


def _floor(lowest: np.ndarray, planted: np.ndarray) -> float:
    """The floor a clip stands on: the median lowest-foot height on planted frames, else its 10th
    percentile."""
    if planted.any():
        return float(np.median(lowest[planted]))
    return float(np.percentile(lowest, 10))


def _penetration(m: Motion, planted: np.ndarray, tolerance: float) -> tuple[float, int, float]:
    """(depth below the clip's floor in heights, frames beyond ``tolerance`` heights, floor in heights)."""
    lowest = m.positions[:, m.parts.feet, 1].min(axis=1)
    floor = _floor(lowest, planted)
    below = (floor - lowest) / m.height
    return float(max(below.max(), 0.0)), int((below > tolerance).sum()), floor / m.height


def _rms_acceleration(m: Motion) -> float:
    if m.positions.shape[0] < 3:
        return float("nan")
    acc = np.diff(m.positions, n=2, axis=0) * (m.fps ** 2) / m.height
    return float(np.sqrt(np.mean(np.sum(acc ** 2, axis=-1))))


def clip_signals(source: Motion, output: Motion, rule: ContactRule = ContactRule(),
                 extra_non_finite: int = 0) -> dict:
    """Every signal of :data:`SIGNALS` for ``output`` (the retargeted clip) against ``source``; both
    with the same frame count. ``extra_non_finite``: non-finite values found in the output's
    root or rotations (counted into ``non_finite``). An output with non-finite positions gets
    only ``non_finite`` (the rest NaN)."""
    out = nan_signals()
    bad = int((~np.isfinite(output.positions)).sum()) + int(extra_non_finite)
    out["non_finite"] = bad
    frames = output.positions.shape[0]
    if bad or frames == 0 or source.positions.shape[0] != frames:
        return out
    src = replace(source, positions=np.asarray(source.positions, dtype=np.float64))
    dst = replace(output, positions=np.asarray(output.positions, dtype=np.float64))

    # ---- feet: contacts of the source's ankle and toe channels, the output's matching joints
    channels_s, channels_o = src.parts.feet_by_channel(), dst.parts.feet_by_channel()
    pairs = [(s, o) for s, o in zip(channels_s, channels_o) if s >= 0 and o >= 0]
    contact = foot_contacts(src.positions, [s for s, _ in pairs], src.fps, src.height, rule)  # (F-1, C)
    if contact.any():
        speed_o = horizontal_speed(dst.positions[:, [o for _, o in pairs]], dst.fps, dst.height, 1)
        speed_s = horizontal_speed(src.positions[:, [s for s, _ in pairs]], src.fps, src.height, 1)
        out["foot_slide"] = float(speed_o[contact].mean())
        out["source_foot_slide"] = float(speed_s[contact].mean())
    planted = np.zeros(frames, dtype=bool)
    planted[:-1] = contact.any(axis=1) if contact.size else False
    tolerance = rule.contact_height
    out["floor_penetration"], out["floor_penetration_frames"], floor_o = _penetration(dst, planted, tolerance)
    out["source_floor_penetration"], _, floor_s = _penetration(src, planted, tolerance)
    if abs(floor_s) <= _ON_THE_FLOOR:  # the source stands on its world's floor: so must the output
        out["floor_height"] = floor_o - floor_s
    else:  # on a prop, whose height need not scale with the rig
        out["prop_height"] = floor_o - floor_s

    # ---- the root's path across the floor
    d_s = src.positions[:, 0, [0, 2]] - src.positions[:1, 0, [0, 2]]
    d_o = dst.positions[:, 0, [0, 2]] - dst.positions[:1, 0, [0, 2]]
    travel = float(np.sqrt(np.mean(np.sum(d_s ** 2, axis=-1))))
    if np.abs(d_s).max() / src.height >= _MOVES and travel > 0:
        spread_o = float(np.sqrt(np.mean(np.sum(d_o ** 2, axis=-1))))
        out["root_path_corr"] = float(np.sum(d_s * d_o) / (np.sqrt(np.sum(d_s ** 2) * np.sum(d_o ** 2)) or np.nan))
        predicted = dst.root_height / src.root_height if src.root_height > 0 else np.nan
        out["stride_ratio"] = spread_o / travel / predicted

    # ---- bones: trunk (uprightness), limbs (pose), hinges
    bones_s, bones_o = _bones(src), _bones(dst)
    angles = _angle(bones_s, bones_o)  # (F, 9)
    with np.errstate(invalid="ignore"):
        out["upright_deviation"] = float(np.nanmean(angles[:, 0]))
        out["pose_deviation"] = float(np.nanmean(angles))
        out["limb_deviation"] = float(np.nanmax(np.nanmean(angles[:, 1:].reshape(frames, 4, 2), axis=(0, 2))))
    trunk_s, trunk_o = _trunk(src), _trunk(dst)
    out["limb_sync"] = _limb_sync(_limbs_in_trunk(trunk_s, bones_s), _limbs_in_trunk(trunk_o, bones_o))
    out["hinge_violations"], out["source_hinge_violations"] = _hinge_violations(trunk_s, trunk_o, bones_s, bones_o)

    # ---- jitter
    acc_s, acc_o = _rms_acceleration(src), _rms_acceleration(dst)
    out["jitter_ratio"] = acc_o / acc_s if acc_s > 0 else float("nan")
    return out


_SWING_DEGREES = 5.0


def _limb_sync(bones_s: np.ndarray, bones_o: np.ndarray) -> float:
    """The lowest cosine over the limbs that swing between source and output bone-direction
    swings ((F, 2, 3) per limb, each minus its clip mean); NaN when no limb swings."""
    lowest = np.nan
    frames = bones_s.shape[0]
    for k in range(len(LIMBS)):
        s = np.nan_to_num(bones_s[:, 1 + 2 * k: 3 + 2 * k])
        o = np.nan_to_num(bones_o[:, 1 + 2 * k: 3 + 2 * k])
        s = s - s.mean(axis=0)
        o = o - o.mean(axis=0)
        spread = np.sqrt(np.sum(s ** 2) / max(frames, 1) / 2)  # RMS chord of the swing, ~ radians
        if np.degrees(spread) < _SWING_DEGREES:
            continue
        norm = np.sqrt(np.sum(s ** 2) * np.sum(o ** 2))
        value = float(np.sum(s * o) / norm) if norm > 0 else 0.0
        lowest = value if np.isnan(lowest) else min(lowest, value)
    return lowest


def _hinge_violations(trunk_s: _Trunk, trunk_o: _Trunk, bones_s: np.ndarray,
                      bones_o: np.ndarray) -> tuple[float, float]:
    bend_s, normal_s = _hinges(bones_s)
    bend_o, normal_o = _hinges(bones_o)
    left_s, left_o = trunk_s.left, trunk_o.left
    with np.errstate(invalid="ignore"):
        over_s = bend_s > HINGE_RANGE_DEGREES
        over_o = bend_o > HINGE_RANGE_DEGREES
        # knees (limbs 0, 1) bend so that their normal points to the body's left
        knee_reversed = ((np.sum(normal_o[:, :2] * left_o[:, None], axis=-1) < 0)
                         & (bend_o[:, :2] > _KNEE_REVERSED_DEGREES)
                         & ~((np.sum(normal_s[:, :2] * left_s[:, None], axis=-1) < 0)
                             & (bend_s[:, :2] > _KNEE_REVERSED_DEGREES)))
        # elbows (limbs 2, 3): against the source's bend, in each body's own left-up-forward frame
        elbow_reversed = ((bend_o[:, 2:] > _BENT_DEGREES) & (bend_s[:, 2:] > _BENT_DEGREES)
                          & (np.sum(_in_frame(trunk_s.hips, normal_s[:, 2:]) * _in_frame(trunk_o.hips, normal_o[:, 2:]),
                                    axis=-1) < 0))
    output = over_o.any(axis=1) | knee_reversed.any(axis=1) | elbow_reversed.any(axis=1)
    return float(output.mean()), float(over_s.any(axis=1).mean())
