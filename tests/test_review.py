"""The static review page (pipeline.quality.review), without a browser: what write_review writes,
the clip asset format (decoded here in Python), error rows, an empty page, the body-part groups of
figures that carry no names, and the `review` command (with a stand-in loader).
tests/test_review_browser.py opens the page in headless Chromium."""

from __future__ import annotations

import base64
import json
import math
import re
from html.parser import HTMLParser

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.quality import review
from pipeline.quality.review import (GROUP_COLOURS, MAX_FPS, QUANT_TOLERANCE, decode_positions, encode_positions,
                                     figure_groups, write_review)
from pipeline.quality.review_rows import ReviewFigure, ReviewRow
from pipeline.rig.groups import body_part_groups
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.rig.skeleton import fk_positions
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion
from review_fixtures import SIGNALS, synthetic_rows


class _Page(HTMLParser):
    """Tags, the text of <script id="review-data"> and the page's visible text."""

    def __init__(self):
        super().__init__()
        self.tags, self.data, self.text, self._in = [], None, [], None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        self._in = dict(attrs).get("id") if tag == "script" else None

    def handle_endtag(self, tag):
        self._in = None

    def handle_data(self, data):
        if self._in == "review-data":
            self.data = (self.data or "") + data
        else:
            self.text.append(data)


def _parse(index):
    page = _Page()
    page.feed(index.read_text(encoding="utf-8"))
    page.close()
    return page, json.loads(page.data)


def _asset(path):
    """The JSON body of a clips/<n>.js file and its n."""
    m = re.fullmatch(r"palumReviewClip\((\d+), (\{.*\})\);\n", path.read_text(encoding="utf-8"), re.S)
    assert m, path.read_text()[:200]
    return int(m.group(1)), json.loads(m.group(2))


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    rows = synthetic_rows(7, frames=40, fps=60.0, errors=2)
    out = tmp_path_factory.mktemp("review")
    return rows, write_review(rows, out, signals=SIGNALS, title="test <page>")


def test_the_page_holds_the_table_as_json(page):
    rows, index = page
    parsed, data = _parse(index)
    assert index.name == "index.html"
    assert ("script", {"src": "review.js"}) in parsed.tags
    assert ("link", {"rel": "stylesheet", "href": "review.css"}) in parsed.tags
    assert (index.parent / "review.js").is_file() and (index.parent / "review.css").is_file()
    assert data["title"] == "test <page>" and "&lt;page&gt;" in index.read_text()
    keys = [c["key"] for c in data["columns"]]
    assert keys == ["source_character", "clip", "target", "verdict", "flags"] + [s for s, _ in SIGNALS]
    assert [c["description"] for c in data["columns"][5:]] == [d for _, d in SIGNALS]
    assert [r[0] for r in data["rows"]] == [r.row_id for r in rows]
    assert [r[1] for r in data["rows"]] == [0, 1, 2, 3, 4, -1, -1]  # error rows: no asset
    for table_row, row in zip(data["rows"], rows):
        values = dict(zip(keys, table_row[2:]))
        assert values["clip"] == row.fields["clip"] and values["verdict"] == row.fields["verdict"]
        assert values["flags"] == ", ".join(row.fields["flags"])
        for s, _ in SIGNALS:
            v = row.fields[s]
            assert values[s] is None if math.isnan(v) else values[s] == v  # NaN -> null
    assert data["group_names"] == list(GROUP_NAMES)
    assert len(data["page_key"]) == 16


def test_one_asset_per_row_with_motion_and_nothing_online(page):
    rows, index = page
    out = index.parent
    assert sorted(p.name for p in (out / "clips").iterdir()) == [f"{n}.js" for n in range(5)]
    assert sorted(p.name for p in out.iterdir()) == ["clips", "index.html", "review.css", "review.js"]
    for path in out.rglob("*"):
        if path.is_file():
            text = path.read_text(encoding="utf-8")
            assert not re.search(r"https?://", text, re.I), path
            assert "fetch(" not in text and "XMLHttpRequest" not in text, path


def test_positions_round_trip_within_half_a_step(page):
    rows, index = page
    n, body = _asset(index.parent / "clips" / "2.js")
    assert n == 2
    assert body["step"] == 2 and body["fps"] == 30.0 and body["frames"] == 20  # 60 fps -> every 2nd frame
    source, output = rows[2].load()
    for figure, encoded in zip((source, output), body["figures"]):
        assert encoded["name"] == figure.name and encoded["parents"] == [int(p) for p in figure.parents]
        assert encoded["height"] == pytest.approx(figure.height)
        want = figure.positions[::2]
        # the format by hand: little-endian uint16, (frames, joints, 3), lo + q / 65535 * span
        q = np.frombuffer(base64.b64decode(encoded["q"]), dtype="<u2").reshape(want.shape)
        by_hand = np.asarray(encoded["lo"]) + q / 65535.0 * np.asarray(encoded["span"])
        np.testing.assert_array_equal(by_hand, decode_positions(encoded, want.shape[1]))
        tolerance = QUANT_TOLERANCE * np.asarray(encoded["span"]) + 1e-9
        assert (np.abs(by_hand - want) <= tolerance).all()
        assert np.asarray(encoded["span"]).max() < 1000  # the clip's own box: centimetres here
        assert tolerance.max() < 0.01  # under 0.1 mm


def test_encoding_edge_cases():
    p = np.zeros((3, 2, 3))
    p[:, 1, 0] = [0.0, 1.0, 2.0]
    p[1, 0] = np.nan
    e = encode_positions(p)
    assert e["span"] == [2.0, 0.0, 0.0]
    d = decode_positions(e, 2)
    assert d[1, 0].tolist() == e["lo"]  # non-finite -> lo
    np.testing.assert_allclose(d[:, 1, 0], [0, 1, 2], atol=2 * QUANT_TOLERANCE)
    assert encode_positions(np.full((1, 1, 3), np.nan))["span"] == [0.0, 0.0, 0.0]


def test_frames_are_kept_at_most_30_a_second():
    assert MAX_FPS == 30
    assert [review._frame_step(f) for f in (24, 30, 50, 60, 120, 0, float("nan"))] == [1, 1, 2, 2, 4, 1, 1]


def test_empty_input_says_there_are_no_rows(tmp_path):
    index = write_review([], tmp_path / "empty", signals=SIGNALS)
    parsed, data = _parse(index)
    assert data["rows"] == []
    assert "There are no rows to review." in " ".join(parsed.text)
    assert list((tmp_path / "empty" / "clips").iterdir()) == []


def test_a_rewrite_replaces_the_clips_and_row_ids_must_be_unique(tmp_path):
    write_review(synthetic_rows(4, frames=5, errors=0), tmp_path, signals=SIGNALS)
    write_review(synthetic_rows(2, frames=5, errors=0), tmp_path, signals=SIGNALS)
    assert sorted(p.name for p in (tmp_path / "clips").iterdir()) == ["0.js", "1.js"]
    twice = synthetic_rows(2, frames=5, errors=0)
    twice[1].row_id = twice[0].row_id
    with pytest.raises(ValueError, match="appears twice"):
        write_review(twice, tmp_path / "b", signals=SIGNALS)


def test_text_cannot_close_the_data_script(tmp_path):
    row = ReviewRow("x</script><script>alert(1)</script>", {"clip": "</script>", "verdict": "error"}, 30.0)
    index = write_review([row], tmp_path, signals=[])
    text = index.read_text()
    assert text.count("</script>") == 2  # the data script's and review.js's own
    _, data = _parse(index)
    assert data["rows"][0][0] == row.row_id and data["rows"][0][3] == "</script>"


def test_progress_counts_rows(tmp_path):
    seen = []
    write_review(synthetic_rows(3, frames=4), tmp_path, signals=SIGNALS, progress=seen.append)
    assert seen == [1, 2, 3]


def _name_group_ids(skeleton):
    ids, done = np.zeros(skeleton.num_joints, dtype=np.int64), np.zeros(skeleton.num_joints, dtype=bool)
    for g, members in enumerate(body_part_groups(skeleton)):
        for j in members:
            if not done[j]:
                ids[j], done[j] = g, True
    return ids


@pytest.mark.parametrize("rig", [dict(), dict(fingers=False, accessories=False), dict(pelvis=True),
                                 dict(scale=2.0, limb_scale=1.3, spine_joints=2)])
def test_figure_groups_find_the_body_parts_without_names(rig):
    skeleton = humanoid_skeleton(**rig)
    motion = procedural_motion(skeleton, frames=10, fps=30, turn=25)
    positions = fk_positions(skeleton.parents, motion.rotations, motion.translations)
    want = _name_group_ids(skeleton)
    np.testing.assert_array_equal(figure_groups(skeleton.parents, positions), want)
    turned = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # facing +X instead of +Z
    np.testing.assert_array_equal(figure_groups(skeleton.parents, positions @ turned.T), want)


def test_figure_groups_of_a_chain_are_torso_and_given_groups_win(tmp_path):
    chain = np.array([-1, 0, 1, 2, 3, 4])
    assert figure_groups(chain, np.random.default_rng(0).normal(size=(2, 6, 3))).tolist() == [0] * 6
    figure = ReviewFigure("chain", chain, np.random.default_rng(1).normal(size=(3, 6, 3)), 1.7)
    figure.groups = np.array([0, 1, 2, 3, 4, 5])
    write_review([ReviewRow("c", {"verdict": "ok"}, 30.0, lambda: (figure, figure))], tmp_path, signals=[])
    _, body = _asset(tmp_path / "clips" / "0.js")
    assert body["figures"][0]["groups"] == [0, 1, 2, 3, 4, 5]


def test_colours_are_the_renders():
    from palum.evaluate.render import GROUP_COLOURS as RENDER_COLOURS

    assert GROUP_COLOURS == RENDER_COLOURS


def test_review_command_writes_the_page_and_names_the_folder_on_error(tmp_path, monkeypatch):
    """The command with a stand-in for pipeline.quality.review_rows.review_rows (the loader)."""
    import pipeline.quality.review_rows as loader
    from cli.main import cli

    def fake(results):
        if "missing" in str(results):
            raise ValueError("not a results folder (no parts/)")
        return synthetic_rows(3, frames=6), SIGNALS

    monkeypatch.setattr(loader, "review_rows", fake, raising=False)
    result = CliRunner().invoke(cli, ["review", str(tmp_path / "results"), "--out", str(tmp_path / "page")])
    assert result.exit_code == 0, result.output
    assert f"wrote {tmp_path / 'page' / 'index.html'}" in result.output and "3 rows, 2 with motion" in result.output
    assert "file://" in result.output
    _, data = _parse(tmp_path / "page" / "index.html")
    assert data["title"] == "palum-batch review: results"
    bad = CliRunner().invoke(cli, ["review", str(tmp_path / "missing"), "--out", str(tmp_path / "p2")])
    assert bad.exit_code == 1 and f"{tmp_path / 'missing'}: not a results folder" in bad.output
