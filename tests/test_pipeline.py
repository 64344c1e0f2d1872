"""Skeleton operations, features, ingest and inspect on generated fixtures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.store.dataset import DatasetError, open_dataset
from pipeline.rig.features import motion_features, resample, root_rest_height, skeleton_height
from pipeline.rig.joint_words import GROUP_NAMES, joint_side
from pipeline.rig.groups import GroupingError, body_part_groups
from pipeline.store.ingest import ingest
from pipeline.rig.character import Rig
from pipeline.store.shards import SKELETON_SCHEMA
from pipeline.rig.policy import (JointPolicy, PolicyError, apply_policy, load_policy, removal_fk_error,
                             select_joints)
from pipeline.rig.rotations import euler_to_matrix, matrix_to_rotation_6d
from pipeline.rig.skeleton import Skeleton, motion_positions, rest_motion
from pipeline.rig.bone_split import can_san_split, san_split, split_bone
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion, write_example_library

MIXAMO = load_policy("mixamo")
ROT = ("Xrotation", "Yrotation", "Zrotation")


def chain(names, offsets=None):
    n = len(names)
    offsets = offsets if offsets is not None else [[0, 1, 0]] * n
    return Skeleton(names, np.arange(-1, n - 1), np.array(offsets, float), [ROT] * n)


# ---------------------------------------------------------------- policy

def test_policy_keeps_body_names_by_substring():
    names = ["Hips", "Pelvis", "Spine", "RightArm", "RightArmour3", "HeadTop_End", "LeftPantLeg",
             "LeftHandIndex1", "LeftHand", "mixamorig:LeftToeBase"]
    kept = {n for n in names if MIXAMO.is_kept(n) and not MIXAMO.is_dropped(n)}
    assert kept == {"Hips", "Spine", "RightArm", "RightArmour3", "HeadTop_End", "LeftHand", "mixamorig:LeftToeBase"}


def test_policy_drops_finger_subtree_even_when_names_match():
    skel = chain(["Hips", "Spine", "LeftHandThumb1", "LeftHandChild"])
    assert select_joints(skel, MIXAMO).tolist() == [0, 1]


def test_policy_that_removes_the_root_is_an_error():
    skel = chain(["Pelvis", "Spine"])
    with pytest.raises(PolicyError, match="removes the root joint 'Pelvis'"):
        select_joints(skel, MIXAMO)


def test_removal_is_exact_when_removed_joints_do_not_rotate():
    skel = humanoid_skeleton()
    motion = procedural_motion(skel, frames=20)
    reduced, reduced_motion, kept = apply_policy(skel, motion, MIXAMO)
    assert reduced.num_joints == 22
    assert removal_fk_error(skel, motion, kept, reduced, reduced_motion) < 1e-9


def test_removal_of_a_rotating_joint_keeps_global_rotations_and_reports_the_error():
    # Hips -> Pelvis (removed, rotates 0..30 deg about Z over the frames) -> Spine -> Neck.
    from pipeline.rig.skeleton import forward_kinematics
    skel = chain(["Hips", "Pelvis", "Spine", "Neck"], [[0, 0, 0], [0, 0, 0], [0, 10, 0], [0, 10, 0]])
    motion = rest_motion(skel, 5)
    for f, degrees in enumerate(np.linspace(0.0, 30.0, 5)):
        motion.rotations[f, 1] = euler_to_matrix(np.array([0.0, 0.0, degrees]), "XYZ")
    reduced, reduced_motion, kept = apply_policy(skel, motion, MIXAMO)
    assert reduced.stripped_names == ["Hips", "Spine", "Neck"]
    np.testing.assert_allclose(reduced.offsets[1], [0, 10, 0])
    _, rot_before = forward_kinematics(skel.parents, motion.rotations, motion.translations)
    _, rot_after = forward_kinematics(reduced.parents, reduced_motion.rotations, reduced_motion.translations)
    np.testing.assert_allclose(rot_before[:, kept], rot_after, atol=1e-12)
    # Spine's offset is no longer rotated by the pelvis; the error says by how much.
    error = removal_fk_error(skel, motion, kept, reduced, reduced_motion)
    before = motion_positions(skel, motion)[:, kept]
    after = motion_positions(reduced, reduced_motion)
    assert error == pytest.approx(np.abs(before - after).max())
    assert error == pytest.approx(10 * np.sin(np.deg2rad(30)))  # x of the rotated spine offset


def test_removal_of_a_joint_turned_but_still_is_exact():
    # The same pelvis turned 30 deg in every frame (an exporter's constant rest-frame rotation): its
    # turn folds into Spine's offset (pipeline.rig.policy.still_turns), so FK is exact.
    skel = chain(["Hips", "Pelvis", "Spine", "Neck"], [[0, 0, 0], [0, 0, 0], [0, 10, 0], [0, 10, 0]])
    motion = rest_motion(skel, 5)
    motion.rotations[:, 1] = euler_to_matrix(np.array([0.0, 0.0, 30.0]), "XYZ")
    reduced, reduced_motion, kept = apply_policy(skel, motion, MIXAMO)
    np.testing.assert_allclose(reduced.offsets[1], [-10 * np.sin(np.deg2rad(30)), 10 * np.cos(np.deg2rad(30)), 0])
    assert removal_fk_error(skel, motion, kept, reduced, reduced_motion) < 1e-12


def test_policy_file_format(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('name = "mine"\ndrop_substrings = ["tail"]\nkeep_substrings = ["Root", "Leg"]\n')
    policy = load_policy(path)
    assert policy == JointPolicy("mine", ("tail",), ("Root", "Leg"))
    path.write_text('keep_substrings = "Root"\n')
    with pytest.raises(PolicyError, match="must be a list"):
        load_policy(path)
    with pytest.raises(PolicyError, match="no such policy"):
        load_policy(tmp_path / "missing.toml")


# ---------------------------------------------------------------- groups

def test_groups_share_root_and_spine_top():
    skel, _, _ = apply_policy(humanoid_skeleton(), None, MIXAMO)
    groups = dict(zip(GROUP_NAMES, body_part_groups(skel)))
    names = skel.stripped_names
    assert [names[j] for j in groups["left_leg"]] == ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"]
    assert [names[j] for j in groups["head"]] == ["Spine2", "Neck", "Head"]
    assert [names[j] for j in groups["torso"]] == ["Hips", "Spine", "Spine1", "Spine2"]
    assert names[groups["right_arm"][0]] == "Spine2"
    disjoint = body_part_groups(skel, shared_joints=False)
    flat = [j for g in disjoint for j in g]
    assert len(flat) == len(set(flat)) == skel.num_joints


def test_groups_from_other_naming_conventions():
    # SMPL-like names, with a different child order.
    names = ["pelvis", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle",
             "spine1", "spine2", "spine3", "neck", "head", "left_collar", "left_shoulder", "left_elbow",
             "left_wrist", "right_collar", "right_shoulder", "right_elbow", "right_wrist"]
    parents = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 10, 9, 12, 13, 14, 9, 16, 17, 18]
    skel = Skeleton(names, np.array(parents), np.ones((20, 3)), [ROT] * 20)
    groups = dict(zip(GROUP_NAMES, body_part_groups(skel)))
    assert [names[j] for j in groups["left_arm"]] == ["spine3", "left_collar", "left_shoulder", "left_elbow",
                                                      "left_wrist"]
    assert [names[j] for j in groups["right_leg"]] == ["pelvis", "right_hip", "right_knee", "right_ankle"]
    assert joint_side("L_Clavicle") == "left" and joint_side("upper_arm.R") == "right"
    assert joint_side("lShldr") == "left" and joint_side("Spine") == "centre"


def test_grouping_failure_names_what_is_missing():
    skel = chain(["Root", "Spine", "Head"])
    with pytest.raises(GroupingError, match="left leg, right leg, left arm, right arm"):
        body_part_groups(skel)


# ---------------------------------------------------------------- split

def test_san_split_layout_and_offsets():
    skel, motion = humanoid_skeleton(accessories=False), None
    reduced, _, _ = apply_policy(skel, motion, MIXAMO)
    spine1, spine2 = reduced.index("Spine1"), reduced.index("Spine2")
    expected_third = (reduced.offsets[spine1] + reduced.offsets[spine2]) / 3
    shoulder = reduced.offsets[reduced.index("LeftShoulder")].copy()
    split, _ = san_split(reduced, None)
    assert split.num_joints == 28
    assert split.stripped_names[:8] == ["Hips", "Spine", "Spine1", "Spine1_split", "Spine2", "Neck", "Head",
                                        "HeadTop_End"]
    for name in ("Spine1", "Spine1_split", "Spine2"):
        np.testing.assert_allclose(split.offsets[split.index(name)], expected_third)
    np.testing.assert_allclose(split.offsets[split.index("LeftShoulder")], shoulder / 2)
    np.testing.assert_allclose(split.offsets[split.index("LeftShoulder_split")], shoulder / 2)
    assert split.parents[split.index("LeftArm")] == split.index("LeftShoulder_split")
    assert not can_san_split(split)


def test_split_motion_gives_identity_to_the_new_joint_and_keeps_rotations():
    skel, _, _ = apply_policy(humanoid_skeleton(), None, MIXAMO)
    motion = procedural_motion(skel, frames=10)
    split, split_motion = split_bone(skel, motion, "LeftForeArm")
    j = split.index("LeftForeArm_split")
    np.testing.assert_allclose(split_motion.rotations[:, j], np.broadcast_to(np.eye(3), (10, 3, 3)))
    np.testing.assert_allclose(split_motion.rotations[:, split.index("LeftForeArm")],
                               motion.rotations[:, skel.index("LeftForeArm")])
    # Splitting a bone halfway keeps the tip positions of the rest pose.
    np.testing.assert_allclose(split.rest_positions()[split.index("LeftHand")],
                               skel.rest_positions()[skel.index("LeftHand")], atol=1e-9)


# ---------------------------------------------------------------- features

def test_features_layout():
    skel, _, _ = apply_policy(humanoid_skeleton(), None, MIXAMO)
    motion = procedural_motion(skel, frames=12)
    feats = motion_features(skel, motion)
    assert feats.shape == (12, 12 + 9 * 21)
    positions = motion_positions(skel, motion)
    np.testing.assert_allclose(feats[:, :3], positions[:, 0], rtol=1e-6)
    np.testing.assert_allclose(feats[:, 3:9], matrix_to_rotation_6d(motion.rotations[:, 0]), atol=1e-6)
    np.testing.assert_allclose(feats[1:, 9:12], np.diff(positions[:, 0], axis=0), rtol=1e-5, atol=1e-4)
    joint5 = feats[:, 12 + 9 * 4: 12 + 9 * 5]  # joint index 5
    np.testing.assert_allclose(joint5[:, :3], positions[:, 5] - positions[:, 0], rtol=1e-5, atol=1e-4)


def test_resample_keeps_every_second_frame_and_frame_time():
    skel = humanoid_skeleton()
    motion = procedural_motion(skel, frames=11, fps=60)
    half = resample(motion, 30)
    assert half.num_frames == 6
    np.testing.assert_allclose(half.rotations, motion.rotations[::2])
    assert half.frame_time == pytest.approx(2 * motion.frame_time)
    assert resample(motion, 0) is motion and resample(motion, 120) is motion
    odd = resample(motion, 25)
    assert odd.num_frames == 5 and odd.frame_time == pytest.approx(1 / 25)


def test_rest_heights():
    skel, _, _ = apply_policy(humanoid_skeleton(scale=2.0), None, MIXAMO)
    assert root_rest_height(skel) == pytest.approx(2 * (6 + 42 + 40 + 7), rel=1e-6)
    # head chain: spine 3x|(0,10,.5)|, neck, head, + head End Site (18); left leg chain with toe End Site.
    head = 3 * np.linalg.norm([0, 10, 0.5]) + np.linalg.norm([0, 14, 1]) + np.linalg.norm([0, 9, 1]) + 18
    leg = np.linalg.norm([9, -6, 0]) + 42 + np.linalg.norm([0, -40, -2]) + np.linalg.norm([0, -7, 12]) + 7
    assert skeleton_height(skel) == pytest.approx(2 * (head + leg), rel=1e-6)


# ---------------------------------------------------------------- ingest + inspect

@pytest.fixture
def library(tmp_path):
    return write_example_library(tmp_path / "library", frames=40)


def test_ingest_and_reading_api(library, tmp_path):
    out = tmp_path / "ds"
    summary = ingest([library], out, MIXAMO, split="san")
    assert summary.clips_written == 12 and summary.rejects_written == 0
    ds = open_dataset(out)
    assert ds.characters == ["Robo", "Robo_m", "Stretch", "Stretch_m"]
    table = ds.clip_table()
    assert len(table) == 12 and set(table.frames) == {20}
    info = ds.character("Stretch")
    assert info.skeleton.names[0] == "mixamorig:Hips" and info.original.num_joints == 26
    assert info.original.names[info.kept_index[3]] == info.skeleton.names[3]
    clip = ds.load_clip("Robo_m", "Walk")
    assert clip.rotation_6d.shape == (20, 28, 6) and clip.positions.shape == (20, 28, 3)
    assert clip.fps == pytest.approx(30, rel=1e-3)
    clips = list(ds.iter_clips(characters=["Robo"], columns=["root_position"]))
    assert len(clips) == 3 and clips[0].root_position.shape == (20, 3) and clips[0].rotation_6d.size == 0
    with pytest.raises(DatasetError, match="no character 'Nobody'"):
        ds.character("Nobody")


def test_a_rig_is_its_skeleton_row(library, tmp_path):
    # pipeline.rig.character.Rig is what a skeletons.parquet row describes: read back, it gives the row again
    # exactly (RESULTS/targets.parquet and the targets' identities are made from it).
    ds = open_dataset(ingest([library], tmp_path / "ds", MIXAMO, split="san").dataset)
    rows = ds.skeleton_rows()
    for name in ds.characters:
        rig = ds.character(name)
        assert isinstance(rig, Rig) and rig.origin == "dataset" and rig.name == name
        assert rig.row() == rows[name]
        assert list(rig.row()) == SKELETON_SCHEMA.names
    stretch = ds.character("Stretch_m")
    assert stretch.variant == "san_split" and stretch.base_character == "Stretch"
    made = Rig.from_skeletons("Stretch_m", stretch.skeleton, stretch.kept_index, stretch.original, stretch.groups,
                              variant="san_split", base_character="Stretch", source_path=stretch.source_path,
                              source_sha256=stretch.source_sha256)
    assert made.row() == rows["Stretch_m"]


def test_same_motion_on_two_characters_matches_in_rotations(library, tmp_path):
    ds = open_dataset(ingest([library], tmp_path / "ds", MIXAMO).dataset)
    a, b = ds.load_clip("Robo", "Walk"), ds.load_clip("Stretch", "Walk")
    np.testing.assert_allclose(a.rotation_6d[:, 1:], b.rotation_6d[:, 1:], atol=1e-5)


def test_rerun_adds_nothing_and_new_files_only_add_themselves(library, tmp_path):
    out = tmp_path / "ds"
    ingest([library], out, MIXAMO)
    shards = sorted(p.name for p in (out / "clips").iterdir())
    again = ingest([library], out, MIXAMO)
    assert again.clips_written == 0 and again.files_skipped == 6
    assert sorted(p.name for p in (out / "clips").iterdir()) == shards
    write_example_library(library, frames=40, clips={"Jog": dict(speed=1.5, turn=0.0)})
    more = ingest([library], out, MIXAMO)
    assert more.clips_written == 2 and more.files_skipped == 6
    assert len(open_dataset(out).clip_table()) == 8


def test_ingest_refuses_other_options_on_an_existing_dataset(library, tmp_path):
    out = tmp_path / "ds"
    ingest([library], out, MIXAMO)
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(out), "--fps", "0", "--quiet"])
    assert result.exit_code == 1
    assert "was ingested with other options" in result.output


def test_cli_ingest_inspect(library, tmp_path):
    out = tmp_path / "ds"
    runner = CliRunner()
    result = runner.invoke(cli, ["ingest", str(library), "--out", str(out), "--split", "san", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "12 clips written, 0 rejected, 0 already ingested, of 6 files (4 characters" in result.output
    result = runner.invoke(cli, ["inspect", str(out), "--json"])
    assert result.exit_code == 0
    summary = json.loads(result.output)
    assert summary["clips"] == 12 and summary["rejects"] == []
    assert summary["characters"]["Robo"]["clips"] == 3
    assert len(summary["characters"]["Robo_m"]["joints"]) == 28
    assert summary["characters"]["Robo"]["height"] > 100
    human = runner.invoke(cli, ["inspect", str(out)])
    assert "Robo_m" in human.output and "torso:5" in human.output
    missing = runner.invoke(cli, ["inspect", str(tmp_path / "nothing")])
    assert missing.exit_code == 1 and "not a palum-batch dataset" in missing.output


def test_cli_bad_policy_name(library, tmp_path):
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(tmp_path / "o"), "--policy", "nope"])
    assert result.exit_code == 1 and "nope: no such policy file (built-in policies: auto, cmu, mixamo)" in result.output


def test_ingest_with_two_dask_workers_equals_serial(library, tmp_path):
    serial = open_dataset(ingest([library], tmp_path / "a", MIXAMO).dataset)
    parallel = open_dataset(ingest([library], tmp_path / "b", MIXAMO, workers=2).dataset)
    assert serial.dataset_id == parallel.dataset_id
    a = serial.load_clip("Stretch", "Turn Walk")
    b = parallel.load_clip("Stretch", "Turn Walk")
    np.testing.assert_array_equal(a.features, b.features)


def test_a_copy_of_an_ingested_file_under_another_path_is_rejected_not_duplicated(library, tmp_path):
    out = tmp_path / "ds"
    ingest([library], out, MIXAMO)
    other = tmp_path / "elsewhere" / "Robo"
    other.mkdir(parents=True)
    (other / "Walk.bvh").write_bytes((library / "Robo" / "Walk.bvh").read_bytes())
    summary = ingest([library, tmp_path / "elsewhere"], out, MIXAMO)
    assert summary.clips_written == 0 and summary.rejects_written == 1
    reason = open_dataset(out).rejects().reason[0]
    assert "same file contents as" in reason and "library/Robo/Walk.bvh" in reason
    assert len(open_dataset(out).clip_table()) == 6


def test_a_copy_under_another_clip_name_is_rejected(library, tmp_path):
    out = tmp_path / "ds"
    ingest([library], out, MIXAMO)
    (library / "Robo" / "Walk copy.bvh").write_bytes((library / "Robo" / "Walk.bvh").read_bytes())
    summary = ingest([library], out, MIXAMO)
    assert summary.clips_written == 0 and summary.rejects_written == 1
    assert "same file contents as" in open_dataset(out).rejects().reason[0]


def test_rerun_still_reports_earlier_rejects(library, tmp_path):
    (library / "Robo" / "broken.bvh").write_text("HIERARCHY\n")
    out = tmp_path / "ds"
    runner = CliRunner()
    first = runner.invoke(cli, ["ingest", str(library), "--out", str(out), "--quiet"])
    second = runner.invoke(cli, ["ingest", str(library), "--out", str(out), "--quiet"])
    assert first.exit_code == second.exit_code == 3
    # the exit status describes the inputs (a re-run exits as the first run did), and the lines agree
    assert "0 clips written, 0 rejected, 7 already ingested (1 of them rejects), of 7 files" in second.output
    assert "1 input file rejected, by an earlier run (this run rejected none)" in second.output
    assert "1 input file rejected;" in first.output and "files rejected" not in first.output


def test_negative_fps_is_a_usage_error(library, tmp_path):
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(tmp_path / "o"), "--fps", "-30"])
    assert result.exit_code == 2 and "-30" in result.output
    with pytest.raises(Exception, match="--fps must be 0"):
        ingest([library], tmp_path / "o2", MIXAMO, fps=-30)


def test_policy_keeps_removed_offsets_for_joints_with_position_channels():
    six = ("Xposition", "Yposition", "Zposition") + ROT
    skel = Skeleton(["Hips", "Pelvis", "Spine", "Neck"], np.array([-1, 0, 1, 2]),
                    np.array([[0, 90, 0], [0, 5, 0], [0, 10, 0], [0, 10, 0]], float), [six, six, six, ROT])
    motion = rest_motion(skel, 3)
    reduced, reduced_motion, kept = apply_policy(skel, motion, MIXAMO)
    assert reduced.stripped_names == ["Hips", "Spine", "Neck"]
    assert removal_fk_error(skel, motion, kept, reduced, reduced_motion) < 1e-12


def test_a_policy_that_removes_no_joint_between_kept_ones_ingests_every_file(library, tmp_path):
    # No kept joint lies below a removed one (Mixamo's Goblin_m under the mixamo policy): the
    # policy's error check has no joint to compare and the error is 0, not a reject.
    keep_all = JointPolicy("keep-all", (), ("",))
    summary = ingest([library], tmp_path / "ds", keep_all)
    assert summary.rejects_written == 0 and summary.clips_written == 6
    clips = open_dataset(tmp_path / "ds").clip_table()
    assert set(clips["policy_fk_error"]) == {0.0}
