"""Evaluation variants of the test characters (pipeline/store/variants.py, `palum-batch variants`).

Built on the procedural example dataset (pipeline/rig/synthetic.py, SAN split: its test character
is Stretch_m, with a namespace and split bones): the variant dataset's clips keep the original
global positions, the variant manifests only swap targets, and bad specs fail naming the file
and the key.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from palum.evaluate.run import limit_pairs, manifest_pairs
from pipeline.store.dataset import open_dataset
from pipeline.rig.repose import limb_elevation
from pipeline.splits import SplitManifest, read_manifest
from pipeline.splits.validate import manifest_counts
from pipeline.rig.synthetic import build_example_dataset
from pipeline.store.variants import (
    VariantError, build_variants, load_variant_spec, target_test_pairs, variant_manifest,
)

SPEC = """
[[variant]]
name = "apose"
a_pose = 45

[[variant]]
name = "ue5-apose"
rename = "ue5"
a_pose = 45

[[variant]]
name = "rigify"
rename = "rigify"

[[variant]]
name = "zup-x"
world_rotate = ["Y:90", "X:90"]

[[variant]]
name = "mb"
rest = "none"
floor_root = "moving"
"""


@pytest.fixture(scope="module")
def example(tmp_path_factory, single_thread):
    root = tmp_path_factory.mktemp("variants")
    dataset, splits = build_example_dataset(root / "example", frames=60)
    spec = root / "variants.toml"
    spec.write_text(SPEC, encoding="utf-8")
    summary = build_variants(dataset, spec, splits, root / "out")
    return {"dataset": dataset, "splits": splits, "spec": spec, "out": root / "out", "summary": summary}


def test_variant_targets_keep_the_original_positions(example):
    original, rebuilt = open_dataset(example["dataset"]), open_dataset(example["summary"]["dataset"])
    test = read_manifest(example["splits"]).characters_test
    assert test == ["Stretch_m"]
    height = original.character("Stretch_m").height
    truth = {c.clip: c.positions for c in original.iter_clips(characters=test, columns=("positions",))}
    for name in ("Stretch_m", "Stretch_m@apose", "Stretch_m@ue5-apose", "Stretch_m@rigify"):
        clips = {c.clip: c.positions for c in rebuilt.iter_clips(characters=[name], columns=("positions",))}
        assert clips and set(clips) <= set(truth), name
        for clip, positions in clips.items():
            assert positions.shape == truth[clip].shape
            assert np.abs(positions - truth[clip]).max() <= 1e-5 * height, (name, clip)
    assert max(example["summary"]["max_position_error"].values()) <= 1e-5
    # ... and the variants really are renamed and re-posed
    ue5 = rebuilt.character("Stretch_m@ue5-apose").skeleton
    assert {"pelvis", "upperarm_l", "lowerarm_r", "thigh_l"} <= set(ue5.names)
    assert limb_elevation(rebuilt.character("Stretch_m").skeleton) == pytest.approx(0, abs=1)
    assert limb_elevation(ue5) == pytest.approx(-45, abs=1)
    assert "DEF-upper_arm.L" in rebuilt.character("Stretch_m@rigify").skeleton.names


def test_a_world_variant_is_the_positions_turned(example):
    """world_rotate turns the whole rig: its clips are the stored positions turned (Y:90 then X:90:
    +Y -> +Z up, facing +Z -> +X -> ... ), and its rest pose stands Z-up."""
    from pipeline.rig.repose import parse_world_rotation
    from pipeline.rig.world import body_frame

    original, rebuilt = open_dataset(example["dataset"]), open_dataset(example["summary"]["dataset"])
    world = parse_world_rotation("X:90") @ parse_world_rotation("Y:90")
    height = original.character("Stretch_m").height
    truth = {c.clip: c.positions for c in original.iter_clips(characters=["Stretch_m"], columns=("positions",))}
    clips = {c.clip: c.positions for c in rebuilt.iter_clips(characters=["Stretch_m@zup-x"], columns=("positions",))}
    assert clips
    for clip, positions in clips.items():
        assert np.abs(positions - truth[clip].astype(np.float64) @ world.T).max() <= 1e-5 * height, clip
    frame = body_frame(rebuilt.character("Stretch_m@zup-x").skeleton)
    assert (frame.up_axis, frame.forward_axis) == ("+Z", "+X")
    assert example["summary"]["max_position_error"]["Stretch_m@zup-x"] <= 1e-5


def test_a_rest_none_variant_is_exact_and_read_from_a_bind(example):
    """rest = "none": the MotionBuilder layout, ingested with its floor root dropped, the same global
    positions (build_variants checks them to 1e-5 of the height) and a bind pose from its frames."""
    rebuilt = open_dataset(example["summary"]["dataset"])
    assert example["summary"]["max_position_error"]["Stretch_m@mb"] <= 1e-5
    rig, plain = rebuilt.character("Stretch_m@mb"), rebuilt.character("Stretch_m")
    assert rig.skeleton.names == plain.skeleton.names and rig.bind is not None
    assert "joint_Root" == rig.original.names[0]


def test_a_bad_world_rotation_names_the_variant(tmp_path):
    from pipeline.store.variants import parse_variant_spec

    with pytest.raises(VariantError, match=r"variant\[0\].world_rotate: .*the axis must be"):
        parse_variant_spec({"variant": [{"name": "w", "world_rotate": ["Q:90"]}]}, "spec.toml")
    assert parse_variant_spec({"variant": [{"name": "w", "world_rotate": "X:90"}]})[0].world_rotate == ("X:90",)
    with pytest.raises(VariantError, match=r"variant\[0\].rest: 'some'"):
        parse_variant_spec({"variant": [{"name": "w", "rest": "some"}]}, "spec.toml")


def test_variant_manifests_only_swap_targets(example):
    manifest = read_manifest(example["splits"])
    original = manifest_pairs(manifest)
    original = original[original["target_character"].isin(manifest.characters_test)].reset_index(drop=True)
    assert len(original) > 0
    key = ["scenario", "kind", "source_character", "clip", "target_character"]
    unmodified = manifest_pairs(read_manifest(example["out"] / "unmodified.json"))
    assert unmodified[key].values.tolist() == original[key].values.tolist()
    for name in ("apose", "ue5-apose", "rigify"):
        variant = read_manifest(example["out"] / f"{name}.json")
        pairs = manifest_pairs(variant)
        swapped = original.assign(target_character=original["target_character"] + f"@{name}")
        assert pairs[key].values.tolist() == swapped[key].values.tolist(), name
        assert variant.dataset_id == open_dataset(example["summary"]["dataset"]).dataset_id
        assert variant.header["variant"]["name"] == name
        excluded = [(e.source_character, e.clip, e.target_character) for e in variant.excluded()]
        assert excluded == [(e.source_character, e.clip, e.target_character + f"@{name}")
                            for e in manifest.excluded() if e.target_character in manifest.characters_test]
    assert json.loads((example["out"] / "variants.json").read_text())["pairs"] == len(original)


def test_excluded_pairs_onto_test_characters_follow_the_target(example):
    raw = json.loads(read_manifest(example["splits"]).to_json())
    moved = raw["scenarios"]["uc+sm"].pop(0)
    raw["excluded"].append({**moved, "scenario": "uc+sm", "reason": "frame counts differ (made up)",
                            "source_frames": 60, "target_frames": 61})
    raw["header"]["counts"] = manifest_counts(raw)
    manifest = SplitManifest(raw)
    pairs = target_test_pairs(manifest)
    variant = SplitManifest(variant_manifest(manifest, pairs, {"Stretch_m": "Stretch_m@x"}, "id", "ds", {}))
    assert [(e.source_character, e.clip, e.target_character, e.reason) for e in variant.excluded()] == [
        (moved["source_character"], moved["source_clip"], "Stretch_m@x", "frame counts differ (made up)")]
    assert [p.target_character for p in variant.pairs()] == ["Stretch_m@x"] * len(pairs)


def test_limit_takes_the_pairs_evaluate_would(example):
    manifest = read_manifest(example["splits"])
    pairs = manifest_pairs(manifest)
    pairs = pairs[pairs["target_character"].isin(manifest.characters_test)].reset_index(drop=True)
    for limit in (1, 3, len(pairs) - 1):
        chosen = [(s, p["source_character"], p["source_clip"], p["target_character"])
                  for s, p in target_test_pairs(manifest, limit)]
        expected = limit_pairs(pairs, limit)
        assert chosen == list(expected[["scenario", "source_character", "clip", "target_character"]]
                              .itertuples(index=False, name=None))


def test_cli_builds_and_copy_scores_the_variant(example, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(cli, ["variants", example["dataset"], "--spec", str(example["spec"]), "--splits",
                                 example["splits"], "--out", str(out), "--limit-pairs", "2"])
    assert result.exit_code == 0, result.output
    assert "2 pairs per manifest" in result.output
    result = runner.invoke(cli, ["evaluate", "--method", "copy", "--splits", str(out / "ue5-apose.json"),
                                 "--dataset", str(out / "dataset"), "--out", str(tmp_path / "eval"),
                                 "--renders", "0"])
    assert result.exit_code == 0, result.output
    assert "copy: 2 pairs scored, 0 failed" in result.output
    again = runner.invoke(cli, ["variants", example["dataset"], "--spec", str(example["spec"]), "--splits",
                                example["splits"], "--out", str(out)])
    assert again.exit_code != 0 and "already exists" in again.output


@pytest.mark.parametrize("text, where", [
    ("[[variant]]\nname = 'a'\nrename = 'ue4'\n", "variant[0].rename: 'ue4'"),
    ("[[variant]]\nname = 'a'\na_pose = 45\n[[variant]]\nrename = 'ue5'\n", "variant[1].name"),
    ("[[variant]]\nname = 'a'\na_pose = 'lots'\n", "variant[0].a_pose"),
    ("[[variant]]\nname = 'a'\na_pose = 120\n", "variant[0].a_pose"),
    ("[[variant]]\nname = 'a'\na_pose = 45\narms = 3\n", "variant[0]: unknown key 'arms'"),
    ("[[variant]]\nname = 'a'\na_pose = 45\n[[variant]]\nname = 'a'\nrename = 'ue5'\n", "given twice"),
    ("[[variant]]\nname = 'a'\n", "changes nothing"),
    ("[[variant]]\nname = 'a b'\na_pose = 45\n", "variant[0].name"),
    ("[variants]\nname = 'a'\n", "unknown key 'variants'"),
    ("", "no variants"),
    ("[[variant]\nname = 'a'\n", "not valid TOML"),
])
def test_bad_spec_names_the_file_and_key(tmp_path, text, where):
    spec = tmp_path / "spec.toml"
    spec.write_text(text, encoding="utf-8")
    with pytest.raises(VariantError) as error:
        load_variant_spec(spec)
    assert str(error.value).startswith(f"{spec}: ")
    assert where in str(error.value)


def test_cli_reports_a_bad_spec_and_a_missing_one(example, tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text("[[variant]]\nname = 'x'\nrename = 'blender'\n", encoding="utf-8")
    runner = CliRunner()
    for path, message in ((spec, f"{spec}: variant[0].rename"), (tmp_path / "none.toml", "variant spec not found")):
        result = runner.invoke(cli, ["variants", example["dataset"], "--spec", str(path), "--splits",
                                     example["splits"], "--out", str(tmp_path / "out")])
        assert result.exit_code == 1 and message in result.output, result.output
        assert not (tmp_path / "out").exists()
