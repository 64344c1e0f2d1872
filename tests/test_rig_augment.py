"""Rig augmentation of paired samples (palum/train/rig_augment.py): other rest poses and joint names,
the ground truth exact."""

from __future__ import annotations

import numpy as np
import pytest

from palum.model.config import PalumConfig
from palum.train.data import CharacterBank, Window
from palum.evaluate.metrics import clip_positions
from palum.train.paired import collate_pairs
from palum.train.rig_augment import RigAugment, renamed_embeddings, repose_window
from palum.model.skeleton_batch import SkeletonInput
from palum.train.loop import TrainOptions, train
from pipeline.rig.groups import body_part_groups
from pipeline.names import BuiltinNameEncoder
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.skeleton import Skeleton
from pipeline.rig.synthetic import build_example_dataset, humanoid_skeleton, procedural_motion


@pytest.fixture(scope="module")
def rig():
    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    motion = procedural_motion(skeleton, frames=16, fps=30.0)
    groups = body_part_groups(skeleton)
    encoder = BuiltinNameEncoder()
    rest = skeleton.rest_positions()
    legs = sorted({j for g in (1, 2) for j in groups[g]})
    skeleton_input = SkeletonInput(parents=skeleton.parents, offsets=skeleton.offsets,
                                   name_emb=encoder.encode(skeleton.names), groups=groups,
                                   root_height=float(-rest[legs, 1].min()))
    root = motion.translations[:, 0].astype(np.float32)
    rot6d = matrix_to_rotation_6d(motion.rotations).astype(np.float32)
    return {"skeleton": skeleton, "input": skeleton_input, "root": root, "rot6d": rot6d, "encoder": encoder}


def _positions(skeleton: Skeleton, skeleton_input: SkeletonInput, root, rot6d) -> np.ndarray:
    moved = skeleton.copy()
    moved.offsets = np.asarray(skeleton_input.offsets, dtype=np.float64)
    return clip_positions(moved, root, rot6d)


def test_a_reposed_window_keeps_every_global_position(rig):
    skeleton, skeleton_input = rig["skeleton"], rig["input"]
    moved, rot6d = repose_window(skeleton, skeleton_input, rig["rot6d"], np.random.default_rng(0), 40.0)
    assert not np.allclose(moved.offsets, skeleton_input.offsets)  # another rest pose ...
    before = _positions(skeleton, skeleton_input, rig["root"], rig["rot6d"])
    after = _positions(skeleton, moved, rig["root"], rot6d)
    height = before[..., 1].max() - before[..., 1].min()
    assert np.abs(after - before).max() < 1e-5 * height  # ... the same motion
    assert moved.body_height() == pytest.approx(skeleton_input.body_height())
    legs = sorted({j for g in (1, 2) for j in skeleton_input.groups[g]})
    assert moved.root_height == pytest.approx(-moved.rest_positions()[legs, 1].min())  # follows the legs


def test_renaming_swaps_only_the_name_embeddings(rig):
    skeleton, skeleton_input = rig["skeleton"], rig["input"]
    renamed = renamed_embeddings({"A": skeleton}, rig["encoder"])
    assert len(renamed["A"]) == 2  # UE5 and Rigify
    assert not np.allclose(renamed["A"][0], skeleton_input.name_emb)
    augment = RigAugment({"A": skeleton}, rest_degrees=0.0, rename_prob=1.0, renamed=renamed, seed=3)
    drawn = augment.draw("A", skeleton_input, rig["rot6d"])
    assert drawn is not None
    changed, rot6d = drawn
    assert any(np.array_equal(changed.name_emb, e) for e in renamed["A"])
    np.testing.assert_array_equal(changed.offsets, skeleton_input.offsets)
    np.testing.assert_array_equal(rot6d, rig["rot6d"])
    assert RigAugment({"A": skeleton}, rest_degrees=0.0, rename_prob=0.0).draw("A", skeleton_input,
                                                                                 rig["rot6d"]) is None


def test_collate_keeps_the_paired_ground_truth_exact(rig):
    skeleton, skeleton_input = rig["skeleton"], rig["input"]
    bank = CharacterBank({"A": skeleton_input, "B": skeleton_input}, "builtin:v1", skeleton_input.name_emb.shape[1])
    augment = RigAugment({"A": skeleton, "B": skeleton}, rest_degrees=45.0, prob=1.0, seed=1)
    window = lambda c: Window(c, "Walk", 0, rig["root"].copy(), rig["rot6d"].copy())  # noqa: E731
    batch = collate_pairs([(window("A"), window("B"))], bank, rig_augment=augment)
    truth = _positions(skeleton, skeleton_input, rig["root"], rig["rot6d"])
    for side_rot, side_skeleton in ((batch.target_rot6d, batch.target), (batch.rot6d, batch.source)):
        offsets = side_skeleton.offsets[0].numpy() * float(side_skeleton.root_height[0])  # batch: per root height
        assert not np.allclose(offsets, skeleton_input.offsets, atol=1e-3)
        moved = SkeletonInput(parents=skeleton_input.parents, offsets=offsets, name_emb=skeleton_input.name_emb,
                              groups=skeleton_input.groups, root_height=1.0)
        got = _positions(skeleton, moved, batch.target_root_pos[0].numpy(), side_rot[0].numpy().astype(np.float64))
        np.testing.assert_allclose(got, truth, atol=1e-3)  # float32 rotations, centimetres


def test_config_bounds():
    with pytest.raises(ValueError, match="augment_rest_degrees"):
        PalumConfig.preset("tiny", augment_rest_degrees=120.0)
    with pytest.raises(ValueError, match="augment_rename_prob"):
        PalumConfig.preset("tiny", augment_rename_prob=1.5)


def test_a_paired_run_trains_with_rig_augmentation(tmp_path, monkeypatch):
    """A paired run with rig augmentation on trains, and its batches really carry other rest poses
    and other joint names: every draw the run made is recorded, and some re-posed a skeleton (its
    offsets moved) and some renamed one (its name embeddings changed); with it off, none is drawn."""
    drawn = []
    real = RigAugment.draw

    def spy(self, character, skeleton, rotation_6d):
        out = real(self, character, skeleton, rotation_6d)
        if out is not None:
            drawn.append((skeleton, out[0], rotation_6d, out[1]))
        return out

    monkeypatch.setattr(RigAugment, "draw", spy)
    dataset, splits = build_example_dataset(tmp_path / "a")
    config = PalumConfig.preset("tiny", batch_size=4, window=16, lambda_rec=0.0, lambda_cyc=0.0, lambda_root=0.0,
                                lambda_paired=1.0, augment_rest_degrees=30.0, augment_rename_prob=0.5)
    summary = train(TrainOptions(dataset=dataset, splits=splits, out=str(tmp_path / "run"), steps=3,
                                 checkpoint_every=3, log_every=1, progress=False), config)
    assert summary["steps"] == 3 and np.isfinite(summary["final_losses"]["total"])
    assert summary["config"]["augment_rest_degrees"] == 30.0
    reposed = [d for d in drawn if not np.allclose(d[0].offsets, d[1].offsets)]
    renamed = [d for d in drawn if not np.array_equal(d[0].name_emb, d[1].name_emb)]
    assert reposed and renamed, (len(drawn), len(reposed), len(renamed))
    for before, after, rotations, turned in reposed:  # a re-pose turns the rotations with the offsets
        assert not np.allclose(rotations, turned)
    drawn.clear()
    off = PalumConfig.preset("tiny", batch_size=4, window=16, lambda_rec=0.0, lambda_cyc=0.0, lambda_root=0.0,
                             lambda_paired=1.0)
    train(TrainOptions(dataset=dataset, splits=splits, out=str(tmp_path / "off"), steps=2, checkpoint_every=2,
                       log_every=1, progress=False), off)
    assert drawn == []
