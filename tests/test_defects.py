"""Issue 10, defects 2-7, each as its user reproduced it: concurrent writers, non-UTF-8 file
names, symlinked folders, colliding export names, errors that were tracebacks, and name
embeddings (on the way; file permissions)."""

from __future__ import annotations

import copy
import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner

import pipeline.store.shards
from cli.main import cli
from palum.model.config import PalumConfig
from palum.model.network import PalumModel
from pipeline.store.results import read_results
from palum.model.checkpoint import save_checkpoint
from pipeline.bvh.write import write_bvh
from pipeline.store.dataset import open_dataset
from pipeline.store.ingest import ingest
from pipeline.names import CACHE_FILENAME, BuiltinNameEncoder, NameEmbeddingCache, cache_path
from pipeline.rig.policy import load_policy
from pipeline.store.shards import FolderBusy, FolderLock
from pipeline.rig.synthetic import BUILTIN_CHARACTERS, humanoid_skeleton, procedural_motion, write_example_library

REPO = Path(__file__).resolve().parents[1]
MIXAMO = load_policy("mixamo")
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


def _write_clip(path: Path, seed: int, character: str = "Robo", frames: int = 12) -> Path:
    skeleton = humanoid_skeleton(**BUILTIN_CHARACTERS[character])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bvh(path, skeleton, procedural_motion(skeleton, frames=frames, seed=seed))
    return path


def _dataset_rows(dataset: Path):
    ds = open_dataset(dataset)
    return ds, ds.clip_table(), ds.rejects()


def _no_traceback(result):
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit), result.exception  # a message, not an exception
    assert result.output.startswith("Error: ") or "\nError: " in result.output, result.output
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A library of Robo and Stretch (3 clips each), its dataset, and a tiny built-in-encoder checkpoint."""
    root = tmp_path_factory.mktemp("defects")
    library = write_example_library(root / "library", frames=20)
    dataset = root / "dataset"
    assert ingest([library], dataset, MIXAMO).rejects_written == 0
    torch.manual_seed(0)
    checkpoint = root / "checkpoint.pt"
    save_checkpoint(checkpoint, PalumModel(PalumConfig.preset("tiny", name_emb_dim=64)), None, 0,
                    {"name_encoder_id": "builtin:v1", "name_encoder_dim": 64}, {})
    return {"root": root, "library": library, "dataset": dataset, "checkpoint": checkpoint}


# ---------------------------------------------------------------- 2. one writer per dataset / results folder

# Runs a palum-batch command with the function that does the work paused until GATE exists,
# so this process holds the folder while another one tries to write it.
_PAUSED = """
import pathlib, sys, time
started, gate, module, name = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.argv[3], sys.argv[4]
import importlib
mod = importlib.import_module(module)
real = getattr(mod, name)
def paused(*args, **kwargs):
    started.touch()
    while not gate.exists():
        time.sleep(0.05)
    return real(*args, **kwargs)
setattr(mod, name, paused)
from cli.main import cli
cli(sys.argv[5:], prog_name="palum-batch")
"""


def _start_paused(tmp_path: Path, module: str, name: str, args: list[str]):
    started, gate = tmp_path / "started", tmp_path / "gate"
    proc = subprocess.Popen([sys.executable, "-c", _PAUSED, str(started), str(gate), module, name, *args],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not started.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the first writer did not start"
        time.sleep(0.05)
    return proc, gate


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], env=ENV, capture_output=True, text=True,
                          timeout=300)


def test_a_second_ingest_into_a_dataset_is_refused_while_the_first_runs(tmp_path):
    robo = write_example_library(tmp_path / "robo", frames=20, characters={"Robo": BUILTIN_CHARACTERS["Robo"]})
    stretch = write_example_library(tmp_path / "stretch", frames=20,
                                    characters={"Stretch": BUILTIN_CHARACTERS["Stretch"]})
    out = tmp_path / "ds"
    first, gate = _start_paused(tmp_path, "pipeline.store.ingest", "process_file",
                                ["ingest", str(robo), "--out", str(out), "--quiet"])
    try:
        # the first run's in-flight temporary must survive the second's start
        in_flight = out / "clips" / ".part-0123456789abcdef.parquet.feedface.tmp"
        in_flight.parent.mkdir(parents=True, exist_ok=True)
        in_flight.write_bytes(b"being written")
        second = _run(["ingest", str(stretch), "--out", str(out), "--quiet"])
        assert second.returncode == 1, second.stderr
        assert (f"Error: {out} is being written by another palum-batch process (pid {first.pid}, ingest)"
                in second.stderr), second.stderr
        assert "Traceback" not in second.stderr
        assert in_flight.exists()
        in_flight.unlink()
    finally:
        gate.touch()
        stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    again = _run(["ingest", str(stretch), "--out", str(out), "--quiet"])
    assert again.returncode == 0, again.stderr
    ds, clips, rejects = _dataset_rows(out)
    assert ds.characters == ["Robo", "Stretch"]  # the first run's skeleton is not lost
    assert len(clips) == 6 and not clips.duplicated(["character", "clip"]).any() and len(rejects) == 0
    assert ds.manifest["complete"] is True and ds.manifest["counts"]["characters"] == 2


def test_a_second_retarget_into_a_results_folder_is_refused_while_the_first_runs(small, tmp_path):
    out = tmp_path / "results"
    args = ["retarget", "--method", "copy", "--motions", str(small["dataset"]), "--characters", "Robo",
            "--to", "Stretch", "--out", str(out), "--quiet", "--batch-clips", "1"]
    first, gate = _start_paused(tmp_path, "palum.retarget.library", "run_task", args)
    try:
        second = _run(args)
        assert second.returncode == 1, second.stderr
        assert (f"Error: {out} is being written by another palum-batch process (pid {first.pid}, retarget)"
                in second.stderr), second.stderr
    finally:
        gate.touch()
        _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    again = _run(args)
    assert again.returncode == 0 and "0 parts written, 3 already there" in again.stdout, again.stderr
    rows = read_results(out, columns=["source_character", "clip", "target", "status"])
    assert len(rows) == 3 and {r["status"] for r in rows} == {"ok"}


_LOCK_AND_DIE = """
import os, signal, sys
from pipeline.store.shards import FolderLock
FolderLock(sys.argv[1], "ingest").acquire()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_the_lock_of_a_killed_run_does_not_block(small, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    died = subprocess.run([sys.executable, "-c", _LOCK_AND_DIE, str(out)], env=ENV, capture_output=True,
                          timeout=120)
    assert died.returncode == -signal.SIGKILL, died.stderr
    assert (out / ".lock").read_text().split()[1] == "ingest"  # the stale file is there, with a dead pid
    result = CliRunner().invoke(cli, ["ingest", str(small["library"]), "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    assert len(open_dataset(out).clip_table()) == 6


def test_folder_lock_refuses_a_second_holder_and_is_reentrant_in_one_process(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import sys\nfrom pipeline.store.shards import FolderLock\n"
                               "FolderLock(sys.argv[1], 'test').acquire()\nprint('held', flush=True)\n"
                               "sys.stdin.read()", str(tmp_path)], env=ENV, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusy, match=f"pid {holder.pid}, test"):
            FolderLock(tmp_path).acquire()
    finally:
        holder.communicate("", timeout=60)
    with FolderLock(tmp_path, "outer"):
        with FolderLock(tmp_path, "inner"):
            pass
        probe = subprocess.run([sys.executable, "-c", "import sys\nfrom pipeline.store.shards import FolderLock\n"
                                "FolderLock(sys.argv[1]).acquire()", str(tmp_path)], env=ENV,
                               capture_output=True, text=True, timeout=120)
        assert probe.returncode != 0 and "FolderBusy" in probe.stderr  # still held after the inner release
    FolderLock(tmp_path).acquire().release()


# ---------------------------------------------------------------- 3. file names that are not UTF-8

def test_a_file_name_that_is_not_utf8_is_ingested_under_an_escaped_name(tmp_path):
    library = tmp_path / "lib"
    _write_clip(library / "Robo" / "Walk.bvh", seed=0)
    _write_clip(library / "Robo" / os.fsdecode(b"Caf\xe9.bvh"), seed=1)
    _write_clip(library / os.fsdecode(b"R\xf6bo") / "Walk.bvh", seed=2)
    out = tmp_path / "ds"
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    assert "2 file name(s) are not UTF-8" in result.output
    ds, clips, rejects = _dataset_rows(out)
    assert set(zip(clips["character"], clips["clip"])) == {("Robo", "Caf\\xe9"), ("Robo", "Walk"),
                                                           ("R\\xf6bo", "Walk")}
    assert str(library.resolve() / "Robo" / "Caf\\xe9.bvh") in set(clips.source_path)
    assert len(rejects) == 0 and ds.manifest["complete"] is True
    again = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(out), "--quiet"])
    assert again.exit_code == 0 and "0 clips written, 0 rejected, 3 already ingested" in again.output


# ---------------------------------------------------------------- 4. symbolic links, and no BVH at all

def test_symlinked_character_folders_are_followed_and_a_dangling_link_is_a_reject(small, tmp_path):
    library = tmp_path / "lib"
    library.mkdir()
    for character in ("Robo", "Stretch"):
        (library / character).symlink_to(small["library"] / character, target_is_directory=True)
    (library / "Robo-again").symlink_to(small["library"] / "Robo", target_is_directory=True)  # same files
    loop = tmp_path / "looping"
    loop.mkdir()
    (loop / "back").symlink_to(loop, target_is_directory=True)  # a link loop must end
    (library / "looping").symlink_to(loop, target_is_directory=True)
    (library / "Ghost.bvh").symlink_to(tmp_path / "nowhere.bvh")
    out = tmp_path / "ds"
    result = CliRunner().invoke(cli, ["ingest", str(library), "--out", str(out), "--quiet"])
    assert result.exit_code == 3, result.output  # finished, one file rejected
    assert "6 clips written, 1 rejected" in result.output
    ds, clips, rejects = _dataset_rows(out)
    assert ds.characters == ["Robo", "Stretch"] and len(clips) == 6
    assert list(rejects.path) == [str(library.absolute() / "Ghost.bvh")]
    assert "cannot read" in rejects.reason[0] and "symbolic link to" in rejects.reason[0]


def test_an_ingest_that_finds_no_bvh_file_is_an_error(tmp_path):
    (tmp_path / "empty" / "Robo").mkdir(parents=True)
    (tmp_path / "empty" / "Robo" / "notes.txt").write_text("no motion here")
    out = tmp_path / "ds"
    result = CliRunner().invoke(cli, ["ingest", str(tmp_path / "empty"), "--out", str(out), "--quiet"])
    _no_traceback(result)
    assert "no BVH files in" in result.output and str(tmp_path / "empty") in result.output
    assert not out.exists()  # no empty dataset marked complete


# ---------------------------------------------------------------- 5. export names that would collide

def test_export_names_are_unique_and_the_count_is_true(tmp_path):
    library = tmp_path / "lib"
    _write_clip(library / "A" / "Walk.bvh", seed=0)
    _write_clip(library / "A" / "Walk .bvh", seed=1)   # safe_file_name strips the space
    _write_clip(library / "A" / "B__C.bvh", seed=2)    # A + B__C ...
    _write_clip(library / "A__B" / "C.bvh", seed=3)    # ... and A__B + C: both A__B__C.bvh
    _write_clip(library / "A" / "walk.bvh", seed=4)    # one file with Walk.bvh where case does not count
    dataset, results, bvh = tmp_path / "ds", tmp_path / "results", tmp_path / "bvh"
    assert ingest([library], dataset, MIXAMO).clips_written == 5
    runner = CliRunner()
    done = runner.invoke(cli, ["retarget", "--method", "copy", "--motions", str(dataset), "--to", "A", "--out",
                               str(results), "--quiet"])
    assert done.exit_code == 0, done.output
    exported = runner.invoke(cli, ["export-bvh", str(results), "--out", str(bvh)])
    assert exported.exit_code == 0, exported.output
    files = sorted(p.name for p in (bvh / "A").iterdir())
    assert len(files) == len({f.casefold() for f in files}) == 5
    assert f"{bvh}: 5 BVH files written" in exported.output
    assert "A__Walk.bvh" in files and "A__B__C.bvh" in files  # the first of each keeps the plain name
    renamed = [f for f in files if "~" in f]
    assert len(renamed) == 3 and all(len(f.split("~")[1]) == len("12345678.bvh") for f in renamed)
    again = runner.invoke(cli, ["export-bvh", str(results), "--out", str(bvh)])
    assert again.exit_code == 0 and sorted(p.name for p in (bvh / "A").iterdir()) == files  # stable names


# ---------------------------------------------------------------- 6. a full disk, --out under a file

def _disk_full_for(monkeypatch, folder: str):
    real = pipeline.store.shards.pq.write_table

    def write_table(table, where, *args, **kwargs):
        if f"/{folder}/" in str(where):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(table, where, *args, **kwargs)

    monkeypatch.setattr(pipeline.store.shards.pq, "write_table", write_table)
    return real


def test_ingest_on_a_full_disk_says_so_and_a_rerun_completes(small, tmp_path, monkeypatch):
    out = tmp_path / "ds"
    real = _disk_full_for(monkeypatch, "clips")
    result = CliRunner().invoke(cli, ["ingest", str(small["library"]), "--out", str(out), "--quiet"])
    _no_traceback(result)
    assert f"Error: {out}/clips/part-" in result.output and "No space left on device" in result.output
    assert not list(out.rglob(".*.tmp"))  # the failed temporary is removed
    monkeypatch.setattr(pipeline.store.shards.pq, "write_table", real)
    assert open_dataset(out).manifest["complete"] is False
    again = CliRunner().invoke(cli, ["ingest", str(small["library"]), "--out", str(out), "--quiet"])
    assert again.exit_code == 0 and "6 clips written" in again.output, again.output


def test_retarget_on_a_full_disk_says_so_and_a_rerun_completes(small, tmp_path, monkeypatch):
    out = tmp_path / "results"
    args = ["retarget", "--method", "copy", "--motions", str(small["dataset"]), "--to", "Stretch", "--out",
            str(out), "--quiet"]
    real = _disk_full_for(monkeypatch, "parts")
    result = CliRunner().invoke(cli, args)
    _no_traceback(result)
    assert f"Error: {out.resolve()}/parts/part-" in result.output and "No space left on device" in result.output
    monkeypatch.setattr(pipeline.store.shards.pq, "write_table", real)
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 0 and "6 rows (6 retargeted, 0 errors)" in again.output, again.output


def test_out_under_a_regular_file_is_an_error_message(small, tmp_path):
    (tmp_path / "file").write_text("a regular file")
    runner = CliRunner()
    result = runner.invoke(cli, ["ingest", str(small["library"]), "--out", str(tmp_path / "file" / "ds"),
                                 "--quiet"])
    _no_traceback(result)
    assert f"Error: {tmp_path / 'file' / 'ds'}: cannot create the dataset folder: Not a directory" in result.output
    result = runner.invoke(cli, ["retarget", "--method", "copy", "--motions", str(small["dataset"]), "--to",
                                 "Stretch", "--out", str(tmp_path / "file" / "results"), "--quiet"])
    _no_traceback(result)
    assert "file/results: cannot create the results folder: Not a directory" in result.output


# ---------------------------------------------------------------- 6. split manifests of wrong types

@pytest.fixture(scope="module")
def manifest(small):
    from pipeline.rig.synthetic import write_example_splits

    path = write_example_splits(small["dataset"], small["root"] / "splits.json")
    return json.loads(Path(path).read_text())


def _broken_manifests(manifest: dict) -> dict[str, tuple[bytes, str]]:
    """name -> (file contents, what the message must say)."""
    cases = {}

    def mutate(name, change, says):
        broken = copy.deepcopy(manifest)
        change(broken)
        cases[name] = (json.dumps(broken).encode(), says)

    mutate("string-for-list", lambda m: m["characters"].__setitem__("train", "Robo"),
           "manifest key 'characters.train' must be a list of strings, got a string ('Robo')")
    mutate("null-list", lambda m: m.__setitem__("training_clips", None),
           "manifest key 'training_clips' must be a list, got null")
    mutate("null-pairs", lambda m: m["scenarios"].__setitem__("sc+sm", None),
           "manifest key 'scenarios.sc+sm' must be a list, got null")
    mutate("string-frames", lambda m: m.__setitem__("frames", "many"),
           "manifest key 'frames' must be an object, got a string ('many')")
    mutate("null-row", lambda m: m["training_clips"].__setitem__(0, None),
           "manifest key 'training_clips[0]' must be an object, got null")
    mutate("string-validation", lambda m: m.__setitem__("validation", "abc"),
           "manifest key 'validation' must be a list, got a string ('abc')")
    mutate("null-validation-pair", lambda m: m.__setitem__("validation", [None]),
           "manifest key 'validation[0]' must be an object, got null")
    mutate("number-validation-motions", lambda m: m["motions"].__setitem__("validation", [1]),
           "manifest key 'motions.validation[0]' must be a string, got a number (1)")
    cases["null"] = (b"null", "manifest must be a JSON object, got null")
    cases["binary"] = (bytes(range(256)) * 4, "not a split manifest (not UTF-8 JSON text")
    return cases


@pytest.mark.parametrize("command", ["evaluate", "train"])
def test_a_split_manifest_of_wrong_types_is_an_error_message(small, manifest, tmp_path, command):
    runner = CliRunner()
    for name, (data, says) in _broken_manifests(manifest).items():
        path = tmp_path / f"{name}.json"
        path.write_bytes(data)
        if command == "evaluate":
            args = ["evaluate", "--method", "copy", "--splits", str(path), "--dataset", str(small["dataset"]),
                    "--out", str(tmp_path / "report"), "--renders", "0"]
        else:
            args = ["train", str(small["dataset"]), "--splits", str(path), "--preset", "tiny", "--out",
                    str(tmp_path / "run"), "--steps", "1", "--quiet"]
        result = runner.invoke(cli, args)
        _no_traceback(result)
        assert f"Error: {path}: {says}" in result.output, (name, result.output)


# ---------------------------------------------------------------- 7. name embeddings

def test_retarget_with_a_builtin_encoder_embeds_missing_names_on_the_way(small, tmp_path):
    import shutil

    dataset = tmp_path / "ds"
    shutil.copytree(small["dataset"], dataset)
    assert not cache_path(dataset).exists()  # never embedded
    result = CliRunner().invoke(cli, ["retarget", "--checkpoint", str(small["checkpoint"]), "--motions",
                                      str(dataset), "--characters", "Robo", "--to", "Stretch", "--out",
                                      str(tmp_path / "results"), "--quiet"])
    assert result.exit_code == 0, result.output
    assert "embedded 44 joint names of" in result.output and "not embedded yet" in result.output
    assert "3 rows (3 retargeted, 0 errors)" in result.output
    names = open_dataset(dataset).character("Stretch").skeleton.names
    assert not NameEmbeddingCache(cache_path(dataset)).missing("builtin:v1", names)
    again = CliRunner().invoke(cli, ["retarget", "--checkpoint", str(small["checkpoint"]), "--motions",
                                     str(dataset), "--characters", "Robo", "--to", "Stretch", "--out",
                                     str(tmp_path / "results"), "--quiet"])
    assert again.exit_code == 0 and "embedded" not in again.output, again.output


def test_the_name_cache_has_the_permissions_of_every_other_dataset_file(small, tmp_path):
    import shutil

    dataset = tmp_path / "ds"
    shutil.copytree(small["dataset"], dataset)
    previous = os.umask(0o022)
    try:
        (dataset / "probe").write_text("a file like any other")
        result = CliRunner().invoke(cli, ["embed-names", str(dataset)])
        assert result.exit_code == 0, result.output
    finally:
        os.umask(previous)
    mode = stat.S_IMODE((dataset / CACHE_FILENAME).stat().st_mode)
    assert mode == stat.S_IMODE((dataset / "probe").stat().st_mode) == 0o644
    assert mode == stat.S_IMODE((dataset / "skeletons.parquet").stat().st_mode)


def test_two_processes_filling_the_name_cache_keep_each_others_names(tmp_path):
    script = ("import sys\nfrom pipeline.names import BuiltinNameEncoder, NameEmbeddingCache\n"
              "cache = NameEmbeddingCache(sys.argv[1])\n"
              "for i in range(12):\n    cache.fill(BuiltinNameEncoder(), [f'{sys.argv[2]}Joint{i}'])\n")
    path = tmp_path / CACHE_FILENAME
    procs = [subprocess.Popen([sys.executable, "-c", script, str(path), side], env=ENV) for side in ("Left", "Right")]
    assert [p.wait(timeout=300) for p in procs] == [0, 0]
    names = NameEmbeddingCache(path).names("builtin:v1")
    assert len(names) == 24 and pq.read_table(path).num_rows == 24


def test_processes_that_read_the_name_cache_exit_cleanly(tmp_path):
    # pyarrow's threaded read from a file object left pool work running after it returned;
    # a process exiting then aborted with SIGABRT about one time in four (CI saw it).
    path = tmp_path / CACHE_FILENAME
    NameEmbeddingCache(path).fill(BuiltinNameEncoder(), [f"Joint{i}" for i in range(8)])
    script = ("import sys\nfrom pipeline.names import NameEmbeddingCache\n"
              "for _ in range(12):\n    NameEmbeddingCache(sys.argv[1])\n")
    # pyarrow 26 itself aborts about 1 exit in 100 at interpreter shutdown: this script's reads
    # 0-3 of 200 processes over four runs, either memory pool; a bare pq.read_table of an in-memory
    # buffer 1 of 300 (benchmarks/pyarrow_exit_aborts.py [--bare], 2026-12-18). No code of ours
    # prevents it; the bug this guards against aborted 1 exit in 4. 32 processes allow 2 aborts: the bug fails this 99.3% of the time, pyarrow's own rate
    # 0.4% of the time.
    codes = []
    for _ in range(8):
        procs = [subprocess.Popen([sys.executable, "-c", script, str(path)], env=ENV,
                                  stderr=subprocess.PIPE) for _ in range(4)]
        codes += [(p.wait(timeout=300), p.stderr.read().decode()) for p in procs]
    aborted = [c for c in codes if c[0] != 0]
    assert len(aborted) <= 2, aborted
