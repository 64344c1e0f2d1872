"""The review page in a real browser: headless Chromium over the DevTools protocol
(tests/headless_chromium.py), the page opened from file://. Loads with no console errors, sorts on
a header click, filters, plays a row, draws both figures, keeps and exports marks. Skipped where
no `chromium` is installed."""

from __future__ import annotations

import json
import re
import time

import pytest

from headless_chromium import Chromium, find_chromium, png_pixels
from pipeline.quality.review import GROUP_COLOURS, write_review
from review_fixtures import SIGNALS, synthetic_rows

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason="no chromium on PATH (apt-get install chromium): the browser tests need it")

ROWS = 250


@pytest.fixture(scope="module")
def index(tmp_path_factory):
    return write_review(synthetic_rows(ROWS, frames=60, fps=60.0, errors=3), tmp_path_factory.mktemp("page"),
                        signals=SIGNALS, title="browser test")


@pytest.fixture(scope="module")
def browser():
    with Chromium(width=1280, height=1000) as chromium:
        yield chromium


@pytest.fixture
def page(browser, index):
    """The page freshly opened, with no marks kept from an earlier test."""
    browser.navigate(index.resolve().as_uri())
    browser.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
    browser.evaluate("localStorage.clear()")
    browser.navigate(index.resolve().as_uri())
    browser.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
    return browser


def _column(browser, key: str) -> list[str]:
    k = browser.evaluate(f"[...document.querySelectorAll('thead th')].findIndex(th => th.dataset.key === '{key}')")
    return browser.evaluate(f"[...document.querySelectorAll('tbody tr')].map(tr => tr.children[{k}].textContent)")


def _frame(browser) -> int:
    text = browser.evaluate("document.getElementById('p-frame').textContent")
    return int(re.match(r"frame (\d+)/", text).group(1))


def test_the_page_loads_with_no_console_errors(page):
    assert page.evaluate("document.querySelectorAll('tbody tr').length") == 100  # one page, not all rows
    assert page.evaluate("document.getElementById('count').textContent").startswith(f"1\u2013100 of {ROWS} rows shown")
    assert page.evaluate("document.getElementById('page').textContent") == "page 1 of 3"
    assert page.errors() == []


def test_a_header_click_sorts_and_a_second_reverses_with_nulls_last(page):
    before = _column(page, "clip")
    page.click("thead th[data-key='foot_skate']")
    assert _column(page, "clip") != before
    ascending = [float(v) for v in _column(page, "foot_skate")]  # no empty cell: NaN sorts last
    assert ascending == sorted(ascending) and len(ascending) == 100
    page.click("thead th[data-key='foot_skate']")
    descending = [float(v) for v in _column(page, "foot_skate")]
    assert descending == sorted(descending, reverse=True) and descending[0] > ascending[-1]
    assert "sorted-desc" in page.evaluate("document.querySelector(\"th[data-key='foot_skate']\").className")
    page.click("#next-page")
    page.click("#next-page")
    last = _column(page, "foot_skate")
    assert last[-1] == "" and all(v == "" for v in last[last.index(""):])  # NaN last, descending too
    page.click("thead th[data-key='clip']")
    clips = _column(page, "clip")
    assert clips == sorted(clips) and clips[0] == "Walk 00000"
    assert "sorted-asc" in page.evaluate("document.querySelector(\"th[data-key='clip']\").className")
    assert page.errors() == []


def test_filters_and_the_count(page):
    page.evaluate("(() => { const s = document.getElementById('f-verdict'); s.value = 'error';"
                  " s.dispatchEvent(new Event('change')); })()")
    assert set(_column(page, "verdict")) == {"error"} and len(_column(page, "verdict")) == 3
    assert page.evaluate("document.getElementById('count').textContent").startswith(f"1\u20133 of 3 rows shown ({ROWS} in all)")
    page.evaluate("(() => { const s = document.getElementById('f-target'); s.value = 'Giant';"
                  " s.dispatchEvent(new Event('change')); })()")
    assert set(_column(page, "target")) <= {"Giant"}
    assert page.errors() == []


def test_clicking_a_row_plays_it(page):
    page.click("tbody tr:nth-child(4) td.clip")
    page.wait_for("window.palumReview.player.clip !== null")
    first = _frame(page)
    time.sleep(0.4)
    second = _frame(page)
    assert second > first or second < first - 10  # it advanced (or looped over the end)
    assert page.evaluate("window.palumReview.player.playing") is True
    assert page.evaluate("document.getElementById('p-frame').textContent").endswith("/30  (30 fps)")  # 60 fps stored at 30
    page.click("#p-play")  # pause
    paused = _frame(page)
    time.sleep(0.3)
    assert _frame(page) == paused
    page.evaluate("(() => { const r = document.getElementById('p-scrub'); r.value = '20';"
                  " r.dispatchEvent(new Event('input')); })()")
    assert _frame(page) == 21
    assert page.errors() == []


def _colour_pixels(rows, x0: int, x1: int, colour, tol: int = 40) -> int:
    n = 0
    for row in rows:
        for x in range(x0, x1):
            r, g, b = row[3 * x:3 * x + 3]
            if abs(r - colour[0]) + abs(g - colour[1]) + abs(b - colour[2]) <= tol:
                n += 1
    return n


def test_the_player_draws_both_figures(page):
    page.click("tbody tr:nth-child(2) td.clip")
    page.wait_for("window.palumReview.player.clip !== null")
    page.click("#p-play")  # pause, so the screenshot is one frame
    rect = page.evaluate("(() => { const r = document.getElementById('p-canvas').getBoundingClientRect();"
                         " return {x: r.left, y: r.top, width: r.width, height: r.height}; })()")
    png = page.screenshot(rect)
    try:
        import io

        from PIL import Image

        image = Image.open(io.BytesIO(png)).convert("RGB")
        width, height = image.size
        raw = image.tobytes()
        rows = [raw[y * 3 * width:(y + 1) * 3 * width] for y in range(height)]
    except ImportError:
        width, height, rows = png_pixels(png)
    assert width == 760 and height == 400
    body = rows[30:]  # below the panel titles
    for half in ((0, width // 2), (width // 2, width)):
        for group in ("left_leg", "right_leg", "left_arm", "right_arm", "head"):
            assert _colour_pixels(body, *half, GROUP_COLOURS[group], tol=30) > 20, (half, group)
        non_white = sum(1 for row in body for x in range(*half) if row[3 * x:3 * x + 3] != b"\xff\xff\xff")
        assert non_white > 1500, half
    assert page.errors() == []


def test_marks_persist_and_export(page):
    page.click("tbody tr:nth-child(1) button.mark.accepted")
    page.click("tbody tr:nth-child(2) td.clip")
    page.wait_for("window.palumReview.player.clip !== null")
    page.click("#p-reject")
    ids = page.evaluate("[...document.querySelectorAll('tbody tr')].slice(0, 2).map(tr => tr.title)")
    stored = page.evaluate("JSON.stringify(Object.fromEntries(Object.entries(localStorage)))")
    (key, value), = json.loads(stored).items()
    assert key.startswith("palum-review:") and json.loads(value) == {ids[0]: "accepted", ids[1]: "rejected"}
    page.navigate(page.evaluate("location.href"))
    page.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
    assert page.evaluate("document.querySelector('tbody tr:nth-child(1) button.accepted').classList.contains('on')")
    csv = page.evaluate("window.palumReview.marksCsv()").splitlines()
    assert csv[0] == "row_id,source_character,clip,target,verdict,mark"
    assert [line.split(",")[0] for line in csv[1:]] == ids and csv[1].endswith(",accepted")
    assert csv[2].split(",")[1:3] == ["Walker", "Walk 00001"]
    exported = json.loads(page.evaluate("window.palumReview.marksJson()"))
    assert [m["mark"] for m in exported["marks"]] == ["accepted", "rejected"]
    page.click("#export-csv")  # a Blob download: no error
    page.click("#export-json")
    page.evaluate("(() => { const s = document.getElementById('f-mark'); s.value = 'rejected';"
                  " s.dispatchEvent(new Event('change')); })()")
    assert page.evaluate("document.querySelectorAll('tbody tr').length") == 1
    assert page.errors() == []


def test_an_error_row_has_no_player(page):
    page.evaluate("(() => { const s = document.getElementById('f-verdict'); s.value = 'error';"
                  " s.dispatchEvent(new Event('change')); })()")
    page.click("tbody tr:nth-child(1) td.clip")
    assert "no motion" in page.evaluate("document.getElementById('p-body').textContent")
    assert page.evaluate("document.getElementById('p-canvas')") is None
    assert page.errors() == []


def test_the_error_check_sees_errors(page):
    """The checks above would see a console error, an uncaught exception and a missing file."""
    page.evaluate("console.error('deliberate'); setTimeout(() => { throw new Error('thrown'); }, 0);"
                  " document.head.appendChild(Object.assign(document.createElement('script'), {src: 'clips/nope.js'}))")
    time.sleep(0.3)
    errors = " | ".join(page.errors())
    assert "deliberate" in errors and "thrown" in errors and "nope.js" in errors, errors
