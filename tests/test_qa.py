"""`palum-batch qa SOURCES OUTPUTS --out QA` (issue 18 item 5): retargeted BVH files of any tool
scored against their sources. A procedural source library (two clips of Robo) and outputs on
another proportion (Stretch): the same motion is ok (also Z-up, at another frame rate, shorter,
named by stem only), deliberate breakages are flagged, files with no source or that cannot be
read are error rows naming the file, and the folder is a results folder of the documented schema."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.bvh.write import write_bvh
from pipeline.quality.broken import break_motion
from pipeline.quality.qa import QA_COLUMNS, QA_SCHEMA, pair_outputs
from pipeline.quality.signals import SIGNALS
from pipeline.quality.summary import counts_by, quality_summary
from pipeline.rig.groups import body_part_groups
from pipeline.rig.no_pose import no_pose_layout
from pipeline.rig.repose import rotate_world
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Motion
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion
from pipeline.store.results import RESULT_SCHEMA, read_result_rows, read_results, read_targets
from pipeline.store.shards import read_schema, read_table

FPS = 30.0
FRAMES = 90
CLIPS = {"Walk": dict(seed=0), "Turn Walk": dict(seed=1, turn=25.0, speed=0.8)}
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def _robo():
    return humanoid_skeleton(fingers=False, accessories=False)


def _stretch():
    return humanoid_skeleton(scale=1.15, limb_scale=1.25, namespace="mixamorig:", fingers=False, accessories=False)


def _motion(skeleton, clip, frames=FRAMES, fps=FPS):
    return procedural_motion(skeleton, frames=frames, fps=fps, **CLIPS[clip])


def _broken(kind, skeleton, motion):
    root, rot = motion.translations[:, 0], matrix_to_rotation_6d(motion.rotations)
    other = np.roll(matrix_to_rotation_6d(_motion(skeleton, "Turn Walk").rotations), 40, axis=0)
    root, rot = break_motion(kind, skeleton, body_part_groups(skeleton), root, rot, other=other, seed=3)
    translations = motion.translations.copy()
    translations[:, 0] = root
    return Motion(rotation_6d_to_matrix(rot), translations, motion.frame_time)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("qa")
    robo, stretch = _robo(), _stretch()
    for clip in CLIPS:
        write_bvh(root / "sources" / "Robo" / f"{clip}.bvh", robo, _motion(robo, clip))
    good = root / "good"
    for clip in CLIPS:
        write_bvh(good / "Stretch" / f"Robo__{clip}.bvh", stretch, _motion(stretch, clip))
    write_bvh(good / "StretchZ" / "Robo__Walk.bvh", *rotate_world(stretch, _motion(stretch, "Walk"), Z_UP))
    write_bvh(good / "Stretch60" / "Robo__Walk.bvh", stretch, _motion(stretch, "Walk", frames=2 * FRAMES, fps=60.0))
    write_bvh(good / "Short" / "Robo__Walk.bvh", stretch, _motion(stretch, "Walk", frames=60))
    write_bvh(good / "Plain" / "Walk.bvh", stretch, _motion(stretch, "Walk"))
    write_bvh(good / "NoPose" / "Robo__Walk.bvh",  # a rest that is no pose: its bind from its own frames
              *no_pose_layout(stretch, _motion(stretch, "Walk"), floor="moving", twist_seed=3))
    broken = root / "broken"
    for kind in ("world_rotated", "sides_swapped", "frames_shuffled"):
        write_bvh(broken / kind / "Robo__Walk.bvh", stretch, _broken(kind, stretch, _motion(stretch, "Walk")))
    bad = root / "bad_files"
    write_bvh(bad / "Stretch" / "Robo__Walk.bvh", stretch, _motion(stretch, "Walk"))
    write_bvh(bad / "Stretch" / "Robo__Jump.bvh", stretch, _motion(stretch, "Walk"))
    text = (good / "Stretch" / "Robo__Walk.bvh").read_text()
    (bad / "Truncated").mkdir()
    (bad / "Truncated" / "Robo__Walk.bvh").write_text(text[: text.index("MOTION") // 2])
    return root


def _qa(library, outputs, *more, name=None):
    out = library / "qa" / (name or outputs)
    result = CliRunner().invoke(cli, ["qa", str(library / "sources"), str(library / outputs), "--out", str(out),
                                      "--quiet", *more])
    return result, out


@pytest.fixture(scope="module")
def good(library):
    result, out = _qa(library, "good")
    return result, out, {(r["target"], r["clip"]): r for r in read_results(out)}


def test_the_same_motion_on_another_proportion_is_ok(good):
    result, out, rows = good
    assert result.exit_code == 0, result.output
    assert set(rows) == {("Stretch", "Walk"), ("Stretch", "Turn Walk"), ("StretchZ", "Walk"),
                         ("Stretch60", "Walk"), ("Short", "Walk"), ("Plain", "Walk"), ("NoPose", "Walk")}
    for key, row in rows.items():
        assert (row["status"], row["verdict"], row["flags"]) == ("ok", "ok", []), (key, row["error"], row["flags"])
        assert row["source_character"] == "Robo" and row["method"] == "qa" and row["checkpoint_id"] == ""
    assert "7 rows: 7 ok, 0 review, 0 bad" in result.output and str(out) in result.output
    assert rows["Plain", "Walk"]["source_path"].endswith("Robo/Walk.bvh")


def test_other_frame_rates_and_lengths_are_scored_and_noted(good):
    _, _, rows = good
    fast = rows["Stretch60", "Walk"]
    assert "output resampled from 60 to 30 fps" in fast["note"]
    assert fast["frames"] == 2 * FRAMES and fast["fps"] == pytest.approx(60.0)  # the output as read
    assert f"scored the common 60 frames (source {FRAMES}, output 60)" in rows["Short", "Walk"]["note"]
    assert rows["Stretch", "Walk"]["note"] == ""


def test_a_z_up_output_scores_as_the_y_up_one(good):
    _, _, rows = good
    plain, turned = rows["Stretch", "Walk"], rows["StretchZ", "Walk"]
    for name in SIGNALS:
        a, b = plain[name], turned[name]
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-4), name
    # the positions are the output's in its own world: Z up there
    p = np.asarray(turned["positions"]).reshape(turned["frames"], turned["joints"], 3)
    q = np.asarray(plain["positions"]).reshape(plain["frames"], plain["joints"], 3)
    np.testing.assert_allclose(p, q @ Z_UP.T, atol=1e-3)


def test_broken_outputs_are_flagged_and_fail_on_sets_the_exit(library):
    result, out = _qa(library, "broken")
    assert result.exit_code == 0, result.output  # --fail-on never
    rows = {r["target"]: r for r in read_results(out)}
    assert set(rows) == {"world_rotated", "sides_swapped", "frames_shuffled"}
    for kind, row in rows.items():
        assert row["status"] == "ok" and row["verdict"] != "ok" and row["flags"], (kind, row)
    assert "upright" in rows["world_rotated"]["flags"]
    assert "(worst: Robo/Walk -> " in result.output
    levels = {r["verdict"] for r in rows.values()}
    assert _qa(library, "broken", "--fail-on", "bad", name="b2")[0].exit_code == (3 if "bad" in levels else 0)
    assert _qa(library, "broken", "--fail-on", "review", name="b3")[0].exit_code == 3


def test_fail_on_passes_good_outputs(library, good):
    assert _qa(library, "good", "--fail-on", "review", name="g2")[0].exit_code == 0


def test_unpaired_and_unreadable_outputs_are_error_rows(library):
    result, out = _qa(library, "bad_files")
    assert result.exit_code == 3, result.output
    rows = {(r["target"], r["clip"]): r for r in read_results(out)}
    assert rows["Stretch", "Walk"]["verdict"] == "ok"
    unpaired = rows["Stretch", "Jump"]
    assert (unpaired["status"], unpaired["verdict"], unpaired["frames"]) == ("error", "error", 0)
    assert "no source named Jump.bvh" in unpaired["error"] and "Robo__Jump.bvh" in unpaired["error"]
    truncated = rows["Truncated", "Walk"]
    assert truncated["status"] == "error"
    path = str(library / "bad_files" / "Truncated" / "Robo__Walk.bvh")
    assert path + ":" in truncated["error"]  # file and line
    line = truncated["error"].split(path + ":", 1)[1].split(":", 1)[0]
    assert line.isdigit(), truncated["error"]
    assert "2 error" in result.output and "no source named Jump.bvh" in result.output
    assert "1 source of 2 with no output" in result.output  # Turn Walk
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["unpaired_sources"] == [str(library / "sources" / "Robo" / "Turn Walk.bvh")]
    assert manifest["counts"]["error"] == 2 and manifest["counts"]["ok"] == 1


def test_empty_outputs_is_a_clear_error(library, tmp_path):
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(cli, ["qa", str(library / "sources"), str(tmp_path / "empty"), "--out",
                                      str(tmp_path / "qa")])
    assert result.exit_code == 1 and "holds no .bvh files" in result.output, result.output
    assert not (tmp_path / "qa").exists()


def test_the_folder_is_a_results_folder_of_the_documented_schema(good):
    _, out, rows = good
    parts = sorted((out / "parts").glob("*.parquet"))
    assert parts
    schema = read_schema(parts[0])
    assert schema.names == QA_SCHEMA.names
    assert schema.names[:len(RESULT_SCHEMA)] == RESULT_SCHEMA.names
    for field in QA_SCHEMA:
        assert schema.field(field.name).type == field.type, field.name
    for name, (dtype, _) in SIGNALS.items():
        assert schema.field(name).type == (pa.int32() if dtype == "int32" else pa.float64()), name
    assert schema.field("flags").type.value_type == pa.string()
    assert [f.name for f in QA_COLUMNS][:3] == ["source_path", "output_path", "note"]
    row = rows["Stretch", "Walk"]
    assert len(row["positions"]) == row["frames"] * row["joints"] * 3
    assert len(row["rotation_6d"]) == row["frames"] * row["joints"] * 6
    assert len(row["root_position"]) == row["frames"] * 3
    chosen = read_result_rows(out)
    assert ("Robo", "Walk", "Stretch") in chosen and chosen["Robo", "Walk", "Stretch"]["status"] == "ok"
    assert sorted(r["character"] for r in read_targets(out)) == sorted({t for t, _ in rows})
    assert [r["character"] for r in read_table(out / "sources.parquet").to_pylist()] == ["Robo"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["method"] == "qa" and len(manifest["thresholds"]["digest"]) == 16
    assert manifest["thresholds"]["path"].endswith("quality.toml")
    assert manifest["counts"] == {"rows": 7, "ok": 7, "review": 0, "bad": 0, "error": 0, "unpaired_sources": 0}


def test_a_qa_folder_is_replaced_and_another_folder_refused(library, tmp_path):
    out = tmp_path / "qa"
    for _ in range(2):
        result = CliRunner().invoke(cli, ["qa", str(library / "sources" / "Robo" / "Walk.bvh"),
                                          str(library / "good" / "Stretch"), "--out", str(out), "--quiet"])
        assert result.exit_code == 3, result.output  # Robo__Turn Walk.bvh has no source here: an error row
    assert [r["status"] for r in read_results(out)] == ["ok", "error"]  # the second run's rows only
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    result = CliRunner().invoke(cli, ["qa", str(library / "sources"), str(library / "good"), "--out",
                                      str(tmp_path / "other")])
    assert result.exit_code == 1 and "not an earlier qa run" in result.output


def test_pairing_rules(tmp_path):
    for name in ("src/Aj/Walk.bvh", "src/Robo/Walk.bvh", "src/Robo/Run.bvh", "src/Robo/Jump__Hi.bvh",
                 "out/Knight/Robo__Walk.bvh", "out/Knight/Aj__Walk~0123abcd.bvh", "out/Knight/Robo__Jump__Hi.bvh",
                 "out/Knight/Run.bvh", "out/Knight/Zed__Walk.bvh", "out/Flat.bvh", "out/Knight/Swim.bvh"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    pairs, unpaired = pair_outputs(tmp_path / "src", tmp_path / "out")
    got = {p.output.relative_to(tmp_path / "out").as_posix():
           (p.source.relative_to(tmp_path / "src").as_posix() if p.source else None, p.source_character, p.clip,
            p.target) for p in pairs}
    assert got == {
        "Flat.bvh": (None, "", "Flat", "Flat"),
        "Knight/Aj__Walk~0123abcd.bvh": ("Aj/Walk.bvh", "Aj", "Walk", "Knight"),
        "Knight/Robo__Jump__Hi.bvh": ("Robo/Jump__Hi.bvh", "Robo", "Jump__Hi", "Knight"),
        "Knight/Robo__Walk.bvh": ("Robo/Walk.bvh", "Robo", "Walk", "Knight"),
        "Knight/Run.bvh": ("Robo/Run.bvh", "Robo", "Run", "Knight"),
        "Knight/Swim.bvh": (None, "", "Swim", "Knight"),
        "Knight/Zed__Walk.bvh": ("Aj/Walk.bvh", "Zed", "Walk", "Knight"),
    }
    by_name = {p.output.name: p for p in pairs}
    assert "2 sources named Walk.bvh" in by_name["Zed__Walk.bvh"].note
    assert "no source named Swim.bvh" in by_name["Swim.bvh"].error
    assert unpaired == []


def test_quality_summary_and_counts():
    def row(source, clip, target, level, flags=(), status="ok"):
        return {"source_character": source, "clip": clip, "target": target, "status": status,
                "verdict": level, "flags": list(flags)}

    rows = [row("A", "w", "T", "ok"), row("A", "r", "T", "review", ["pose"]),
            row("B", "w", "U", "bad", ["upright"]), row("B", "j", "U", "bad", ["upright", "limb"]),
            row("B", "k", "U", "error", status="error")]
    assert quality_summary(rows) == "5 rows: 1 ok, 1 review, 2 bad, 1 error (worst: B/j -> U: upright, limb)"
    assert quality_summary(rows[:2]) == "2 rows: 1 ok, 1 review, 0 bad (worst: A/r -> T: pose)"
    assert quality_summary([row("A", "w", "T", "ok")] * 3812) == "3,812 rows: 3,812 ok, 0 review, 0 bad"
    by_target = counts_by(rows, "target")
    assert list(by_target) == ["T", "U"]
    assert by_target["U"] == {"ok": 0, "review": 0, "bad": 2, "error": 1, "unscored": 0}
    by_flag = counts_by(rows, "flag")
    assert list(by_flag) == ["limb", "pose", "upright"] and by_flag["upright"]["bad"] == 2


def test_the_review_of_a_qa_folder_shows_every_output_upright(good):
    """review_rows reads a qa folder: each figure turned into the display world (Y up), the Z-up and
    the no-pose outputs too (the latter's world read from its own frames)."""
    from pipeline.quality.review_rows import review_rows

    _, out, _ = good
    rows, signals = review_rows(out)
    assert len(rows) == 7 and {name for name, _ in signals} == set(SIGNALS)
    for row in rows:
        source, output = row.load()
        for figure in (source, output):
            pose = figure.positions[0]  # a standing walk: tall along Y, narrow across X and Z
            tall = np.ptp(pose[:, 1])
            assert tall > 0.6 * figure.height and tall > 1.5 * max(np.ptp(pose[:, 0]), np.ptp(pose[:, 2])), \
                (row.fields["target"], figure.name)
