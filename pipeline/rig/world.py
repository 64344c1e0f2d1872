"""A rig's world convention, found from its anatomy, and the canonical world every method works in
(issue 17, items 1 and 3).

BVH files do not say which way is up or where a character faces: Mixamo and the CMU release are
Y-up and face +Z, game rigs are often Z-up, some rigs face +X. This module reads the convention off
the body itself:

* **up** runs from between the feet to the spine top (where the two upper arms branch): the whole
  standing body, which leans less than the spine alone (the pelvis, where the thighs branch, to the
  spine top: that spine is what tells a stance, below);
* **left** runs from the right thigh to the left one plus from the right upper arm to the left one
  (each as a unit vector), made perpendicular to up; left and right come from the limb names
  (:func:`pipeline.rig.repose.limb_chains`);
* **forward** = left x up (a Y-up rig whose left is +X faces +Z).

Where the rest pose is a stance (both legs point away from the spine, the hips and shoulders lie
across it: a T-pose, an A-pose, anything upright) the directions are read from it. Where it is not
(the MotionBuilder layout, every bone along its parent's X axis, so the rest is a straight line:
"no pose"), up is read from the motion's frames, averaged over the frames in which the body
stands; such a rig has no rest facing (a clip may start facing anywhere and turn), so its forward
is what the up axis's convention makes it (:func:`upright_rotation`: +Z for Y-up, -Y for Z-up),
and a clip keeps its own heading in that world. A direction within :data:`SNAP_DEGREES` of a coordinate axis is snapped to it: a spine
that leans forward at rest (up to 9 degrees on the shared Mixamo characters) still means +Y, so
an axis-aligned rig keeps its world exactly. A frame far from every axis (a world rotated by an
arbitrary angle) is taken as it is.

The **canonical world** is Y up, +Z forward, +X left: the world of the Mixamo rigs the model was
trained on. :attr:`BodyFrame.world` (3, 3) takes a vector of the rig's world there (its rows are
left, up and forward). A whole rig re-expressed in the canonical world is the same rig rotated:
offsets ``o' = W o`` (End Sites too), local rotations ``L' = W L W^T`` on every joint, the root's
position ``p' = W p``; every global position becomes ``W`` times itself, so the re-expression is
exact and :func:`from_canonical_world` undoes it. A rig already in the canonical world (W = I:
every Mixamo rig) is passed through untouched, bit for bit.

Conventions: column vectors, ``G[j] = G[p] @ L[j]``; rotations (..., J, 6) in the 6D layout of
:mod:`pipeline.rig.rotations`; positions in BVH units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton, forward_kinematics

#: A body direction within this many degrees of a coordinate axis is snapped onto it.
SNAP_DEGREES = 20.0
_SNAP_COS = float(np.cos(np.deg2rad(SNAP_DEGREES)))
#: A pose is a stance when each leg (thigh to foot) is within this many degrees of "down" (the
#: opposite of pelvis -> spine top) and left is within this many degrees of perpendicular to up.
STANCE_DEGREES = 60.0
_STANCE_COS = float(np.cos(np.deg2rad(STANCE_DEGREES)))
_AXIS_NAMES = ("X", "Y", "Z")


class BodyFrameError(ValueError):
    """A rig whose up or left cannot be told from its anatomy; the message says what is missing."""


class NoPoseError(ValueError):
    """A rig whose rest pose is no pose, met where no frames are at hand to take a bind pose from."""


@dataclass(frozen=True)
class BodyFrame:
    """A rig's body frame in its own world.

    left, up, forward: (3,) unit vectors in the rig's world axes (right-handed: forward = left x up)
    rest:     "stance" (the rest pose stands) or "no pose" (it does not: read from the frames)
    origin:   where the directions were read: "rest pose", or "frames (N of M stand)"
    sides:    where left and right came from ("limb names")
    snapped:  True when every direction is a coordinate axis (snapped within SNAP_DEGREES)
    """

    left: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    rest: str
    origin: str
    sides: str = "limb names"
    snapped: bool = True

    @property
    def world(self) -> np.ndarray:
        """(3, 3) rotation taking the rig's world to the canonical one (Y up, +Z forward, +X left)."""
        return np.stack([self.left, self.up, self.forward])

    @property
    def is_canonical(self) -> bool:
        """True when the rig's world is the canonical one already (nothing to re-express)."""
        return bool(np.array_equal(self.world, np.eye(3)))

    @property
    def up_axis(self) -> str:
        return axis_label(self.up)

    @property
    def forward_axis(self) -> str:
        return axis_label(self.forward)

    def describe(self) -> dict:
        """The frame as plain data (for ``palum-batch rig --json``)."""
        return {"up": self.up_axis, "forward": self.forward_axis, "left": axis_label(self.left),
                "rest": self.rest, "from": self.origin, "sides": self.sides, "axis_aligned": self.snapped}


def axis_label(direction: np.ndarray) -> str:
    """``+Y``, ``-Z`` ... for a coordinate axis; else the rounded vector, ``(0.71, 0.71, 0)``."""
    direction = np.asarray(direction, dtype=np.float64)
    k = int(np.argmax(np.abs(direction)))
    if abs(direction[k]) == 1.0 and np.count_nonzero(direction) == 1:
        return ("+" if direction[k] > 0 else "-") + _AXIS_NAMES[k]
    return "(" + ", ".join(f"{v:.2g}" for v in direction) + ")"


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if not np.isfinite(n) or n < 1e-9 else v / n


def _snap(direction: np.ndarray) -> np.ndarray | None:
    """The signed coordinate axis within SNAP_DEGREES of unit ``direction``, else None."""
    k = int(np.argmax(np.abs(direction)))
    if abs(direction[k]) < _SNAP_COS:
        return None
    axis = np.zeros(3)
    axis[k] = 1.0 if direction[k] > 0 else -1.0
    return axis


@dataclass(frozen=True)
class BodyLandmarks:
    """The joints a body frame is read from (indices into the skeleton they were found on)."""

    pelvis: int
    chest: int
    left_thigh: int
    right_thigh: int
    left_foot: int
    right_foot: int
    left_arm: int
    right_arm: int


def _lowest_common_ancestor(parents: np.ndarray, a: int, b: int) -> int:
    seen = set()
    while a >= 0:
        seen.add(a)
        a = int(parents[a])
    while b not in seen:
        b = int(parents[b])
    return b


def body_landmarks(skeleton: Skeleton) -> BodyLandmarks:
    """The pelvis, spine top, thighs, feet and upper arms of ``skeleton``, from its body-part
    groups and limb names (:func:`pipeline.rig.repose.limb_chains`). Raises :class:`BodyFrameError`
    naming the limb that cannot be found."""
    from pipeline.rig.rename import ReposeError
    from pipeline.rig.repose import limb_chains

    try:
        chains = limb_chains(skeleton)
    except ReposeError as error:
        raise BodyFrameError(f"cannot find the body's limbs to tell up and left: {error}") from None
    (la, _), (ra, _) = chains["left_arm"], chains["right_arm"]
    (lt, lf), (rt, rf) = chains["left_leg"], chains["right_leg"]
    parents = skeleton.parents
    return BodyLandmarks(pelvis=_lowest_common_ancestor(parents, lt, rt),
                         chest=_lowest_common_ancestor(parents, la, ra),
                         left_thigh=lt, right_thigh=rt, left_foot=lf, right_foot=rf, left_arm=la, right_arm=ra)


def _pose_directions(positions: np.ndarray, marks: BodyLandmarks):
    """Per pose (..., J, 3): (up, left, stands) with unit up / left (..., 3) (NaN where a bone has no
    length) and ``stands`` (...,) bool: both legs point away from the spine and left lies across it."""
    def unit(v):
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 1e-9, v / n, np.nan)

    p = positions
    spine = unit(p[..., marks.chest, :] - p[..., marks.pelvis, :])
    # Up: from between the feet to the spine top, the whole standing body's axis (within 2.4 degrees
    # of +Y on the six shared Mixamo characters, whose spines alone lean up to 9 degrees).
    up = unit(p[..., marks.chest, :] - 0.5 * (p[..., marks.left_foot, :] + p[..., marks.right_foot, :]))
    left = unit(unit(p[..., marks.left_thigh, :] - p[..., marks.right_thigh, :])
                + unit(p[..., marks.left_arm, :] - p[..., marks.right_arm, :]))
    legs = [unit(p[..., foot, :] - p[..., thigh, :]) for thigh, foot in
            ((marks.left_thigh, marks.left_foot), (marks.right_thigh, marks.right_foot))]
    with np.errstate(invalid="ignore"):
        stands = ((np.sum(legs[0] * spine, axis=-1) < -_STANCE_COS)
                  & (np.sum(legs[1] * spine, axis=-1) < -_STANCE_COS)
                  & (np.abs(np.sum(left * spine, axis=-1)) < np.sin(np.deg2rad(90 - STANCE_DEGREES))))
    return up, left, stands


def _frame(up: np.ndarray, left: np.ndarray, rest: str, origin: str, what: str) -> BodyFrame:
    """The right-handed frame of mean directions ``up`` and ``left``, snapped where near an axis."""
    up = _unit(up)
    if up is None:
        raise BodyFrameError(f"{what}: cannot tell up: the spine (pelvis to spine top) has no length")
    left = _unit(left - (left @ up) * up) if _unit(left) is not None else None
    if left is None:
        raise BodyFrameError(f"{what}: cannot tell left: the hips and shoulders have no width across the spine")
    snapped_up, snapped_left = _snap(up), None
    if snapped_up is not None:
        snapped_left = _snap(left - (left @ snapped_up) * snapped_up)
        if snapped_left is not None and abs(snapped_left @ snapped_up) > 0:
            snapped_left = None
    if snapped_up is not None and snapped_left is not None:
        up, left, snapped = snapped_up, snapped_left, True
    else:
        snapped = False
    forward = np.cross(left, up)
    if snapped:
        forward = np.round(forward)  # exact axes stay exact
    return BodyFrame(left=left, up=up, forward=forward, rest=rest, origin=origin, snapped=snapped)


def rest_stands(skeleton: Skeleton, marks: BodyLandmarks | None = None) -> bool:
    """True when ``skeleton``'s rest pose is a stance (module docstring)."""
    marks = marks or body_landmarks(skeleton)
    return bool(_pose_directions(skeleton.rest_positions(), marks)[2])


def body_frame(skeleton: Skeleton, rotations: np.ndarray | None = None, translations: np.ndarray | None = None,
               what: str = "rig") -> BodyFrame:
    """The body frame of ``skeleton`` (module docstring): from its rest pose when that stands,
    else from the frames of the motion given as local ``rotations`` (F, J, 3, 3) and
    ``translations`` (F, J, 3) (BVH units). Raises :class:`BodyFrameError` (message starting with
    ``what``) when the limbs cannot be found, the rest pose does not stand and no frames were
    given, or the body stands in none of them."""
    marks = body_landmarks(skeleton)
    up, left, stands = _pose_directions(skeleton.rest_positions(), marks)
    if stands:
        return _frame(up, left, "stance", "rest pose", what)
    if rotations is None or len(rotations) == 0:
        raise BodyFrameError(f"{what}: the rest pose does not stand (its legs do not point away from the spine: "
                             "a rest pose that is no pose, as MotionBuilder exports write) and there are no "
                             "frames to read the body's up and facing from")
    positions, _ = forward_kinematics(skeleton.parents, rotations, translations)
    return frame_from_positions(skeleton, positions, what, marks)


def frame_from_positions(skeleton: Skeleton, positions: np.ndarray, what: str = "rig",
                         marks: BodyLandmarks | None = None) -> BodyFrame:
    """:func:`body_frame` read from the frames' global joint ``positions`` (F, J, 3) (the "no pose"
    reading: up averaged over the standing frames, forward by the up axis's convention)."""
    marks = marks or body_landmarks(skeleton)
    ups, lefts, standing = _pose_directions(positions, marks)
    count = int(standing.sum())
    if count == 0:
        raise BodyFrameError(f"{what}: the body stands upright in none of its {len(positions)} frames (the legs "
                             "never point away from the spine), so its up and facing cannot be told")
    origin = f"frames ({count} of {len(positions)} stand; facing by the up axis's convention)"
    up = _unit(ups[standing].mean(axis=0))
    if up is None:
        raise BodyFrameError(f"{what}: the body's up averages to nothing over its standing frames")
    snapped = _snap(up)
    up = snapped if snapped is not None else up
    world = upright_rotation(up)
    return BodyFrame(left=world[0], up=world[1], forward=world[2], rest="no pose", origin=origin,
                     snapped=snapped is not None)


def upright_rotation(up: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit ``up`` onto +Y (about X when ``up`` is -Y): the world
    of a rig with no rest facing, whose forward is what its up axis's convention makes it (+Z for a
    Y-up world, -Y for a Z-up one, as Blender's), so a clip keeps its heading in its world. Exact
    (entries 0 and +-1) for an axis ``up``."""
    from pipeline.rig.repose import smallest_rotation

    up = np.asarray(up, dtype=np.float64)
    matrix = smallest_rotation(up, np.array([0.0, 1.0, 0.0]), fallback_axis=(1.0, 0.0, 0.0))
    return np.round(matrix) if np.count_nonzero(up) == 1 else matrix


def floor_joints(skeleton: Skeleton) -> int:
    """How many joints at the top of ``skeleton`` stand above its pelvis (the joint the two thighs
    branch from): a floor root (MotionBuilder's ``joint_Root``, UE's ``root``) above ``Hips``. They
    are the joints before the pelvis, each the parent of the next, with every later joint below the
    pelvis; anything else (or limbs that cannot be found) gives 0. Such joints are no part of the
    body: the body's root, its path and its heights are the pelvis's (issue 17, item 4)."""
    try:
        pelvis = body_landmarks(skeleton).pelvis
    except BodyFrameError:
        return 0
    if pelvis == 0:
        return 0
    parents = skeleton.parents
    if any(int(parents[j]) != j - 1 for j in range(1, pelvis + 1)):
        return 0
    for j in range(pelvis + 1, skeleton.num_joints):
        a = j
        while a > pelvis:
            a = int(parents[a])
        if a != pelvis:
            return 0
    return pelvis


def without_floor_joints(skeleton: Skeleton, kept: np.ndarray, reduced: Skeleton | None = None) -> np.ndarray:
    """``kept`` (sorted joint indices of ``skeleton`` a joint policy keeps) without the floor joints
    at its top (:func:`floor_joints` of ``reduced``, the skeleton of ``kept``, made here when not
    given): the joints ingest, targets and ``palum-batch rig`` keep of a body."""
    from pipeline.rig.policy import reduce_skeleton

    kept = np.asarray(kept)
    return kept[floor_joints(reduce_skeleton(skeleton, kept) if reduced is None else reduced):]


#: The frame of a rig in the canonical world already (Y up, +Z forward, +X left).
CANONICAL = BodyFrame(left=np.array([1.0, 0.0, 0.0]), up=np.array([0.0, 1.0, 0.0]),
                      forward=np.array([0.0, 0.0, 1.0]), rest="stance", origin="assumed (limbs not found)")


def world_frame(skeleton: Skeleton, rotations: np.ndarray | None = None, translations: np.ndarray | None = None,
                what: str = "rig") -> BodyFrame:
    """:func:`body_frame`, or :data:`CANONICAL` for a rig whose limbs cannot be found by their names
    (its body-part groups decide whether it can be retargeted at all, with their own messages, as
    before this module existed). Every other failure raises :class:`BodyFrameError`."""
    try:
        body_landmarks(skeleton)
    except BodyFrameError:
        return CANONICAL
    return body_frame(skeleton, rotations, translations, what)


# ---------------------------------------------------------------- re-expression in the canonical world

def rotated_skeleton(skeleton: Skeleton, world: np.ndarray) -> Skeleton:
    """``skeleton`` with its whole world rotated by ``world`` (3, 3): every offset (the root's too)
    and End Site offset turned, names, parents and channel layouts unchanged
    (:func:`pipeline.rig.repose.rotate_world` without a motion)."""
    from pipeline.rig.repose import rotate_world

    return rotate_world(skeleton, None, world)[0]


def rotate_motion(world: np.ndarray, root_position: np.ndarray, rotation_6d: np.ndarray):
    """A motion (root (F, 3), local rotations (F, J, 6)) with its world rotated by ``world`` (3, 3):
    ``p' = W p``, ``L'[j] = W L[j] W^T`` on every joint; dtypes kept. The identity passes the
    arrays through untouched."""
    world = np.asarray(world, dtype=np.float64)
    if np.array_equal(world, np.eye(3)):
        return root_position, rotation_6d
    root = np.asarray(root_position)
    rot = np.asarray(rotation_6d)
    matrices = world @ rotation_6d_to_matrix(rot.astype(np.float64)) @ world.T
    return (root.astype(np.float64) @ world.T).astype(root.dtype), matrix_to_rotation_6d(matrices).astype(rot.dtype)


def to_canonical_world(frame: BodyFrame, root_position: np.ndarray, rotation_6d: np.ndarray):
    """A motion of the rig of ``frame`` re-expressed in the canonical world (:func:`rotate_motion`)."""
    return rotate_motion(frame.world, root_position, rotation_6d)


def from_canonical_world(frame: BodyFrame, root_position: np.ndarray, rotation_6d: np.ndarray):
    """The inverse of :func:`to_canonical_world`: a canonical-world motion back in the rig's world."""
    return rotate_motion(frame.world.T, root_position, rotation_6d)
