"""Per-cell confidence of the evaluation report (palum/evaluate/confidence.py; issue 21, item 10): the
pairs and standard error of each cell, copy - palum paired, and "within the noise"."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from palum.evaluate.confidence import NOISE_Z, confidence_metrics, verdict, weighted_mean_se
from palum.evaluate.run import aggregate_cells, aggregate_character_pairs, write_report
from palum.evaluate.report import confidence_rows, confidence_summary, confidence_text


def _scores(rows):
    frame = pd.DataFrame(rows, columns=["method", "scenario", "kind", "source_character", "target_character", "clip",
                                        "error"])
    frame["status"] = "ok"
    return frame


def test_standard_error_of_equal_character_pairs_is_the_plain_one():
    values = [1.0, 2.0, 3.0, 4.0]
    mean, se, n = weighted_mean_se(values, ["ab", "ab", "cd", "cd"])
    assert (mean, n) == (2.5, 4)
    assert se == pytest.approx(np.std(values, ddof=1) / math.sqrt(4)) and se == pytest.approx(0.6454972244)


def test_standard_error_weighs_character_pairs_like_the_cell_value():
    # A->B: clips 1 and 3 (mean 2); C->B: 8. Cell value (2 + 8) / 2 = 5 (aggregate_cells), weights 1/4, 1/4, 1/2:
    # se^2 = 3/2 * (1/16 * 16 + 1/16 * 4 + 1/4 * 9) = 5.25
    mean, se, n = weighted_mean_se([1.0, 3.0, 8.0], [("A", "B"), ("A", "B"), ("C", "B")])
    assert mean == 5.0 and n == 3 and se == pytest.approx(math.sqrt(5.25))
    assert weighted_mean_se([7.0], ["x"])[0] == 7.0 and math.isnan(weighted_mean_se([7.0], ["x"])[1])
    assert weighted_mean_se([math.nan, 2.0, 4.0], ["x", "x", "x"])[2] == 2   # NaN left out
    assert weighted_mean_se([], [])[2] == 0


def test_cell_values_match_the_table_and_the_difference_is_paired():
    rows = []
    palum = {("A", "B", "c1"): 1.0, ("A", "B", "c2"): 3.0, ("C", "B", "c1"): 8.0}
    for (s, t, c), y in palum.items():
        rows.append(("palum", "sc+sm", "intra", s, t, c, y))
        rows.append(("copy", "sc+sm", "intra", s, t, c, y + 10 + (c == "c2")))   # copy - palum: 10, 11, 10
    rows.append(("palum", "uc+um", "intra", "A", "D", "c3", 0.5))              # one pair: no standard error
    rows.append(("copy", "uc+um", "intra", "A", "D", "c3", 0.7))
    scores = _scores(rows)
    found = confidence_metrics(scores, ["palum", "copy"])
    cells = aggregate_cells(aggregate_character_pairs(scores))
    assert found["scored_pairs"]["palum"]["intra"]["sc+sm"] == 3
    assert found["standard_error"]["palum"]["intra"]["sc+sm"] == pytest.approx(math.sqrt(5.25))
    cell = cells[(cells.method == "copy") & (cells.scenario == "sc+sm")]["error"].item()
    diff = found["difference"]
    assert diff["value"]["intra"]["sc+sm"] == pytest.approx(cell - 5.0) == pytest.approx(10.25)
    # differences 10, 11, 10 with weights 1/4, 1/4, 1/2 around 10.25
    se = math.sqrt(1.5 * (1 / 16 * 0.25 ** 2 + 1 / 16 * 0.75 ** 2 + 1 / 4 * 0.25 ** 2))
    assert diff["standard_error"]["intra"]["sc+sm"] == pytest.approx(se)
    assert diff["verdict"]["intra"]["sc+sm"] == "palum ahead"
    assert diff["verdict"]["intra"]["uc+um"] == "too few pairs" and diff["standard_error"]["intra"]["uc+um"] is None
    assert diff["verdict"]["intra"]["sc+um"] is None and diff["pairs"]["intra"]["sc+um"] == 0     # empty
    assert diff["verdict"]["cross"]["mean"] is None
    # the mean column: mean of the non-empty cells, their pairs, se = sqrt(sum se^2) / cells (NaN: one is NaN)
    assert diff["value"]["intra"]["mean"] == pytest.approx((10.25 + 0.2) / 2)
    assert diff["pairs"]["intra"]["mean"] == 4 and diff["standard_error"]["intra"]["mean"] is None
    assert found["scored_pairs"]["copy"]["intra"]["mean"] == 4


def test_within_the_noise():
    assert verdict(0.1, 0.1, 5) == "within the noise" and verdict(-0.1, 0.1, 5) == "within the noise"
    assert verdict(NOISE_Z * 0.1 + 1e-9, 0.1, 5) == "palum ahead"
    assert verdict(-0.3, 0.1, 5) == "copy ahead"
    assert verdict(1.0, math.nan, 1) == "too few pairs" and verdict(0.0, math.nan, 0) is None


def _two_cells(noisy: bool):
    """Six pairs in intra sc+sm (palum clearly ahead) and six in cross uc+um (noisy: the sign flips)."""
    rng = np.random.default_rng(3)
    rows = []
    for i in range(6):
        p = 0.0005 + 0.00002 * i
        rows += [("palum", "sc+sm", "intra", f"S{i % 3}", f"T{i % 2}", f"c{i}", p),
                 ("copy", "sc+sm", "intra", f"S{i % 3}", f"T{i % 2}", f"c{i}", p + 0.0005)]
        q = 0.0006 + float(rng.normal(0, 0.0002))
        flip = 0.0004 * (1 if i % 2 else -1) if noisy else 0.0003
        rows += [("palum", "uc+um", "cross", f"S{i % 3}", f"U{i % 2}", f"c{i}", q),
                 ("copy", "uc+um", "cross", f"S{i % 3}", f"U{i % 2}", f"c{i}", q + flip + 0.00001)]
    return _scores(rows)


def test_report_and_metrics_carry_the_confidence(tmp_path):
    scores = _two_cells(noisy=True)
    report = write_report(tmp_path / "r", scores, info={"limit_pairs": 12})
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    for key in ("table", "character_pairs", "clips", "evaluated_pairs"):          # the old keys stay
        assert key in metrics
    assert metrics["difference"]["verdict"]["intra"]["sc+sm"] == "palum ahead"
    assert metrics["difference"]["verdict"]["cross"]["uc+um"] == "within the noise"
    se = metrics["standard_error"]["palum"]["intra"]["sc+sm"]
    ok = scores[(scores.method == "palum") & (scores.scenario == "sc+sm")]["error"]
    assert se == pytest.approx(np.std(ok, ddof=1) / math.sqrt(6))   # char pairs of 1 pair each: plain
    md = (tmp_path / "r" / "report.md").read_text()
    expected = f"| intra sc+sm | 0.00055 ± {se:.5f} (n=6) |"
    assert expected in md, md
    assert "within the noise in 2" in md and "2 cells cannot tell palum from copy at --limit-pairs 12" in md
    text = confidence_text(report.metrics)
    assert "0.00055 ± " in text and "(n=6)" in text and "within the noise" in text
    assert confidence_rows(report.metrics)[0] == ["cell", "palum", "copy", "copy − palum", "verdict"]
    assert len(confidence_rows(report.metrics)) == 1 + 10


def test_a_full_run_says_nothing_about_a_limit(tmp_path):
    report = write_report(tmp_path / "r", _two_cells(noisy=False), info={"limit_pairs": None})
    summary = confidence_summary(report.metrics)
    assert summary.startswith("copy − palum over 4 cells: palum ahead in 4") and "--limit-pairs" not in summary
    single = write_report(tmp_path / "s", _two_cells(noisy=False).query("method == 'copy'"))
    assert "difference" not in single.metrics and confidence_summary(single.metrics) is None
    assert confidence_rows(single.metrics)[0] == ["cell", "copy"]
    assert "(n=6)" in confidence_text(single.metrics)
