"""Every retargeted row is scored (issue 18): the quality columns land in the results, the run
ends with the verdict counts, `inspect RESULTS` shows them per target and flag, `--fail-on`
turns bad rows into exit 3, and `review` writes a page of the run."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.quality.signals import SIGNALS
from pipeline.rig.synthetic import build_example_dataset
from pipeline.store.results import QUALITY_COLUMNS, read_results
from pipeline.store.shards import read_schema


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("quality")
    return build_example_dataset(root, frames=90)[0]


def _retarget(dataset, out, *extra):
    return CliRunner().invoke(cli, ["retarget", "--method", "copy", "--motions", dataset, "--characters", "Robo",
                                    "--to", "Stretch", "--to", "Stretch_m", "--out", str(out), *extra])


def test_rows_carry_signals_verdict_and_flags(dataset, tmp_path):
    done = _retarget(dataset, tmp_path / "r")
    assert done.exit_code == 0, done.output
    assert "6 rows: 6 ok, 0 review, 0 bad" in done.output
    rows = read_results(tmp_path / "r", columns=list(QUALITY_COLUMNS))
    assert len(rows) == 6 and {r["verdict"] for r in rows} == {"ok"}
    schema = read_schema(next((tmp_path / "r" / "parts").glob("*.parquet")))
    for name, (dtype, _) in SIGNALS.items():
        assert str(schema.field(name).type) == ("int32" if dtype == "int32" else "double"), name
    assert str(schema.field("flags").type) == "list<element: string>"
    assert all(0 <= r["pose_deviation"] < 14 and r["non_finite"] == 0 for r in rows)


def test_fail_on_bad_exits_3_and_inspect_counts(dataset, tmp_path):
    strict = tmp_path / "strict.toml"
    strict.write_text("[rules.any_pose]\nsignal = 'pose_deviation'\nabove = [-1.0, -1.0]\n")
    done = _retarget(dataset, tmp_path / "r", "--thresholds", str(strict))
    assert done.exit_code == 0, done.output  # bad rows alone do not fail a run
    assert "6 rows: 0 ok, 0 review, 6 bad (worst: Robo/" in done.output
    again = _retarget(dataset, tmp_path / "r", "--thresholds", str(strict), "--fail-on", "bad")
    assert again.exit_code == 3 and "--fail-on bad: 6 bad" in again.output
    shown = CliRunner().invoke(cli, ["inspect", str(tmp_path / "r")])
    assert shown.exit_code == 0, shown.output
    assert "6 rows: 0 ok, 0 review, 6 bad" in shown.output and "any_pose" in shown.output
    data = json.loads(CliRunner().invoke(cli, ["inspect", str(tmp_path / "r"), "--json"]).output)
    assert data["by_target"]["Stretch"]["bad"] == 3 and data["by_flag"]["any_pose"]["bad"] == 6
    assert len(data["worst"]) == 6


def test_no_quality_leaves_rows_unscored(dataset, tmp_path):
    done = _retarget(dataset, tmp_path / "r", "--no-quality")
    assert done.exit_code == 0, done.output
    assert " ok, 0 review" not in done.output
    rows = read_results(tmp_path / "r", columns=["verdict", "flags"])
    assert {r["verdict"] for r in rows} == {""}


def test_a_bad_thresholds_file_stops_the_run_naming_it(dataset, tmp_path):
    broken = tmp_path / "q.toml"
    broken.write_text("[rules.x]\nsignal = 'nope'\nabove = [1, 2]\n")
    done = _retarget(dataset, tmp_path / "r", "--thresholds", str(broken))
    assert done.exit_code == 1 and str(broken) in done.output and "unknown signal" in done.output
    assert not (tmp_path / "r").exists()


def test_review_writes_a_page_of_the_run(dataset, tmp_path):
    assert _retarget(dataset, tmp_path / "r").exit_code == 0
    done = CliRunner().invoke(cli, ["review", str(tmp_path / "r"), "--out", str(tmp_path / "page")])
    assert done.exit_code == 0, done.output
    page = (tmp_path / "page" / "index.html").read_text()
    assert "Stretch_m" in page and len(list((tmp_path / "page" / "clips").glob("*.js"))) == 6


def test_review_of_a_folder_that_is_no_results_is_named(tmp_path):
    done = CliRunner().invoke(cli, ["review", str(tmp_path), "--out", str(tmp_path / "page")])
    assert done.exit_code == 1 and str(tmp_path) in done.output and "not a results folder" in done.output
