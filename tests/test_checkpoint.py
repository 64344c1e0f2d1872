"""Checkpoint files (palum.model.checkpoint) are data: a pickle that would run code is refused by every
entry point before anything in it runs; format-1 files are converted, never unpickled freely."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from cli.main import cli
from palum.model.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    checkpoint_encoder,
    checkpoint_id,
    convert_legacy_checkpoint,
    export_checkpoint,
    load_checkpoint,
    read_checkpoint_encoder,
    save_checkpoint,
)
from palum.model.config import PalumConfig
from palum.model.network import PalumModel
from pipeline.rig.synthetic import build_example_dataset

pytestmark = pytest.mark.usefixtures("single_thread")

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "models" / "palum-small" / "checkpoint.pt"
META = {"name_encoder_id": "builtin:v1", "name_encoder_dim": 64}


class RunsCode:
    """Unpickles to ``os.system("touch MARKER")``: harmless, and observable if it ever runs."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch '{self.marker}'",)


def tiny_model(seed: int = 0) -> PalumModel:
    torch.manual_seed(seed)
    return PalumModel(PalumConfig.preset("tiny", name_emb_dim=64, window=16))


def evil_checkpoint(folder: Path, name: str = "evil.pt", **fields) -> tuple[Path, Path]:
    """A torch.save'd checkpoint-looking dict whose meta runs ``touch MARKER`` when unpickled."""
    marker = folder / f"{name}.ran"
    path = folder / name
    model = tiny_model()
    torch.save({"format": CHECKPOINT_FORMAT, "config": model.config.to_dict(), "model": model.state_dict(),
                "optimizer": None, "step": 0, "meta": RunsCode(marker), "rng": None, **fields}, path)
    return path, marker


def legacy_payload(model: PalumModel, optimizer, rng) -> dict:
    """What format-1 save_checkpoint wrote (pickled dicts, numpy's get_state() tuple)."""
    return {"format": 1, "config": model.config.to_dict(), "model": model.state_dict(),
            "optimizer": optimizer.state_dict() if optimizer is not None else None, "step": 5,
            "meta": {**META, "seed": 0, "training_characters": ["Robo"]}, "rng": rng}


def plain(value) -> bool:
    """Only tensors, containers and JSON scalars."""
    if isinstance(value, dict):
        return all(isinstance(k, (str, int)) and plain(v) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return all(plain(v) for v in value)
    return value is None or isinstance(value, (str, int, float, bool, torch.Tensor))


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    dataset, splits = build_example_dataset(root / "data", frames=40)
    return {"root": root, "dataset": dataset, "splits": splits}


# --- code in a file never runs ----------------------------------------------------------------------


def test_the_payload_is_live_with_an_unrestricted_unpickler(tmp_path):
    """The control: the payload really runs when unpickled with weights_only=False."""
    path, marker = evil_checkpoint(tmp_path)
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_load_checkpoint_refuses_a_pickle_that_runs_code(tmp_path):
    path, marker = evil_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="refused: not a plain-data checkpoint, its pickle calls code") as error:
        load_checkpoint(path)
    message = str(error.value)
    assert str(path) in message and "system" in message and "nothing was run" in message
    assert "weights_only=False" not in message
    for call in (lambda: read_checkpoint_encoder(path), lambda: export_checkpoint(path, tmp_path / "out.pt"),
                 lambda: convert_legacy_checkpoint(path, tmp_path / "conv.pt")):
        with pytest.raises(CheckpointError, match="refused"):
            call()
    legacy, legacy_marker = evil_checkpoint(tmp_path, "evil1.pt", format=1)  # format 1: not converted either
    with pytest.raises(CheckpointError, match="refused"):
        convert_legacy_checkpoint(legacy, tmp_path / "conv.pt")
    old_style = tmp_path / "evil-old-style.pt"  # torch's pre-zip serialization: no static scan, same refusal
    old_marker = tmp_path / "old-style.ran"
    torch.save({"format": 2, "meta": RunsCode(old_marker)}, old_style, _use_new_zipfile_serialization=False)
    for call in (load_checkpoint, lambda p: convert_legacy_checkpoint(p, tmp_path / "conv.pt")):
        with pytest.raises(CheckpointError, match="refused: .*system") as error:
            call(old_style)
        assert str(old_style) in str(error.value)
    assert not marker.exists() and not legacy_marker.exists() and not old_marker.exists()
    assert not (tmp_path / "out.pt").exists() and not (tmp_path / "conv.pt").exists()


def test_every_command_refuses_it_with_a_message(example, tmp_path):
    path, marker = evil_checkpoint(tmp_path)
    runner = CliRunner()
    runs = {
        "retarget": ["retarget", "--checkpoint", str(path), "--motions", example["dataset"], "--to", "Stretch",
                     "--out", str(tmp_path / "r"), "--quiet"],
        "evaluate": ["evaluate", "--checkpoint", str(path), "--splits", example["splits"], "--dataset",
                     example["dataset"], "--method", "palum", "--out", str(tmp_path / "e")],
        "demo": ["demo", "--checkpoint", str(path), "--out", str(tmp_path / "d")],
        "convert-checkpoint": ["convert-checkpoint", str(path), str(tmp_path / "c.pt")],
    }
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(path.read_bytes())
    runs["train --resume"] = ["train", example["dataset"], "--splits", example["splits"], "--preset", "tiny",
                              "--out", str(run), "--steps", "2", "--resume", "--quiet"]
    for name, args in runs.items():
        result = runner.invoke(cli, args)
        assert result.exit_code == 1, (name, result.output)
        assert "Error:" in result.output and "refused" in result.output, (name, result.output)
        assert "Traceback" not in result.output and isinstance(result.exception, SystemExit), name
        assert not marker.exists(), f"{name} ran the checkpoint's code"
    assert not (tmp_path / "d").exists() and not (tmp_path / "c.pt").exists()


def test_the_entry_point_refuses_it_too(tmp_path):
    """The installed console script, in a fresh process."""
    path, marker = evil_checkpoint(tmp_path)
    script = Path(sys.executable).with_name("palum-batch")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "cli.main"]
    result = subprocess.run([*command, "demo", "--checkpoint", str(path), "--out", str(tmp_path / "d")],
                            capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 1 and "Error:" in result.stderr and "refused" in result.stderr
    assert "Traceback" not in result.stderr and not marker.exists()


# --- the format --------------------------------------------------------------------------------------


def test_a_checkpoint_is_plain_data(tmp_path):
    model = tiny_model()
    optimizer = torch.optim.AdamW(model.parameters())
    rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
           "ranks": [{"torch": torch.get_rng_state(), "numpy": np.random.get_state()}] * 2}
    path = tmp_path / "c.pt"
    save_checkpoint(path, model, optimizer, 3, {**META, "training_characters": ["A", "B"]}, rng)
    raw = torch.load(path, weights_only=True)  # no extra globals needed
    assert raw["format"] == CHECKPOINT_FORMAT == 2 and plain(raw)
    assert isinstance(raw["config"], str) and isinstance(raw["meta"], str)
    assert set(raw["rng"]["numpy"]) == {"bit_generator", "key", "pos", "has_gauss", "cached_gaussian"}

    loaded = load_checkpoint(path)
    assert loaded["meta"]["training_characters"] == ["A", "B"] and loaded["step"] == 3
    assert PalumConfig.from_dict(loaded["config"]) == model.config
    for got in (loaded["rng"], *loaded["rng"]["ranks"]):
        name, key, pos, has_gauss, cached = got["numpy"]
        expected = np.random.get_state()
        assert name == expected[0] and key.dtype == np.uint32 and np.array_equal(key, expected[1])
        assert (pos, has_gauss, cached) == expected[2:] and torch.equal(got["torch"], rng["torch"])
    # The decoded state drives numpy exactly as the original.
    np.random.seed(7)
    np.random.standard_normal()  # a cached gaussian in the state
    state = np.random.get_state()
    save_checkpoint(path, model, None, 0, META, {"torch": torch.get_rng_state(), "numpy": state})
    expected = np.random.standard_normal(5)
    np.random.set_state(load_checkpoint(path)["rng"]["numpy"])
    assert np.array_equal(np.random.standard_normal(5), expected)


def test_damaged_or_foreign_payloads_are_refused(tmp_path):
    model = tiny_model()
    good = {"format": 2, "config": "{}", "meta": "{}", "model": model.state_dict(), "optimizer": None,
            "step": 0, "rng": None}
    cases = {
        "meta-dict": ({**good, "meta": {}}, "'meta' is not a JSON string"),
        "bad-json": ({**good, "config": "{"}, "'config' is not valid JSON"),
        "list-json": ({**good, "meta": "[]"}, "'meta' is not a JSON object"),
        "model": ({**good, "model": {"w": [1.0]}}, "not a state dict of tensors"),
        "step": ({**good, "step": "3"}, "'step' is not an integer"),
        "rng": ({**good, "rng": {"numpy": {"key": torch.zeros(3)}}}, "bad RNG state"),
        "format3": ({**good, "format": 3}, "not a palum-batch checkpoint"),
        "list": ([1, 2], "not a palum-batch checkpoint"),
    }
    for name, (payload, message) in cases.items():
        path = tmp_path / f"{name}.pt"
        torch.save(payload, path)
        with pytest.raises(CheckpointError, match=message) as error:
            load_checkpoint(path)
        assert str(path) in str(error.value)


def test_encoder_meta_and_id(tmp_path):
    import palum.evaluate.run
    import palum.retarget.library

    path = tmp_path / "c.pt"
    save_checkpoint(path, tiny_model(), None, 0, META, None)
    assert read_checkpoint_encoder(path) == ("builtin:v1", 64)
    with pytest.raises(CheckpointError, match="x.pt: the checkpoint records no name encoder"):
        checkpoint_encoder({"name_encoder_id": "builtin:v1"}, "x.pt")
    assert palum.retarget.library.checkpoint_id is palum.evaluate.run.checkpoint_id is checkpoint_id
    assert len(checkpoint_id(path)) == 16


def test_inference_does_not_import_training():
    code = ("import sys, palum.retarget.library, palum.evaluate.run, cli.demo; "
            "assert 'palum.train.loop' not in sys.modules, 'palum.train.loop imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


# --- format 1 ----------------------------------------------------------------------------------------


def test_a_format_1_training_checkpoint_converts_exactly(tmp_path):
    model = tiny_model(3)
    optimizer = torch.optim.AdamW(model.parameters())
    model.train()
    loss = sum(p.square().sum() for p in model.parameters())
    loss.backward()
    optimizer.step()
    np.random.seed(1)
    np.random.standard_normal()
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
    rng = {**state, "ranks": [state, {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}]}
    old = tmp_path / "old.pt"
    torch.save(legacy_payload(model, optimizer, rng), old)
    before = old.read_bytes()
    with pytest.raises(CheckpointError, match="format-1 palum-batch checkpoints .*convert-checkpoint") as error:
        load_checkpoint(old)
    assert str(old) in str(error.value)

    new = tmp_path / "new.pt"
    summary = convert_legacy_checkpoint(old, new)
    assert summary["format_from"] == 1 and summary["format"] == 2 and summary["step"] == 5
    assert old.read_bytes() == before and plain(torch.load(new, weights_only=True))
    loaded = load_checkpoint(new)
    assert loaded["meta"] == legacy_payload(model, optimizer, rng)["meta"] and loaded["step"] == 5
    assert PalumConfig.from_dict(loaded["config"]) == model.config
    for name, value in model.state_dict().items():
        assert torch.equal(loaded["model"][name], value), name
    for index, values in optimizer.state_dict()["state"].items():
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(loaded["optimizer"]["state"][index][key], values[key])
    assert loaded["optimizer"]["param_groups"] == optimizer.state_dict()["param_groups"]
    for got, expected in zip((loaded["rng"], *loaded["rng"]["ranks"]), (rng, *rng["ranks"])):
        assert torch.equal(got["torch"], expected["torch"])
        assert got["numpy"][0] == expected["numpy"][0] and np.array_equal(got["numpy"][1], expected["numpy"][1])
        assert got["numpy"][2:] == expected["numpy"][2:]
    with pytest.raises(CheckpointError, match="already a format-2"):
        convert_legacy_checkpoint(new, tmp_path / "again.pt")


def test_a_format_1_checkpoint_with_a_numpy_lr_converts_to_plain_numbers(tmp_path):
    """Format-1 training runs could store the lr of a numpy-computed schedule as a numpy float in
    the optimiser's param_groups; conversion reads it (weights_only, numpy's scalar allowed) and
    writes a plain Python float, so the result loads and resumes."""
    model = tiny_model(4)
    optimizer = torch.optim.AdamW(model.parameters())
    for group in optimizer.param_groups:
        group["lr"] = np.float64(3e-4)
    old, new = tmp_path / "old.pt", tmp_path / "new.pt"
    torch.save(legacy_payload(model, optimizer, {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}),
               old)
    with pytest.raises(CheckpointError):
        load_checkpoint(old)
    convert_legacy_checkpoint(old, new)
    assert plain(torch.load(new, weights_only=True))
    lr = load_checkpoint(new)["optimizer"]["param_groups"][0]["lr"]
    assert type(lr) is float and lr == 3e-4


def test_convert_checkpoint_command_in_place(tmp_path):
    model = tiny_model()
    old = tmp_path / "model.pt"
    torch.save(legacy_payload(model, None, None), old)  # an exported format-1 file: no numpy in it
    with pytest.raises(CheckpointError, match="a format-1 palum-batch checkpoint; convert it"):
        load_checkpoint(old)
    runner = CliRunner()
    assert "weights_only=True" in runner.invoke(cli, ["convert-checkpoint", "--help"]).output
    result = runner.invoke(cli, ["convert-checkpoint", str(old), str(old)])
    assert result.exit_code == 0, result.output
    assert "format 2 checkpoint (step 5" in result.output
    assert load_checkpoint(old)["meta"]["name_encoder_id"] == "builtin:v1"
    again = runner.invoke(cli, ["convert-checkpoint", str(old), str(old)])
    assert again.exit_code == 1 and "already a format-2" in again.output
    missing = runner.invoke(cli, ["convert-checkpoint", str(tmp_path / "none.pt"), str(tmp_path / "x.pt")])
    assert missing.exit_code == 1 and "none.pt: no such checkpoint" in missing.output


def test_the_shipped_checkpoint_is_format_2():
    raw = torch.load(SHIPPED, weights_only=True)
    assert raw["format"] == CHECKPOINT_FORMAT and plain(raw)
    payload = load_checkpoint(SHIPPED)
    assert payload["optimizer"] is None and payload["rng"] is None and payload["step"] == 900
    assert checkpoint_encoder(payload["meta"]) == ("builtin:v1", 64)
    # fine-tuned (models/palum-small/README.md): it says what it started from
    assert payload["meta"]["init_from"]["step"] == 1200
    assert payload["config"]["root_scale_height_weight"] == 0.3
