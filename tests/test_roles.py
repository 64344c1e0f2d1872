"""Joint roles (pipeline/rig/roles.py) on every convention's rig, built here from the procedural
Mixamo-named humanoid by renaming and inserting the bones each convention adds; the ``auto``
policy; real Mixamo and CMU files (skipped where ../shared/data is absent)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.bvh.read import read_bvh
from pipeline.rig.policy import apply_policy, load_policy, policy_from_dict, reduce_skeleton, removal_fk_error, select_joints
from pipeline.rig.rename import RIGIFY_NAMES, UE5_NAMES
from pipeline.rig.roles import REQUIRED_ROLES, RoleError, RolePolicy, find_roles
from pipeline.rig.skeleton import Skeleton
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

# ---------------------------------------------------------------------------------------------
# Building rigs: a rig as {name: [parent name, offset, channels]} in insertion order.


class Rig:
    def __init__(self, skeleton: Skeleton):
        self.joints = {}
        self.ends = {}
        for j, name in enumerate(skeleton.names):
            parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else None
            self.joints[name] = [parent, skeleton.offsets[j].copy(), skeleton.channels[j]]
            if j in skeleton.end_sites:
                self.ends[name] = skeleton.end_sites[j].copy()

    def rename(self, mapping: dict[str, str]) -> "Rig":
        mapping = {k: v for k, v in mapping.items() if k in self.joints}
        self.joints = {mapping.get(n, n): [mapping.get(p, p) if p else None, o, c]
                       for n, (p, o, c) in self.joints.items()}
        self.ends = {mapping.get(n, n): e for n, e in self.ends.items()}
        return self

    def insert_above(self, children: list[str], name: str) -> "Rig":
        """A new joint between ``children`` (one parent) and their parent, at the first child's
        midpoint (at the root's place for the root)."""
        parent, offset, channels = self.joints[children[0]]
        if parent is None:  # a new root above the old one
            self.joints = {name: [None, offset.copy(), channels],
                           **{n: ([name, np.zeros(3), ("Zrotation", "Xrotation", "Yrotation")] if n == children[0]
                                  else v) for n, v in self.joints.items()}}
            return self
        half = offset / 2
        self.joints[name] = [parent, half, ("Zrotation", "Xrotation", "Yrotation")]
        for child in children:
            self.joints[child][0] = name
            self.joints[child][1] = self.joints[child][1] - half
        return self

    def add_leaf(self, parent: str, name: str, offset=(0.0, 2.0, 0.0)) -> "Rig":
        self.joints[name] = [parent, np.asarray(offset, dtype=float), ("Zrotation", "Xrotation", "Yrotation")]
        return self

    def reparent(self, name: str, parent: str) -> "Rig":
        """Keep ``name``'s rest position, under another parent."""
        rest = self.positions()
        self.joints[name][0] = parent
        self.joints[name][1] = rest[name] - rest[parent]
        return self

    def positions(self) -> dict[str, np.ndarray]:
        out = {}
        for name, (parent, offset, _) in self.joints.items():
            if parent is None:
                out[name] = np.zeros(3)
        changed = True
        while changed:
            changed = False
            for name, (parent, offset, _) in self.joints.items():
                if name not in out and parent in out:
                    out[name] = out[parent] + offset
                    changed = True
        return out

    def skeleton(self) -> Skeleton:
        kids = {n: [] for n in self.joints}
        root = next(n for n, (p, _, _) in self.joints.items() if p is None)
        for n, (p, _, _) in self.joints.items():
            if p is not None:
                kids[p].append(n)
        order, todo = [], [root]
        while todo:
            n = todo.pop()
            order.append(n)
            todo.extend(reversed(kids[n]))
        index = {n: k for k, n in enumerate(order)}
        return Skeleton(order, [index[self.joints[n][0]] if self.joints[n][0] else -1 for n in order],
                        [self.joints[n][1] for n in order], [self.joints[n][2] for n in order],
                        {index[n]: e for n, e in self.ends.items() if n in index})


def mixamo_rig() -> Rig:
    return Rig(humanoid_skeleton(fingers=True, accessories=True))


def sides(table: dict[str, str]) -> dict[str, str]:
    """A left-side role -> name table plus its right side: Left/left_/l/L mirrored."""
    out = dict(table)
    for role, name in table.items():
        if role.startswith("left_"):
            right = (name.replace("Left", "Right").replace("left_", "right_").replace(" L ", " R ")
                     .replace(".L", ".R").replace("_l", "_r"))
            if right == name and name.startswith("l"):
                right = "r" + name[1:]
            out["right_" + role[5:]] = right
    return out


def names_of_roles(skeleton: Skeleton) -> dict[str, str]:
    roles = find_roles(skeleton).roles
    return {role: skeleton.names[j] for role, j in roles.items()}


MIXAMO_ROLES = sides({
    "hips": "Hips", "spine_1": "Spine", "spine_2": "Spine1", "spine_3": "Spine2", "neck": "Neck", "head": "Head",
    "left_clavicle": "LeftShoulder", "left_upper_arm": "LeftArm", "left_forearm": "LeftForeArm",
    "left_hand": "LeftHand", "left_thigh": "LeftUpLeg", "left_shin": "LeftLeg", "left_foot": "LeftFoot",
    "left_toe": "LeftToeBase",
})


def test_mixamo_roles_and_kept_joints():
    skeleton = mixamo_rig().skeleton()
    assert names_of_roles(skeleton) == MIXAMO_ROLES
    kept = find_roles(skeleton).kept
    assert kept == tuple(select_joints(skeleton, load_policy("mixamo")).tolist())
    dropped = find_roles(skeleton).dropped
    assert dropped[skeleton.names.index("LeftHandIndex2")] == "finger"
    assert "accessory" in dropped[skeleton.names.index("Hat")]
    assert "accessory" in dropped[skeleton.names.index("LeftSleeve")]


def test_mixamo_namespace_and_san_split_end_joints():
    rig = Rig(humanoid_skeleton(namespace="mixamorig:", fingers=True, accessories=False))
    rig.insert_above(["mixamorig:Spine2"], "mixamorig:Spine1_split")
    rig.insert_above(["mixamorig:LeftArm"], "mixamorig:LeftShoulder_split")
    rig.add_leaf("mixamorig:Head", "mixamorig:HeadTop_End", (0, 18, 0))
    rig.add_leaf("mixamorig:LeftToeBase", "mixamorig:LeftToe_End", (0, 0, 7))
    skeleton = rig.skeleton()
    roles = names_of_roles(skeleton)
    assert roles["spine_3"] == "mixamorig:Spine1_split" and roles["spine_4"] == "mixamorig:Spine2"
    assert roles["left_clavicle"] == "mixamorig:LeftShoulder" and roles["left_upper_arm"] == "mixamorig:LeftArm"
    assert roles["head_end"] == "mixamorig:HeadTop_End" and roles["left_toe_end"] == "mixamorig:LeftToe_End"
    kept = find_roles(skeleton).kept
    assert skeleton.names.index("mixamorig:LeftShoulder_split") in kept  # between clavicle and upper arm
    assert kept == tuple(select_joints(skeleton, load_policy("mixamo")).tolist())


def test_ue5_mannequin_roles():
    rig = mixamo_rig().rename(UE5_NAMES)
    rig.insert_above(["pelvis"], "root")
    for side in "lr":
        rig.add_leaf(f"upperarm_{side}", f"upperarm_twist_01_{side}", (0, 0, 0.5))
        rig.add_leaf(f"lowerarm_{side}", f"lowerarm_twist_01_{side}", (0, 0, 0.5))
        rig.add_leaf(f"thigh_{side}", f"thigh_twist_01_{side}", (0, -10, 0))
    rig.add_leaf("root", "ik_foot_root", (0, 0, 0)).add_leaf("ik_foot_root", "ik_foot_l", (9, 8, 0))
    rig.add_leaf("ik_foot_root", "ik_hand_root", (0, 0, 0)).add_leaf("ik_hand_root", "ik_hand_l", (60, 140, 0))
    skeleton = rig.skeleton()
    expected = sides({
        "root": "root", "hips": "pelvis", "spine_1": "spine_01", "spine_2": "spine_02", "spine_3": "spine_03",
        "neck": "neck_01", "head": "head", "left_clavicle": "clavicle_l", "left_upper_arm": "upperarm_l",
        "left_forearm": "lowerarm_l", "left_hand": "hand_l", "left_thigh": "thigh_l", "left_shin": "calf_l",
        "left_foot": "foot_l", "left_toe": "ball_l"})
    assert names_of_roles(skeleton) == expected
    roles = find_roles(skeleton)
    assert "twist" in roles.dropped[skeleton.names.index("upperarm_twist_01_l")]
    assert "helper" in roles.dropped[skeleton.names.index("ik_hand_l")]
    assert skeleton.names.index("root") in roles.kept


def test_rigify_neck_found_by_where_it_sits():
    rig = mixamo_rig().rename(RIGIFY_NAMES)
    rig.insert_above(["DEF-spine.006"], "DEF-spine.005")
    for side in "LR":
        rig.insert_above([f"DEF-forearm.{side}"], f"DEF-upper_arm.{side}.001")
        rig.insert_above([f"DEF-hand.{side}"], f"DEF-forearm.{side}.001")
        rig.insert_above([f"DEF-shin.{side}"], f"DEF-thigh.{side}.001")
        rig.insert_above([f"DEF-foot.{side}"], f"DEF-shin.{side}.001")
    skeleton = rig.skeleton()
    expected = sides({
        "hips": "DEF-spine", "spine_1": "DEF-spine.001", "spine_2": "DEF-spine.002", "spine_3": "DEF-spine.003",
        "neck": "DEF-spine.004", "head": "DEF-spine.006", "left_clavicle": "DEF-shoulder.L",
        "left_upper_arm": "DEF-upper_arm.L", "left_forearm": "DEF-forearm.L", "left_hand": "DEF-hand.L",
        "left_thigh": "DEF-thigh.L", "left_shin": "DEF-shin.L", "left_foot": "DEF-foot.L", "left_toe": "DEF-toe.L"})
    assert names_of_roles(skeleton) == expected
    roles = find_roles(skeleton)
    assert skeleton.names.index("DEF-spine.005") in roles.kept  # between the neck and the head
    for name in ("DEF-forearm.L.001", "DEF-thigh.R.001"):
        assert "twist, roll or helper" in roles.dropped[skeleton.names.index(name)]
    assert "accessory" in roles.dropped[skeleton.names.index("Hat")]  # a child of the unnamed head
    assert "finger" == roles.dropped[skeleton.names.index("DEF-f_index.01.L")]


def test_rigify_neck_without_a_name_stem():
    """Neck and head named nothing like either: the spine top's centred child going up is the neck,
    its highest centred child the head."""
    skeleton = mixamo_rig().rename({"Neck": "Bone.017", "Head": "Bone.018"}).skeleton()
    roles = names_of_roles(skeleton)
    assert roles["neck"] == "Bone.017" and roles["head"] == "Bone.018"


def test_cmu_names():
    skeleton = _renamed(mixamo_rig(), {
        "Spine": "lowerback", "Spine1": "Chest", "Spine2": "Chest2", "Neck": "lowerneck",
        "LeftShoulder": "LeftCollar", "LeftArm": "LeftShoulder", "LeftForeArm": "LeftElbow", "LeftHand": "LeftWrist",
        "LeftUpLeg": "LeftHip", "LeftLeg": "LeftKnee", "LeftFoot": "LeftAnkle", "LeftToeBase": "LeftToe"},
        lambda r: (r.insert_above(["Head"], "Neck").insert_above(["LeftHip"], "LHipJoint")
                   .insert_above(["RightHip"], "RHipJoint").add_leaf("LeftWrist", "lhand", (3, 0, 0))))
    roles = names_of_roles(skeleton)
    assert roles == sides({
        "hips": "Hips", "spine_1": "lowerback", "spine_2": "Chest", "spine_3": "Chest2", "neck": "lowerneck",
        "head": "Head", "left_clavicle": "LeftCollar", "left_upper_arm": "LeftShoulder", "left_forearm": "LeftElbow",
        "left_hand": "LeftWrist", "left_thigh": "LeftHip", "left_shin": "LeftKnee", "left_foot": "LeftAnkle",
        "left_toe": "LeftToe"})
    found = find_roles(skeleton)
    assert skeleton.names.index("Neck") in found.kept
    assert "between the hips and the left thigh" in found.dropped[skeleton.names.index("LHipJoint")]
    assert "below the left hand" in found.dropped[skeleton.names.index("lhand")]


def _renamed(rig: Rig, left_table: dict[str, str], edit=None) -> Skeleton:
    """``rig`` renamed by a Mixamo -> other table given for the left side (mirrored here), then edited."""
    table = dict(left_table)
    for old, new in left_table.items():
        if old.startswith("Left"):
            right = (new.replace("Left", "Right").replace("left_", "right_").replace(" L ", " R ")
                     .replace(".L", ".R"))
            if right == new and new.startswith("l"):
                right = "r" + new[1:]
            table["Right" + old[4:]] = right
    rig.rename(table)
    if edit is not None:
        edit(rig)
    return rig.skeleton()


def test_biped_names_clavicles_on_the_neck():
    skeleton = _renamed(mixamo_rig(), {
        "Hips": "Bip01 Pelvis", "Spine": "Bip01 Spine", "Spine1": "Bip01 Spine1", "Spine2": "Bip01 Spine2",
        "Neck": "Bip01 Neck", "Head": "Bip01 Head", "LeftShoulder": "Bip01 L Clavicle",
        "LeftArm": "Bip01 L UpperArm", "LeftForeArm": "Bip01 L Forearm", "LeftHand": "Bip01 L Hand",
        "LeftUpLeg": "Bip01 L Thigh", "LeftLeg": "Bip01 L Calf", "LeftFoot": "Bip01 L Foot",
        "LeftToeBase": "Bip01 L Toe0", "LeftHandIndex1": "Bip01 L Finger1", "LeftHandIndex2": "Bip01 L Finger11"},
        lambda r: (r.insert_above(["Bip01 Pelvis"], "Bip01").reparent("Bip01 L Clavicle", "Bip01 Neck")
                   .reparent("Bip01 R Clavicle", "Bip01 Neck").add_leaf("Bip01 Head", "Bip01 HeadNub")
                   .add_leaf("Bip01 L Toe0", "Bip01 L Toe0Nub", (0, 0, 5))
                   .add_leaf("Bip01 L Forearm", "Bip01 L ForeTwist", (5, 0, 0))))
    roles = names_of_roles(skeleton)
    assert roles == sides({
        "root": "Bip01", "hips": "Bip01 Pelvis", "spine_1": "Bip01 Spine", "spine_2": "Bip01 Spine1",
        "spine_3": "Bip01 Spine2", "neck": "Bip01 Neck", "head": "Bip01 Head", "head_end": "Bip01 HeadNub",
        "left_clavicle": "Bip01 L Clavicle", "left_upper_arm": "Bip01 L UpperArm", "left_forearm": "Bip01 L Forearm",
        "left_hand": "Bip01 L Hand", "left_thigh": "Bip01 L Thigh", "left_shin": "Bip01 L Calf",
        "left_foot": "Bip01 L Foot", "left_toe": "Bip01 L Toe0"}) | {"left_toe_end": "Bip01 L Toe0Nub"}
    groups = find_roles(skeleton).groups(skeleton)
    neck = skeleton.names.index("Bip01 Neck")
    assert neck in groups[3] and neck in groups[5] and neck in groups[0]  # arms and head share the neck


def test_daz_genesis_names_twist_bones_in_the_chain():
    skeleton = _renamed(mixamo_rig(), {
        "Hips": "hip", "Spine": "abdomenLower", "Spine1": "abdomenUpper", "Spine2": "chestUpper",
        "Neck": "neckLower", "Head": "head", "LeftShoulder": "lCollar", "LeftArm": "lShldrBend",
        "LeftForeArm": "lForearmBend", "LeftHand": "lHand", "LeftUpLeg": "lThighBend", "LeftLeg": "lShin",
        "LeftFoot": "lFoot", "LeftToeBase": "lToe", "LeftHandIndex1": "lIndex1", "LeftHandIndex2": "lIndex2"},
        lambda r: (r.insert_above(["lThighBend", "rThighBend"], "pelvis").insert_above(["head"], "neckUpper")
                   .insert_above(["lForearmBend"], "lShldrTwist").insert_above(["rForearmBend"], "rShldrTwist")
                   .insert_above(["lHand"], "lForearmTwist").insert_above(["rHand"], "rForearmTwist")
                   .insert_above(["lShin"], "lThighTwist").insert_above(["rShin"], "rThighTwist")
                   .insert_above(["lToe"], "lMetatarsals").add_leaf("lToe", "lBigToe", (1, 0, 3))))
    roles = names_of_roles(skeleton)
    assert roles == sides({
        "hips": "hip", "spine_1": "abdomenLower", "spine_2": "abdomenUpper", "spine_3": "chestUpper",
        "neck": "neckLower", "head": "head", "left_clavicle": "lCollar", "left_upper_arm": "lShldrBend",
        "left_forearm": "lForearmBend", "left_hand": "lHand", "left_thigh": "lThighBend", "left_shin": "lShin",
        "left_foot": "lFoot", "left_toe": "lToe"})
    found = find_roles(skeleton)
    names = skeleton.names
    assert names.index("neckUpper") in found.kept and names.index("lMetatarsals") in found.kept
    assert "twist" in found.dropped[names.index("lShldrTwist")]
    assert "between the hips" in found.dropped[names.index("pelvis")]


def test_smpl_names_left_shoulder_is_the_upper_arm():
    skeleton = _renamed(mixamo_rig(), {
        "Hips": "pelvis", "Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3", "Neck": "neck", "Head": "head",
        "LeftShoulder": "left_collar", "LeftArm": "left_shoulder", "LeftForeArm": "left_elbow",
        "LeftHand": "left_wrist", "LeftHandIndex1": "left_hand", "LeftUpLeg": "left_hip", "LeftLeg": "left_knee",
        "LeftFoot": "left_ankle", "LeftToeBase": "left_foot"})
    roles = names_of_roles(skeleton)
    assert roles == sides({
        "hips": "pelvis", "spine_1": "spine1", "spine_2": "spine2", "spine_3": "spine3", "neck": "neck",
        "head": "head", "left_clavicle": "left_collar", "left_upper_arm": "left_shoulder",
        "left_forearm": "left_elbow", "left_hand": "left_wrist", "left_thigh": "left_hip", "left_shin": "left_knee",
        "left_foot": "left_ankle", "left_toe": "left_foot"})
    assert "below the left hand" in find_roles(skeleton).dropped[skeleton.names.index("left_hand")]


def test_sides_from_geometry_when_names_have_none():
    """No side words: the +X limbs are left. Named _b on +X and _a on -X, so a name-order guess fails."""
    table = {}
    for limb in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase", "HandIndex1", "HandIndex2"):
        table[f"Left{limb}"] = f"{limb}_b"
        table[f"Right{limb}"] = f"{limb}_a"
    skeleton = mixamo_rig().rename(table).skeleton()
    roles = names_of_roles(skeleton)
    assert roles["left_hand"] == "Hand_b" and roles["right_hand"] == "Hand_a"
    assert roles["left_upper_arm"] == "Arm_b" and roles["right_thigh"] == "UpLeg_a"
    assert roles["left_toe"] == "ToeBase_b"
    # mirrored in x, the sides swap
    mirrored = skeleton.copy()
    mirrored.offsets[:, 0] *= -1
    assert names_of_roles(mirrored)["left_hand"] == "Hand_a"


def test_missing_arm_is_a_clear_error():
    full = humanoid_skeleton(fingers=True, accessories=True)
    right_arm = {j for j, name in enumerate(full.names) if name.startswith("Right") and "Leg" not in name
                 and "Foot" not in name and "Toe" not in name}
    skeleton = full.subset([j for j in range(full.num_joints) if j not in right_arm])
    with pytest.raises(RoleError) as error:
        find_roles(skeleton)
    message = str(error.value)
    for role in ("right_clavicle", "right_upper_arm", "right_forearm", "right_hand"):
        assert role in message
    assert "left_hand" not in message and "--policy FILE.toml" in message and "'Hips'" in message
    # through the policy machinery it is a PolicyError naming the policy
    from pipeline.rig.policy import PolicyError
    with pytest.raises(PolicyError, match="policy 'auto'.*right_hand"):
        apply_policy(skeleton, None, load_policy("auto"))


def test_missing_toes_and_neck_are_named():
    full = humanoid_skeleton(fingers=False, accessories=False)
    skeleton = full.subset([j for j, n in enumerate(full.names) if "Toe" not in n])
    with pytest.raises(RoleError, match="left_toe, right_toe|left_toe.*right_toe"):
        find_roles(skeleton)
    rig = Rig(full)
    rig.reparent("Head", "Spine2")
    del rig.joints["Neck"]
    with pytest.raises(RoleError, match="neck"):
        find_roles(rig.skeleton())


def test_auto_policy_composes_dropped_joints_and_round_trips():
    skeleton = _renamed(mixamo_rig(), {"Hips": "hip"}, lambda r: r.insert_above(["LeftUpLeg", "RightUpLeg"], "pelvis"))
    motion = procedural_motion(skeleton, frames=20)
    policy = load_policy("auto")
    assert isinstance(policy, RolePolicy) and policy_from_dict(policy.to_dict()) == policy
    reduced, reduced_motion, kept = apply_policy(skeleton, motion, policy)
    assert "pelvis" not in reduced.names and len(reduced.names) == 22
    # the pelvis does not rotate in the procedural motion: removing it is exact
    assert removal_fk_error(skeleton, motion, kept, reduced, reduced_motion) < 1e-9
    # roles of the reduced rig are the same joints (what ingest relies on: it selects again on a subset)
    again = find_roles(reduced)
    assert {r: reduced.names[j] for r, j in again.roles.items()} == names_of_roles(skeleton) and \
        len(again.kept) == reduced.num_joints
    assert set(REQUIRED_ROLES) <= set(again.roles)


# ---------------------------------------------------------------------------------------------
# Real files


def _real(pattern: str) -> list[Path]:
    files = sorted(DATA.glob(pattern))
    if not files:
        pytest.skip(f"no {pattern} under {DATA} (the shared real data is absent)")
    return files


def test_real_mixamo_tpose_files_every_role_and_the_mixamo_joints():
    for path in _real("mixamo/std_bvhs/*.bvh"):
        skeleton, _ = read_bvh(path)
        found = find_roles(skeleton)
        assert set(REQUIRED_ROLES) <= set(found.roles), path
        assert found.kept == tuple(select_joints(skeleton, load_policy("mixamo")).tolist()), path


def test_real_cmu_files_every_role_and_the_cmu_joints():
    for path in _real("cmu/*.bvh"):
        skeleton, _ = read_bvh(path)
        found = find_roles(skeleton)
        assert set(REQUIRED_ROLES) <= set(found.roles), path
        assert skeleton.names[found.roles["left_upper_arm"]] == "LeftShoulder"
        assert found.kept == tuple(select_joints(skeleton, load_policy("cmu")).tolist()), path


# ---------------------------------------------------------------------------------------------
# palum-batch rig


def _write(tmp_path, skeleton: Skeleton, name: str) -> Path:
    from pipeline.bvh.write import write_bvh
    from pipeline.rig.skeleton import rest_motion

    path = tmp_path / name
    write_bvh(path, skeleton, rest_motion(skeleton, 2))
    return path


def test_rig_command_text_and_json(tmp_path):
    import json

    from click.testing import CliRunner

    from cli.main import cli
    from pipeline.rig.features import root_rest_height, skeleton_height

    skeleton = humanoid_skeleton(fingers=True, accessories=True)
    path = _write(tmp_path, skeleton, "Robo.bvh")
    result = CliRunner().invoke(cli, ["rig", str(path)])
    assert result.exit_code == 0, result.output
    assert "the auto policy keeps 22" in result.output
    assert "LeftHandIndex1" in result.output and "finger" in result.output
    result = CliRunner().invoke(cli, ["rig", str(path), "--json"])
    report = json.loads(result.output)
    table = {j["name"]: j for j in report["joint_table"]}
    assert table["LeftArm"]["role"] == "left_upper_arm" and table["LeftArm"]["groups"] == ["left_arm"]
    assert table["Spine2"]["groups"] == ["torso", "left_arm", "right_arm", "head"]
    assert table["Hat"]["kept"] is False and "accessory" in table["Hat"]["dropped"]
    reduced, _, _ = apply_policy(skeleton, None, load_policy("mixamo"))
    assert report["san_height"] == pytest.approx(skeleton_height(reduced))
    assert report["root_rest_height"] == pytest.approx(root_rest_height(reduced))
    assert report["name_grouping"] == {"ok": True, "agrees": True, "error": None}


def test_rig_command_rigify_says_names_alone_do_not_group(tmp_path):
    from click.testing import CliRunner

    from cli.main import cli

    path = _write(tmp_path, mixamo_rig().rename(RIGIFY_NAMES).skeleton(), "rigify.bvh")
    result = CliRunner().invoke(cli, ["rig", str(path)])
    assert result.exit_code == 0, result.output
    assert "DEF-spine.004" in result.output and "neck" in result.output
    assert "note: names alone do not give the body-part groups" in result.output


def test_rig_command_missing_arm_is_an_error_naming_the_file(tmp_path):
    from click.testing import CliRunner

    from cli.main import cli

    full = humanoid_skeleton(fingers=False, accessories=False)
    skeleton = full.subset([j for j, n in enumerate(full.names)
                            if not any(n.startswith(f"Left{p}") for p in ("Shoulder", "Arm", "ForeArm", "Hand"))])
    path = _write(tmp_path, skeleton, "one_arm.bvh")
    result = CliRunner().invoke(cli, ["rig", str(path)])
    assert result.exit_code == 1
    assert str(path) in result.output and "left_hand" in result.output and "--policy FILE.toml" in result.output
    result = CliRunner().invoke(cli, ["rig", str(tmp_path / "absent.bvh")])
    assert result.exit_code == 1 and "absent.bvh" in result.output


# ---------------------------------------------------------------------------------------------
# Groups from roles where names say too little, and --policy auto through ingest and targets


def test_groups_from_roles_for_rigify_and_the_same_as_names_elsewhere():
    from pipeline.rig.joint_words import GROUP_NAMES
    from pipeline.rig.groups import _groups_from_roles, body_part_groups

    mixamo = mixamo_rig().skeleton()
    rigify = mixamo_rig().rename(RIGIFY_NAMES).skeleton()
    assert mixamo.names != rigify.names
    for shared in (True, False):
        # names alone fail on Rigify (its head says nothing); the roles give Mixamo's groups
        assert body_part_groups(rigify, shared) == body_part_groups(mixamo, shared)
        assert _groups_from_roles(mixamo, shared) == body_part_groups(mixamo, shared)
    head = body_part_groups(rigify)[GROUP_NAMES.index("head")]
    assert rigify.names.index("DEF-spine.006") in head and rigify.names.index("Hat") in head


def test_policy_auto_ingests_ue5_and_rigify_libraries_and_targets(tmp_path):
    from click.testing import CliRunner

    from cli.main import cli
    from pipeline.bvh.write import write_bvh
    from pipeline.store.dataset import open_dataset
    from pipeline.store.targets import resolve_targets

    skeleton = humanoid_skeleton(fingers=True, accessories=True)
    motion = procedural_motion(skeleton, frames=24)
    for convention, rig in (("Mix", mixamo_rig()), ("Ue", mixamo_rig().rename(UE5_NAMES)),
                            ("Rig", mixamo_rig().rename(RIGIFY_NAMES))):
        (tmp_path / "lib" / convention).mkdir(parents=True)
        renamed = rig.skeleton()
        assert renamed.parents.tolist() == skeleton.parents.tolist()  # same joint order: same motion
        write_bvh(tmp_path / "lib" / convention / "Walk.bvh", renamed, motion)
    out = tmp_path / "ds"
    result = CliRunner().invoke(cli, ["ingest", str(tmp_path / "lib"), "--out", str(out), "--policy", "auto",
                                      "--quiet"])
    assert result.exit_code == 0, result.output
    dataset = open_dataset(out)
    assert dataset.manifest["options"]["policy"]["name"] == "auto"
    rows = dataset.skeleton_rows()
    assert sorted(rows) == ["Mix", "Rig", "Ue"]
    for name in ("Rig", "Ue"):
        assert len(rows[name]["kept_index"]) == len(rows["Mix"]["kept_index"]) == 22
        assert list(rows[name]["kept_index"]) == list(rows["Mix"]["kept_index"])
        assert [list(g) for g in rows[name]["groups"]] == [list(g) for g in rows["Mix"]["groups"]]
        assert rows[name]["height"] == pytest.approx(rows["Mix"]["height"])
    # a Rigify BVH target through the dataset's (auto) policy
    target = resolve_targets([str(tmp_path / "lib" / "Rig" / "Walk.bvh")], dataset)[0]
    assert target.skeleton.num_joints == 22 and "DEF-spine.006" in target.skeleton.names


def test_other_conventions_are_targets_of_a_mixamo_library_with_no_flags(tmp_path):
    """A library ingested with the mixamo policy takes UE5, Rigify and A-posed rigs as BVH targets
    (the automatic role policy reads what the dataset's cannot); a rig neither can read is an error
    giving both reasons."""
    from pipeline.bvh.write import write_bvh
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.repose import a_pose_rotations, repose
    from pipeline.rig.skeleton import rest_motion
    from pipeline.store.targets import TargetError, resolve_targets

    skeleton = humanoid_skeleton(fingers=True, accessories=True)
    (tmp_path / "lib" / "Mix").mkdir(parents=True)
    write_bvh(tmp_path / "lib" / "Mix" / "Walk.bvh", skeleton, procedural_motion(skeleton, frames=24))
    ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("mixamo"))
    dataset = open_dataset(tmp_path / "ds")
    mix = dataset.skeleton_rows()["Mix"]
    ue5 = mixamo_rig().rename(UE5_NAMES).skeleton()
    a_posed, _ = repose(ue5, None, a_pose_rotations(ue5, 40.0))
    files = []
    for name, rig in (("ue5", ue5), ("rigify", mixamo_rig().rename(RIGIFY_NAMES).skeleton()), ("ue5_a", a_posed)):
        files.append(tmp_path / f"{name}.bvh")
        write_bvh(files[-1], rig, rest_motion(rig, 1))
    targets = resolve_targets([str(f) for f in files], dataset)
    for target in targets:
        assert target.skeleton.num_joints == len(mix["kept_index"]) == 22, target.name
        assert [list(g) for g in target.groups] == [list(g) for g in mix["groups"]], target.name
    assert "thigh_l" in targets[0].skeleton.names and "DEF-thigh.L" in targets[1].skeleton.names

    plain = humanoid_skeleton(fingers=False, accessories=False)
    one_arm = plain.subset([j for j, n in enumerate(plain.names)
                            if not any(n.startswith(f"Left{p}") for p in ("Shoulder", "Arm", "ForeArm", "Hand"))])
    write_bvh(tmp_path / "one_arm.bvh", one_arm, rest_motion(one_arm, 1))
    with pytest.raises(TargetError) as error:
        resolve_targets([str(tmp_path / "one_arm.bvh")], dataset)
    message = str(error.value)
    assert "one_arm.bvh" in message and "automatic role policy" in message and "left_hand" in message


def test_ingest_with_no_policy_is_auto_and_extends_a_dataset_with_its_own(tmp_path):
    """No --policy: a new dataset gets the automatic role policy (a UE5 library ingests with no
    flags); an existing dataset is extended with the policy it was made with."""
    from click.testing import CliRunner

    from cli.main import cli
    from pipeline.bvh.write import write_bvh
    from pipeline.store.dataset import open_dataset

    skeleton = humanoid_skeleton(fingers=True, accessories=True)
    motion = procedural_motion(skeleton, frames=24)
    for convention, rig in (("Ue", mixamo_rig().rename(UE5_NAMES)), ("Mix", mixamo_rig())):
        (tmp_path / convention / convention).mkdir(parents=True)
        write_bvh(tmp_path / convention / convention / "Walk.bvh", rig.skeleton(), motion)
    run = lambda *args: CliRunner().invoke(cli, ["ingest", *map(str, args), "--quiet"])  # noqa: E731
    result = run(tmp_path / "Ue", "--out", tmp_path / "ue")
    assert result.exit_code == 0, result.output
    assert open_dataset(tmp_path / "ue").manifest["options"]["policy"]["name"] == "auto"
    assert run(tmp_path / "Mix", "--out", tmp_path / "mix", "--policy", "mixamo").exit_code == 0
    (tmp_path / "Mix" / "Mix2").mkdir()
    write_bvh(tmp_path / "Mix" / "Mix2" / "Walk.bvh", mixamo_rig().skeleton(), procedural_motion(skeleton, frames=24, seed=5))
    result = run(tmp_path / "Mix", "--out", tmp_path / "mix")
    assert result.exit_code == 0, result.output
    dataset = open_dataset(tmp_path / "mix")
    assert dataset.manifest["options"]["policy"]["name"] == "mixamo" and sorted(dataset.characters) == ["Mix", "Mix2"]


def test_real_mixamo_ingest_auto_equals_mixamo(tmp_path):
    """What switching the default policy to auto would change on Mixamo: nothing in the data (the
    manifest's options.policy aside)."""
    import pyarrow.parquet as pq

    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest

    files = _real("mixamo/std_bvhs/*.bvh")
    for policy in ("mixamo", "auto"):
        ingest(files, tmp_path / policy, load_policy(policy), split="san", character_from="file")
    a, b = open_dataset(tmp_path / "mixamo"), open_dataset(tmp_path / "auto")
    rows_a, rows_b = a.skeleton_rows(), b.skeleton_rows()
    assert sorted(rows_a) == sorted(rows_b) and len(rows_a) == 9
    for name, row in rows_a.items():
        assert str(row) == str(rows_b[name]), name
    clips = [pq.read_table(root / "clips").to_pandas().sort_values(["character", "clip"]).reset_index(drop=True)
             for root in (tmp_path / "mixamo", tmp_path / "auto")]
    assert len(clips[0]) == len(clips[1]) == 9
    for x, y in zip(clips[0]["features"], clips[1]["features"]):
        assert np.array_equal(np.stack(x), np.stack(y))


def test_role_names_spell_every_role_joint_the_mixamo_way():
    from pipeline.rig.roles import role_names

    mixamo = mixamo_rig().skeleton()
    assert role_names(mixamo) == list(mixamo.names)  # unchanged, namespaces and all
    ue5 = mixamo_rig().rename(UE5_NAMES).skeleton()
    names = role_names(ue5)
    for old, new in zip(mixamo.names, names):
        if old in ("Hips", "Neck", "Head") or any(old.endswith(p) for p in (
                "Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase")):
            assert new == old
    assert [n for n in names if n.startswith("Spine")] == ["Spine", "Spine1", "Spine2"]  # numbered from the hips
    assert "index_01_l" in names  # joints without a role keep their names
    # a SAN-split rig's split joint keeps its name, the spine around it is numbered without it
    from pipeline.rig.bone_split import split_bone

    split, _ = split_bone(ue5, None, "spine_02")
    assert [n for n in role_names(split) if "pine" in n] == ["Spine", "Spine1", "spine_02_split", "Spine2"]
    # a CMU-like rig: its upper arm is called LeftShoulder and its clavicle LeftCollar
    cmu = mixamo.copy()
    cmu.names = [{"LeftShoulder": "LeftCollar", "LeftArm": "LeftShoulder", "RightShoulder": "RightCollar",
                  "RightArm": "RightShoulder"}.get(n, n) for n in mixamo.names]
    assert role_names(cmu) == list(mixamo.names)
    assert len(set(role_names(cmu))) == len(cmu.names)


@pytest.mark.parametrize("missing", [("LeftShoulder", "RightShoulder"), ("LeftToeBase", "RightToeBase")])
def test_rig_command_shows_what_retarget_uses_when_roles_are_missing(tmp_path, missing):
    """No clavicles or no toes: the roles cannot all be found, but a --to target still reads the rig
    by names (the mixamo policy); `rig` shows that reading, with the missing roles as a note."""
    from click.testing import CliRunner

    from cli.main import cli
    from pipeline.rig.policy import load_policy
    from pipeline.store.targets import target_from_any_bvh

    full = humanoid_skeleton(fingers=False, accessories=False)
    skeleton = reduce_skeleton(full, np.array([j for j, n in enumerate(full.names) if n not in missing]))
    path = _write(tmp_path, skeleton, "partial.bvh")
    result = CliRunner().invoke(cli, ["rig", str(path)])
    assert result.exit_code == 0, result.output
    assert "the mixamo policy keeps" in result.output and "note: roles not found" in result.output
    assert "(by name)" in result.output and "To use this rig anyway" not in result.output
    kept = target_from_any_bvh(path, load_policy("mixamo")).skeleton.names  # what retarget reads
    report = json.loads(CliRunner().invoke(cli, ["rig", str(path), "--json"]).output)
    assert [j["name"] for j in report["joint_table"] if j["kept"]] == kept
