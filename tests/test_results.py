"""pipeline/store/results.py: the results folder's parts, manifest and rows (retarget, evaluate, render and
export-bvh all read it through this module)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.store.results import (
    ResultsError, is_results_folder, part_file_name, part_files, read_manifest, read_result_rows, read_results,
    recorded_dataset, recorded_method, result_parts, write_manifest, write_result_rows,
)


def _row(source, clip="Walk", target="T", status="ok", frames=2, joints=1):
    return {"source_character": source, "clip": clip, "target": target, "method": "copy", "checkpoint_id": "copy",
            "status": status, "error": "" if status == "ok" else "boom", "frames": frames, "joints": joints,
            "fps": 30.0, "frame_time": 1 / 30, "root_position": np.zeros((frames, 3)),
            "rotation_6d": np.zeros((frames, joints, 6)), "positions": np.full((frames, joints, 3), len(source))}


def test_every_parquet_in_parts_is_a_part_and_the_manifest_orders_them(tmp_path):
    assert not is_results_folder(tmp_path) and part_files(tmp_path) == [] and read_results(tmp_path) == []
    write_result_rows(tmp_path, [_row("B")], name="part-b.parquet")
    write_result_rows(tmp_path, [_row("A")], name="custom.parquet")  # another tool's name: still a part
    default = write_result_rows(tmp_path, [_row("C")])
    assert default.name == part_file_name("000002") == "part-000002.parquet"
    assert is_results_folder(tmp_path)
    assert [p.name for p in part_files(tmp_path)] == ["custom.parquet", "part-000002.parquet", "part-b.parquet"]
    (tmp_path / "parts" / ".part-x.parquet.1.tmp").write_bytes(b"half written")  # a temporary is no part
    assert [r["source_character"] for r in read_results(tmp_path)] == ["A", "C", "B"]  # no manifest: by name

    write_manifest(tmp_path, {"run_id": "r", "method": "copy", "parts": ["part-b.parquet", "gone.parquet",
                                                                         "custom.parquet"]})
    assert [p.name for p in result_parts(tmp_path)] == ["part-b.parquet", "custom.parquet"]  # plan order, present
    assert [r["source_character"] for r in read_results(tmp_path, columns=["source_character"])] == ["B", "A"]
    write_manifest(tmp_path, {"run_id": "r"})  # a manifest without a part list: every part
    assert len(read_results(tmp_path)) == 3
    # keyed reading looks at every part, whatever the manifest lists
    rows = read_result_rows(tmp_path)
    assert sorted(k[0] for k in rows) == ["A", "B", "C"]
    assert rows[("A", "Walk", "T")]["positions"].tolist() == [1.0] * 6


def test_last_ok_row_wins_and_bad_parts(tmp_path):
    write_result_rows(tmp_path, [_row("A")], name="part-a.parquet")
    write_result_rows(tmp_path, [_row("A", status="error", frames=0)], name="part-b.parquet")
    assert read_result_rows(tmp_path)[("A", "Walk", "T")]["status"] == "ok"
    pq.write_table(pa.table({"clip": ["Walk"]}), tmp_path / "parts" / "part-c.parquet")
    with pytest.raises(ResultsError, match="not a results part"):
        read_result_rows(tmp_path)


def test_manifest_reading(tmp_path):
    assert read_manifest(tmp_path) is None and recorded_method(tmp_path) is None
    (tmp_path / "manifest.json").write_text("{half")
    assert read_manifest(tmp_path) is None
    with pytest.raises(json.JSONDecodeError):
        read_manifest(tmp_path, strict=True)
    (tmp_path / "results-test-dataset").mkdir()
    write_manifest(tmp_path, {"checkpoint_id": "copy", "dataset": {"path": "results-test-dataset"}})
    assert recorded_method(tmp_path) == "copy"
    assert recorded_dataset(tmp_path) == tmp_path / "results-test-dataset"  # relative: against RESULTS when there
    write_manifest(tmp_path, {"method": "palum", "dataset": "/elsewhere"})
    assert recorded_method(tmp_path) == "palum" and str(recorded_dataset(tmp_path)) == "/elsewhere"
