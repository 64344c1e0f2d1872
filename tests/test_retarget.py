"""Mass retargeting (palum.retarget.library), targets (pipeline.store.targets) and BVH export (pipeline.store.export)
on generated fixtures: a tiny random-weight checkpoint, two characters, a few short clips."""

from __future__ import annotations

import dataclasses
import re

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner

import palum.retarget.library as retarget_module
from cli.export_bvh import export_bvh_command
from cli.retarget import retarget_command
from palum.model.checkpoint import save_checkpoint
from palum.model.config import PalumConfig
from palum.model.network import PalumModel
from palum.retarget.plan import ClipItem, RetargetError, RetargetTask, longest_first
from palum.retarget.worker import clear_model_cache
from pipeline.store.results import read_results, result_arrays
from palum.retarget.library import retarget_library
from pipeline.bvh.read import read_bvh
from pipeline.bvh.write import write_bvh
from pipeline.store.dataset import open_dataset
from pipeline.store.export import export_results
from pipeline.store.ingest import ingest
from pipeline.names import embed_dataset_names
from pipeline.rig.policy import load_policy
from pipeline.store.shards import atomic_write_table
from pipeline.rig.skeleton import motion_positions, rest_motion
from pipeline.rig.synthetic import BUILTIN_CLIPS, humanoid_skeleton, procedural_motion, write_example_library
from pipeline.store.targets import TargetError, resolve_targets

KEY = ("source_character", "clip", "target")
SCALARS = ("method", "checkpoint_id", "status", "error", "frames", "joints", "fps", "frame_time")
ARRAYS = ("root_position", "rotation_6d", "positions")


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    """Dataset (Robo: Walk, Wave Walk, Short; Stretch: Walk, Wave Walk), a tiny checkpoint, a T-pose BVH."""
    root = tmp_path_factory.mktemp("retarget")
    library = root / "library"
    # 140 frames at 60 fps -> 70 at 30 fps: two 64-frame windows with a blended seam.
    write_example_library(library, frames=140, clips={k: BUILTIN_CLIPS[k] for k in ("Walk", "Wave Walk")})
    robo = read_bvh(library / "Robo" / "Walk.bvh")[0]
    write_bvh(library / "Robo" / "Short.bvh", robo, procedural_motion(robo, frames=8, seed=3))  # 4 frames at 30 fps
    dataset = root / "dataset"
    summary = ingest([library], dataset, load_policy("mixamo"))
    assert summary.rejects_written == 0
    embed_dataset_names(dataset, "builtin")

    torch.manual_seed(0)
    model = PalumModel(PalumConfig.preset("tiny", name_emb_dim=64))
    checkpoint = root / "checkpoint.pt"
    save_checkpoint(checkpoint, model, None, 0, {"name_encoder_id": "builtin:v1", "name_encoder_dim": 64}, {})

    tpose_dir = root / "rigs"
    tpose_dir.mkdir()
    mini = humanoid_skeleton(scale=0.8, limb_scale=1.1, fingers=True, accessories=True)
    write_bvh(tpose_dir / "Mini.bvh", mini, rest_motion(mini, 1))
    return {"root": root, "dataset": dataset, "checkpoint": checkpoint, "tpose": tpose_dir / "Mini.bvh",
            "tpose_dir": tpose_dir}


@pytest.fixture(scope="module")
def serial_run(fixture):
    """The reference: palum, in this process, onto a dataset character and a T-pose BVH target."""
    clear_model_cache()
    out = fixture["root"] / "serial"
    summary = retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out,
                               checkpoint=fixture["checkpoint"], batch_clips=2)
    return {"out": out, "summary": summary, "model_loads": retarget_module.MODEL_LOADS,
            "rows": read_results(out)}


class Killed(Exception):
    """Stands in for SIGKILL in the middle of a run."""


def assert_same_rows(a: list[dict], b: list[dict], atol: float = 1e-6) -> None:
    assert [tuple(r[k] for k in KEY) for r in a] == [tuple(r[k] for k in KEY) for r in b]
    for ra, rb in zip(a, b):
        assert {k: ra[k] for k in SCALARS} == {k: rb[k] for k in SCALARS}
        for k in ARRAYS:
            np.testing.assert_allclose(np.asarray(ra[k]), np.asarray(rb[k]), atol=atol, rtol=0, err_msg=k)


def test_serial_run_rows_and_model_loaded_once(fixture, serial_run):
    summary, rows = serial_run["summary"], serial_run["rows"]
    assert summary["parts"] == 3 and summary["parts_written"] == 3  # 5 clips, 2 per task
    assert serial_run["model_loads"] == 1  # one load for three tasks (and the driver's meta read)
    assert summary["rows"] == len(rows) == 5 * 2 and summary["errors"] == 0
    keys = [tuple(r[k] for k in KEY) for r in rows]
    assert len(set(keys)) == len(keys)
    assert keys[0] == ("Robo", "Short", "Stretch") and keys[1] == ("Robo", "Short", "Mini")
    ds = open_dataset(fixture["dataset"])
    for row in rows:
        assert row["status"] == "ok" and row["method"] == "palum" and len(row["checkpoint_id"]) == 16
        clip = ds.load_clip(row["source_character"], row["clip"])
        assert row["frames"] == clip.frames and row["frame_time"] == clip.frame_time  # any length, 4 or 70
        root, rot, pos = result_arrays(row)
        assert rot.shape == (clip.frames, 22, 6) and np.isfinite(pos).all()
        np.testing.assert_allclose(pos[:, 0], root, atol=1e-5)
    assert {r["frames"] for r in rows} == {4, 70}
    # targets.parquet: SKELETON_SCHEMA rows; the T-pose target went through the mixamo policy.
    targets = {r["character"]: r for r in pq.read_table(serial_run["out"] / "targets.parquet").to_pylist()}
    assert sorted(targets) == ["Mini", "Stretch"]
    assert len(targets["Mini"]["joint_names"]) == 22 and len(targets["Mini"]["original_names"]) == 28
    assert targets["Mini"]["root_height"] == pytest.approx(0.8 * ds.character("Robo").root_height / 1.0, rel=0.2)
    manifest = __import__("json").loads((serial_run["out"] / "manifest.json").read_text())
    assert manifest["complete"] and manifest["counts"]["rows"] == 10 and manifest["checkpoint_id"] == summary["checkpoint_id"]


def test_two_dask_workers_equal_one_and_load_the_model_once_each(fixture, serial_run):
    out = fixture["root"] / "parallel"
    summary = retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out,
                               checkpoint=fixture["checkpoint"], batch_clips=2, workers=2)
    assert_same_rows(serial_run["rows"], read_results(out))
    assert sum(summary["tasks_per_worker"].values()) == 3  # three tasks on two processes
    assert summary["model_loads"] and all(n == 1 for n in summary["model_loads"].values())
    assert set(summary["model_loads"]) == set(summary["tasks_per_worker"])


def test_workers_are_handed_the_longest_tasks_first():
    """A run on workers hands its tasks out by output frames (frames x targets), largest first, so
    it does not end on one worker's long task while the other waits; ties keep the plan order."""
    def task(index, frames, targets):
        return RetargetTask(index=index, part=f"part{index}", results="", dataset="", method="copy",
                            checkpoint=None, checkpoint_id="", encoder_id=None, device="cpu",
                            clips=[ClipItem("A", f"clip{index}", "shard", ["T"] * targets, frames)],
                            targets={}, target_name_emb={})

    tasks = [task(0, 10, 1), task(1, 50, 2), task(2, 100, 1), task(3, 50, 2), task(4, 40, 3)]
    assert [t.index for t in longest_first(tasks)] == [4, 1, 2, 3, 0]


def test_killed_run_resumes_to_the_clean_result(fixture, serial_run, monkeypatch):
    out = fixture["root"] / "killed"
    real_write = retarget_module.write_part
    calls = []

    def write_then_die(path, rows):
        if calls:
            raise Killed("killed after the first part")
        calls.append(path)
        return real_write(path, rows)

    monkeypatch.setattr(retarget_module, "write_part", write_then_die)
    with pytest.raises(Killed):
        retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out,
                         checkpoint=fixture["checkpoint"], batch_clips=2)
    assert len(list((out / "parts").glob("part-*.parquet"))) == 1
    (out / "parts" / ".part-leftover.parquet.0.tmp").write_bytes(b"half written")
    monkeypatch.setattr(retarget_module, "write_part", real_write)

    summary = retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out,
                               checkpoint=fixture["checkpoint"], batch_clips=2)
    assert summary["parts_skipped"] == 1 and summary["parts_written"] == 2
    assert not list((out / "parts").glob(".*.tmp"))
    assert_same_rows(serial_run["rows"], read_results(out))
    # Everything there: a third run writes nothing.
    again = retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out,
                             checkpoint=fixture["checkpoint"], batch_clips=2)
    assert again["parts_written"] == 0 and again["rows"] == 10
    # Another plan into the same folder is refused rather than mixed in.
    with pytest.raises(RetargetError, match="another run"):
        retarget_library(fixture["dataset"], ["Robo"], out, checkpoint=fixture["checkpoint"], batch_clips=2)


def test_export_reads_back_to_the_same_positions_on_the_full_rig(fixture, serial_run):
    out = fixture["root"] / "bvh"
    paths = export_results(serial_run["out"], out)
    assert len(paths) == 10
    targets = {r["character"]: r for r in pq.read_table(serial_run["out"] / "targets.parquet").to_pylist()}
    for row in serial_run["rows"]:
        path = out / row["target"] / f"{row['source_character']}__{row['clip']}.bvh"
        assert path in paths
        target = targets[row["target"]]
        skeleton, motion = read_bvh(path)
        assert skeleton.names == target["original_names"]  # every joint, original names (mixamorig: kept)
        assert [" ".join(c) for c in skeleton.channels] == target["original_channels"]
        assert motion.num_frames == row["frames"] and motion.frame_time == pytest.approx(row["frame_time"])
        kept = np.array(target["kept_index"])
        positions = motion_positions(skeleton, motion)[:, kept]
        error = np.abs(positions - result_arrays(row)[2]).max()
        assert error < 1e-4 * target["height"], (path, error)
        removed = sorted(set(range(skeleton.num_joints)) - set(kept))
        assert removed and np.allclose(motion.rotations[:, removed], np.eye(3), atol=1e-6)  # at rest
        text = path.read_text()
        assert "nan" not in text.lower() and "\tOFFSET" in text
    mini = read_bvh(out / "Mini" / "Robo__Walk.bvh")[0]
    assert "LeftHandIndex1" in mini.names and "Hat" in mini.names


def test_targets_from_bvh_files_and_folders(fixture):
    ds = open_dataset(fixture["dataset"])
    rigs = resolve_targets(["Robo", fixture["tpose_dir"]], ds)
    assert [r.name for r in rigs] == ["Robo", "Mini"]
    mini = rigs[1]
    assert mini.skeleton.names == ds.character("Robo").skeleton.names
    assert mini.original.num_joints == 28 and len(mini.kept_index) == 22
    assert mini.height == pytest.approx(0.8 * ds.character("Robo").height, rel=0.1)
    with pytest.raises(TargetError, match="Robo, Stretch"):
        resolve_targets(["Nobody"], ds)
    with pytest.raises(TargetError, match="two targets"):
        resolve_targets([fixture["tpose"], fixture["tpose_dir"]], ds)


def _broken_copy(fixture, root: Path) -> Path:
    """A copy of the dataset where Robo/Walk's rotations hold NaN and Stretch's names have no embeddings."""
    broken = root / "broken"
    shutil.copytree(fixture["dataset"], broken)
    for shard in (broken / "clips").glob("part-*.parquet"):
        table = pq.read_table(shard)
        rows = table.to_pylist()
        for row in rows:
            if (row["character"], row["clip"]) == ("Robo", "Walk"):
                values = np.asarray(row["rotation_6d"], dtype=np.float32)
                values[500] = np.nan
                row["rotation_6d"] = values
        atomic_write_table(shard, pa.Table.from_pylist(rows, schema=table.schema))
    names = pq.read_table(broken / "name_embeddings.parquet")
    keep = [not n.startswith("mixamorig:") for n in names.column("raw_name").to_pylist()]
    pq.write_table(names.filter(pa.array(keep)), broken / "name_embeddings.parquet")
    return broken


def test_broken_clips_become_error_rows(fixture, tmp_path, monkeypatch):
    broken = _broken_copy(fixture, tmp_path)
    # Names the run cannot embed on the way (an encoder not at hand, e.g. a local T5 without
    # --encoder) become error rows; the built-in encoder's are embedded (tests/test_defects.py).
    monkeypatch.setattr(retarget_module, "embed_source_names", lambda *args: 0)
    summary = retarget_library(broken, ["Robo"], tmp_path / "out", checkpoint=fixture["checkpoint"])
    rows = {(r["source_character"], r["clip"]): r for r in read_results(tmp_path / "out")}
    assert len(rows) == 5 and summary["errors"] == 3 and summary["ok"] == 2
    walk = rows[("Robo", "Walk")]
    assert walk["status"] == "error" and "NaN" in walk["error"] and walk["frames"] == 0
    assert walk["root_position"] == [] and walk["rotation_6d"] == [] and walk["positions"] == []
    assert "embedding" in rows[("Stretch", "Walk")]["error"]
    assert rows[("Robo", "Short")]["status"] == "ok" and rows[("Robo", "Wave Walk")]["status"] == "ok"
    skipped: list = []
    assert len(export_results(tmp_path / "out", tmp_path / "bvh", skipped=skipped)) == 2
    assert len(skipped) == 3 and any("NaN" in s["reason"] for s in skipped)

    # Through the CLI: exit status 3 and the reason on stderr.
    result = CliRunner().invoke(retarget_command, ["--motions", str(broken), "--to", "Robo", "--method", "copy",
                                                   "--out", str(tmp_path / "copy"), "--quiet"])
    assert result.exit_code == 3, result.output
    assert "Robo/Walk -> Robo" in result.output and "NaN" in result.output


def test_copy_on_identical_skeletons_returns_the_source_motion(fixture, tmp_path):
    summary = retarget_library(fixture["dataset"], ["Robo"], tmp_path / "copy", method="copy", characters=["Robo"])
    assert summary["checkpoint_id"] == "copy" and summary["rows"] == 3 and summary["errors"] == 0
    ds = open_dataset(fixture["dataset"])
    for row in read_results(tmp_path / "copy"):
        assert row["method"] == "copy" and row["checkpoint_id"] == "copy"
        clip = ds.load_clip("Robo", row["clip"])
        root, rot, pos = result_arrays(row)
        assert np.array_equal(rot, clip.rotation_6d) and np.array_equal(root, clip.root_position)
        np.testing.assert_allclose(pos, clip.positions, atol=1e-3)
    with pytest.raises(RetargetError, match="no clips selected"):
        retarget_library(fixture["dataset"], ["Robo"], tmp_path / "none", method="copy", clips_glob="Nope*")


def test_pairs_select_exact_rows(fixture, tmp_path):
    pairs = [("Stretch", "Walk", "Robo"), ("Robo", "Walk", "Stretch"), ("Stretch", "Walk", "Robo")]
    summary = retarget_library(fixture["dataset"], ["Robo", "Stretch"], tmp_path / "pairs", method="copy",
                               pairs=pairs)
    rows = read_results(tmp_path / "pairs")
    assert summary["rows"] == 2
    assert [tuple(r[k] for k in KEY) for r in rows] == [("Stretch", "Walk", "Robo"), ("Robo", "Walk", "Stretch")]


def test_progress_moves_with_the_output_frames(fixture, tmp_path):
    """The progress state counts work as output frames (a clip's frames x its targets), so a bar's
    ETA holds when long tasks go first; clips and tasks are counted too, and all end at their totals."""
    ds = open_dataset(fixture["dataset"])
    table = ds.clip_table()
    frames = dict(zip(table["clip"][table["character"] == "Robo"], table["frames"][table["character"] == "Robo"]))
    states = []
    summary = retarget_library(fixture["dataset"], ["Robo", "Stretch"], tmp_path / "copy", method="copy",
                               characters=["Robo"], batch_clips=2,
                               progress=lambda report, state: states.append((report, dataclasses.replace(state))))
    assert states[0][0] is None and states[0][1].work_done == 0
    last = states[-1][1]
    assert last.work_total == last.work_done == 2 * sum(frames.values())  # two targets
    assert last.clips_done == last.clips_total == len(frames) and last.tasks_done == last.tasks_total
    done = [state.work_done for _, state in states]
    assert done == sorted(done) and len(set(done)) == len(done)  # every task moves it
    for (report, state), (_, before) in zip(states[1:], states):
        assert state.work_done - before.work_done == report.frames  # all rows ok: the frames it wrote
    assert summary["errors"] == 0
    result = CliRunner().invoke(retarget_command, ["--motions", str(fixture["dataset"]), "--to", "Robo",
                                                   "--method", "copy", "--out", str(tmp_path / "cli")])
    assert result.exit_code == 0, result.output
    clips = int(re.search(r"for (\d+) clips", result.output).group(1))
    assert "frame/s" in result.output and f"clips={clips}/{clips}" in result.output


def test_cli_retarget_and_export(fixture, tmp_path):
    runner = CliRunner()
    out = tmp_path / "results"
    result = runner.invoke(retarget_command, ["--motions", str(fixture["dataset"]), "--to", "Stretch",
                                              "--method", "copy", "--clips", "W*", "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    assert "4 rows (4 retargeted, 0 errors)" in result.output
    result = runner.invoke(export_bvh_command, [str(out), "--out", str(tmp_path / "bvh")])
    assert result.exit_code == 0, result.output
    assert "4 BVH files written" in result.output
    assert (tmp_path / "bvh" / "Stretch" / "Robo__Wave Walk.bvh").is_file()

    missing = tmp_path / "nowhere" / "checkpoint.pt"
    result = runner.invoke(retarget_command, ["--checkpoint", str(missing), "--motions", str(fixture["dataset"]),
                                              "--to", "Robo", "--out", str(tmp_path / "x")])
    assert result.exit_code == 1 and str(missing) in result.output and "no such checkpoint" in result.output

    result = runner.invoke(retarget_command, ["--checkpoint", str(fixture["checkpoint"]), "--motions",
                                              str(fixture["dataset"]), "--to", "Nobody", "--out", str(tmp_path / "y")])
    assert result.exit_code == 1 and "Nobody" in result.output and "Robo, Stretch" in result.output

    result = runner.invoke(retarget_command, ["--motions", str(fixture["dataset"]), "--to", "Robo",
                                              "--out", str(tmp_path / "z")])
    assert result.exit_code == 1 and "--checkpoint" in result.output

    result = runner.invoke(export_bvh_command, [str(tmp_path / "not-results"), "--out", str(tmp_path / "b2")])
    assert result.exit_code == 1 and "targets.parquet" in result.output


class _FakeT5:
    """Stands in for a T5 encoder when filling the dataset's name cache."""

    def __init__(self, encoder_id: str):
        from pipeline.names import BuiltinNameEncoder

        self.encoder_id, self.dim, self._builtin = encoder_id, 64, BuiltinNameEncoder()

    def encode(self, names):
        return self._builtin.encode(names)


@pytest.mark.parametrize("encoder_id, message", [
    ("t5:mydir@0123456789ab", "local T5 directory"),
    ("t5:no-such-model-anywhere", "cannot embed the target joint names"),
])
def test_t5_checkpoint_needs_its_encoder_for_new_target_names(fixture, tmp_path, encoder_id, message):
    from pipeline.names import NameEmbeddingCache, cache_path

    dataset = tmp_path / "dataset"
    shutil.copytree(fixture["dataset"], dataset)
    NameEmbeddingCache(cache_path(dataset)).fill(_FakeT5(encoder_id), open_dataset(dataset).character("Robo").joint_names)
    torch.manual_seed(0)
    checkpoint = tmp_path / "t5.pt"
    save_checkpoint(checkpoint, PalumModel(PalumConfig.preset("tiny", name_emb_dim=64)), None, 0,
                    {"name_encoder_id": encoder_id, "name_encoder_dim": 64}, {})
    # Names the cache has: no encoder needed.
    summary = retarget_library(dataset, ["Robo"], tmp_path / "ok", checkpoint=checkpoint, characters=["Robo"],
                               clips_glob="Short")
    assert summary["ok"] == 1
    # A rig with other joint names needs the T5 model itself: a clear error, not a crash.
    other = humanoid_skeleton(namespace="rig:")
    write_bvh(tmp_path / "Other.bvh", other, rest_motion(other, 1))
    with pytest.raises(RetargetError, match=message):
        retarget_library(dataset, [tmp_path / "Other.bvh"], tmp_path / "no", checkpoint=checkpoint,
                         characters=["Robo"], clips_glob="Short")


def test_foot_lock_bends_only_the_legs_and_is_part_of_the_plan(fixture, serial_run, tmp_path):
    """palum's default holds planted feet (palum.retarget.foot_lock): same roots, same upper body, other legs;
    an unlocked run is another plan (other part names), recorded in the manifest."""
    import json

    out = tmp_path / "unlocked"
    retarget_library(fixture["dataset"], ["Stretch", fixture["tpose"]], out, checkpoint=fixture["checkpoint"],
                     batch_clips=2, foot_lock=False)
    locked, unlocked = serial_run["rows"], read_results(out)
    assert [tuple(r[k] for k in KEY) for r in locked] == [tuple(r[k] for k in KEY) for r in unlocked]
    stretch = open_dataset(fixture["dataset"]).character("Stretch")
    legs = sorted(set(stretch.groups[1] + stretch.groups[2]) - {0})
    others = [j for j in range(len(stretch.skeleton.names)) if j not in legs]
    legs_moved = 0
    for a, b in zip(locked, unlocked):
        (root_a, rot_a, _), (root_b, rot_b, _) = result_arrays(a), result_arrays(b)
        np.testing.assert_array_equal(root_a, root_b)
        if a["target"] == "Stretch":
            np.testing.assert_array_equal(rot_a[:, others], rot_b[:, others])
            legs_moved += int(not np.array_equal(rot_a[:, legs], rot_b[:, legs]))
    assert legs_moved > 0
    manifests = [json.loads((folder / "manifest.json").read_text()) for folder in (serial_run["out"], out)]
    assert [m["foot_lock"] for m in manifests] == [True, False]
    assert not set(manifests[0]["parts"]) & set(manifests[1]["parts"])
    copy = retarget_library(fixture["dataset"], ["Stretch"], tmp_path / "copy", method="copy", characters=["Robo"])
    assert json.loads((tmp_path / "copy" / "manifest.json").read_text())["foot_lock"] is False and copy["errors"] == 0


def test_an_a_posed_target_gets_the_motion_of_its_t_pose(fixture, tmp_path):
    """palum re-poses an A-posed target onto the T-pose it came from for the model and back
    (palum.model.rest_pose): the same global positions as onto the T-pose file; --no-t-pose differs."""
    import json

    from pipeline.rig.repose_file import repose_bvh_file

    a_posed = tmp_path / "rigs" / "MiniA.bvh"
    a_posed.parent.mkdir()
    repose_bvh_file(fixture["tpose"], a_posed, a_pose=45.0)
    targets = [fixture["tpose"], a_posed]
    runs = {}
    for t_pose in (True, False):
        out = tmp_path / f"t-pose-{t_pose}"
        retarget_library(fixture["dataset"], targets, out, checkpoint=fixture["checkpoint"], characters=["Robo"],
                         t_pose=t_pose, foot_lock=False)
        rows = {(r["clip"], r["target"]): result_arrays(r)[2] for r in read_results(out)}
        runs[t_pose] = {clip: (rows[(clip, "Mini")], rows[(clip, "MiniA")]) for clip, _ in rows}
        assert json.loads((out / "manifest.json").read_text())["t_pose"] is t_pose
    for clip, (t_positions, a_positions) in runs[True].items():
        np.testing.assert_allclose(a_positions, t_positions, atol=1e-3, err_msg=clip)  # BVH units (cm)
    assert any(np.abs(a - t).max() > 0.1 for t, a in runs[False].values())


def test_role_names_bring_a_renamed_target_nearer_its_mixamo_original(fixture, tmp_path):
    """With --role-names (the default) a UE5-named copy of a target is read under Mixamo names for
    its role joints: its output is nearer the original's than with --raw-names."""
    from pipeline.rig.repose_file import repose_bvh_file

    renamed = tmp_path / "rigs" / "MiniUe5.bvh"
    renamed.parent.mkdir()
    repose_bvh_file(fixture["tpose"], renamed, rename="ue5")
    gaps = {}
    for use in (True, False):
        out = tmp_path / f"role-names-{use}"
        retarget_library(fixture["dataset"], [fixture["tpose"], renamed], out, checkpoint=fixture["checkpoint"],
                         characters=["Robo"], role_names=use, foot_lock=False)
        rows = {(r["clip"], r["target"]): result_arrays(r)[2] for r in read_results(out)}
        gaps[use] = max(np.abs(rows[(c, "MiniUe5")] - rows[(c, "Mini")]).max() for c, t in rows if t == "Mini")
    assert gaps[True] < gaps[False]
