"""A bind pose for rigs whose rest pose is no pose (issue 17, items 2 and 5).

MotionBuilder / Vicon-style exports lay every bone along its parent's X axis at rest, so the rest
pose is a straight line and each joint frame carries whatever twist the exporter gave it; the body
exists only in the frames. Such a rig is re-expressed, exactly, onto a **bind pose taken from its
motion**: a pose ``B`` of global joint rotations, one per joint. Any ``B`` is exact; the re-expression
is the re-pose of :mod:`pipeline.rig.repose` with global rest rotations ``A[j] = B[j]``:

    o'[c] = B[p] @ o[c]          (offsets; End Sites e'[j] = B[j] @ e[j])
    L'[j] = B[p] @ L[j] @ B[j]^T (local rotations; the root's L'[0] = L[0] @ B[0]^T)

so every global position is unchanged, and in the pose ``B`` every L' is the identity: the new rest
pose *is* that pose, with every joint frame aligned with the world axes, as a BVH T-pose's are, so
each bone's twist is that of a real pose of the body, not an exporter's choice.

Which pose (:func:`bind_rotations`): the T-pose a stance rig would have, as near as the motion
tells it. The motion's mean pose over its standing frames (neutral spine, neck, wrists and ankles),
stood square in the world (spine up, pelvis level, facing forward), elbows and knees straightened,
arms along the world's left and right and legs straight down. Or, for libraries whose files start
with a T-pose calibration frame, a frame given (``bind_frame``): that frame's pose as it is, turned
to face forward.

What the motion cannot tell is each character's own T-pose detail (a spine that leans back, feet
on their toes): copy and the model read the rest pose as the T-pose, so those differences remain
(benchmarks/RESULTS-world.md measures them against the true rest).

A rig's bind comes from one clip: the file that defined the character (its skeleton row's
``source_path``) for a dataset character, the file itself for a ``--to FILE.bvh`` target; the same
rotations re-express every clip of the rig.

Conventions: column vectors, ``G[j] = G[p] @ L[j]``; rotations (..., J, 3, 3) or 6D (first two
columns); positions in BVH units.
"""

from __future__ import annotations

import numpy as np

from pipeline.rig.skeleton import Skeleton, forward_kinematics
from pipeline.rig.world import BodyFrameError, _pose_directions, body_landmarks

def bind_rotations(skeleton: Skeleton, rotations: np.ndarray, translations: np.ndarray,
                   frame: int | None = None, what: str = "rig", positions: np.ndarray | None = None) -> np.ndarray:
    """(J, 3, 3) the bind's global rest rotations.

    * ``frame`` given (a calibration frame, ``--bind-frame``): that frame's pose is the rig's T-pose.
      Its global rotations, turned to face the world's forward (:func:`facing_forward`), each elbow
      and knee straightened (:func:`straightened`) and any limb over 15 degrees off turned onto the
      T-pose (:func:`t_posed`), as a stance rest is on its way into the model.
    * Otherwise: the motion's **mean pose** (:func:`mean_pose`: each joint's local rotation averaged
      over the standing frames), whose spine, neck, wrists and ankles sit near their neutral angles
      where any one frame of a walk or a throw bends them, stood square in the world
      (:func:`upright`: spine up, pelvis level, facing forward), elbows and knees straightened, and
      every limb exactly on the T-pose (arms along the world's left and right, legs straight down).

    ``positions``: the motion's FK, when the caller has it. Raises
    :class:`pipeline.rig.world.BodyFrameError` for a frame outside the motion or a motion in which the
    body never stands."""
    frames = len(rotations)
    if positions is None:
        positions, _ = forward_kinematics(skeleton.parents, rotations, translations)
    if frame is not None and not 0 <= frame < frames:
        raise BodyFrameError(f"{what}: bind frame {frame} is outside the motion's {frames} frames (0 to {frames - 1})")
    if frame is not None:
        _, global_rot = forward_kinematics(skeleton.parents, rotations[frame:frame + 1], translations[frame:frame + 1])
        return t_posed(skeleton, straightened(skeleton, facing_forward(skeleton, global_rot[0], positions)))
    marks = body_landmarks(skeleton)
    _, _, standing = _pose_directions(positions, marks)
    if not standing.any():
        raise BodyFrameError(f"{what}: the body stands upright in none of its {frames} frames (the legs never "
                             "point away from the spine), so no bind pose can be taken from them")
    local = mean_pose(rotations, standing)
    _, global_rot = forward_kinematics(skeleton.parents, local[None], translations[:1])  # rotations only
    return t_posed(skeleton, straightened(skeleton, upright(skeleton, global_rot[0], positions, marks)),
                   min_degrees=0.0)


def mean_pose(rotations: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """(J, 3, 3) local rotations of the motion's mean pose: each joint's local rotation (``rotations``
    (F, J, 3, 3)) averaged over the ``standing`` frames ((F,) bool; the chordal mean, the rotation
    nearest the mean matrix). The root's is the first standing frame's: :func:`upright` turns the
    whole body after, and its result does not depend on it. Measured on 18 clips of six Mixamo
    characters rewritten with no rest pose (3 clips each; benchmarks/RESULTS-world.md), the bind of
    the mean pose reads a root height 0-15% off the true T-pose's (median 2.5%), that of the
    straightest single frame, stood the same way, 2-18% (median 4.6%)."""
    mean = rotations[standing].mean(axis=0)  # (J, 3, 3)
    u, _, vt = np.linalg.svd(mean)
    det = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= det[..., None]
    out = u @ vt
    out[0] = rotations[int(np.argmax(standing)), 0]
    return out


def facing_forward(skeleton: Skeleton, bind: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``bind`` (J, 3, 3) turned about the body's up so that its rest pose faces the forward of the
    rig's world (:func:`pipeline.rig.world.body_frame` from the frames: a rig with no rest facing faces
    what its up axis's convention says), as every T-pose rest does; the frame's own facing would
    turn every clip of the rig by its yaw. ``positions`` (F, J, 3): the motion's global joint
    positions. Exact like any bind; a rig whose frame cannot be told keeps ``bind``."""
    from pipeline.rig.repose import axis_angle_matrix
    from pipeline.rig.world import body_frame, frame_from_positions

    try:
        world = frame_from_positions(skeleton, positions)
        rest = body_frame(bound_skeleton(skeleton, bind))
    except BodyFrameError:
        return bind
    up = world.up
    have = rest.forward - (rest.forward @ up) * up
    want = world.forward - (world.forward @ up) * up
    if np.linalg.norm(have) < 1e-9 or np.linalg.norm(want) < 1e-9:
        return bind
    have, want = have / np.linalg.norm(have), want / np.linalg.norm(want)
    angle = np.degrees(np.arctan2(np.cross(have, want) @ up, have @ want))
    return axis_angle_matrix(up, angle) @ bind if abs(angle) > 1e-9 else bind


def upright(skeleton: Skeleton, bind: np.ndarray, positions: np.ndarray, marks=None) -> np.ndarray:
    """``bind`` (J, 3, 3) stood square in the rig's world (:func:`pipeline.rig.world.frame_from_positions`),
    as a T-pose stands: turned as one rigid body so that the pelvis-to-spine-top line runs along the
    world's up and the line from the right thigh to the left one (square to it) along the world's
    left, so the body faces the world's forward; then the pelvis alone (the root and the legs below
    it, not the spine above) levelled, its thigh line turned onto the world's left by the smallest
    rotation. A frame of a walk or a throw leans, turns and rolls its pelvis against its spine; a
    T-pose's spine is upright over a level pelvis. ``positions`` (F, J, 3): the motion's global joint
    positions; ``marks``: the skeleton's :func:`pipeline.rig.world.body_landmarks`, when the caller
    has them. Exact like any bind; a rig whose frame cannot be told keeps ``bind``."""
    from pipeline.rig.repose import smallest_rotation
    from pipeline.rig.world import frame_from_positions

    try:
        marks = marks or body_landmarks(skeleton)
        world = frame_from_positions(skeleton, positions, marks=marks)
    except BodyFrameError:
        return bind
    rest = bound_skeleton(skeleton, bind).rest_positions()
    thighs, up = rest[marks.left_thigh] - rest[marks.right_thigh], rest[marks.chest] - rest[marks.pelvis]
    if np.linalg.norm(up) < 1e-9 or np.linalg.norm(np.cross(up, thighs)) < 1e-9:
        return bind
    up = up / np.linalg.norm(up)
    left = thighs - (thighs @ up) * up
    left = left / np.linalg.norm(left)
    turn = world.world.T @ np.stack([left, up, np.cross(left, up)])  # rows: the body's left, up, forward
    bind = turn @ bind
    spine = int(marks.chest)
    while int(skeleton.parents[spine]) != int(marks.pelvis):
        spine = int(skeleton.parents[spine])
        if spine <= 0:
            return bind
    thighs = turn @ thighs
    level = smallest_rotation(thighs / np.linalg.norm(thighs), world.left)
    pelvis = _below(skeleton.parents, int(marks.pelvis)) & ~_below(skeleton.parents, spine)
    bind = bind.copy()
    bind[pelvis] = level @ bind[pelvis]
    return bind


def _below(parents: np.ndarray, top: int) -> np.ndarray:
    """(J,) bool: ``top`` and every joint below it (parents come before their children)."""
    out = np.zeros(len(parents), dtype=bool)
    out[top] = True
    for j in range(top + 1, len(parents)):
        out[j] = out[int(parents[j])]
    return out


def t_posed(skeleton: Skeleton, bind: np.ndarray, min_degrees: float = 15.0) -> np.ndarray:
    """``bind`` (J, 3, 3) with each limb turned onto the T-pose, as any rig's are on the way into the
    model (:func:`pipeline.rig.repose.t_pose_rotations`: arms out to the sides, legs straight down, the
    smallest rotation of each limb root resting over 15 degrees off), so the root height is read
    off straight legs standing straight down. A rig whose limbs cannot be found is left as it is."""
    from pipeline.rig.rename import ReposeError
    from pipeline.rig.repose import global_rest_rotations, t_pose_rotations

    bound = bound_skeleton(skeleton, bind)
    try:
        turns = t_pose_rotations(bound, min_degrees)
    except ReposeError:
        return bind
    return global_rest_rotations(bound, turns) @ bind if turns else bind


def straightened(skeleton: Skeleton, bind: np.ndarray) -> np.ndarray:
    """``bind`` (J, 3, 3) with each limb's middle joint (the elbow below the upper arm, the knee
    below the thigh, on the way to the hand or foot) turned by the smallest rotation that lines its
    bone up with the bone above: the bind of a frame whose elbows and knees bend, straightened, as
    a T-pose's are (the root height follows the straight legs). The bend is in the hinge's plane,
    so the joint frames keep their twist. A limb that cannot be found is left as it is."""
    from pipeline.rig.rename import ReposeError
    from pipeline.rig.repose import accumulate_rest_rotations, limb_chains, smallest_rotation

    bound = bound_skeleton(skeleton, bind)
    rest = bound.rest_positions()
    try:
        chains = limb_chains(bound)
    except ReposeError:
        return bind
    local = np.broadcast_to(np.eye(3), (skeleton.num_joints, 3, 3)).copy()
    for upper, end in chains.values():
        middle = end
        while middle > 0 and int(skeleton.parents[middle]) != upper:
            middle = int(skeleton.parents[middle])
        if middle <= 0 or middle == end:
            continue
        above, below = rest[middle] - rest[upper], rest[end] - rest[middle]
        if np.linalg.norm(above) < 1e-9 or np.linalg.norm(below) < 1e-9:
            continue
        above, below = above / np.linalg.norm(above), below / np.linalg.norm(below)
        if np.linalg.norm(np.cross(below, above)) > 1e-9:  # a limb folded straight back stays as it is
            local[middle] = smallest_rotation(below, above)
    return accumulate_rest_rotations(skeleton.parents, local) @ bind


def bound_skeleton(skeleton: Skeleton, bind: np.ndarray) -> Skeleton:
    """``skeleton`` on its bind pose (module docstring): offsets ``B[p] @ o``, End Sites ``B[j] @ e``
    (:func:`pipeline.rig.repose.repose_arrays`); names, parents and channel layouts unchanged."""
    from pipeline.rig.repose import repose_arrays

    out = skeleton.copy()
    out.offsets, _ = repose_arrays(skeleton.parents, skeleton.offsets, None, bind)
    out.end_sites = {j: bind[j] @ off for j, off in skeleton.end_sites.items()}
    return out


class Canonical:
    """How one rig's motions go into the canonical bind and world (Y up, +Z forward, every joint
    frame world-aligned at rest) and back: the bind re-expression (None: the rig's rest stands
    already), then the world rotation of ``frame`` (:mod:`pipeline.rig.world`). Exact both ways."""

    def __init__(self, parents: np.ndarray, frame, bind: np.ndarray | None = None):
        self.parents = np.asarray(parents)
        self.frame = frame
        self.bind = bind

    @property
    def is_identity(self) -> bool:
        """True when the rig is canonical already (its motions pass through untouched)."""
        return self.bind is None and self.frame.is_canonical

    def to_canonical(self, root_position: np.ndarray, rotation_6d: np.ndarray):
        """A motion (root (F, 3), local rot6d (F, J, 6)) on the rig -> on its canonical form."""
        from pipeline.rig.repose import repose_arrays
        from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
        from pipeline.rig.world import to_canonical_world

        if self.bind is not None:  # L' = B[p] L B[j]^T
            dtype = np.asarray(rotation_6d).dtype
            _, local = repose_arrays(self.parents, np.zeros((len(self.parents), 3)),
                                     rotation_6d_to_matrix(np.asarray(rotation_6d, np.float64)), self.bind)
            rotation_6d = matrix_to_rotation_6d(local).astype(dtype)
        return to_canonical_world(self.frame, root_position, rotation_6d)

    def from_canonical(self, root_position: np.ndarray, rotation_6d: np.ndarray):
        """The inverse of :meth:`to_canonical`."""
        from pipeline.rig.repose import restore_rotations
        from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
        from pipeline.rig.world import from_canonical_world

        root_position, rotation_6d = from_canonical_world(self.frame, root_position, rotation_6d)
        if self.bind is not None:  # L = B[p]^T L' B[j]
            dtype = np.asarray(rotation_6d).dtype
            local = restore_rotations(self.parents, rotation_6d_to_matrix(np.asarray(rotation_6d, np.float64)),
                                      self.bind)
            rotation_6d = matrix_to_rotation_6d(local).astype(dtype)
        return root_position, rotation_6d
