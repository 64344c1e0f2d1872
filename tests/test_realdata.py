"""Real-data checks on ../shared/data (skipped with a reason where it is absent)."""

from __future__ import annotations

import tarfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.bvh.read import parse_bvh_bytes, read_bvh
from pipeline.store.dataset import open_dataset
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.rig.groups import body_part_groups
from pipeline.store.ingest import ingest
from pipeline.rig.policy import apply_policy, load_policy, removal_fk_error
from pipeline.rig.bone_split import san_split

pytestmark = pytest.mark.realdata
REPO_ROOT = Path(__file__).resolve().parents[1]
STANDARD = ("Aj", "BigVegas", "SportyGranny")
SPLIT = ("Goblin_m", "Mousey_m", "Vampire_m")


@pytest.fixture(scope="module")
def std_dataset(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("std") / "ds"
    summary = ingest([shared_data / "mixamo" / "std_bvhs"], out, load_policy("mixamo"), split="san",
                     character_from="file")
    assert summary.rejects_written == 0
    return open_dataset(out)


def test_all_six_characters_ingest_with_22_or_28_joints(std_dataset):
    for name in STANDARD:
        assert std_dataset.character(name).skeleton.num_joints == 22
        assert std_dataset.character(f"{name}_m").skeleton.num_joints == 28
    for name in SPLIT:
        assert std_dataset.character(name).skeleton.num_joints == 28


def test_san_split_of_aj_matches_goblin_m(std_dataset):
    goblin = std_dataset.character("Goblin_m").skeleton
    for name in STANDARD:
        split = std_dataset.character(f"{name}_m").skeleton
        assert split.stripped_names == goblin.stripped_names
        assert split.parents.tolist() == goblin.parents.tolist()
        assert split.topology_signature() == goblin.topology_signature()


def test_split_function_directly_on_aj(shared_data):
    policy = load_policy("mixamo")
    aj, aj_motion = read_bvh(shared_data / "mixamo" / "std_bvhs" / "Aj.bvh")
    goblin, _ = read_bvh(shared_data / "mixamo" / "std_bvhs" / "Goblin_m.bvh")
    reduced, reduced_motion, _ = apply_policy(aj, aj_motion, policy)
    split, split_motion = san_split(reduced, reduced_motion)
    goblin_reduced, _, _ = apply_policy(goblin, None, policy)
    assert split.stripped_names == goblin_reduced.stripped_names
    assert split_motion.rotations.shape[1] == 28


def _some_archive_clips(shared_data, character, count):
    """The first ``count`` clips of a character's archive, read straight from the .tar.xz."""
    out = []
    with tarfile.open(shared_data / "mixamo" / f"{character}.tar.xz") as archive:
        for member in archive:
            if member.isfile() and member.name.endswith(".bvh") and "std_bvh" not in member.name:
                out.append((member.name, archive.extractfile(member).read()))
                if len(out) == count:
                    break
    return out


def test_policy_removal_changes_kept_fk_by_at_most_1e6_of_height(shared_data, std_dataset, record_property):
    policy = load_policy("mixamo")
    worst = (0.0, "")
    for character in STANDARD + SPLIT:
        height = std_dataset.character(character).height
        clips = _some_archive_clips(shared_data, character, 3)
        clips.append((f"std_bvhs/{character}.bvh", (shared_data / "mixamo" / "std_bvhs" / f"{character}.bvh").read_bytes()))
        for name, data in clips:
            skel, motion = parse_bvh_bytes(data, name)
            reduced, reduced_motion, kept = apply_policy(skel, motion, policy)
            relative = removal_fk_error(skel, motion, kept, reduced, reduced_motion) / height
            worst = max(worst, (relative, name))
    record_property("largest_policy_fk_error_relative_to_height", worst[0])
    print(f"largest policy FK error: {worst[0]:.3g} of the height ({worst[1]})")
    assert worst[0] <= 1e-6


def test_cmu_clips_parse_and_group_with_the_cmu_policy(shared_data, tmp_path):
    out = tmp_path / "cmu"
    summary = ingest([shared_data / "cmu"], out, load_policy("cmu"))
    assert summary.clips_written == 2 and summary.rejects_written == 0
    ds = open_dataset(out)
    info = ds.character("cmu")
    names = info.skeleton.stripped_names
    groups = dict(zip(GROUP_NAMES, ([names[j] for j in g] for g in info.groups)))
    assert groups["left_arm"][1:] == ["LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"]
    assert groups["right_leg"] == ["Hips", "RightHip", "RightKnee", "RightAnkle", "RightToe"]
    assert groups["head"][1:] == ["lowerneck", "Neck", "Head"]
    clip = ds.load_clip("cmu", "131_01")
    assert clip.fps == pytest.approx(30, rel=1e-3)  # 120 fps resampled
    skel, _ = read_bvh(shared_data / "cmu" / "131_01.bvh")
    orders = {skel.rotation_order(j) for j in range(skel.num_joints)}
    assert {"ZYX", "ZXY"} <= orders
    body_part_groups(info.skeleton)
    assert np.isfinite(clip.features).all()


@pytest.fixture(scope="module")
def small_real_library(shared_data, tmp_path_factory):
    """The first 6 clips of each shared Mixamo character, unpacked from the archives."""
    root = tmp_path_factory.mktemp("mixamo-few")
    for character in STANDARD + SPLIT:
        (root / character).mkdir()
        for name, data in _some_archive_clips(shared_data, character, 6):
            (root / character / name.rsplit("/", 1)[-1]).write_bytes(data)
    return root


def test_shipped_split_spec_on_real_characters(small_real_library, tmp_path):
    from pipeline.splits import split_dataset, validate_manifest

    summary = ingest([small_real_library], tmp_path / "ds", load_policy("mixamo"), split="san")
    assert summary.rejects_written == 0 and len(summary.characters) == 9
    manifest = split_dataset(tmp_path / "ds", REPO_ROOT / "data_manifests" / "mixamo.toml")
    validate_manifest(manifest)
    assert manifest["characters"]["test"] == ["BigVegas", "BigVegas_m", "Mousey_m"]
    assert "BigVegas_m" not in manifest["characters"]["train"]
    unseen = set(manifest["motions"]["unseen"])
    assert not unseen & {c["clip"] for c in manifest["training_clips"]}
    assert {c["character"] for c in manifest["training_clips"]} == set(manifest["characters"]["train"])
    for scenario, pairs in manifest["scenarios"].items():
        for pair in pairs:
            seen_target = pair["target_character"] in manifest["characters"]["train"]
            assert scenario.startswith("sc" if seen_target else "uc")
            assert scenario.endswith("um" if pair["source_clip"] in unseen else "sm")
            cross = ("_m" in pair["source_character"]) != ("_m" in pair["target_character"])
            assert pair["kind"] == ("cross" if cross else "intra")
