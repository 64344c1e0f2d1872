"""The model sees every rig in a T-pose (palum/model/rest_pose.py, pipeline.rig.repose.t_pose_rotations)."""

from __future__ import annotations

import numpy as np
import pytest

from palum.evaluate.metrics import clip_positions
from palum.model.rest_pose import TPosed, t_posed
from palum.model.skeleton_batch import SkeletonInput
from pipeline.rig.groups import body_part_groups
from pipeline.names import BuiltinNameEncoder
from pipeline.rig.repose import (
    a_pose_rotations,
    axis_angle_matrix,
    body_axes,
    limb_rest_deviation,
    repose,
    t_pose_rotations,
)
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion


def _input(skeleton) -> SkeletonInput:
    groups = body_part_groups(skeleton)
    legs = sorted({j for g in (1, 2) for j in groups[g]})
    return SkeletonInput(parents=skeleton.parents, offsets=skeleton.offsets,
                         name_emb=BuiltinNameEncoder().encode(skeleton.names), groups=groups,
                         root_height=float(-skeleton.rest_positions()[legs, 1].min()))


@pytest.fixture(scope="module")
def rigs():
    t_pose = humanoid_skeleton(fingers=False, accessories=False)
    motion = procedural_motion(t_pose, frames=12)
    a_pose, a_motion = repose(t_pose, motion, a_pose_rotations(t_pose, 45.0))
    return {"t": t_pose, "motion": motion, "a": a_pose, "a_motion": a_motion}


def test_a_t_pose_rig_passes_through_untouched(rigs):
    assert max(angle for angle, _, _ in limb_rest_deviation(rigs["t"]).values()) < 15
    assert t_pose_rotations(rigs["t"]) == {}
    posed = t_posed(rigs["t"], _input(rigs["t"]))
    assert posed.accumulated is None
    rot = matrix_to_rotation_6d(rigs["motion"].rotations)
    assert posed.to_model(rot) is rot and posed.from_model(rot) is rot


def test_an_a_pose_rig_is_seen_as_the_t_pose_it_came_from(rigs):
    deviation = limb_rest_deviation(rigs["a"])
    assert deviation["left_arm"][0] == pytest.approx(45.0, abs=1e-6) and deviation["left_leg"][0] < 15
    posed = t_posed(rigs["a"], _input(rigs["a"]))
    np.testing.assert_allclose(posed.input.offsets, rigs["t"].offsets, atol=1e-9)  # the original T-pose
    assert posed.input.root_height == pytest.approx(_input(rigs["t"]).root_height)
    # the clip on the A-pose rig becomes the original clip on the T-pose, and comes back
    a_rot = matrix_to_rotation_6d(rigs["a_motion"].rotations)
    seen = posed.to_model(a_rot)
    np.testing.assert_allclose(seen, matrix_to_rotation_6d(rigs["motion"].rotations), atol=1e-9)
    np.testing.assert_allclose(posed.from_model(seen), a_rot, atol=1e-9)
    root = rigs["motion"].translations[:, 0]
    np.testing.assert_allclose(clip_positions(rigs["t"], root, seen), clip_positions(rigs["a"], root, a_rot), atol=1e-9)


def test_hanging_arms_and_splayed_legs_go_to_the_t_pose():
    """A CMU-like rest pose: arms straight down, legs 20 degrees apart."""
    t_pose = humanoid_skeleton(fingers=False, accessories=False)
    _, _, forward = body_axes(t_pose)
    rest = a_pose_rotations(t_pose, 90.0)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        rest[f"{side}UpLeg"] = axis_angle_matrix(forward, sign * 20.0)
    cmu_like, _ = repose(t_pose, None, rest)
    deviation = limb_rest_deviation(cmu_like)
    assert deviation["left_arm"][0] == pytest.approx(90.0, abs=0.5) and deviation["right_leg"][0] > 15
    posed = t_posed(cmu_like, _input(cmu_like))
    again = limb_rest_deviation(_as_skeleton(cmu_like, posed))
    assert max(angle for angle, _, _ in again.values()) < 1e-6
    assert posed.input.root_height > _input(cmu_like).root_height  # straightened legs lift the hips


def _as_skeleton(skeleton, posed: TPosed):
    out = skeleton.copy()
    out.offsets = np.asarray(posed.input.offsets, dtype=np.float64)
    return out
