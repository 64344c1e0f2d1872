"""The learning recipe: validation split, paired training data, the validation metric in the
log, model selection, the collapse check, and that training reads only the training set.

Generated fixtures only: the example library with a fourth clip, 3 training characters
(Robo, Robo_m, Stretch), one test character (Stretch_m), one unseen and one validation motion.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from palum.model.config import PalumConfig
from palum.train.data import CharacterBank, open_training_data
from palum.model.network import PalumModel
from palum.train.paired import PairedWindowStream, load_training_clips, paired_batches
from palum.train.loop import TrainOptions, lr_at, train
from palum.train.validation import Validator, collapse_check, select_pairs
from pipeline.store.dataset import Dataset
from pipeline.splits import SplitManifestError, SplitSpecError, build_split_manifest, parse_split_spec, read_split_inputs, \
    validate_manifest, write_manifest
from pipeline.rig.synthetic import BUILTIN_CHARACTERS, BUILTIN_CLIPS, write_example_library

pytestmark = pytest.mark.usefixtures("single_thread")

CLIPS = {**BUILTIN_CLIPS, "Slow Walk": dict(speed=0.4, turn=10.0), "Fast Turn": dict(speed=1.2, turn=-30.0)}
CHARACTERS = {**BUILTIN_CHARACTERS, "Tall": dict(scale=1.3, limb_scale=0.9, namespace="", fingers=False,
                                                 accessories=False)}
SPEC = {"train_characters": ["Robo", "Robo_m", "Tall", "Tall_m"], "test_characters": ["Stretch", "Stretch_m"],
        "unseen_motions": {"clips": ["Wave Walk"]}, "validation_motions": {"clips": ["Turn Walk"]},
        "variant_suffixes": ["_m"]}
PAIRED = dict(lambda_rec=0.0, lambda_cyc=0.0, lambda_root=0.0, lambda_paired=1.0, lambda_paired_rot=1.0,
              lr=3e-3, warmup_steps=5, lr_schedule="cosine")  # the collapse test's numbers were measured with these


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy

    root = tmp_path_factory.mktemp("learning")
    library = write_example_library(root / "library", frames=160, characters=CHARACTERS, clips=CLIPS)
    dataset = root / "dataset"
    ingest([library], dataset, load_policy("mixamo"), split="san")
    embed_dataset_names(dataset)
    clips, topology, dataset_id = read_split_inputs(dataset)
    manifest = build_split_manifest(clips, topology, parse_split_spec(SPEC), dataset_id)
    write_manifest(manifest, root / "splits.json")
    return {"root": root, "dataset": str(dataset), "splits": str(root / "splits.json"), "manifest": manifest}


def test_validation_motions_leave_training_and_every_test_cell(data):
    manifest = data["manifest"]
    assert manifest["motions"]["validation"] == ["Turn Walk"]
    assert "Turn Walk" not in manifest["motions"]["seen"]
    assert all(c["clip"] != "Turn Walk" for c in manifest["training_clips"])
    for pairs in manifest["scenarios"].values():
        assert all(p["source_clip"] != "Turn Walk" for p in pairs)
    validation = manifest["validation"]
    assert validation and {p["source_clip"] for p in validation} == {"Turn Walk"}
    train = set(SPEC["train_characters"])
    assert all(p["source_character"] in train and p["target_character"] in train for p in validation)
    # a character and its own split variant carry the same motion: not a validation pair
    assert not any({p["source_character"], p["target_character"]} == {"Robo", "Robo_m"} for p in validation)
    assert manifest["header"]["counts"]["validation_pairs"] == len(validation)


def test_manifest_with_a_validation_pair_on_a_test_character_is_invalid(data):
    manifest = {**data["manifest"], "validation": [*data["manifest"]["validation"],
                {"source_character": "Robo", "source_clip": "Turn Walk", "target_character": "Stretch",
                 "kind": "intra"}]}
    manifest["header"] = {**manifest["header"], "counts": {**manifest["header"]["counts"],
                                                           "validation_pairs": len(manifest["validation"])}}
    with pytest.raises(SplitManifestError, match="training characters only"):
        validate_manifest(manifest)


def test_a_validation_motion_cannot_be_an_unseen_one():
    import pandas as pd
    clips = pd.DataFrame([{"character": c, "clip": k, "frames": 10} for c in ("Robo", "Stretch")
                          for k in ("Walk", "Wave Walk")])
    spec = parse_split_spec({**SPEC, "train_characters": ["Robo"], "test_characters": ["Stretch"],
                             "validation_motions": {"clips": ["Wave Walk"]}})
    with pytest.raises(SplitSpecError, match="unseen motion"):
        build_split_manifest(clips, {"Robo": "a", "Stretch": "a"}, spec)


def test_paired_windows_are_the_same_clip_and_frames_on_two_training_characters(data):
    manifest = data["manifest"]
    clips = [(c["character"], c["clip"]) for c in manifest["training_clips"]]
    library = load_training_clips(data["dataset"], clips)
    assert set(library) == set(clips)
    stream = iter(PairedWindowStream(library, window=16, seed=1))
    training = set(clips)
    for _ in range(60):
        a, b = next(stream)
        assert a.clip == b.clip and a.start == b.start
        assert (a.character, a.clip) in training and (b.character, b.clip) in training
        assert a.character != b.character  # self_prob 0 (a split variant is a valid partner)
        np.testing.assert_array_equal(a.root_position[0, [0, 2]], 0.0)  # x/z relative to the window start


def test_paired_batch_carries_the_targets_ground_truth(data):
    manifest = data["manifest"]
    clips = [(c["character"], c["clip"]) for c in manifest["training_clips"]]
    dataset, encoder_id, _ = open_training_data(data["dataset"])
    bank = CharacterBank.from_dataset(dataset, encoder_id, manifest["characters"]["train"])
    batch = next(paired_batches(PairedWindowStream(load_training_clips(data["dataset"], clips), window=16),
                                bank, batch_size=4))
    assert batch.paired and batch.target_rot6d.shape[:3] == (4, 16, batch.target.max_joints)
    # the paired loss of the ground truth itself is zero
    from palum.model.losses import paired_losses
    zero = paired_losses(batch.target_root_pos, batch.target_rot6d, batch.target_root_pos, batch.target_rot6d,
                         batch.target)
    assert all(float(v) == 0.0 for v in zero.values())


def test_cosine_schedule_warms_up_then_decays_to_the_floor():
    assert lr_at(0, 1e-3, warmup=10, schedule="cosine", total_steps=100) == pytest.approx(1e-4)
    assert lr_at(10, 1e-3, warmup=10, schedule="cosine", total_steps=100) == pytest.approx(1e-3)
    assert lr_at(100, 1e-3, warmup=10, schedule="cosine", total_steps=100, min_ratio=0.05) == pytest.approx(5e-5)
    assert lr_at(50, 1e-3, warmup=10) == 1e-3  # constant: the paper


class _ReadLog:
    """Records every (character, clip) the dataset hands out."""

    def __init__(self, monkeypatch):
        self.read: set[tuple[str, str]] = set()
        original_iter, original_load = Dataset.iter_clips, Dataset.load_clip
        log = self

        def iter_clips(self, *args, **kwargs):
            for clip in original_iter(self, *args, **kwargs):
                log.read.add((clip.character, clip.clip))
                yield clip

        def load_clip(self, character, clip, *args, **kwargs):
            log.read.add((character, clip))
            return original_load(self, character, clip, *args, **kwargs)

        monkeypatch.setattr(Dataset, "iter_clips", iter_clips)
        monkeypatch.setattr(Dataset, "load_clip", load_clip)


def test_paired_training_reads_only_training_and_validation_clips_and_logs_the_metric(data, monkeypatch):
    log = _ReadLog(monkeypatch)
    out = data["root"] / "paired-run"
    config = PalumConfig.preset("tiny", batch_size=4, window=16, **PAIRED)
    summary = train(TrainOptions(dataset=data["dataset"], splits=data["splits"], out=str(out), steps=6,
                                 checkpoint_every=6, log_every=2, validate_every=3, progress=False), config)
    manifest = data["manifest"]
    training = {(c["character"], c["clip"]) for c in manifest["training_clips"]}
    validation = {(p[role], p["source_clip"]) for p in manifest["validation"]
                  for role in ("source_character", "target_character")}
    assert log.read and log.read <= training | validation
    assert not any(c in manifest["characters"]["test"] for c, _ in log.read)
    assert not any(k in manifest["motions"]["unseen"] for _, k in log.read)

    rows = list(csv.DictReader(open(out / "losses.csv")))
    scored = [r for r in rows if r["val_mean"]]
    assert [int(r["step"]) for r in scored] == [3, 6]
    assert all(math.isfinite(float(r["val_mean"])) and float(r["val_mean"]) > 0 for r in scored)
    assert rows[0]["pos"] and not rows[0]["cyc"]  # the paired terms, no cycle pass
    best = min(float(r["val_mean"]) for r in scored)
    assert summary["best_val_mean"] == pytest.approx(best, rel=1e-5)
    from palum.model.checkpoint import load_checkpoint
    assert load_checkpoint(out / "best.pt")["meta"]["val_mean"] == pytest.approx(best, rel=1e-5)


def test_a_fine_tuning_run_scores_its_starting_weights_first(data):
    """--init-from with validation: step 0 is scored and kept in best.pt, so a fine-tune whose
    steps only get worse still leaves the starting weights as the best."""
    config = PalumConfig.preset("tiny", batch_size=4, window=16, **PAIRED)
    start = data["root"] / "fine-tune-start"
    train(TrainOptions(dataset=data["dataset"], splits=data["splits"], out=str(start), steps=2,
                       checkpoint_every=2, validate_every=0, progress=False), config)
    out = data["root"] / "fine-tune"
    summary = train(TrainOptions(dataset=data["dataset"], splits=data["splits"], out=str(out), steps=2,
                                 checkpoint_every=2, log_every=1, validate_every=2, progress=False,
                                 init_from=str(start / "checkpoint.pt")),
                    PalumConfig.from_dict({**config.to_dict(), "lr": 1.0}))  # lr 1: the steps ruin it
    rows = list(csv.DictReader(open(out / "losses.csv")))
    assert rows[0]["step"] == "0" and rows[0]["val_mean"] and not rows[0]["total"]
    from palum.model.checkpoint import load_checkpoint
    best = load_checkpoint(out / "best.pt")
    assert summary["best_val_mean"] == pytest.approx(float(rows[0]["val_mean"]), rel=1e-5)
    assert best["step"] == 0


def test_validator_scores_the_truth_zero_copy_low_and_an_untrained_model_high(data, monkeypatch):
    """The validation error is the evaluation's: the ground truth itself scores exactly 0, the copy
    baseline (the procedural characters share their motion, so copy is nearly right) far below an
    untrained model, and every score is deterministic."""
    dataset, encoder_id, _ = open_training_data(data["dataset"])
    bank = CharacterBank.from_dataset(dataset, encoder_id, data["manifest"]["characters"]["train"])
    validator = Validator(data["dataset"], data["manifest"], bank, max_pairs=None)
    model = PalumModel(PalumConfig.preset("tiny", window=16, name_emb_dim=bank.name_dim))
    first, second = validator.score(model), validator.score(model)
    copy = validator.score(None)
    assert first == second and copy == validator.score(None)
    assert first["val_mean"] > 1e-3 and first["val_mean"] > 10 * copy["val_mean"]
    truths = [validator.clips[(p.target, p.clip)].positions for p in validator.pairs]
    monkeypatch.setattr(validator, "predicted_positions", lambda model, device="cpu": truths)
    assert validator.score(model)["val_mean"] == 0.0


def test_validator_foot_sliding_of_the_truth_is_the_truths_own(data):
    """Validator.foot_sliding: the copy baseline gives finite numbers, and the ground truth row is
    the evaluation metric's ground-truth sliding (the same number whatever is predicted)."""
    dataset, encoder_id, _ = open_training_data(data["dataset"])
    bank = CharacterBank.from_dataset(dataset, encoder_id, data["manifest"]["characters"]["train"])
    validator = Validator(data["dataset"], data["manifest"], bank, max_pairs=None)
    copy = validator.foot_sliding(None)
    model = PalumModel(PalumConfig.preset("tiny", window=16, name_emb_dim=bank.name_dim))
    untrained = validator.foot_sliding(model)
    assert math.isfinite(copy["val_sliding"]) and math.isfinite(untrained["val_sliding"])
    assert copy["val_gt_sliding"] == untrained["val_gt_sliding"]
    assert validator.copy_clip_errors() == validator.clip_errors(None)


def test_select_pairs_keeps_both_kinds():
    pairs = [{"kind": "intra", "i": i} for i in range(40)] + [{"kind": "cross", "i": i} for i in range(10)]
    chosen = select_pairs(pairs, 8)
    assert len(chosen) == 8 and {p["kind"] for p in chosen} == {"intra", "cross"}


def test_a_short_paired_run_does_not_collapse(data):
    """The collapse of FINDINGS.md: H carries the frame index, not the motion. After a short paired
    run, H varies across clips comparably to across frames, and shuffling H between clips
    changes the decoded motion. (Measured on this fixture at the same budget: paired H ratio
    0.66, output change 8e-3; the paper's unpaired objective ratio 6e-4, output change 3e-6.)"""
    out = data["root"] / "collapse-run"
    config = PalumConfig.preset("tiny", batch_size=4, window=16, **PAIRED)
    train(TrainOptions(dataset=data["dataset"], splits=data["splits"], out=str(out), steps=400,
                       checkpoint_every=400, log_every=100, validate_every=0, progress=False, seed=3), config)
    from palum.model.checkpoint import load_checkpoint, model_from_checkpoint
    model = model_from_checkpoint(load_checkpoint(out / "checkpoint.pt"))
    dataset, encoder_id, _ = open_training_data(data["dataset"])
    bank = CharacterBank.from_dataset(dataset, encoder_id, ["Robo"])
    stats = collapse_check(model, data["dataset"], bank, "Robo", clips=["Walk", "Slow Walk", "Fast Turn"],
                           window=16, starts=[0, 20, 40])
    assert stats["clips"] == 3
    assert stats["h_across_clips"] > 0.3 * stats["h_across_frames"], stats
    assert stats["output_change_when_shuffled"] > 1e-3, stats
