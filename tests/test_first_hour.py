"""The first hour of a new user (issue 21): what ingest says on a re-run, about other options,
archives and odd folders; the progress output in a log; the options every command shares; the
clips a retarget run leaves out. (The demo's wording: tests/test_cli.py; the README:
tests/test_readme_walkthrough.py.)"""

from __future__ import annotations

import shutil
import tarfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.store.ingest import ingest
from pipeline.store.ingest_notes import options_difference
from pipeline.rig.policy import load_policy
from pipeline.rig.synthetic import write_example_library

REPO = Path(__file__).resolve().parents[1]
MIXAMO = load_policy("mixamo")


@pytest.fixture
def library(tmp_path):
    return write_example_library(tmp_path / "library", frames=40)


def _ingest(*args):
    return CliRunner().invoke(cli, ["ingest", *map(str, args)])


# ---------------------------------------------------------------- item 2: a re-run's exit status and lines

def test_a_rerun_exits_as_the_first_run_and_its_lines_agree(library, tmp_path):
    (library / "Robo" / "Walk copy.bvh").write_bytes((library / "Robo" / "Walk.bvh").read_bytes())
    out = tmp_path / "ds"
    first = _ingest(library, "--out", out, "--quiet")
    assert first.exit_code == 3
    assert "6 clips written, 1 rejected, 0 already ingested, of 7 files (2 characters" in first.output
    assert "1 input file rejected; `palum-batch inspect" in first.output
    again = _ingest(library, "--out", out, "--quiet")
    assert again.exit_code == 3, again.output  # the same inputs, the same status
    assert "0 clips written, 0 rejected, 7 already ingested (1 of them rejects), of 7 files" in again.output
    assert "1 input file rejected, by an earlier run (this run rejected none)" in again.output
    assert "1 files" not in first.output + again.output


def test_singular_counts(library, tmp_path):
    result = _ingest(library / "Robo" / "Walk.bvh", "--out", tmp_path / "ds", "--quiet")
    assert result.exit_code == 0
    assert "1 clip written, 0 rejected, 0 already ingested, of 1 file (1 character," in result.output


# ---------------------------------------------------------------- item 3: only the options that differ

def test_other_options_name_only_what_differs(library, tmp_path):
    out = tmp_path / "ds"
    assert _ingest(library, "--out", out, "--split", "san", "--policy", "mixamo", "--quiet").exit_code == 0
    result = _ingest(library, "--out", out, "--quiet")
    assert result.exit_code == 1
    assert "ingested with other options (--split: dataset san, this run none); repeat" in result.output
    assert "keep_substrings" not in result.output and "character_from" not in result.output
    result = _ingest(library, "--out", out, "--quiet", "--split", "san", "--fps", "0", "--policy", "auto")
    assert "(--policy: dataset mixamo, this run auto; --fps: dataset 30, this run 0 (the native rate))" \
        in result.output


def test_options_difference_of_a_changed_policy_of_the_same_name():
    old = {"policy": {"name": "mine", "keep_substrings": ["Hips"]}, "fps": 30.0, "split": "none"}
    new = {"policy": {"name": "mine", "keep_substrings": ["Hips", "Head"]}, "fps": 30.0, "split": "none",
           "bind_frame": 0}
    assert options_difference(old, new) == ("--policy: dataset mine, this run mine (another policy of that name: "
                                            "keep_substrings differ); --bind-frame: dataset not given, this run 0")


# ---------------------------------------------------------------- item 4: archives and odd folders

def test_archives_are_named_with_how_to_unpack_them(library, tmp_path):
    with tarfile.open(library / "Extra.tar.xz", "w:xz") as archive:
        archive.add(library / "Robo", arcname="Extra")
    result = _ingest(library, "--out", tmp_path / "ds", "--quiet")
    assert result.exit_code == 0, result.output
    assert "note: skipped 1 archive (Extra.tar.xz): ingest reads unpacked .bvh files; unpack them first" \
        in result.output
    assert 'tar -xf "$f" -C unpacked' in result.output
    only = tmp_path / "only-archives"
    only.mkdir()
    shutil.move(library / "Extra.tar.xz", only / "Extra.tar.xz")
    result = _ingest(only, "--out", tmp_path / "ds2", "--quiet")
    assert result.exit_code == 1
    assert "no BVH files in" in result.output and "skipped 1 archive (Extra.tar.xz)" in result.output
    summary = ingest([library, only / "Extra.tar.xz"], tmp_path / "ds3", MIXAMO)
    assert summary.archives == [str((only / "Extra.tar.xz").resolve())] and summary.clips_written == 6


def test_a_folder_of_one_file_per_character_says_so(tmp_path):
    source = write_example_library(tmp_path / "lib", frames=20, clips={"Walk": {}},
                                   characters={"A": dict(scale=1.0), "B": dict(scale=1.3), "C": dict(scale=0.8)})
    folder = tmp_path / "std_bvhs"
    folder.mkdir()
    for character in ("A", "B", "C"):
        shutil.copy(source / character / "Walk.bvh", folder / f"{character}.bvh")
    result = _ingest(folder, "--out", tmp_path / "ds", "--quiet", "--policy", "mixamo")
    assert result.exit_code == 3
    assert ("note: character 'std_bvhs': 2 of its 3 files have another skeleton than the one it was ingested "
            "with and were rejected (a folder of one file per character? ingest it with --character-from file)"
            in result.output)
    by_file = _ingest(folder, "--out", tmp_path / "ds2", "--quiet", "--policy", "mixamo", "--character-from", "file")
    assert by_file.exit_code == 0 and "note:" not in by_file.output


def test_one_frame_files_get_a_warning(tmp_path):
    folder = write_example_library(tmp_path / "rest", frames=1, characters={"Rest": dict(scale=1.0)})
    result = _ingest(folder, "--out", tmp_path / "ds", "--quiet", "--policy", "mixamo", "--split", "san")
    assert result.exit_code == 0, result.output
    assert result.output.count("note:") == 1  # the base character, not its split variant again
    assert "note: character 'Rest': every clip of it written by this run has a single frame" in result.output


# ---------------------------------------------------------------- item 7: progress in a log

def test_ingest_progress_in_a_log_is_a_few_lines(tmp_path):
    library = write_example_library(tmp_path / "lib", frames=8, clips={f"Clip {k}": {} for k in range(20)})
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(tmp_path / "ds")])  # not a terminal
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stderr.replace("\r", "\n").splitlines() if line.startswith("ingest")]
    assert 1 <= len(lines) <= 3, result.stderr  # was one redraw per file (40)
    assert lines[-1].startswith("ingest: 40/40 files (100%)")


def test_line_progress_prints_at_most_every_few_seconds_and_per_tenth():
    import io

    from pipeline.store.progress import LineProgress

    now = [0.0]
    out = io.StringIO()
    bar = LineProgress(1000, "clip", "retarget", file=out, clock=lambda: now[0])
    for _ in range(1000):  # 1000 updates over 100 s
        now[0] += 0.1
        bar.update(1)
        bar.set_postfix(errors=0)
    bar.close()
    lines = out.getvalue().splitlines()
    assert 9 <= len(lines) <= 12, lines  # a line per tenth of the work, and the last one
    assert lines[-1] == "retarget: 1000/1000 clips (100%), 100.0s, 10.0 clip/s, errors=0"


# ---------------------------------------------------------------- item 8: options every command shares

def _param(command, name):
    return next((p for p in command.params if name in p.opts), None)


def test_every_command_follows_the_shared_options_table():
    from cli.shared_options import SHARED

    for option_name, option in SHARED.items():
        assert set(option.commands) <= set(cli.commands) and set(option.without) <= set(cli.commands)
        assert not set(option.commands) & set(option.without), option_name
        for name in cli.commands:
            param = _param(cli.commands[name], option_name)
            assert (param is not None) == (name in option.commands), f"{name} {option_name}"
            if param is None:
                continue
            assert param.help.startswith(option.help), f"{name} {option_name}: {param.help}"
            assert param.is_flag == option.is_flag, f"{name} {option_name}"
            if not option.is_flag:
                assert param.default == option.default, f"{name} {option_name}: default {param.default!r}"
            if option.type is not None:
                assert type(param.type) is type(option.type) and param.type.min == option.type.min


def test_every_option_of_every_command_has_help():
    for name in cli.commands:
        for param in cli.commands[name].params:
            if isinstance(param, __import__("click").Option) and param.name != "help":
                assert (param.help or "").strip(), f"{name} {param.opts[0]} has no help text"


def test_help_texts_a_new_user_copies_from():
    train = CliRunner().invoke(cli, ["train", "--help"]).output
    assert "palum-batch train DATA --splits S.json --out runs/cpu --threads 1" in train  # the default recipe
    assert "--objective paper --out runs/paper-objective" in train
    main = CliRunner().invoke(cli, ["--help"]).output
    assert "palum-batch ingest LIBRARY --out data/mixamo --policy mixamo --split san" in main


def test_device_auto(monkeypatch):
    import torch

    from palum.retarget.plan import RetargetError
    from palum.retarget.library import resolve_device

    assert resolve_device("auto", "copy") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu"
    with pytest.raises(RetargetError, match="--device cuda:1: CUDA is not available on this machine"):
        resolve_device("cuda:1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda" and resolve_device("cuda:1") == "cuda:1"


# ---------------------------------------------------------------- item 5: clips left out of a retarget run

def test_retarget_exclude_clips_leaves_them_out_of_results_and_export(library, tmp_path):
    from pipeline.store.export import export_results

    out = tmp_path / "ds"
    ingest([library], out, MIXAMO)
    result = CliRunner().invoke(cli, ["retarget", "--method", "copy", "--motions", str(out), "--characters", "Robo",
                                      "--to", "Stretch", "--out", str(tmp_path / "res"), "--exclude-clips", "Wave*",
                                      "--exclude-clips", "Turn Walk", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "1 row (1 retargeted, 0 errors) for 1 clip" in result.output
    written = export_results(tmp_path / "res", tmp_path / "bvh")
    assert sorted(Path(p).name for p in written) == ["Robo__Walk.bvh"]


def test_line_progress_does_not_repeat_its_last_line():
    """The walkthrough saw train's last line twice (its update printed, then close printed the same
    step with the new loss): close prints only what the last line did not say."""
    import io

    from pipeline.store.progress import LineProgress

    now = [0.0]
    out = io.StringIO()
    bar = LineProgress(20, "step", "train", file=out, clock=lambda: now[0])
    for step in range(20):
        now[0] += 1.0
        bar.set_postfix(loss=f"{1.0 / (step + 1):.4g}")
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[-1].startswith("train: 20/20 steps (100%)") and lines[-1].endswith("loss=0.05")
    assert sum(line.startswith("train: 20/20") for line in lines) == 1, lines
