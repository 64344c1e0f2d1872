"""Tests of palum/evaluate/run.py, palum/evaluate/render.py and the evaluate / render commands, on generated fixtures."""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image

from cli.evaluate import evaluate_command
from cli.render import render_command
from palum.evaluate.report import COLUMNS, format_value
from palum.evaluate.options import EvalOptions
from palum.evaluate.run import (
    EvaluationError, aggregate_cells, aggregate_character_pairs, count_table, error_table, evaluate, limit_pairs,
    manifest_pairs, resolve_dataset, run_retarget, score_results, write_report,
)
from palum.evaluate.metrics import clip_error, end_effector_joints, foot_contacts, foot_joints, foot_sliding
from pipeline.store.results import write_result_rows
from palum.evaluate.render import Panel, RenderError, character_panel, joint_group_ids, parse_address, render_panels
from pipeline.store.dataset import open_dataset
from pipeline.store.ingest import ingest
from pipeline.rig.policy import load_policy
from pipeline.splits import KINDS, build_split_manifest, parse_split_spec, read_split_inputs, write_manifest
from pipeline.rig.synthetic import write_example_library

CHARACTERS = {
    "Robo": dict(scale=1.0, limb_scale=1.0, namespace="", fingers=True, accessories=True),
    # Same topology and offsets as Robo after the policy (other namespace, no fingers / accessories).
    "Twin": dict(scale=1.0, limb_scale=1.0, namespace="mixamorig:", fingers=False, accessories=False),
    "Stretch": dict(scale=1.15, limb_scale=1.25, namespace="mixamorig:", fingers=True, accessories=False),
}
CLIPS = {"Walk": dict(speed=1.0, turn=0.0), "Turn Walk": dict(speed=0.8, turn=25.0),
         "Wave Walk": dict(speed=0.6, turn=-15.0, wave=1.0)}


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A dataset of Robo, Twin, Stretch and their SAN `_m` variants, 3 clips of 30 frames, plus a clip
    "Jog" whose frame count differs for Twin (excluded pairs), and its split manifest."""
    root = tmp_path_factory.mktemp("eval")
    lib = write_example_library(root / "lib", frames=60, characters=CHARACTERS, clips=CLIPS)
    jog = {"Jog": dict(speed=1.4, turn=5.0)}
    write_example_library(root / "lib2", frames=60, characters={k: CHARACTERS[k] for k in ("Robo", "Stretch")},
                          clips=jog)
    write_example_library(root / "lib3", frames=80, characters={"Twin": CHARACTERS["Twin"]}, clips=jog)
    dataset = root / "ds"
    ingest([lib, root / "lib2", root / "lib3"], dataset, load_policy("mixamo"), split="san")
    clips, topology, dataset_id = read_split_inputs(dataset)
    spec = parse_split_spec({"train_characters": ["Robo", "Robo_m", "Stretch"],
                             "test_characters": ["Twin", "Twin_m", "Stretch_m"],
                             "unseen_motions": {"clips": ["Wave Walk"]}})
    manifest = build_split_manifest(clips, topology, spec, dataset_id)
    write_manifest(manifest, root / "splits.json")
    return {"root": root, "dataset": dataset, "ds": open_dataset(dataset), "manifest": manifest,
            "splits": root / "splits.json"}


def _gt_rows(world, pairs, method="palum", transform=None, **extra):
    """Results rows whose prediction is the target's ground truth (optionally transformed)."""
    ds = world["ds"]
    rows = []
    for src, clip, tgt in pairs[["source_character", "clip", "target_character"]].itertuples(index=False):
        gt = ds.load_clip(tgt, clip)
        positions = gt.positions.astype(np.float64)
        if transform is not None:
            positions = transform(positions, ds.character(tgt))
        rows.append({"source_character": src, "clip": clip, "target": tgt, "method": method,
                     "checkpoint_id": "test", "frames": gt.frames, "joints": positions.shape[1], "fps": gt.fps,
                     "frame_time": gt.frame_time, "root_position": positions[:, 0], "rotation_6d": gt.rotation_6d,
                     "positions": positions, **extra})
    return rows


@pytest.fixture(scope="module")
def copy_run(world):
    """One real `evaluate --method copy` run on every manifest pair (shared by the report tests)."""
    out = world["root"] / "report-copy"
    report = evaluate(world["splits"], out, dataset=world["dataset"], method="copy", renders=2, render_frames=12)
    return report


# ---------------------------------------------------------------------------- the metric


def test_clip_error_formula():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(5, 4, 3))
    assert clip_error(gt, gt, 2.0) == 0.0
    pred = gt.copy()
    pred[..., 0] += 0.1 * 2.0
    assert clip_error(pred, gt, 2.0) == pytest.approx(0.01 / 3, rel=1e-12)
    pred = gt + rng.normal(size=gt.shape)
    assert clip_error(pred, gt, 3.0) == pytest.approx(np.mean(((pred - gt) / 3.0) ** 2))
    assert clip_error(pred, gt, 3.0, joints=[1]) == pytest.approx(np.mean(((pred - gt)[:, 1] / 3.0) ** 2))


def test_prediction_equal_to_ground_truth_scores_exactly_zero(world, tmp_path):
    pairs = manifest_pairs(world["manifest"])
    write_result_rows(tmp_path / "res", _gt_rows(world, pairs))
    scores = score_results(tmp_path / "res", world["ds"], world["manifest"])
    assert len(scores) == len(pairs) and (scores["status"] == "ok").all()
    assert (scores["error"] == 0).all() and (scores["end_effector_error"] == 0).all()
    assert set(scores["method"]) == {"palum"}
    # A perfect prediction slides exactly as much as the ground truth.
    both = scores.dropna(subset=["foot_sliding"])
    assert len(both) and np.allclose(both["foot_sliding"], both["gt_foot_sliding"])
    table = error_table(aggregate_cells(aggregate_character_pairs(scores)))
    assert (table.to_numpy() == 0).all()


def test_known_offset_gives_known_error(world, tmp_path):
    pairs = manifest_pairs(world["manifest"]).head(12)

    def shift(positions, info):
        out = positions.copy()
        out[..., 0] += 0.1 * info.height
        return out

    write_result_rows(tmp_path / "res", _gt_rows(world, pairs, transform=shift))
    scores = score_results(tmp_path / "res", world["ds"], world["manifest"], pairs=pairs)
    assert (scores["status"] == "ok").all()
    np.testing.assert_allclose(scores["error"], 0.01 / 3, rtol=1e-4)
    np.testing.assert_allclose(scores["end_effector_error"], 0.01 / 3, rtol=1e-4)
    # A constant shift does not move the feet: no extra sliding.
    ok = scores.dropna(subset=["foot_sliding"])
    np.testing.assert_allclose(ok["foot_sliding"], ok["gt_foot_sliding"], atol=1e-4)


def test_copy_baseline_is_zero_on_identical_skeletons(world, tmp_path):
    ds = world["ds"]
    assert ds.character("Robo").topology == ds.character("Twin").topology
    pairs = pd.DataFrame([
        ("sc+sm", "intra", "Robo", "Walk", "Robo"),        # the same character
        ("uc+sm", "intra", "Robo", "Walk", "Twin"),        # same topology, same offsets, other names' namespace
        ("uc+sm", "intra", "Robo_m", "Turn Walk", "Twin_m"),
        ("sc+sm", "intra", "Robo", "Walk", "Stretch"),     # other proportions: not zero
    ], columns=["scenario", "kind", "source_character", "clip", "target_character"])
    run_retarget("copy", world["dataset"], tmp_path / "res", pairs, checkpoint=None)
    scores = score_results(tmp_path / "res", ds, world["manifest"], pairs=pairs)
    assert (scores["status"] == "ok").all() and set(scores["method"]) == {"copy"}
    assert (scores["error"].iloc[:3] < 1e-10).all()
    assert scores["error"].iloc[3] > 1e-6


def test_failed_missing_and_mismatched_rows_are_reported_not_averaged(world, tmp_path):
    pairs = manifest_pairs(world["manifest"]).head(4)
    rows = _gt_rows(world, pairs.iloc[:2])
    rows[1]["positions"] = rows[1]["positions"][:-1]          # one frame short
    rows[1]["frames"] -= 1
    failed = dict(_gt_rows(world, pairs.iloc[2:3])[0], status="error", error="inference failed: boom",
                  frames=0, positions=None, root_position=None, rotation_6d=None)
    write_result_rows(tmp_path / "res", rows + [failed])
    scores = score_results(tmp_path / "res", world["ds"], world["manifest"], pairs=pairs)
    assert list(scores["status"]) == ["ok", "error", "error", "missing"]
    assert "frame counts differ" in scores["reason"][1]
    assert "boom" in scores["reason"][2]
    assert "no results row" in scores["reason"][3]
    assert scores["error"][0] == 0 and scores["error"][1:].isna().all()
    cp = aggregate_character_pairs(scores)
    assert cp["clips"].sum() == 1


def test_rerun_rows_last_ok_wins(world, tmp_path):
    pairs = manifest_pairs(world["manifest"]).head(1)
    bad = dict(_gt_rows(world, pairs)[0], status="error", error="first try", positions=None)
    write_result_rows(tmp_path / "res", [bad], name="part-a.parquet")
    write_result_rows(tmp_path / "res", _gt_rows(world, pairs), name="part-b.parquet")
    scores = score_results(tmp_path / "res", world["ds"], world["manifest"], pairs=pairs)
    assert scores["status"][0] == "ok" and scores["error"][0] == 0


# ---------------------------------------------------------------------------- averaging and the table


def _scores(rows):
    frame = pd.DataFrame(rows, columns=["method", "scenario", "kind", "source_character", "target_character",
                                        "clip", "error"])
    frame["status"] = "ok"
    return frame


def test_averaging_order_clip_then_character_pair_then_pairs():
    scores = _scores([
        ("palum", "sc+sm", "intra", "A", "B", "c1", 1.0),
        ("palum", "sc+sm", "intra", "A", "B", "c2", 3.0),   # A->B: mean of its clips = 2
        ("palum", "sc+sm", "intra", "C", "B", "c1", 8.0),   # C->B: 8
        ("palum", "sc+um", "intra", "A", "B", "c3", 4.0),   # another cell: not mixed in
        ("palum", "sc+sm", "cross", "A", "D", "c1", 6.0),
    ])
    cp = aggregate_character_pairs(scores)
    ab = cp[(cp.scenario == "sc+sm") & (cp.source_character == "A") & (cp.target_character == "B")]
    assert ab["error"].item() == 2.0 and ab["clips"].item() == 2
    cells = aggregate_cells(cp)
    cell = cells[(cells.scenario == "sc+sm") & (cells.kind == "intra")]
    assert cell["error"].item() == 5.0          # (2 + 8) / 2, not the clip mean 4
    assert cell["character_pairs"].item() == 2 and cell["clips"].item() == 3
    table = error_table(cells)
    assert table.loc["palum", ("intra", "sc+sm")] == 5.0
    assert table.loc["palum", ("intra", "sc+um")] == 4.0
    assert np.isnan(table.loc["palum", ("intra", "uc+sm")])
    assert table.loc["palum", ("intra", "mean")] == 4.5          # mean of the non-empty cells
    assert table.loc["palum", ("cross", "mean")] == 6.0
    counts = count_table(cells)
    assert counts.loc["palum", ("intra", "sc+sm")] == 2 and counts.loc["palum", ("intra", "mean")] == 2


def test_table_layout_and_empty_cells_are_nan(tmp_path):
    scores = _scores([("copy", "uc+um", "cross", "A", "D", "c1", 0.5),
                      ("palum", "sc+sm", "intra", "A", "B", "c1", 0.25)])
    table = error_table(aggregate_cells(aggregate_character_pairs(scores)))
    assert list(table.index) == ["palum", "copy"]
    assert list(table.columns) == [(k, c) for k in ("intra", "cross")
                                   for c in ("sc+sm", "sc+um", "uc+sm", "uc+um", "mean")]
    assert np.isnan(table.loc["copy", ("intra", "mean")])        # every intra cell empty: NaN, not 0
    assert int(np.isnan(table.to_numpy()).sum()) == 20 - 4
    assert format_value(float("nan")) == "–" and format_value(0.00214) == "0.00214"
    report = write_report(tmp_path / "r", scores)
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| palum | 0.25000 | – | – | – | 0.25000 (1/4) |" in md
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["table"]["copy"]["intra"]["sc+sm"] is None
    assert metrics["table"]["copy"]["cross"]["uc+um"] == 0.5
    assert report.table.equals(table)


def test_limit_pairs_stratified_over_cells_and_characters(world):
    pairs = manifest_pairs(world["manifest"])
    cells = pairs.groupby(["scenario", "kind"]).ngroups
    picked = limit_pairs(pairs, cells)
    assert len(picked) == cells and picked.groupby(["scenario", "kind"]).ngroups == cells
    assert limit_pairs(pairs, None).equals(pairs)
    # enough pairs per cell for its sources + targets: every character of every cell is taken
    per_cell = pairs.groupby(["scenario", "kind"])
    need = int((per_cell["source_character"].nunique() + per_cell["target_character"].nunique()).max())
    picked = limit_pairs(pairs, min(need * cells, len(pairs) - 1))
    for role in ("source_character", "target_character"):
        assert picked.groupby(["scenario", "kind"])[role].agg(set).equals(per_cell[role].agg(set))


def test_a_full_run_scores_every_pair_in_manifest_order(copy_run, world):
    """No --limit-pairs: the pairs, their order and the inputs are what they were before sampling existed."""
    pairs = manifest_pairs(world["manifest"])
    scored = copy_run.scores[["scenario", "kind", "source_character", "clip", "target_character"]]
    assert scored.reset_index(drop=True).equals(pairs)
    assert "pair_sampling" not in copy_run.metrics["inputs"] and copy_run.metrics["inputs"]["limit_pairs"] is None
    assert not [n for n in copy_run.metrics["notes"] if "--limit-pairs" in n]
    assert copy_run.metrics["scored_pairs"]["copy"]["intra"]["mean"] == copy_run.metrics["evaluated_pairs"]["copy"] - \
        copy_run.metrics["scored_pairs"]["copy"]["cross"]["mean"]


# ---------------------------------------------------------------------------- secondary metrics


def test_end_effectors_and_feet_of_a_mixamo_rig(world):
    for name in ("Robo", "Robo_m"):
        info = world["ds"].character(name)
        stripped = info.skeleton.stripped_names
        ee = {stripped[j] for j in end_effector_joints(info.skeleton.parents, info.groups)}
        # The _m variant keeps the end joints (HeadTop_End, *Toe_End) as joints: they are the leaves.
        head, toe = ("HeadTop_End", "Toe_End") if "HeadTop_End" in stripped else ("Head", "ToeBase")
        assert ee == {"LeftHand", "RightHand", f"Left{toe}", f"Right{toe}", head}
        feet = {stripped[j] for j in foot_joints(info.skeleton.names, info.skeleton.parents, info.groups)}
        assert {"LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"} <= feet
        assert feet <= {"LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase", "LeftToe_End", "RightToe_End"}


def test_foot_sliding_measures_predicted_speed_on_ground_truth_contacts():
    fps, height = 30.0, 2.0
    frames = 20
    gt = np.zeros((frames, 2, 3))
    gt[:, 1, 1] = 1.0                          # joint 1 stays high: never in contact
    gt[10:, 0, 1] = np.linspace(0, 1, 10)      # joint 0 planted for frames 0..9, then lifts
    contact = foot_contacts(gt, [0, 1], fps, height, EvalOptions(contact_height=0.02, contact_speed=0.15))
    # joint 1 is always at its own lowest height and static: it counts as contact too.
    assert contact[:9, 0].all() and not contact[11:, 0].any() and contact[:, 1].all()
    pred = gt.copy()
    speed = 0.5 * height                       # 0.5 heights per second, horizontally
    pred[:, 0, 0] = np.arange(frames) * speed / fps
    slide, gt_slide, n = foot_sliding(pred, gt, [0], fps, height)
    assert gt_slide == 0 and n == int(contact[:, 0].sum())
    assert slide == pytest.approx(0.5)
    nothing, _, zero = foot_sliding(pred, gt + np.arange(frames)[:, None, None], [0], fps, height)
    assert np.isnan(nothing) and zero == 0     # moving foot: no contact, NaN (not 0)


# ---------------------------------------------------------------------------- evaluate end to end


def test_copy_evaluation_writes_every_output(copy_run, world):
    out = copy_run.out
    for name in ("report.md", "table.png", "pairs.parquet", "character_pairs.parquet", "metrics.json",
                 "worst-1.gif", "best-1.gif"):
        assert (out / name).is_file(), name
    assert (out / "results-copy" / "parts").is_dir()
    pairs = pq.read_table(out / "pairs.parquet").to_pandas()
    assert len(pairs) == len(manifest_pairs(world["manifest"])) and (pairs["status"] == "ok").all()
    cp = pq.read_table(out / "character_pairs.parquet").to_pandas()
    assert {"clips", "error", "end_effector_error", "foot_sliding"} <= set(cp.columns)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["methods"] == ["copy"]
    assert metrics["excluded_pairs"] == len(world["manifest"]["excluded"]) > 0
    for k in KINDS:
        for c in COLUMNS:
            assert metrics["table"]["copy"][k][c] >= 0
    md = (out / "report.md").read_text()
    assert "| PALUM (paper, Table 1) | 0.00214 | 0.00343 | 0.00341 | 0.00188 | 0.00272 | 0.00225 | 0.00755 " \
           "| 0.00492 | 0.00795 | 0.00567 |" in md
    assert f"or a character and its own split variant): {metrics['excluded_pairs']}" in md
    assert "[worst-1.gif](worst-1.gif)" in md and "Foot sliding" in md and "Worst clips" in md
    with Image.open(out / "worst-1.gif") as im:
        assert im.n_frames == 12 and im.size[0] == 3 * 300    # source, copy, ground truth


def test_evaluate_both_with_a_stand_in_model(world, tmp_path):
    """--method both: the palum results come from a stand-in retargeter (ground truth + offset)."""
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"not really a checkpoint")

    def fake(method, dataset, out, pairs, *, checkpoint, workers=1, **kwargs):
        if method == "copy":
            return run_retarget(method, dataset, out, pairs, checkpoint=None, workers=workers)
        from palum.model.checkpoint import checkpoint_id

        def shift(p, info):
            return p + np.array([0.1 * info.height, 0, 0])
        write_result_rows(out, _gt_rows(world, pairs, transform=shift, checkpoint_id=checkpoint_id(checkpoint)))

    report = evaluate(world["splits"], tmp_path / "both", dataset=world["dataset"], checkpoint=ckpt, method="both",
                      limit=3, renders=0, retarget=fake)
    assert list(report.table.index) == ["palum", "copy"]
    palum = report.table.loc["palum"]
    np.testing.assert_allclose(palum[~palum.isna()], 0.01 / 3, rtol=1e-4)
    assert report.table.isna().any().any()                     # 3 pairs leave cells empty
    md = (tmp_path / "both" / "report.md").read_text()
    assert "–" in md and "| palum |" in md and "| copy |" in md
    assert report.metrics["inputs"]["checkpoint_id"] and not list((tmp_path / "both").glob("*.gif"))


def test_dataset_defaults_to_the_manifest_record_and_errors_name_files(world, tmp_path):
    manifest = dict(world["manifest"])
    with pytest.raises(EvaluationError, match="--dataset"):
        resolve_dataset(manifest, None, "splits.json")
    manifest["header"] = {**manifest["header"], "dataset_path": str(world["dataset"])}
    assert resolve_dataset(manifest, None) == world["dataset"]
    with pytest.raises(EvaluationError, match="missing.json"):
        evaluate(tmp_path / "missing.json", tmp_path / "o", dataset=world["dataset"], method="copy")
    with pytest.raises(EvaluationError, match="nope.pt"):
        evaluate(world["splits"], tmp_path / "o", dataset=world["dataset"], checkpoint=tmp_path / "nope.pt")
    with pytest.raises(EvaluationError, match="no-dataset"):
        evaluate(world["splits"], tmp_path / "o", dataset=tmp_path / "no-dataset", method="copy")
    with pytest.raises(EvaluationError, match="results directory not found"):
        score_results(tmp_path / "none", world["ds"], world["manifest"])


# ---------------------------------------------------------------------------- CLI


def test_evaluate_cli_copy_end_to_end(world, tmp_path):
    out = tmp_path / "cli"
    args = ["--splits", str(world["splits"]), "--dataset", str(world["dataset"]), "--out", str(out),
            "--method", "copy", "--limit-pairs", "8", "--renders", "0"]
    result = CliRunner().invoke(evaluate_command, args)
    assert result.exit_code == 0, result.output
    assert "copy" in result.output and "wrote" in result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert sum(metrics["evaluated_pairs"].values()) == 8
    assert "(n=1)" in result.output and "(n=4)" in result.output    # 8 pairs over 8 cells: no standard error
    assert metrics["inputs"]["pair_sampling"].startswith("stratified")
    assert (out / "report.md").is_file() and (out / "table.png").is_file()
    again = CliRunner().invoke(evaluate_command, args)          # resumes: same results
    assert again.exit_code == 0, again.output
    assert json.loads((out / "metrics.json").read_text())["table"] == metrics["table"]


def _untrained_checkpoint(world, path):
    """A real (untrained, tiny) checkpoint: the model path of evaluate runs without minutes of training."""
    import torch

    from palum.model.checkpoint import save_checkpoint
    from palum.model.config import PalumConfig
    from palum.train.data import open_training_data
    from palum.model.network import PalumModel
    from pipeline.names import embed_dataset_names

    embed_dataset_names(world["dataset"])
    _, encoder_id, name_dim = open_training_data(str(world["dataset"]), "builtin", False)
    torch.manual_seed(0)
    model = PalumModel(PalumConfig.preset("tiny", name_emb_dim=name_dim))
    save_checkpoint(path, model, None, 0, {"name_encoder_id": encoder_id, "name_encoder_dim": name_dim}, {})
    return path


def test_evaluate_cli_both_with_a_real_checkpoint(world, tmp_path):
    ckpt = _untrained_checkpoint(world, tmp_path / "ckpt" / "checkpoint.pt")
    out = tmp_path / "both"
    result = CliRunner().invoke(evaluate_command, [
        "--checkpoint", str(ckpt), "--splits", str(world["splits"]), "--dataset", str(world["dataset"]),
        "--out", str(out), "--limit-pairs", "8", "--renders", "1"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["methods"] == ["palum", "copy"]
    assert metrics["evaluated_pairs"] == {"palum": 8, "copy": 8}, metrics["failed_pairs"]
    pairs = pq.read_table(out / "pairs.parquet").to_pandas()
    palum = pairs[pairs["method"] == "palum"]
    assert (palum["checkpoint_id"] == metrics["inputs"]["checkpoint_id"]).all()
    assert (palum["error"] > 0).all() and np.isfinite(palum["error"]).all()
    with Image.open(out / "worst-1.gif") as im:                  # source, palum, copy, ground truth
        assert im.size[0] == 4 * 300
    assert metrics["inputs"]["palum_foot_lock"] is True and "palum foot lock: `True`" in (out / "report.md").read_text()
    assert metrics["inputs"]["palum_t_pose"] is True and metrics["inputs"]["palum_role_names"] is True
    # --no-foot-lock: the network's raw output, recorded as such; copy's rows are the same either way
    raw = tmp_path / "raw"
    result = CliRunner().invoke(evaluate_command, [
        "--checkpoint", str(ckpt), "--splits", str(world["splits"]), "--dataset", str(world["dataset"]),
        "--out", str(raw), "--limit-pairs", "8", "--renders", "0", "--no-foot-lock"])
    assert result.exit_code == 0, result.output
    assert json.loads((raw / "metrics.json").read_text())["inputs"]["palum_foot_lock"] is False
    raw_pairs = pq.read_table(raw / "pairs.parquet").to_pandas()
    np.testing.assert_array_equal(raw_pairs[raw_pairs["method"] == "copy"]["error"], pairs[pairs["method"] == "copy"]["error"])


def test_evaluate_cli_errors_name_the_missing_file(world, tmp_path):
    runner = CliRunner()
    r = runner.invoke(evaluate_command, ["--splits", str(tmp_path / "nosuch.json"), "--out", str(tmp_path / "o"),
                                         "--method", "copy", "--dataset", str(world["dataset"])])
    assert r.exit_code != 0 and "nosuch.json" in r.output and "not found" in r.output
    r = runner.invoke(evaluate_command, ["--splits", str(world["splits"]), "--out", str(tmp_path / "o"),
                                         "--dataset", str(world["dataset"]), "--checkpoint", str(tmp_path / "x.pt")])
    assert r.exit_code != 0 and "x.pt" in r.output
    r = runner.invoke(evaluate_command, ["--splits", str(world["splits"]), "--out", str(tmp_path / "o")])
    assert r.exit_code != 0 and "--checkpoint" in r.output
    r = runner.invoke(evaluate_command, ["--splits", str(world["splits"]), "--out", str(tmp_path / "o"),
                                         "--method", "copy"])
    assert r.exit_code != 0 and "--dataset" in r.output


# ---------------------------------------------------------------------------- render


def _panels(world, frames=None):
    ds = world["ds"]
    out = []
    for name in ("Robo", "Stretch_m", "Twin"):
        positions = ds.load_clip(name, "Walk").positions
        if frames is not None:
            positions = np.concatenate([positions] * (frames // len(positions) + 1))[:frames]
        out.append(character_panel(name, positions, ds.character(name)))
    return out


def test_render_gif_frame_count_panels_and_speed(world, tmp_path):
    panels = _panels(world, frames=100)
    started = time.perf_counter()
    path = render_panels(panels, tmp_path / "a.gif", fps=30)
    assert time.perf_counter() - started < 5.0
    with Image.open(path) as im:
        assert im.n_frames == 100 and im.size == (3 * 300, 340)
        im.seek(50)
        rgb = np.asarray(im.convert("RGB"))
    # Every panel draws body-part colours (left leg blue, right arm orange).
    for k in range(3):
        part = rgb[:, k * 300:(k + 1) * 300].reshape(-1, 3)
        assert (part == (31, 119, 180)).all(axis=1).any() and (part == (255, 127, 14)).all(axis=1).any()
    path = render_panels(panels[:1], tmp_path / "b.gif", fps=30, max_frames=7)
    with Image.open(path) as im:
        assert im.n_frames == 7 and im.size == (300, 340)


def test_render_groups_and_output_formats(world, tmp_path):
    info = world["ds"].character("Robo")
    ids = joint_group_ids(info.groups, info.skeleton.num_joints)
    assert ids[0] == 0 and ids[info.skeleton.index("Head")] == 5 and ids[info.skeleton.index("LeftHand")] == 3
    with pytest.raises(RenderError, match=".png"):
        render_panels(_panels(world)[:1], tmp_path / "a.png")
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(RenderError, match="imageio-ffmpeg"):
            render_panels(_panels(world)[:1], tmp_path / "a.mp4")
    with pytest.raises(RenderError, match="joints"):
        Panel("bad", np.zeros((3, 4, 3)), np.array([-1, 0, 1]), np.zeros(4))


def test_render_figures_in_other_units_each_fill_their_panel(world):
    """Panels share one scale (sizes compare) unless one figure is over 3x taller than another
    (a rig in inches beside one in centimetres): then each fills its own panel."""
    from palum.evaluate.render import _GROUP0, render_frames

    def drawn_height(frame, panel: int) -> int:
        index = np.asarray(frame)[:, 300 * panel:300 * (panel + 1)]  # palette indices
        bones = (index >= _GROUP0) & (index < _GROUP0 + 6)  # the figure's colours, not grid or text
        rows = np.flatnonzero(bones[22:-18].any(axis=1))
        return int(rows.max() - rows.min())

    big = _panels(world)[0]
    ratios = {}
    for factor in (0.6, 0.1):
        small = Panel("small", big.positions * factor, big.parents, big.joint_groups)
        frame = render_frames([big, small], max_frames=1)[0]
        ratios[factor] = drawn_height(frame, 1) / drawn_height(frame, 0)
    assert ratios[0.6] < 0.75 and ratios[0.1] > 0.8, ratios  # shared scale; then its own


def test_render_cli_addresses(world, copy_run, tmp_path):
    runner = CliRunner()
    r = runner.invoke(render_command, [f"{world['dataset']}::Robo::Turn Walk", "--vs",
                                       f"{world['dataset']}::Stretch::Turn Walk", "--out", str(tmp_path / "d.gif"),
                                       "--max-frames", "6"])
    assert r.exit_code == 0, r.output
    with Image.open(tmp_path / "d.gif") as im:
        assert im.n_frames == 6 and im.size[0] == 2 * 300
    results = copy_run.out / "results-copy"
    address = f"{results}::Stretch_m::Robo::Walk"
    assert parse_address(address).kind == "results"
    r = runner.invoke(render_command, [address, "--vs", f"{results}::Stretch_m::Twin::Walk",
                                       "--out", str(tmp_path / "r.gif")])
    assert r.exit_code == 0, r.output
    assert "4 panels" in r.output and "ground truth: Stretch_m" in r.output
    with Image.open(tmp_path / "r.gif") as im:
        assert im.n_frames == 30 and im.size[0] == 4 * 300
    r = runner.invoke(render_command, [f"{tmp_path / 'nowhere'}::A::B", "--out", str(tmp_path / "x.gif")])
    assert r.exit_code != 0 and "nowhere" in r.output and "not found" in r.output
    r = runner.invoke(render_command, [f"{results}::Stretch_m::Robo", "--out", str(tmp_path / "x.gif")])
    assert r.exit_code != 0 and "RESULTS::TARGET::SOURCE_CHARACTER::CLIP" in r.output
    r = runner.invoke(render_command, [f"{world['dataset']}::Robo::No Such Clip", "--out", str(tmp_path / "x.gif")])
    assert r.exit_code != 0 and "No Such Clip" in r.output


def test_result_schema_matches_the_retargeting_writer():
    from pipeline.store.results import RESULT_SCHEMA
    from pipeline.store.results import RESULT_SCHEMA as WRITTEN

    assert RESULT_SCHEMA.equals(WRITTEN)
