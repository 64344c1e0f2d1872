"""Rest poses and joint names as data (pipeline/rig/repose.py, `palum-batch repose`).

Skeletons and motions come from pipeline/rig/synthetic.py, with every joint given its own Euler
order and one non-root joint given position channels, so the conjugation, the channel
orders and per-frame translations are all exercised. One real Mixamo file (../shared/data)
is checked where present.
"""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.bvh.read import BvhError, parse_bvh_text, read_bvh
from pipeline.bvh.write import format_bvh, write_bvh
from pipeline.rig.rename import MIXAMO_BODY, RIGIFY_NAMES, UE5_NAMES, ReposeError, load_rename_mapping, rename_joints
from pipeline.rig.repose import (
    a_pose_rotations, axis_angle_matrix, body_axes, positions_with_end_sites, inverse_rest_rotations, limb_elevation,
    limb_roots, random_rest_rotations, repose, rest_extent,
)
from pipeline.rig.skeleton import Motion, Skeleton
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]
_POSITION = ("Xposition", "Yposition", "Zposition")


def mixed_rig(namespace: str = "", frames: int = 24) -> tuple[Skeleton, Motion]:
    """The procedural humanoid with a different Euler order per joint (root ZYX, others cycling
    through all six), position channels on Spine1 that move every frame, and its walk."""
    skeleton = humanoid_skeleton(namespace=namespace)
    channels = []
    for j, chans in enumerate(skeleton.channels):
        order = "ZYX" if j == 0 else ORDERS[j % 6]
        rot = tuple(f"{axis}rotation" for axis in order)
        if j == 0:
            channels.append(_POSITION + rot)
        elif skeleton.stripped_names[j] == "Spine1":
            channels.append(rot[:1] + _POSITION + rot[1:])  # positions between the rotations
        else:
            channels.append(rot)
    skeleton = Skeleton(skeleton.names, skeleton.parents, skeleton.offsets, channels, skeleton.end_sites)
    motion = procedural_motion(skeleton, frames=frames, wave=1.0)
    spine1 = skeleton.index("Spine1")
    wobble = np.stack([np.sin(np.arange(frames)), 0.5 * np.cos(np.arange(frames)), np.zeros(frames)], 1)
    motion.translations[:, spine1] = skeleton.offsets[spine1] + wobble
    return skeleton, motion


def through_bvh(skeleton: Skeleton, motion: Motion) -> tuple[Skeleton, Motion]:
    return parse_bvh_text(format_bvh(skeleton, motion), "<test>")


def random_rotations(skeleton: Skeleton, seed: int, degrees: float = 170.0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {name: axis_angle_matrix(rng.normal(size=3), rng.uniform(-degrees, degrees)) for name in skeleton.names}


# ---------------------------------------------------------------- the transform itself

@pytest.mark.parametrize("which", ["a-pose", "every joint, large angles", "random limbs"])
def test_reposed_clip_keeps_every_global_position_through_bvh_text(which):
    skeleton, motion = mixed_rig()
    rest = {"a-pose": lambda: a_pose_rotations(skeleton, 45.0),
            "every joint, large angles": lambda: random_rotations(skeleton, 3),
            "random limbs": lambda: random_rest_rotations(skeleton, np.random.default_rng(5), 60.0)}[which]()
    new_skeleton, new_motion = repose(skeleton, motion, rest)
    read_skeleton, read_motion = through_bvh(new_skeleton, new_motion)

    height = rest_extent(skeleton)
    before = positions_with_end_sites(skeleton, motion)  # joints, then End Sites
    assert before.shape[1] == skeleton.num_joints + len(skeleton.end_sites) > skeleton.num_joints
    assert np.abs(positions_with_end_sites(new_skeleton, new_motion) - before).max() < 1e-9 * height
    assert np.abs(positions_with_end_sites(read_skeleton, read_motion) - before).max() < 1e-5 * height
    # Only the rest pose changed: names, parents and channel layouts (Euler orders) are kept.
    assert read_skeleton.names == skeleton.names
    assert read_skeleton.parents.tolist() == skeleton.parents.tolist()
    assert read_skeleton.channels == skeleton.channels
    assert not np.allclose(read_skeleton.offsets, skeleton.offsets, atol=1e-3)


def test_new_offsets_and_rotations_follow_the_derivation():
    """Root -> a -> b -> End Site, a's rest rotated by R: a's offset (in the unrotated root's
    frame) stays, b's and the End Site's turn by A[a] = R, and L'[a] = L[a] R^-1, L'[b] = R L[b] R^-1."""
    skeleton = Skeleton(["root", "a", "b"], [-1, 0, 1], [[0, 1, 0], [2, 0, 0], [3, 0, 0]],
                        [_POSITION + ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Zrotation"),
                         ("Yrotation", "Zrotation", "Xrotation")], {2: np.array([1.0, 0, 0])})
    rng = np.random.default_rng(0)
    local = np.stack([axis_angle_matrix(rng.normal(size=3), rng.uniform(-90, 90)) for _ in range(3)])[None]
    motion = Motion(local, np.array([[[5.0, 1, 2], [2, 0, 0], [3, 0, 0]]]), 1 / 30)
    turn = axis_angle_matrix([0, 0, 1], -45)
    new_skeleton, new_motion = repose(skeleton, motion, {"a": turn})
    np.testing.assert_allclose(new_skeleton.offsets, [[0, 1, 0], [2, 0, 0], turn @ [3, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(new_skeleton.end_sites[2], turn @ [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(new_skeleton.offsets[2], [3 * np.sqrt(0.5), -3 * np.sqrt(0.5), 0], atol=1e-12)
    np.testing.assert_allclose(new_motion.rotations[0, 0], local[0, 0], atol=1e-12)
    np.testing.assert_allclose(new_motion.rotations[0, 1], local[0, 1] @ turn.T, atol=1e-12)
    np.testing.assert_allclose(new_motion.rotations[0, 2], turn @ local[0, 2] @ turn.T, atol=1e-12)
    np.testing.assert_allclose(new_motion.translations[0, 0], [5, 1, 2])  # the root's position channels
    np.testing.assert_allclose(positions_with_end_sites(new_skeleton, new_motion), positions_with_end_sites(skeleton, motion),
                               atol=1e-12)
    # A rotated root turns every child offset by itself: L'[0] = L[0] R0^-1.
    root_turn = axis_angle_matrix([1, 1, 0], 30)
    rooted, rooted_motion = repose(skeleton, motion, {"root": root_turn})
    np.testing.assert_allclose(rooted.offsets[1:], (root_turn @ skeleton.offsets[1:].T).T, atol=1e-12)
    np.testing.assert_allclose(rooted.offsets[0], skeleton.offsets[0])
    np.testing.assert_allclose(rooted_motion.rotations[0, 0], local[0, 0] @ root_turn.T, atol=1e-12)
    np.testing.assert_allclose(positions_with_end_sites(rooted, rooted_motion), positions_with_end_sites(skeleton, motion),
                               atol=1e-12)


def test_reposing_back_restores_the_original_offsets_and_rotations():
    skeleton, motion = mixed_rig(namespace="mixamorig:")
    rest = random_rotations(skeleton, 11)
    new_skeleton, new_motion = repose(skeleton, motion, rest)
    undo = inverse_rest_rotations(skeleton, rest)
    back, back_motion = repose(new_skeleton, new_motion, undo)
    np.testing.assert_allclose(back.offsets, skeleton.offsets, atol=1e-9)
    for j, offset in skeleton.end_sites.items():
        np.testing.assert_allclose(back.end_sites[j], offset, atol=1e-9)
    np.testing.assert_allclose(back_motion.rotations, motion.rotations, atol=1e-9)
    np.testing.assert_allclose(back_motion.translations, motion.translations, atol=1e-9)
    # Also when the re-posed clip went through a file in between.
    read_skeleton, read_motion = through_bvh(new_skeleton, new_motion)
    back_again, _ = repose(read_skeleton, read_motion, undo)
    assert np.abs(back_again.offsets - skeleton.offsets).max() < 1e-5 * rest_extent(skeleton)


def test_skeleton_only_and_untouched_inputs():
    skeleton, motion = mixed_rig()
    offsets, rotations_before = skeleton.offsets.copy(), motion.rotations.copy()
    new_skeleton, none = repose(skeleton, None, a_pose_rotations(skeleton))
    assert none is None
    same_skeleton, _ = repose(skeleton, motion, a_pose_rotations(skeleton))
    np.testing.assert_array_equal(new_skeleton.offsets, same_skeleton.offsets)
    np.testing.assert_array_equal(skeleton.offsets, offsets)  # the inputs are not modified
    np.testing.assert_array_equal(motion.rotations, rotations_before)


# ---------------------------------------------------------------- A-pose and limbs

@pytest.mark.parametrize("namespace", ["", "mixamorig:"])
def test_a_pose_lowers_both_arms_by_the_angle(namespace):
    skeleton = humanoid_skeleton(namespace=namespace)  # T-pose, arms along +-X, facing +Z
    up, left, forward = body_axes(skeleton)
    np.testing.assert_allclose([up, left, forward], np.eye(3)[[1, 0, 2]])
    rest = skeleton.rest_positions()
    new_skeleton, _ = repose(skeleton, None, a_pose_rotations(skeleton, 45.0))
    new_rest = new_skeleton.rest_positions()
    for side, sign in (("Left", 1), ("Right", -1)):
        arm, hand = skeleton.index(f"{side}Arm"), skeleton.index(f"{side}Hand")
        length = np.linalg.norm(rest[hand] - rest[arm])
        np.testing.assert_allclose(new_rest[arm], rest[arm], atol=1e-12)  # the shoulder stays
        drop = new_rest[arm, 1] - new_rest[hand, 1]
        assert drop == pytest.approx(length * np.sin(np.deg2rad(45)), abs=1e-9)  # the hand is that much lower
        assert sign * (new_rest[hand, 0] - new_rest[arm, 0]) == pytest.approx(length * np.cos(np.deg2rad(45)))
        assert new_rest[hand, 2] == pytest.approx(rest[hand, 2])  # about the forward axis: no z change
    for name in ("Head", "LeftFoot", "LeftShoulder"):  # nothing else moves
        np.testing.assert_allclose(new_rest[skeleton.index(name)], rest[skeleton.index(name)], atol=1e-12)
    assert limb_elevation(skeleton) == pytest.approx(0.0, abs=1e-9)
    assert limb_elevation(new_skeleton) == pytest.approx(-45.0)
    assert limb_elevation(new_skeleton, "right_arm") == pytest.approx(-45.0)
    raised, _ = repose(skeleton, None, a_pose_rotations(skeleton, -30.0))
    assert limb_elevation(raised) == pytest.approx(30.0)


def test_limb_roots_in_mixamo_and_ue5_names_and_with_twist_bones():
    skeleton = humanoid_skeleton(namespace="mixamorig:")
    names = {limb: skeleton.stripped_names[j] for limb, j in limb_roots(skeleton).items()}
    assert names == {"left_arm": "LeftArm", "right_arm": "RightArm", "left_leg": "LeftUpLeg",
                     "right_leg": "RightUpLeg"}
    ue5 = load_rename_mapping("ue5").apply(skeleton)
    assert {limb: ue5.names[j] for limb, j in limb_roots(ue5).items()} == {
        "left_arm": "upperarm_l", "right_arm": "upperarm_r", "left_leg": "thigh_l", "right_leg": "thigh_r"}
    # Rigify-style numbered segments in the chain (upper_arm.L.001 between the upper arm and the
    # forearm) are skipped: the upper arm is two real joints above the hand.
    twisted = _with_segment_bones(ue5)
    assert twisted.names[limb_roots(twisted)["left_arm"]] == "upperarm_l"
    assert twisted.names[limb_roots(twisted)["left_leg"]] == "thigh_l"


def _with_segment_bones(skeleton: Skeleton) -> Skeleton:
    """Split upperarm_l and thigh_l in two collinear halves, the second named `<name>.001`."""
    names, parents, offsets, channels = [], [], [], []
    index = {}
    ends = {}
    for j in range(skeleton.num_joints):
        name = skeleton.names[j]
        parent = index[skeleton.parents[j]] if j else -1
        offset = skeleton.offsets[j]
        if skeleton.parents[j] >= 0 and skeleton.names[skeleton.parents[j]] in ("upperarm_l", "thigh_l"):
            # this joint hangs below the split bone: its half goes to the `.001` segment
            segment = len(names)
            names.append(skeleton.names[skeleton.parents[j]] + ".001")
            parents.append(parent)
            offsets.append(offset / 2)
            channels.append(skeleton.channels[j])
            parent, offset = segment, offset / 2
        index[j] = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        channels.append(skeleton.channels[j])
        if j in skeleton.end_sites:
            ends[index[j]] = skeleton.end_sites[j]
    return Skeleton(names, parents, offsets, channels, ends)


def test_random_rest_rotations_are_reproducible_and_keep_positions():
    skeleton, motion = mixed_rig()
    one = random_rest_rotations(skeleton, np.random.default_rng(7), 40.0)
    two = random_rest_rotations(skeleton, np.random.default_rng(7), 40.0)
    assert sorted(one) == ["LeftArm", "LeftUpLeg", "RightArm", "RightUpLeg"]
    for name in one:
        np.testing.assert_array_equal(one[name], two[name])
        angle = np.rad2deg(np.arccos(np.clip((np.trace(one[name]) - 1) / 2, -1, 1)))
        assert angle <= 40.0 + 1e-9
    new_skeleton, new_motion = repose(skeleton, motion, one)
    np.testing.assert_allclose(positions_with_end_sites(new_skeleton, new_motion), positions_with_end_sites(skeleton, motion),
                               atol=1e-9)
    with pytest.raises(ReposeError, match="unknown limb 'tail'"):
        random_rest_rotations(skeleton, np.random.default_rng(0), limbs=("tail",))


# ---------------------------------------------------------------- renaming

@pytest.mark.parametrize("table", ["ue5", "rigify"])
def test_renaming_keeps_positions_and_changes_only_names(table):
    skeleton, motion = mixed_rig(namespace="mixamorig:")
    renamed = load_rename_mapping(table).apply(skeleton)
    read_skeleton, read_motion = through_bvh(renamed, motion)
    expected = {"ue5": UE5_NAMES, "rigify": RIGIFY_NAMES}[table]
    for old, new in zip(skeleton.stripped_names, read_skeleton.names):
        assert new == expected.get(old, "mixamorig:" + old)  # unmapped joints keep their (raw) names
    assert read_skeleton.parents.tolist() == skeleton.parents.tolist()
    assert read_skeleton.channels == skeleton.channels
    np.testing.assert_allclose(read_skeleton.offsets, skeleton.offsets, atol=1e-6)
    assert np.abs(positions_with_end_sites(read_skeleton, read_motion) - positions_with_end_sites(skeleton, motion)).max() \
        < 1e-5 * rest_extent(skeleton)
    if table == "ue5":
        assert {"pelvis", "spine_01", "spine_03", "neck_01", "clavicle_l", "upperarm_r", "lowerarm_l", "hand_r",
                "thigh_l", "calf_r", "foot_l", "ball_r", "index_01_l"} <= set(read_skeleton.names)
    else:
        assert {"DEF-spine", "DEF-spine.001", "DEF-spine.004", "DEF-upper_arm.L", "DEF-forearm.R", "DEF-hand.L",
                "DEF-thigh.R", "DEF-shin.L", "DEF-foot.R", "DEF-toe.L", "DEF-f_index.01.L"} <= set(read_skeleton.names)


def test_rename_by_a_mapping_with_raw_or_stripped_names_and_swaps():
    skeleton = humanoid_skeleton(namespace="mixamorig:")
    swapped = rename_joints(skeleton, {"LeftArm": "RightArm", "mixamorig:RightArm": "LeftArm", "Hat": "cap"})
    assert swapped.names[skeleton.index("LeftArm")] == "RightArm"
    assert swapped.names[skeleton.index("RightArm")] == "LeftArm"
    assert swapped.names[skeleton.index("Hat")] == "cap"
    assert skeleton.names[skeleton.index("Hat")] == "mixamorig:Hat"  # the input is not modified


def test_rename_errors_name_the_problem():
    skeleton = humanoid_skeleton()
    with pytest.raises(ReposeError, match=r"unknown joint\(s\): 'LeftElbow'"):
        rename_joints(skeleton, {"LeftArm": "upperarm_l", "LeftElbow": "lowerarm_l"})
    with pytest.raises(ReposeError, match=r"two joints the name 'Head': 'Neck' -> 'Head' and 'Head' \(unmapped\)"):
        rename_joints(skeleton, {"Neck": "Head"})
    with pytest.raises(ReposeError, match="two joints the name 'arm'"):
        rename_joints(skeleton, {"LeftArm": "arm", "RightArm": "rig:arm"})  # equal once the namespace goes
    for bad in ("", " head", "he{ad", "line\nbreak", "ns:"):
        with pytest.raises(ReposeError, match="cannot be a BVH joint name"):
            rename_joints(skeleton, {"Head": bad})
    with pytest.raises(ReposeError, match="renamed twice"):
        rename_joints(skeleton, {"Head": "a", "Hips": "b", "Hips ": "c"})
    with pytest.raises(ReposeError, match="renames no joint"):
        rename_joints(skeleton, {"Nothing": "x"}, strict=False)
    # A built-in table on a rig of another convention (CMU: LeftShoulder is the upper arm).
    cmu = rename_joints(skeleton, {"LeftArm": "LeftShoulder", "LeftShoulder": "LeftCollar", "LeftForeArm": "LeftElbow",
                                   "LeftUpLeg": "LeftHip", "Spine": "Chest"})
    with pytest.raises(ReposeError, match="renames Mixamo rigs, and this skeleton has no Spine, LeftArm, LeftForeArm"):
        load_rename_mapping("ue5").apply(cmu)
    assert set(MIXAMO_BODY) <= set(skeleton.stripped_names)


def test_rest_rotation_errors():
    skeleton = humanoid_skeleton()
    with pytest.raises(ReposeError, match="unknown joint 'LeftElbow'"):
        repose(skeleton, None, {"LeftElbow": np.eye(3)})
    with pytest.raises(ReposeError, match="not a rotation matrix"):
        repose(skeleton, None, {"LeftArm": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(ReposeError, match="not a rotation matrix"):
        repose(skeleton, None, {"LeftArm": 2 * np.eye(3)})
    with pytest.raises(ReposeError, match="finite 3x3 matrix"):
        repose(skeleton, None, {"LeftArm": np.eye(4)})
    with pytest.raises(ReposeError, match="two rest rotations for joint 'LeftArm'"):
        repose(skeleton, None, {"LeftArm": np.eye(3), skeleton.index("LeftArm"): np.eye(3)})
    with pytest.raises(ReposeError, match="no direction"):
        axis_angle_matrix([0, 0, 0], 10)
    no_arms = Skeleton(["Hips", "Spine", "Head"], [-1, 0, 1], [[0, 1, 0], [0, 1, 0], [0, 1, 0]], [()] * 3)
    with pytest.raises(ReposeError, match="cannot find the left leg"):
        a_pose_rotations(no_arms)


def test_load_rename_mapping_errors_name_the_file(tmp_path):
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"Hips": "root"}))
    spec = load_rename_mapping(good)
    assert spec.strict and spec.mapping == {"Hips": "root"}
    for text, message in (("{not json", "cannot read the rename mapping"), ('["Hips", "root"]', "one JSON object"),
                          ('{"Hips": 3}', "one JSON object"), ("{}", "is empty")):
        path = tmp_path / "bad.json"
        path.write_text(text)
        with pytest.raises(ReposeError, match=f"^{re.escape(str(path))}: .*{message}"):
            load_rename_mapping(path)
    with pytest.raises(ReposeError, match=f"^{re.escape(str(tmp_path / 'missing.json'))}: no such rename mapping .*ue5 or rigify"):
        load_rename_mapping(tmp_path / "missing.json")


# ---------------------------------------------------------------- the command

def _write_clip(path, namespace=""):
    skeleton, motion = mixed_rig(namespace=namespace)
    write_bvh(path, skeleton, motion)
    return skeleton, motion


def test_command_reposes_and_renames_a_file(tmp_path):
    skeleton, motion = _write_clip(tmp_path / "in.bvh", namespace="mixamorig:")
    result = CliRunner().invoke(cli, ["repose", str(tmp_path / "in.bvh"), str(tmp_path / "out.bvh"),
                                      "--a-pose", "45", "--rename", "ue5"])
    assert result.exit_code == 0, result.output
    assert "arm elevation 0.0 / 0.0 -> -45.0 / -45.0 deg" in result.output
    assert "largest change of a global position" in result.output
    out_skeleton, out_motion = read_bvh(tmp_path / "out.bvh")
    assert out_skeleton.names[skeleton.index("LeftArm")] == "upperarm_l"
    assert out_skeleton.channels == skeleton.channels
    assert np.abs(positions_with_end_sites(out_skeleton, out_motion) - positions_with_end_sites(skeleton, motion)).max() \
        < 1e-5 * rest_extent(skeleton)
    assert limb_elevation(out_skeleton) == pytest.approx(-45.0, abs=1e-4)


def test_command_errors_name_the_file(tmp_path):
    runner = CliRunner()
    _write_clip(tmp_path / "in.bvh")
    not_bvh = tmp_path / "notes.txt"
    not_bvh.write_text("these are no motions\n")
    result = runner.invoke(cli, ["repose", str(not_bvh), str(tmp_path / "out.bvh"), "--a-pose", "45"])
    assert result.exit_code == 1 and f"{not_bvh}:1: expected HIERARCHY" in result.output
    result = runner.invoke(cli, ["repose", str(tmp_path / "none.bvh"), str(tmp_path / "out.bvh"), "--a-pose", "45"])
    assert result.exit_code == 1 and f"{tmp_path / 'none.bvh'}: No such file" in result.output
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"LeftArm": "upperarm_l", "LeftElbow": "lowerarm_l"}))
    result = runner.invoke(cli, ["repose", str(tmp_path / "in.bvh"), str(tmp_path / "out.bvh"), "--rename",
                                 str(mapping)])
    assert result.exit_code == 1
    assert f"{tmp_path / 'in.bvh'} (mapping {mapping}): mapping names 1 unknown joint(s): 'LeftElbow'" \
        in result.output
    result = runner.invoke(cli, ["repose", str(tmp_path / "in.bvh"), str(tmp_path / "new" / "out.bvh"), "--a-pose",
                                 "45"])  # a new folder is made, as every command makes its output's
    assert result.exit_code == 0 and (tmp_path / "new" / "out.bvh").is_file(), result.output
    (tmp_path / "file").write_text("")
    result = runner.invoke(cli, ["repose", str(tmp_path / "in.bvh"), str(tmp_path / "file" / "out.bvh"), "--a-pose",
                                 "45"])
    assert result.exit_code == 1 and "cannot be made" in result.output and str(tmp_path / "file") in result.output
    result = runner.invoke(cli, ["repose", str(tmp_path / "in.bvh"), str(tmp_path / "out.bvh")])
    assert result.exit_code == 2 and "nothing to do" in result.output
    assert not (tmp_path / "out.bvh").exists()


def test_command_on_a_rig_without_arms_names_the_file(tmp_path):
    rig = Skeleton(["Hips", "Spine", "Head"], [-1, 0, 1], [[0, 1, 0], [0, 1, 0], [0, 1, 0]],
                   [_POSITION + ("Zrotation", "Xrotation", "Yrotation"), ("Zrotation", "Xrotation", "Yrotation"), ()],
                   {2: np.array([0.0, 1.0, 0.0])})
    motion = Motion(np.broadcast_to(np.eye(3), (2, 3, 3, 3)).copy(), np.broadcast_to(rig.offsets, (2, 3, 3)).copy(),
                    1 / 30)
    write_bvh(tmp_path / "stick.bvh", rig, motion)
    result = CliRunner().invoke(cli, ["repose", str(tmp_path / "stick.bvh"), str(tmp_path / "out.bvh"),
                                      "--a-pose", "45"])
    assert result.exit_code == 1
    assert f"{tmp_path / 'stick.bvh'}: cannot lower the arms: cannot find the left leg" in result.output
    result = CliRunner().invoke(cli, ["repose", str(tmp_path / "stick.bvh"), str(tmp_path / "out.bvh"),
                                      "--rename", "rigify"])
    assert result.exit_code == 1
    assert f"{tmp_path / 'stick.bvh'}: the rigify table renames Mixamo rigs, and this skeleton has no Neck" \
        in result.output


def test_bvh_error_is_a_bvh_error(tmp_path):
    """The library raises BvhError (a ValueError naming the file) for a non-BVH input file."""
    from pipeline.rig.repose_file import repose_bvh_file

    bad = tmp_path / "x.bvh"
    bad.write_bytes(b"\x00\x01binary")
    with pytest.raises(BvhError, match=f"^{re.escape(str(bad))}:1: binary data"):
        repose_bvh_file(bad, tmp_path / "out.bvh", a_pose=45)


# ---------------------------------------------------------------- real data

@pytest.mark.realdata
def test_real_mixamo_file(shared_data):
    """Aj's skeleton file (74 joints: fingers, hoodie strings, a 6-channel root): A-pose plus
    UE5 names through the command, every joint and End Site kept to 1e-5 of the height."""
    source = shared_data / "mixamo" / "std_bvhs" / "Aj.bvh"
    skeleton, motion = read_bvh(source)
    assert {skeleton.names[j] for j in limb_roots(skeleton).values()} == {"LeftArm", "RightArm", "LeftUpLeg",
                                                                          "RightUpLeg"}
    new_skeleton, new_motion = repose(skeleton, motion, a_pose_rotations(skeleton, 45.0))
    read_skeleton, read_motion = through_bvh(new_skeleton, new_motion)
    height = rest_extent(skeleton)
    assert np.abs(positions_with_end_sites(read_skeleton, read_motion) - positions_with_end_sites(skeleton, motion)).max() \
        < 1e-5 * height
    assert limb_elevation(read_skeleton) == pytest.approx(limb_elevation(skeleton) - 45.0, abs=1.0)
    undo = inverse_rest_rotations(skeleton, a_pose_rotations(skeleton, 45.0))
    back, _ = repose(read_skeleton, read_motion, undo)
    assert np.abs(back.offsets - skeleton.offsets).max() < 1e-5 * height
    renamed = load_rename_mapping("ue5").apply(read_skeleton)
    assert renamed.names[skeleton.index("Hips")] == "pelvis"
    assert renamed.names[skeleton.index("Pelvis")] == "Pelvis"  # Aj's own Pelvis joint is unmapped and kept

