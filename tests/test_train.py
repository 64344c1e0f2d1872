"""The training loop (palum.train.loop) on generated fixtures: one DDP step (2 gloo processes) equals
one process on the whole batch, bit-exact resume, checkpoint contents and export, the CLI.

Everything runs the tiny preset on 16-frame windows, batches of 2, a handful of steps, one thread.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import faulthandler
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from click.testing import CliRunner
from torch import nn

from cli.train import train_command
from palum.model.config import PalumConfig
from palum.train.data import CharacterBank, WindowStream, collate_windows, open_training_data
from palum.model.checkpoint import (
    CheckpointError,
    checkpoint_id,
    export_checkpoint,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from palum.model.kinematics import FEATURE_DIM
from palum.model.network import PalumModel
from palum.model.skeleton_batch import SkeletonBatch, TrainingBatch
from palum.train.loop import TrainingError, TrainingObjective, TrainOptions, train, train_step
from pipeline.rig.synthetic import build_example_dataset, write_example_splits

pytestmark = pytest.mark.usefixtures("single_thread")

WINDOW = 16
NAME_DIM = 64  # the built-in name encoder's
CONFIG = PalumConfig.preset("tiny", batch_size=2, window=WINDOW)  # train() sets name_emb_dim from the encoder
LOSS_COLUMNS = ("step", "total", "rec", "cyc", "root", "lr")  # samples_per_s is a timing


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    dataset, splits = build_example_dataset(root / "a")
    other_splits = write_example_splits(dataset, root / "a" / "other-splits.json", "Turn Walk")
    other_dataset, other_dataset_splits = build_example_dataset(root / "b", frames=200)
    return {"root": root, "dataset": dataset, "splits": splits, "other_splits": other_splits,
            "other_dataset": other_dataset, "other_dataset_splits": other_dataset_splits}


def options(data, out, **overrides) -> TrainOptions:
    values = dict(dataset=data["dataset"], splits=data["splits"], out=str(out), steps=4, checkpoint_every=2,
                  log_every=1, progress=False)
    return TrainOptions(**{**values, **overrides})


def loss_rows(out: Path) -> dict[int, tuple]:
    rows = list(csv.DictReader(open(out / "losses.csv")))
    return {int(r["step"]): tuple(r[k] for k in LOSS_COLUMNS) for r in rows}


@pytest.fixture(scope="module")
def straight(data):
    """train(steps=4) without interruption."""
    out = data["root"] / "straight"
    summary = train(options(data, out), CONFIG)
    return {"out": out, "summary": summary}


# --- one DDP step == one process on the whole batch -------------------------------------------------


def fixed_batch(data, config: PalumConfig) -> TrainingBatch:
    """4 windows of one character (Robo) retargeted to one other (Stretch), with explicit decoder
    noise: same skeleton everywhere, so the masked means of two halves average to the whole
    batch's mean."""
    dataset, encoder_id, _ = open_training_data(data["dataset"])
    bank = CharacterBank.from_dataset(dataset, encoder_id, ["Robo", "Stretch"])
    clips = [("Robo", "Walk"), ("Robo", "Turn Walk")]
    stream = iter(WindowStream(data["dataset"], clips, window=config.window, seed=3))
    windows = [next(stream) for _ in range(4)]
    batch = collate_windows(windows, bank, ["Stretch"] * 4)
    generator = torch.Generator().manual_seed(11)
    b, t = batch.rot6d.shape[:2]
    return TrainingBatch(batch.root_pos, batch.rot6d, batch.source, batch.target,
                         noise_target=torch.rand(b, t, batch.target.max_joints, FEATURE_DIM, generator=generator),
                         noise_source=torch.rand(b, t, batch.source.max_joints, FEATURE_DIM, generator=generator))


def one_step(objective: nn.Module, model: PalumModel, batch: TrainingBatch) -> dict[str, float]:
    """The loop's own step (palum.train.loop.train_step) with AdamW at the config's lr."""
    config = model.config
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)
    return train_step(objective, model, optimizer, batch)


DDP_TIMEOUT_S = 240  # a two-process test that has not finished by then is stuck, not slow


def _init_gloo(rank: int, world: int, init_file: Path) -> None:
    """Join a gloo group through ``init_file``; a stuck rank dumps every thread's stack to stderr
    and exits, so a deadlock fails the test with a traceback instead of hanging the suite."""
    faulthandler.dump_traceback_later(DDP_TIMEOUT_S, exit=True)
    if sys.platform.startswith("linux"):
        os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world,
                            timeout=datetime.timedelta(seconds=DDP_TIMEOUT_S // 2))


def spawn_two(worker, *args) -> None:
    """Run ``worker(rank, 2, *args)`` in two processes; fail (never hang) past the time limit."""
    context = mp.spawn(worker, args=(2, *args), nprocs=2, join=False)
    deadline = time.monotonic() + DDP_TIMEOUT_S + 30
    while not context.join(timeout=5):
        if time.monotonic() > deadline:
            for process in context.processes:
                process.kill()
            pytest.fail(f"the two DDP processes did not finish in {DDP_TIMEOUT_S + 30} s")


def _ddp_step_worker(rank: int, world: int, folder: str) -> None:
    torch.set_num_threads(1)
    folder = Path(folder)
    with torch.serialization.safe_globals([TrainingBatch, SkeletonBatch]):
        setup = torch.load(folder / "setup.pt", weights_only=True)
    _init_gloo(rank, world, folder / "init")
    try:
        model = PalumModel(PalumConfig.from_dict(setup["config"]))
        model.load_state_dict(setup["state"])
        objective = nn.parallel.DistributedDataParallel(TrainingObjective(model))
        share = setup["batch"].batch_size // world
        one_step(objective, model, setup["batch"].index_select(range(rank * share, (rank + 1) * share)))
        torch.save({k: v.detach().clone() for k, v in model.state_dict().items()}, folder / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_training_batch_noise_is_used_and_checked(data):
    config = PalumConfig.preset("tiny", window=WINDOW, name_emb_dim=NAME_DIM)
    batch = fixed_batch(data, config)
    torch.manual_seed(0)
    model = PalumModel(config)
    first = model.training_step(batch)
    torch.manual_seed(123)  # the global RNG no longer matters
    second = model.training_step(batch)
    for key in first:
        assert torch.equal(first[key], second[key])
    drawn = model.training_step(TrainingBatch(batch.root_pos, batch.rot6d, batch.source, batch.target))
    assert not torch.equal(drawn["total"], first["total"])
    moved = batch.to("cpu", torch.float64)
    assert moved.noise_target.dtype == torch.float64 and moved.noise_source.shape == batch.noise_source.shape
    half = batch.index_select([1, 3])
    assert torch.equal(half.noise_target, batch.noise_target[[1, 3]]) and half.source.batch_size == 2
    with pytest.raises(ValueError, match="noise_target must have shape"):
        TrainingBatch(batch.root_pos, batch.rot6d, batch.source, batch.target, noise_target=batch.noise_target[:, :, :-1])


def test_ddp_step_on_two_processes_equals_one_process_on_the_whole_batch(data, tmp_path):
    config = PalumConfig.preset("tiny", window=WINDOW, name_emb_dim=NAME_DIM)
    assert config.dropout == 0.0 and config.joint_mask_prob == 0.0
    torch.manual_seed(0)
    model = PalumModel(config)
    initial = {k: v.clone() for k, v in model.state_dict().items()}
    batch = fixed_batch(data, config)
    torch.save({"config": config.to_dict(), "state": initial, "batch": batch}, tmp_path / "setup.pt")
    spawn_two(_ddp_step_worker, str(tmp_path))

    one_step(TrainingObjective(model), model, batch)  # one process, all 4 samples
    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    moved = 0.0
    for name, value in model.state_dict().items():
        assert torch.equal(rank0[name], rank1[name]), f"{name}: the ranks disagree"
        torch.testing.assert_close(rank0[name], value, atol=1e-6, rtol=0, msg=lambda m: f"{name}: {m}")
        moved = max(moved, float((value - initial[name]).abs().max()))
    assert moved > 0.5 * config.lr  # the step really changed the parameters


def _ddp_train_worker(rank: int, world: int, folder: str, dataset: str, splits: str) -> None:
    """train() under a 2-process group, as torchrun would start it: straight to 3 steps, and
    2 steps then resumed to 3."""
    torch.set_num_threads(1)
    folder = Path(folder)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    _init_gloo(rank, world, folder / "init")  # one group for the three runs: train() leaves it alone
    try:
        for name, steps, resume in [("straight", 3, False), ("resumed", 2, False), ("resumed", 3, True)]:
            train(TrainOptions(dataset=dataset, splits=splits, out=str(folder / name), steps=steps, resume=resume,
                               checkpoint_every=2, log_every=1, progress=False), CONFIG)
            assert dist.is_initialized()
    finally:
        dist.destroy_process_group()


def test_ddp_training_resumes_exactly_with_every_ranks_rng(data, tmp_path):
    spawn_two(_ddp_train_worker, str(tmp_path), data["dataset"], data["splits"])
    straight = load_checkpoint(tmp_path / "straight" / "checkpoint.pt")
    resumed = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")
    assert straight["meta"]["world_size"] == 2 and straight["step"] == resumed["step"] == 3
    ranks = resumed["rng"]["ranks"]
    assert len(ranks) == 2 and not torch.equal(ranks[0]["torch"], ranks[1]["torch"])
    for name, value in straight["model"].items():
        assert torch.equal(resumed["model"][name], value), name
    assert loss_rows(tmp_path / "straight") == loss_rows(tmp_path / "resumed")


# --- resume ----------------------------------------------------------------------------------------


def test_resume_is_bit_identical_to_an_uninterrupted_run(data, straight):
    out = data["root"] / "resumed"
    first = train(options(data, out, steps=2), CONFIG)
    assert first["start_step"] == 0 and sorted(loss_rows(out)) == [1, 2]
    with open(out / "losses.csv", "a") as handle:  # a row a killed run logged after its last checkpoint
        handle.write("3,9,9,9,9,9,9\n")
    # Another config is ignored on resume (the checkpoint's is used), and a progress bar draws nothing random.
    second = train(options(data, out, resume=True, progress=True), PalumConfig.preset("tiny", d_model=16))
    assert second["start_step"] == 2 and second["config"] == straight["summary"]["config"]

    a = load_checkpoint(straight["out"] / "checkpoint.pt")
    b = load_checkpoint(out / "checkpoint.pt")
    assert a["step"] == b["step"] == 4
    for name, value in a["model"].items():
        torch.testing.assert_close(b["model"][name], value, atol=1e-7, rtol=0)
        assert torch.equal(b["model"][name], value), name
    for key in ("exp_avg", "exp_avg_sq", "step"):
        for index, state in a["optimizer"]["state"].items():
            assert torch.equal(b["optimizer"]["state"][index][key], state[key])
    assert torch.equal(a["rng"]["torch"], b["rng"]["torch"])
    rows_a, rows_b = loss_rows(straight["out"]), loss_rows(out)
    assert sorted(rows_b) == [1, 2, 3, 4]  # the stale row 3 was replaced
    assert [rows_b[s] for s in (3, 4)] == [rows_a[s] for s in (3, 4)]
    assert rows_b == rows_a
    assert second["final_losses"] == straight["summary"]["final_losses"]


def test_two_runs_of_one_command_write_the_same_checkpoint_bytes(data, straight, tmp_path):
    """The checkpoint is the run's artifact: the same options give the same file, whatever state
    numpy's global generator is in (it was saved, and differs from process to process)."""
    state = np.random.get_state()
    try:
        np.random.seed(12345)  # as a fresh process would have it: any other state
        train(options(data, tmp_path / "again"), CONFIG)
    finally:
        np.random.set_state(state)
    again = (tmp_path / "again" / "checkpoint.pt").read_bytes()
    assert again == (straight["out"] / "checkpoint.pt").read_bytes()


def test_resume_refuses_another_manifest_dataset_or_seed(data, straight, tmp_path):
    out = tmp_path / "run"
    train(options(data, out, steps=2), CONFIG)
    before = (out / "checkpoint.pt").read_bytes()
    with pytest.raises(TrainingError, match="cannot resume: splits_sha256 was"):
        train(options(data, out, splits=data["other_splits"], resume=True), CONFIG)
    with pytest.raises(TrainingError, match="cannot resume: dataset_id was"):
        train(options(data, out, dataset=data["other_dataset"], splits=data["other_dataset_splits"], resume=True),
              CONFIG)
    with pytest.raises(TrainingError, match="cannot resume: seed was 0"):
        train(options(data, out, seed=1, resume=True), CONFIG)
    with pytest.raises(TrainingError, match="at step 2, past --steps 1"):
        train(options(data, out, steps=1, resume=True), CONFIG)
    with pytest.raises(TrainingError, match="exists: pass --resume"):
        train(options(data, out), CONFIG)
    assert (out / "checkpoint.pt").read_bytes() == before  # nothing was overwritten


# --- checkpoints -----------------------------------------------------------------------------------


def test_checkpoint_contents(data, straight):
    payload = load_checkpoint(straight["out"] / "checkpoint.pt")
    assert {"format", "config", "model", "optimizer", "step", "meta", "rng"} <= set(payload)
    assert payload["step"] == 4 and payload["optimizer"]["state"]
    config = PalumConfig.from_dict(payload["config"])
    assert config == PalumConfig.preset("tiny", batch_size=2, window=WINDOW, name_emb_dim=NAME_DIM)
    meta = payload["meta"]
    assert meta["name_encoder_id"].startswith("builtin") and meta["name_encoder_dim"] == 64
    assert meta["dataset_id"] == open_training_data(data["dataset"])[0].dataset_id
    assert meta["splits_dataset_id"] == meta["dataset_id"]
    import hashlib
    assert meta["splits_sha256"] == hashlib.sha256(Path(data["splits"]).read_bytes()).hexdigest()
    assert meta["training_characters"] == ["Robo", "Robo_m", "Stretch"]
    assert meta["world_size"] == 1 and meta["seed"] == 0

    model = model_from_checkpoint(payload)
    for name, value in model.state_dict().items():
        assert torch.equal(value, payload["model"][name])


def retarget_outputs(model: PalumModel, data) -> dict[str, torch.Tensor]:
    batch = fixed_batch(data, model.config)
    return model.retarget(batch.root_pos, batch.rot6d, batch.source, batch.target, seed=5)


def test_model_from_checkpoint_gives_identical_outputs(data, tmp_path):
    torch.manual_seed(4)
    model = PalumModel(PalumConfig.preset("tiny", name_emb_dim=NAME_DIM, window=WINDOW))
    optimizer = torch.optim.AdamW(model.parameters())
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, model, optimizer, 7, {"name_encoder_id": "builtin:v1", "name_encoder_dim": 64}, {})
    rebuilt = model_from_checkpoint(load_checkpoint(path))
    expected, got = retarget_outputs(model, data), retarget_outputs(rebuilt, data)
    for key in expected:
        assert torch.equal(got[key], expected[key]), key


def test_damaged_checkpoints_name_their_path(data, straight, tmp_path):
    good = (straight["out"] / "checkpoint.pt").read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good[: len(good) // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    for path, message in ((truncated, "not a readable checkpoint"), (garbage, "not a readable checkpoint"),
                          (foreign, "not a palum-batch checkpoint"), (tmp_path / "missing.pt", "no such checkpoint")):
        with pytest.raises(CheckpointError, match=message) as error:
            load_checkpoint(path)
        assert str(path) in str(error.value)
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(good[:100])
    with pytest.raises(TrainingError, match="not a readable checkpoint") as error:
        train(options(data, out, resume=True), CONFIG)
    assert str(out / "checkpoint.pt") in str(error.value)


def test_export_checkpoint_is_smaller_and_gives_identical_outputs(data, straight, tmp_path):
    from palum.retarget.worker import cached_model, clear_model_cache
    from pipeline.store.results import read_results
    from palum.retarget.library import retarget_library

    src = straight["out"] / "checkpoint.pt"
    dst = tmp_path / "exported" / "model.pt"
    summary = export_checkpoint(src, dst)
    assert summary["dst_bytes"] == dst.stat().st_size < src.stat().st_size == summary["src_bytes"]
    original, exported = load_checkpoint(src), load_checkpoint(dst)
    assert exported["optimizer"] is None and not exported.get("rng") and exported["step"] == 4
    assert exported["config"] == original["config"]
    assert exported["meta"] == {**original["meta"], "exported_from": str(src), "step": 4}
    expected = retarget_outputs(model_from_checkpoint(original), data)
    got = retarget_outputs(model_from_checkpoint(exported), data)
    for key in expected:
        assert torch.equal(got[key], expected[key]), key

    clear_model_cache()
    model, meta = cached_model(dst)
    assert meta["exported_from"] == str(src) and not model.training
    result = retarget_library(data["dataset"], ["Stretch"], tmp_path / "results", checkpoint=dst,
                              characters=["Robo"], clips_glob="Walk", batch_clips=1)
    assert result["errors"] == 0 and result["rows"] == 1
    assert [r["status"] for r in read_results(tmp_path / "results")] == ["ok"]
    clear_model_cache()

    with pytest.raises(CheckpointError, match="overwrite its own"):
        export_checkpoint(src, src)
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(dst.read_bytes())
    with pytest.raises(TrainingError, match="cannot resume: an inference checkpoint"):
        train(options(data, run, resume=True), CONFIG)


# --- CLI -------------------------------------------------------------------------------------------


def cli_args(data, out, *extra) -> list[str]:
    return [data["dataset"], "--splits", data["splits"], "--preset", "tiny", "--set", "batch_size=2",
            "--set", f"window={WINDOW}", "--out", str(out), "--threads", "1", "--quiet", *extra]


def test_cli_trains_and_writes_its_outputs(data, tmp_path):
    from PIL import Image

    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(train_command, cli_args(data, out, "--steps", "3", "--log-every", "1"))
    assert result.exit_code == 0, result.output
    assert "trained to step 3" in result.output
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 3
    lines = (out / "losses.csv").read_text().splitlines()
    assert lines[0] == "step,total,rec,cyc,root,pos,rot,vel,contact,lr,samples_per_s,val_intra,val_cross,val_mean" and [l.split(",")[0] for l in lines[1:]] == \
        ["1", "2", "3"]
    with Image.open(out / "losses.png") as image:
        assert image.format == "PNG" and image.size[0] > 100
    import json
    run = json.loads((out / "run.json").read_text())
    assert run["steps"] == 3 and run["config"]["window"] == WINDOW and run["meta"]["training_clips"] == 6

    again = runner.invoke(train_command, cli_args(data, out, "--steps", "3"))
    assert again.exit_code == 1 and "pass --resume" in again.output
    resumed = runner.invoke(train_command, cli_args(data, out, "--steps", "4", "--resume"))
    assert resumed.exit_code == 0, resumed.output
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 4


def test_cli_rejects_an_unknown_config_field(data, tmp_path):
    result = CliRunner().invoke(train_command, cli_args(data, tmp_path / "bad", "--set", "foo=1"))
    assert result.exit_code == 1 and "foo" in result.output
    assert not (tmp_path / "bad").exists()


def test_cli_unknown_config_field_message(data, tmp_path):
    result = CliRunner().invoke(train_command, cli_args(data, tmp_path / "bad", "--set", "foo=1"))
    assert result.exit_code == 1 and "unknown PalumConfig fields" in result.output


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cli_cuda_on_a_cpu_machine(data, tmp_path):
    result = CliRunner().invoke(train_command, cli_args(data, tmp_path / "gpu", "--device", "cuda"))
    assert result.exit_code == 1
    assert "CUDA is not available on this machine" in result.output and "--device cpu" in result.output


def test_init_from_starts_from_the_weights_with_a_new_optimiser(data, straight, tmp_path):
    """--init-from: the fine-tuning run's first forward pass uses the given weights (step 0, new
    optimiser and schedule), records where it started, and refuses weights of another shape."""
    source = straight["out"] / "checkpoint.pt"
    out = tmp_path / "fine-tune"
    summary = train(options(data, out, steps=2, init_from=str(source)), CONFIG)
    assert summary["start_step"] == 0
    payload = load_checkpoint(out / "checkpoint.pt")
    assert payload["step"] == 2
    assert payload["meta"]["init_from"]["step"] == 4
    assert payload["meta"]["init_from"]["checkpoint_id"] == checkpoint_id(source)
    # zero steps of learning rate would leave the weights as they were: check against a tiny lr run
    still = tmp_path / "still"
    train(options(data, still, steps=1, init_from=str(source)), dataclasses.replace(CONFIG, lr=1e-12))
    start, after = load_checkpoint(source)["model"], load_checkpoint(still / "checkpoint.pt")["model"]
    for key in start:
        torch.testing.assert_close(after[key], start[key], atol=1e-6, rtol=0)
    with pytest.raises(TrainingError, match="do not fit"):
        train(options(data, tmp_path / "wide", steps=1, init_from=str(source)),
              dataclasses.replace(CONFIG, d_model=CONFIG.d_model * 2))


def test_the_default_objective_is_the_shipped_recipe_and_paper_is_one_option_away(data, tmp_path):
    """Issue 21 item 12: `train` with no --config trains the paired recipe that works (the shipped
    base run's train-config.toml, field for field); --objective paper is the paper's objective."""
    import json
    import tomllib

    from palum.model.config import OBJECTIVES, PalumConfig

    shipped = tomllib.loads((Path(__file__).resolve().parents[1] / "models" / "palum-small" / "train-config.toml")
                            .read_text())
    assert OBJECTIVES["paired"] == shipped
    assert PalumConfig.recipe("small") == PalumConfig.preset("small", **shipped)
    assert PalumConfig.recipe("small", "paper") == PalumConfig.preset("small")
    runner = CliRunner()
    for objective, expected in ((None, dict(lambda_paired=1.0, lambda_cyc=0.0, root_residual=True)),
                                ("paper", dict(lambda_paired=0.0, lambda_cyc=20.0, root_residual=False))):
        out = tmp_path / (objective or "default")
        extra = ("--objective", objective) if objective else ()
        result = runner.invoke(train_command, cli_args(data, out, "--steps", "2", *extra))
        assert result.exit_code == 0, result.output
        config = json.loads((out / "run.json").read_text())["config"]
        assert {k: config[k] for k in expected} == expected, objective
    shown = runner.invoke(train_command, ["--help"]).output
    assert "--objective [paired|paper]" in shown and "collapses" in shown
