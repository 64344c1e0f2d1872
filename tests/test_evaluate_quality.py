"""The quality signals beside the ground-truth error in `evaluate` (issue 18 item 6): the columns
of pairs.parquet, the Spearman helper, the report's section and its verdict counts, on the
procedural example data."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from palum.evaluate.quality import DERIVED, QUALITY_COLUMNS, QualityScorer, quality_metrics, spearman
from palum.evaluate.run import SCORE_COLUMNS, evaluate, manifest_pairs, score_results, write_report
from pipeline.quality.signals import SIGNALS, SIGNAL_NAMES
from pipeline.quality.verdict import VERDICTS, load_thresholds
from pipeline.rig.synthetic import build_example_dataset
from pipeline.splits import read_manifest
from pipeline.store.dataset import open_dataset


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The example dataset (60 frames a clip), its splits and one `evaluate --method copy` run."""
    root = tmp_path_factory.mktemp("evalq")
    dataset, splits = build_example_dataset(root / "example", frames=60)
    report = evaluate(splits, root / "out", dataset=dataset, method="copy", renders=0)
    return {"root": root, "dataset": dataset, "splits": splits, "report": report, "out": root / "out"}


# ---------------------------------------------------------------------------- spearman


def test_spearman_of_a_monotone_relation_is_one():
    x = np.linspace(0.1, 5, 40)
    assert spearman(x, np.exp(3 * x)) == (pytest.approx(1.0, abs=1e-12), 40)
    assert spearman(x, -x ** 3)[0] == pytest.approx(-1.0, abs=1e-12)
    rho, n = spearman(np.random.default_rng(0).normal(size=500), np.random.default_rng(1).normal(size=500))
    assert n == 500 and abs(rho) < 0.15


def test_spearman_averages_ties():
    # ranks x: 1, 2.5, 2.5, 4; y: 1, 2, 3, 4 -> 4.5 / sqrt(4.5 * 5)
    rho, n = spearman([1, 2, 2, 3], [10, 20, 30, 40])
    assert n == 4 and rho == pytest.approx(4.5 / math.sqrt(4.5 * 5), rel=1e-12)
    assert spearman([1, 1, 2, 2], [5, 5, 9, 9])[0] == pytest.approx(1.0)


def test_spearman_skips_non_finite_and_says_when_it_cannot_tell():
    x = [1.0, np.nan, 3.0, 4.0, np.inf, 6.0]
    y = [2.0, 5.0, np.nan, 8.0, 1.0, 9.0]
    assert spearman(x, y) == (pytest.approx(1.0), 3)          # rows 0, 3, 5
    rho, n = spearman([1.0, 2.0, np.nan], [1.0, 2.0, 3.0])
    assert math.isnan(rho) and n == 2                          # under 3 rows
    rho, n = spearman([7, 7, 7, 7], [1, 2, 3, 4])
    assert math.isnan(rho) and n == 4                          # a constant side
    assert spearman(np.arange(5, dtype=np.int32), [1, 3, 2, 5, 4])[1] == 5
    with pytest.raises(ValueError):
        spearman([1, 2, 3], [1, 2])


# ---------------------------------------------------------------------------- the pairs table


def test_pairs_table_has_the_quality_columns_with_their_dtypes(example):
    pairs = pq.read_table(example["out"] / "pairs.parquet")
    assert pairs.column_names == SCORE_COLUMNS
    assert SCORE_COLUMNS[:16] == ["method", "scenario", "kind", "source_character", "clip", "target_character",
                                  "status", "reason", "checkpoint_id", "frames", "fps", "error",
                                  "end_effector_error", "foot_sliding", "gt_foot_sliding", "contact_frames"]
    for name, (dtype, _) in SIGNALS.items():
        assert pairs.schema.field(name).type == (pa.int32() if dtype == "int32" else pa.float64()), name
    for name in ("verdict", "quality_reason"):
        assert pa.types.is_string(pairs.schema.field(name).type) or pa.types.is_large_string(
            pairs.schema.field(name).type), name
    assert pairs.schema.field("flags").type == pa.list_(pa.string())
    frame = pairs.to_pandas()
    in_memory = example["report"].scores
    for name, (dtype, _) in SIGNALS.items():
        assert str(in_memory[name].dtype) == dtype, name
    assert len(frame) == len(manifest_pairs(read_manifest(example["splits"])))
    assert (frame["status"] == "ok").all() and (frame["quality_reason"] == "").all()
    assert set(frame["verdict"]) <= set(VERDICTS) - {"error"}
    rules = {r.name for r in load_thresholds().rules}
    assert all(set(f) <= rules for f in frame["flags"])
    assert (frame["verdict"] == "ok").eq(frame["flags"].map(len) == 0).all()
    # the signals are there (the copy rows of the example walk: feet planted, a pose to compare)
    assert frame["pose_deviation"].notna().all() and frame["foot_slide"].notna().any()
    assert (frame["non_finite"] == 0).all()


def test_signals_are_against_the_source_clip(example):
    """A row whose prediction is the source's own clip (same character) has zero pose deviation."""
    ds = open_dataset(example["dataset"])
    scorer = QualityScorer(ds.character)
    clip = ds.load_clip("Robo", "Walk")
    row = scorer.row("Robo", "Robo", clip.positions, clip.positions.astype(np.float64), clip.fps)
    assert row["verdict"] == "ok" and row["flags"] == [] and row["quality_reason"] == ""
    assert row["pose_deviation"] == pytest.approx(0, abs=1e-6)
    assert row["limb_sync"] == pytest.approx(1, abs=1e-9)


def test_scoring_rigs_are_cached_per_character_and_a_failure_is_named(example):
    ds = open_dataset(example["dataset"])
    calls: list[str] = []

    def rig_of(name):
        calls.append(name)
        return ds.character(name)

    scorer = QualityScorer(rig_of)
    manifest = read_manifest(example["splits"])
    pairs = manifest_pairs(manifest)
    for _ in range(2):  # two methods share one scorer
        scores = score_results(example["out"] / "results-copy", ds, manifest, pairs=pairs, method="copy",
                               quality=scorer)
    assert sorted(calls) == sorted(set(calls)) and len(set(calls)) >= 2
    np.testing.assert_array_equal(scores["error"], example["report"].scores["error"])
    np.testing.assert_array_equal(scores["pose_deviation"], example["report"].scores["pose_deviation"])

    def broken(name):
        raise ValueError(f"no rig {name}")

    row = QualityScorer(broken).row("A", "B", np.zeros((4, 3, 3)), np.zeros((4, 3, 3)), 30.0)
    assert row["verdict"] == "error" and "no rig A" in row["quality_reason"] and math.isnan(row["pose_deviation"])
    row = QualityScorer(broken).row("A", "B", None, np.zeros((4, 3, 3)), 30.0)
    assert row["verdict"] == "error" and "no source clip" in row["quality_reason"]


# ---------------------------------------------------------------------------- the report


def test_report_section_and_verdict_counts_add_up(example):
    metrics = json.loads((example["out"] / "metrics.json").read_text())
    quality = metrics["quality"]
    assert quality["thresholds"]["digest"] == load_thresholds().digest
    scores = example["report"].scores
    for m in metrics["methods"]:
        rows = scores[scores["method"] == m]
        verdicts = quality["verdicts"][m]
        assert set(verdicts) == set(VERDICTS)
        assert sum(v["rows"] for v in verdicts.values()) == len(rows)
        assert sum(v["share"] for v in verdicts.values()) == pytest.approx(1.0)
        for v, entry in verdicts.items():
            chosen = rows[rows["verdict"] == v]
            assert entry["rows"] == len(chosen)
            if len(chosen):
                assert entry["mean_error"] == pytest.approx(chosen["error"].mean())
        assert set(quality["spearman"][m]) == set(SIGNAL_NAMES) | set(DERIVED)
        for name in SIGNAL_NAMES:
            rho, n = spearman(rows[name], rows["error"])
            entry = quality["spearman"][m][name]
            assert entry["n"] == n and (entry["rho"] is None if math.isnan(rho) else entry["rho"] == pytest.approx(rho))
        assert quality["spearman"][m]["non_finite"]["rho"] is None          # always 0: constant
        for rule, entry in quality["flags"][m].items():
            assert entry["rows"] == int(rows["flags"].map(lambda f, r=rule: r in f).sum())
    md = (example["out"] / "report.md").read_text()
    assert "## Quality signals against the true error" in md
    assert "without ground truth" in md and "Spearman" in md
    assert "| pose_deviation |" in md and "| copy ρ (n) |" in md
    assert "| verdict | copy share (rows) | copy mean error |" in md and "| all scored |" in md
    assert "| # | method | scenario | kind | source | target | clip | error | end-effector | foot sliding | verdict |" \
        in md


def test_write_report_takes_scores_without_signals(tmp_path):
    """Scores from before the signals (or made by hand) still report: no signals, verdict error."""
    scores = pd.DataFrame([{"method": "copy", "scenario": "sc+sm", "kind": "intra", "source_character": "S",
                            "clip": f"c{i}", "target_character": "T", "error": 0.001 * (i + 1)} for i in range(4)])
    report = write_report(tmp_path / "r", scores)
    assert list(report.scores.columns) == SCORE_COLUMNS
    assert (report.scores["verdict"] == "error").all() and report.scores["flags"].map(list).eq([[]] * 4).all()
    quality = report.metrics["quality"]
    assert quality["verdicts"]["copy"]["error"]["rows"] == 4 and quality["no_signals"]["copy"] == 4
    assert quality["spearman"]["copy"]["pose_deviation"] == {"rho": None, "n": 0}
    assert pq.read_table(tmp_path / "r" / "pairs.parquet").schema.field("flags").type == pa.list_(pa.string())
    assert "Scored rows without signals (verdict `error`): copy: 4" in (tmp_path / "r" / "report.md").read_text()


def test_quality_metrics_rank_the_true_error():
    """Synthetic rows: a signal that grows with the error has rho 1, a bad verdict's mean error is its rows'."""
    thresholds = load_thresholds()
    rows = []
    for i in range(10):
        signals = {name: float("nan") for name in SIGNAL_NAMES}
        signals.update(non_finite=0, floor_penetration_frames=0, pose_deviation=2.0 * i, limb_sync=1 - 0.05 * i)
        bad = i >= 8
        rows.append({"method": "palum", "status": "ok", "error": 0.001 * i ** 2, **signals,
                     "verdict": "bad" if bad else "ok", "flags": ["pose"] if bad else [], "quality_reason": ""})
    rows.append({"method": "palum", "status": "error", "error": float("nan"),
                 **{name: float("nan") for name in SIGNAL_NAMES}, "verdict": "error", "flags": [],
                 "quality_reason": ""})
    quality = quality_metrics(pd.DataFrame(rows), ["palum"], thresholds)
    assert quality["spearman"]["palum"]["pose_deviation"] == {"rho": pytest.approx(1.0), "n": 10}
    assert quality["spearman"]["palum"]["limb_sync"]["rho"] == pytest.approx(-1.0)
    verdicts = quality["verdicts"]["palum"]
    assert verdicts["bad"] == {"rows": 2, "share": pytest.approx(2 / 11), "mean_error": pytest.approx(0.001 * (64 + 81) / 2)}
    assert verdicts["error"]["rows"] == 1 and verdicts["error"]["mean_error"] is None
    assert quality["flags"]["palum"]["pose"]["rows"] == 2
    assert QUALITY_COLUMNS[-3:] == ("verdict", "flags", "quality_reason")
