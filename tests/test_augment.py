"""Proportion augmentation of paired samples (palum/train/paired.py)."""

from __future__ import annotations

import numpy as np
import pytest

from palum.model.config import PalumConfig
from palum.train.data import CharacterBank, Window
from palum.model.network import horizontal_root_scale
from palum.train.paired import (
    ProportionAugment,
    collate_pairs,
    rescale_root_path,
    scale_proportions,
)
from palum.train.loop import TrainOptions, train
from pipeline.rig.synthetic import build_example_dataset
from tests.test_model import LEFT_LEG, RIGHT_LEG, TORSO, humanoid


def test_unit_factors_change_nothing():
    skeleton = humanoid(0)
    same = scale_proportions(skeleton, [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(same.offsets, skeleton.offsets)
    assert same.root_height == pytest.approx(skeleton.root_height)
    assert same.body_height() == pytest.approx(skeleton.body_height())


def test_leg_factor_scales_the_legs_and_the_root_height_only():
    skeleton = humanoid(0)
    longer = scale_proportions(skeleton, [1.0, 2.0, 1.0, 1.0])
    legs = sorted((set(skeleton.groups[LEFT_LEG]) | set(skeleton.groups[RIGHT_LEG])) - {0})
    torso = sorted(set(skeleton.groups[TORSO]) - {0})
    np.testing.assert_allclose(longer.offsets[legs], 2 * skeleton.offsets[legs])
    np.testing.assert_allclose(longer.offsets[torso], skeleton.offsets[torso])
    drop = lambda s: -s.rest_positions()[legs, 1].min()
    assert longer.root_height / skeleton.root_height == pytest.approx(drop(longer) / drop(skeleton))
    assert longer.body_height() > skeleton.body_height()


def test_moving_the_root_path_there_and_on_keeps_the_stride_scale():
    """Source A re-proportioned to A' with its root path rescaled: the stride scale A' -> B applied
    to that path gives the same target path as A -> B, so the paired ground truth stays right."""
    a, b = humanoid(0), humanoid(1, spine=5, arm=5, leg=5)
    a2 = scale_proportions(a, [0.8, 1.2, 1.1, 0.9])
    path = np.random.default_rng(0).normal(size=(10, 3)) * 30
    moved = rescale_root_path(path, a, a2, 0.3)
    direct = horizontal_root_scale(0.3, a.root_height, a.body_height(), b.root_height, b.body_height())
    via = horizontal_root_scale(0.3, a2.root_height, a2.body_height(), b.root_height, b.body_height())
    np.testing.assert_allclose(moved[:, [0, 2]] * via, path[:, [0, 2]] * direct, rtol=1e-9)
    np.testing.assert_allclose(moved[:, 1], path[:, 1] * a2.root_height / a.root_height)


def test_collate_with_augmentation_changes_skeletons_and_root_paths_not_rotations():
    a, b = humanoid(0), humanoid(1, spine=5, arm=5, leg=5)
    bank = CharacterBank({"A": a, "B": b}, "test", a.name_emb.shape[1])
    rng = np.random.default_rng(1)

    def window(character, skeleton):
        return Window(character, "clip", 0, rng.normal(size=(8, 3)).astype(np.float32) * 10,
                      np.tile(np.array([1, 0, 0, 0, 1, 0], np.float32), (8, skeleton.num_joints, 1)))

    pairs = [(window("A", a), window("B", b)) for _ in range(4)]
    plain = collate_pairs(pairs, bank)
    augmented = collate_pairs(pairs, bank, ProportionAugment(0.3, prob=1.0, height_weight=0.3, seed=2))
    assert not np.allclose(augmented.source.offsets.numpy(), plain.source.offsets.numpy())
    assert not np.allclose(augmented.target_root_pos.numpy(), plain.target_root_pos.numpy())
    np.testing.assert_array_equal(augmented.rot6d.numpy(), plain.rot6d.numpy())
    np.testing.assert_array_equal(augmented.target_rot6d.numpy(), plain.target_rot6d.numpy())
    ratio = augmented.target_root_pos[..., 1] / plain.target_root_pos[..., 1]
    np.testing.assert_allclose(ratio.numpy(), (augmented.target.root_height / plain.target.root_height)
                               .numpy()[:, None].repeat(8, 1), rtol=1e-5)
    unchanged = collate_pairs(pairs, bank, ProportionAugment(0.3, prob=0.0, seed=2))
    np.testing.assert_array_equal(unchanged.source.offsets.numpy(), plain.source.offsets.numpy())


def test_training_with_augmentation_runs_and_is_reproducible(tmp_path):
    dataset, splits = build_example_dataset(tmp_path / "data")
    config = PalumConfig.preset("tiny", batch_size=2, window=16, lambda_rec=0, lambda_cyc=0, lambda_root=0,
                                lambda_paired=1.0, lambda_paired_contact=1.0, augment_proportions=0.25, augment_prob=0.5,
                                root_residual=True, root_scale_height_weight=0.3)
    runs = []
    for name in ("one", "two"):
        options = TrainOptions(dataset=dataset, splits=splits, out=str(tmp_path / name), steps=3,
                               checkpoint_every=3, log_every=1, progress=False, validate_every=0)
        runs.append(train(options, config)["final_losses"])
    assert runs[0] == runs[1]
    assert np.isfinite(runs[0]["total"])


def test_config_rejects_bad_augmentation_values():
    with pytest.raises(ValueError, match="augment_prob"):
        PalumConfig(augment_prob=1.5)
    with pytest.raises(ValueError, match="augment_proportions"):
        PalumConfig(augment_proportions=-0.1)
