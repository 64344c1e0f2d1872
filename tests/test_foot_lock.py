"""Foot locking (palum/retarget/foot_lock.py): planted feet stop sliding, nothing else moves."""

from __future__ import annotations

import numpy as np
import pytest

from palum.retarget.foot_lock import (
    FootLockOptions,
    contact_runs,
    leg_feet,
    lock_feet,
    lock_targets,
    match_feet,
    rotation_towards,
    source_contacts,
)
from palum.evaluate.metrics import clip_positions
from pipeline.rig.groups import body_part_groups
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.skeleton import forward_kinematics
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion


@pytest.fixture(scope="module")
def walker():
    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    motion = procedural_motion(skeleton, frames=90, fps=30.0)
    groups = body_part_groups(skeleton)
    root = np.repeat(motion.translations[:1, 0], len(motion.translations), axis=0)  # walking on the spot:
    rot6d = matrix_to_rotation_6d(motion.rotations)
    return skeleton, groups, root, rot6d


def test_contact_runs():
    contact = np.array([0, 1, 1, 0, 1, 0, 1, 1, 1], dtype=bool)
    assert contact_runs(contact) == [(1, 3), (4, 5), (6, 9)]
    assert contact_runs(contact, min_run=2) == [(1, 3), (6, 9)]
    assert contact_runs(np.zeros(4, dtype=bool)) == [] and contact_runs(np.zeros(0, dtype=bool)) == []


def test_lock_targets_hold_the_run_mean_and_fade_back_to_the_prediction():
    positions = np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], axis=1)
    contact = np.zeros(12, dtype=bool)
    contact[4:7] = True
    weight, goal = lock_targets(positions, contact, blend=2, min_run=1)
    np.testing.assert_allclose(weight, [0, 0, 1 / 3, 2 / 3, 1, 1, 1, 2 / 3, 1 / 3, 0, 0, 0])
    np.testing.assert_allclose(goal[4:7, 0], 5.0)  # the mean of frames 4..6
    np.testing.assert_allclose(goal[[0, 1, 9, 10, 11]], positions[[0, 1, 9, 10, 11]])
    np.testing.assert_allclose(goal[3, 0], 2 / 3 * 5 + 1 / 3 * 3)


def test_rotation_towards_turns_one_direction_onto_another():
    a = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 0]])
    b = np.array([[0, 3.0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    full = rotation_towards(a, b, np.ones(3))
    np.testing.assert_allclose(full @ np.swapaxes(full, 1, 2), np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    np.testing.assert_allclose((full[0] @ a[0]), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose((full[1] @ a[1]), [0, 0, 2], atol=1e-12)
    np.testing.assert_allclose(full[2], np.eye(3))  # a zero vector: no turn
    half = rotation_towards(a[:1], b[:1], np.array([0.5]))
    np.testing.assert_allclose(half[0] @ a[0], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-12)


def test_match_feet_pairs_joints_by_place_in_the_chain():
    assert match_feet([[1, 2, 3], [7, 8, 9]], [[11, 12], [21, 22]]) == [(11, 1), (12, 3), (21, 7), (22, 9)]
    assert match_feet([[1, 2]], [[11, 12, 13]]) == [(11, 1), (12, 2), (13, 2)]
    assert match_feet([[], [5]], [[1], [2]]) == [(2, 5)]


def test_a_planted_foot_stops_sliding_and_nothing_else_moves(walker):
    skeleton, groups, root, rot6d = walker
    left, right = leg_feet(skeleton.names, skeleton.parents, groups)
    ankle = left[0]
    contact = np.zeros(len(root), dtype=bool)
    contact[20:30] = True
    before = clip_positions(skeleton, root, rot6d)
    assert np.linalg.norm(np.diff(before[20:30, ankle], axis=0), axis=1).mean() > 0.5  # cm a frame: it slides

    locked = lock_feet(skeleton, groups, root, rot6d, {ankle: contact}, FootLockOptions(blend=3))
    after = clip_positions(skeleton, root, locked)
    drift = np.linalg.norm(after[20:30, ankle] - after[20:30, ankle].mean(axis=0), axis=1)
    assert drift.max() < 0.05  # centimetres: held in place
    leg = set(groups[1]) - {0}
    untouched = [j for j in range(skeleton.num_joints) if j not in leg]
    np.testing.assert_array_equal(locked[:, untouched], rot6d[:, untouched])
    np.testing.assert_array_equal(locked[:17], rot6d[:17])  # before the fade-in
    np.testing.assert_array_equal(locked[33:], rot6d[33:])  # after the fade-out
    # the foot keeps its global orientation, so the toes ride along rigidly
    rest = forward_kinematics(skeleton.parents, *_matrices(skeleton, root, rot6d))[1][:, ankle]
    now = forward_kinematics(skeleton.parents, *_matrices(skeleton, root, locked))[1][:, ankle]
    np.testing.assert_allclose(now[20:30], rest[20:30], atol=1e-9)
    # the fade has no jump: the per-frame step stays the size of the motion's own
    step = np.linalg.norm(np.diff(after[:, ankle], axis=0), axis=1)
    assert step.max() < 2 * np.linalg.norm(np.diff(before[:, ankle], axis=0), axis=1).max()


def test_a_planted_toe_is_held_while_the_ankle_is_free(walker):
    skeleton, groups, root, rot6d = walker
    ankle, toe = leg_feet(skeleton.names, skeleton.parents, groups)[0][:2]
    contact = np.zeros(len(root), dtype=bool)
    contact[50:60] = True
    locked = lock_feet(skeleton, groups, root, rot6d, {ankle: np.zeros_like(contact), toe: contact},
                       FootLockOptions(blend=2))
    before = clip_positions(skeleton, root, rot6d)[50:60, toe]
    after = clip_positions(skeleton, root, locked)[50:60, toe]
    spread_before = np.linalg.norm(before - before.mean(axis=0), axis=1).max()
    spread_after = np.linalg.norm(after - after.mean(axis=0), axis=1).max()
    assert spread_before > 5 and spread_after < 0.5  # centimetres (CCD: close, not exact)


def test_no_contact_changes_nothing(walker):
    skeleton, groups, root, rot6d = walker
    ankle = leg_feet(skeleton.names, skeleton.parents, groups)[0][0]
    assert np.array_equal(lock_feet(skeleton, groups, root, rot6d, {}), rot6d)
    assert np.array_equal(lock_feet(skeleton, groups, root, rot6d, {ankle: np.zeros(len(root), dtype=bool)}), rot6d)


def test_source_contacts_are_read_off_the_source_and_matched_to_the_target(walker):
    skeleton, groups, root, rot6d = walker
    standing = np.repeat(clip_positions(skeleton, root[:1], rot6d[:1]), 40, axis=0)
    left, right = leg_feet(skeleton.names, skeleton.parents, groups)
    moving = standing.copy()
    moving[20:, left] += np.linspace(0, 400, 20)[:, None, None] * np.array([0.0, 1.0, 1.0])  # the left foot lifts off
    tall = humanoid_skeleton(scale=1.3, fingers=False, accessories=False)
    tall_groups = body_part_groups(tall)
    contacts = source_contacts(skeleton, groups, moving, 170.0, 30.0, tall, tall_groups)
    tall_left, tall_right = leg_feet(tall.names, tall.parents, tall_groups)
    assert sorted(contacts) == sorted(tall_left + tall_right)
    assert all(mask.shape == (40,) and mask.dtype == bool for mask in contacts.values())
    for joint in tall_right:
        assert contacts[joint].all()
    for joint in tall_left:  # planted up to frame 20: the step 19 -> 20 still starts from the ground
        assert contacts[joint][:20].all() and not contacts[joint][21:].any()
    assert source_contacts(skeleton, groups, moving[:1], 170.0, 30.0, tall, tall_groups) == {}


def _matrices(skeleton, root, rot6d):
    from pipeline.rig.rotations import rotation_6d_to_matrix

    local = rotation_6d_to_matrix(rot6d)
    translations = np.broadcast_to(skeleton.offsets, (len(root), skeleton.num_joints, 3)).copy()
    translations[:, 0] = root
    return local, translations
