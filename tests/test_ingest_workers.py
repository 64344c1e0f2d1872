"""Ingest on Dask workers that write their own (staged) shards: the same dataset as a serial run,
rejects decided by the driver, nothing staged left behind, and the fallbacks when a worker cannot
write where the driver reads."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

import pipeline.store.ingest
from pipeline.store.dataset import open_dataset
from pipeline.store.ingest import ingest, process_chunk
from pipeline.rig.policy import load_policy
from pipeline.rig.synthetic import write_example_library

MIXAMO = load_policy("mixamo")


@pytest.fixture
def library(tmp_path):
    return write_example_library(tmp_path / "library", frames=40)


@pytest.fixture(scope="module")
def scheduler():
    """An in-process cluster (threads): workers share this process, so tests can patch them."""
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0",
                      silence_logs=40) as cluster:
        yield cluster.scheduler_address


def _state(out):
    ds = open_dataset(out)
    clips = ds.clip_table().sort_values(["character", "clip"]).reset_index(drop=True)
    rejects = sorted(zip(ds.rejects().path, ds.rejects().reason))
    return ds.dataset_id, list(zip(clips["character"], clips["clip"], clips["source_sha256"])), rejects, ds


def _no_staged(out):
    assert not list(out.rglob(".*.tmp")), list(out.rglob(".*.tmp"))


def _with_copy(library, tmp_path):
    """The library plus a copy of one of its files under another folder (a reject the driver decides)."""
    other = tmp_path / "elsewhere" / "Robo"
    other.mkdir(parents=True)
    (other / "Walk.bvh").write_bytes((library / "Robo" / "Walk.bvh").read_bytes())
    return [library, tmp_path / "elsewhere"]


@pytest.mark.parametrize("shard_size", [1, 2, 64])
def test_workers_give_the_serial_dataset_with_the_driver_deciding_rejects(library, tmp_path, scheduler, shard_size):
    inputs = _with_copy(library, tmp_path)
    serial = ingest(inputs, tmp_path / "serial", MIXAMO, split="san", shard_size=shard_size)
    parallel = ingest(inputs, tmp_path / "parallel", MIXAMO, split="san", shard_size=shard_size,
                      scheduler=scheduler)
    assert (parallel.clips_written, parallel.rejects_written) == (serial.clips_written, serial.rejects_written) \
        == (12, 1)
    a, b = _state(tmp_path / "serial"), _state(tmp_path / "parallel")
    assert a[:3] == b[:3]
    assert "same file contents as" in b[2][0][1]
    for character, clip, _ in a[1]:
        x, y = a[3].load_clip(character, clip), b[3].load_clip(character, clip)
        assert (x.features == y.features).all() and (x.positions == y.positions).all()
    _no_staged(tmp_path / "parallel")
    for shard in (tmp_path / "parallel" / "clips").iterdir():
        assert shard.name.startswith("part-") and pq.read_table(shard).num_rows <= 2 * shard_size
    again = ingest(inputs, tmp_path / "parallel", MIXAMO, split="san", scheduler=scheduler)
    assert again.clips_written == 0 and again.files_skipped == 7 and again.rejects_earlier == 1


def test_strict_stop_on_workers_lands_what_a_serial_run_lands(library, tmp_path, scheduler):
    inputs = _with_copy(library, tmp_path)
    serial = ingest(inputs, tmp_path / "serial", MIXAMO, strict=True, shard_size=2)
    parallel = ingest(inputs, tmp_path / "parallel", MIXAMO, strict=True, shard_size=2, scheduler=scheduler)
    assert serial.stopped_early and parallel.stopped_early
    assert _state(tmp_path / "serial")[1:3] == _state(tmp_path / "parallel")[1:3]
    _no_staged(tmp_path / "parallel")
    assert open_dataset(tmp_path / "parallel").manifest["complete"] is False


def test_a_staged_shard_left_by_a_killed_run_is_removed_and_the_run_completes(library, tmp_path, scheduler):
    out = tmp_path / "ds"
    ingest([library / "Robo"], out, MIXAMO, scheduler=scheduler)
    leftover = out / "clips" / ".stage-deadbeef0000-000000.parquet.tmp"
    leftover.write_bytes(b"half a shard")
    summary = ingest([library], out, MIXAMO, scheduler=scheduler)
    assert summary.clips_written == 3 and summary.files_skipped == 3
    _no_staged(out)
    assert len(open_dataset(out).clip_table()) == 6 and open_dataset(out).manifest["complete"] is True


def test_a_worker_that_cannot_stage_sends_its_rows_instead(library, tmp_path, scheduler, monkeypatch):
    def full_disk(path, rows):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(pipeline.store.ingest, "stage_clip_shard", full_disk)
    ingest([library], tmp_path / "ds", MIXAMO, scheduler=scheduler)
    ingest([library], tmp_path / "serial", MIXAMO)
    assert _state(tmp_path / "ds")[:3] == _state(tmp_path / "serial")[:3]
    _no_staged(tmp_path / "ds")


def test_a_shard_staged_where_the_driver_cannot_see_is_redone_by_the_driver(library, tmp_path, scheduler,
                                                                             monkeypatch):
    """A worker on another machine without the dataset's file system: its staged file is not here."""
    real = pipeline.store.ingest.stage_clip_shard
    elsewhere = tmp_path / "other-machine"

    def other_disk(path, rows):
        real(elsewhere / path.name, rows)
    monkeypatch.setattr(pipeline.store.ingest, "stage_clip_shard", other_disk)
    ingest([library], tmp_path / "ds", MIXAMO, scheduler=scheduler)
    ingest([library], tmp_path / "serial", MIXAMO)
    assert _state(tmp_path / "ds")[:3] == _state(tmp_path / "serial")[:3]
    _no_staged(tmp_path / "ds")


def test_process_chunk_sends_keys_not_arrays(library, tmp_path):
    from pipeline.store.ingest import IngestOptions
    from pipeline.store.discover import discover
    tasks = discover([library / "Robo"])
    options = IngestOptions(policy=MIXAMO.to_dict())
    stage = tmp_path / "clips" / ".stage-test-000000.parquet.tmp"
    chunk = process_chunk((str(stage), tasks), options)
    assert chunk.staged == str(stage) and pq.read_table(stage).num_rows == 3
    for result in chunk.results:
        assert result.reject is None and "features" not in result.clips[0] and "clip" in result.clips[0]
    inline = process_chunk((None, tasks), options)
    assert inline.staged is None and inline.results[0].clips[0]["features"].size > 0


def test_a_strict_stop_inside_a_chunk_lands_only_the_rows_before_it(tmp_path, scheduler):
    """24 files, chunks of 3: file 10 is bad, in the middle of a chunk whose staged shard also holds
    file 11's rows; only files 0-9 land, as in a serial run."""
    from bad_inputs import bad_cases, write_humanoid_bvh
    from pipeline.store.ingest import chunk_size
    folder = tmp_path / "lib" / "Hero"
    case = next(c for c in bad_cases(include_deep=False) if c.name not in ("no_hips", "no_arms", "huge_offset"))
    for i in range(24):
        if i == 10:
            (folder / f"{i:02d}.bvh").write_bytes(case.data)
        else:
            write_humanoid_bvh(folder / f"{i:02d}.bvh", frames=3, seed=i)
    assert chunk_size(24, 2, 64) == 3
    for kwargs in ({}, {"scheduler": scheduler}):
        out = tmp_path / f"ds{len(kwargs)}"
        summary = ingest([tmp_path / "lib"], out, MIXAMO, strict=True, **kwargs)
        assert summary.stopped_early and summary.clips_written == 10 and summary.rejects_written == 1
        assert sorted(open_dataset(out).clip_table()["clip"]) == [f"{i:02d}" for i in range(10)]
        _no_staged(out)
