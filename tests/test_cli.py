"""The command line as a whole: every command has help; the demo (README's main job) runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from PIL import Image

from cli.main import cli
from pipeline.rig.synthetic import build_example_dataset

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(cli.commands))
def test_every_command_has_help(name):
    result = CliRunner().invoke(cli, [name, "--help"])
    assert result.exit_code == 0, result.output
    assert f"Usage: cli {name}" in result.output or f"Usage: palum-batch {name}" in result.output
    assert len(cli.commands[name].help or "") > 40, f"{name} needs a docstring that explains it"


def test_readme_commands_match_cli():
    readme = (REPO / "README.md").read_text()
    first_lines = readme.split("---", 1)[0]
    assert "pip install -e \".[test]\"" in first_lines and "palum-batch demo --out demo-out" in first_lines
    assert "python -m pytest -q" in first_lines
    ci = (REPO / ".ci" / "run").read_text()
    assert "pip install -e \".[test]\"" in ci and "palum-batch demo --out demo-out" in ci
    assert "python -m pytest -q" in ci
    for verb in set(re.findall(r"`palum-batch ([a-z][a-z-]*)", readme)):  # a verb, not an option
        assert verb in cli.commands, f"README mentions `palum-batch {verb}`, which does not exist"


def test_demo_with_a_tiny_checkpoint(tmp_path):
    runner = CliRunner()
    dataset, splits = build_example_dataset(tmp_path / "train-data", frames=80)
    result = runner.invoke(cli, ["train", dataset, "--splits", splits, "--preset", "tiny", "--out",
                                 str(tmp_path / "run"), "--steps", "2", "--quiet"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "demo"
    result = runner.invoke(cli, ["demo", "--out", str(out), "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"),
                                 "--frames", "40"])
    assert result.exit_code == 0, result.output
    assert "4. retargeted 3 clips of Robo onto Stretch (0 errors)" in result.output
    assert sorted(p.name for p in (out / "bvh" / "Stretch").iterdir()) == [
        "Robo__Turn Walk.bvh", "Robo__Walk.bvh", "Robo__Wave Walk.bvh"]
    assert Image.open(out / "retarget.gif").n_frames == 20
    again = runner.invoke(cli, ["demo", "--out", str(out), "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"),
                                "--frames", "40"])
    assert "2. ingested 12 new clips from 6 files, 0 rejects, characters" in result.output
    assert "3. embedded " in result.output and "already" not in result.output
    # a re-run counts files as files and says the names were cached (issue 21)
    assert again.exit_code == 0 and "2. ingested 0 new clips from 0 files, 6 files already ingested" in again.output
    assert "3. all " in again.output and " joint names already embedded with builtin:v1 (cached)" in again.output
    assert "3. embedded" not in again.output


def test_demo_without_a_checkpoint_says_what_to_do(tmp_path):
    result = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path), "--checkpoint", str(tmp_path / "none.pt")])
    assert result.exit_code == 1
    assert "none.pt: no such checkpoint" in result.output
