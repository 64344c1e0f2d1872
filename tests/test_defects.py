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

import pipeline.shards
from cli.main import cli
from palum.config import PalumConfig
from palum.model import PalumModel
from palum.retarget import read_results
from palum.train import save_checkpoint
from pipeline.bvh import write_bvh
from pipeline.dataset import open_dataset
from pipeline.ingest import ingest
from pipeline.names import CACHE_FILENAME, NameEmbeddingCache, cache_path
from pipeline.policy import load_policy
from pipeline.synthetic import BUILTIN_CHARACTERS, humanoid_skeleton, procedural_motion, write_example_library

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


# ---------------------------------------------------------------- 6. split manifests of wrong types

@pytest.fixture(scope="module")
def manifest(small):
    from pipeline.synthetic import write_example_splits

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
