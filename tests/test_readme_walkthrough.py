"""README as a new user reads it (issue 21): the commands of "Working with the real data" run as
written, in a `set -e` shell, on the shared data (skipped with a reason where it is absent), and
print what the README quotes; no README command writes into a tracked path; the README's exit
status, command table and shared-options table agree with the commands."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import cli

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
IGNORED_TOPS = ("work", "data", "demo-out")  # what README's commands may write into


def _section(title: str) -> str:
    return README.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def _blocks(text: str) -> list[list[str]]:
    """The indented code blocks of ``text``, as lists of lines (indent removed)."""
    blocks, current = [], []
    for line in text.splitlines():
        if line.startswith("    "):
            current.append(line[4:])
        elif line.strip() == "" and current:
            continue
        else:
            if current:
                blocks.append(current)
            current = []
    if current:
        blocks.append(current)
    return blocks


def _commands(text: str) -> list[str]:
    """The shell commands of the code blocks of ``text`` (continuation lines joined)."""
    out = []
    for block in _blocks(text):
        command = ""
        for line in block:
            command += " " + line.strip()
            if command.endswith("\\"):
                command = command[:-1]
                continue
            command = command.strip()
            if re.match(r"(palum-batch|torchrun|python|mkdir)\b", command):
                out.append(command)
            command = ""
    return out


def _masked(text: str) -> str:
    return re.sub(r"\d+\.\ds\)", "N.Ns)", text)


def test_exit_status_is_documented_the_same_in_help_and_readme():
    help_text = " ".join(CliRunner().invoke(cli, ["ingest", "--help"]).output.split())
    assert "whether this run or an earlier one rejected them, so re-running the same command exits as the " \
           "first run did" in help_text
    readme = " ".join(README.split())
    assert "whether this run or an earlier one rejected them: re-running the same command exits as the first " \
           "run did" in readme

def test_readme_shows_the_shared_options_table():
    from cli.shared_options import options_table

    assert options_table() in README

def test_readme_command_table_lists_every_command():
    import re

    readme = README
    rows = readme.split("| command | what it does |", 1)[1].split("\n\n", 1)[0]
    table = set(re.findall(r"^\| `palum-batch ([a-z][a-z-]*)", rows, flags=re.M))
    assert table == set(cli.commands), f"missing: {set(cli.commands) - table}, unknown: {table - set(cli.commands)}"


def test_readme_commands_write_only_under_ignored_folders():
    gitignore = (REPO / ".gitignore").read_text().split()
    for top in IGNORED_TOPS:
        assert f"/{top}/" in gitignore, f".gitignore lacks /{top}/"
    outputs = []
    for command in _commands(README):
        words = shlex.split(command.split(" #", 1)[0])
        outputs += [words[i + 1] for i, word in enumerate(words[:-1]) if word == "--out"]
    assert len(outputs) >= 8, outputs
    for path in outputs:
        assert Path(path).parts[0] in IGNORED_TOPS, f"README writes {path}, outside {IGNORED_TOPS}"


@pytest.mark.realdata
def test_the_real_data_walkthrough_prints_what_the_readme_says(shared_data, tmp_path):
    section = _section("Working with the real data")
    blocks = _blocks(section)
    commands, first_run, rerun = blocks[0], blocks[1], blocks[2]
    assert len(commands) == 4 and commands[1].startswith("palum-batch ingest ")
    # A `palum-batch` on PATH that runs this checkout, and the README's relative paths under tmp_path.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "palum-batch").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m cli.main "$@"\n')
    (bin_dir / "palum-batch").chmod(0o755)
    home = tmp_path / "repo"
    home.mkdir()
    (home / "data_manifests").symlink_to(REPO / "data_manifests")
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": str(REPO)}

    def run(command: str) -> str:
        command = (command.replace("../shared/data", str(shared_data))
                   .replace("../mixamo-unpacked", str(tmp_path / "mixamo-unpacked")))
        done = subprocess.run(["bash", "-euo", "pipefail", "-c", command], cwd=home, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
        return done.stdout + done.stderr

    outputs = [run(command) for command in commands]
    said = [line for line in outputs[1].splitlines() if not line.startswith("ingest:")]  # not the progress lines
    assert _masked("\n".join(said)) == _masked("\n".join(first_run))
    again = [line for line in run(commands[1]).splitlines() if not line.startswith("ingest:")]
    assert _masked("\n".join(again)) == _masked("\n".join(rerun))

    # The numbers and claims of the prose.
    from pipeline.store.dataset import open_dataset

    dataset = open_dataset(home / "data" / "mixamo")
    text = " ".join(section.split())
    clips, characters = map(int, re.search(r"The dataset holds (\d+) clips of (\d+) characters", text).groups())
    table = dataset.clip_table()
    assert (clips, characters) == (len(table), len(dataset.characters))
    assert {c: dataset.character(c).skeleton.num_joints for c in dataset.characters} == {
        c: 28 if c.endswith("_m") else 22 for c in dataset.characters}
    assert f"`{dataset.dataset_id}`" in text
    reason = dataset.rejects().reason.tolist()
    assert len(reason) == 1 and "SportyGranny/Catwalk Walk Forward Arc 90L.bvh: same file contents as" in reason[0] \
        and reason[0].endswith("SportyGranny/Baseball Pitching.bvh, which is already in the dataset; a copy would "
                               "duplicate its clips")
    std = sorted(table.loc[table["clip"] == "std_bvh", "character"])
    assert std == ["Aj", "Aj_m", "BigVegas", "BigVegas_m", "Mousey_m"] and "(5 clip rows" in text
    assert set(table.loc[table["clip"] == "std_bvh", "frames"]) == {136 // 2}  # 136 frames at 60 fps, ingested at 30
    for character in ("Aj", "BigVegas", "Mousey_m"):  # "the same bytes as std_bvhs/<Character>.bvh"
        assert (tmp_path / "mixamo-unpacked" / character / "std_bvh.bvh").read_bytes() == \
            (shared_data / "mixamo" / "std_bvhs" / f"{character}.bvh").read_bytes()
    assert (home / "work" / "mixamo-splits.json").read_bytes() == (REPO / "data_manifests" / "mixamo-splits.json").read_bytes()
    manifest = json.loads((home / "work" / "mixamo-splits.json").read_text())
    assert manifest["motions"]["excluded"] == ["std_bvh"]
    assert manifest["missing_clips"] == {"SportyGranny": ["Catwalk Walk Forward Arc 90L"],
                                         "SportyGranny_m": ["Catwalk Walk Forward Arc 90L"]}
