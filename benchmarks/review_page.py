"""Size and opening time of the static review page (pipeline.quality.review) for many rows.

    python benchmarks/review_page.py                       # 10,000 rows of 120 frames, ~25 joints
    python benchmarks/review_page.py --rows 1000 --out /tmp/review --keep
    python benchmarks/review_page.py --rows 200 --loads 1 --screenshot reports/review/synthetic.png

Writes a page of synthetic rows (tests/review_fixtures.py: the procedural rigs walking; every row
loads the same two figures, so writing measures the encoding, not the motion), then opens it in
headless Chromium over the DevTools protocol (tests/headless_chromium.py) ``--loads`` times and
reports the median of:

* table rendered: navigation start -> the first page of rows in the DOM (the page's script runs
  at the end of <body>, before DOMContentLoaded: parsing the rows' JSON is inside this time);
* DOMContentLoaded and load event end, from navigation start;
* sort: one click on a signal's header, the 10,000 rows re-sorted and the page redrawn;
* player: a click on a row -> its clip's <script> loaded, decoded and the first frame drawn.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import cpu_model, git_state, machine_load  # noqa: E402
from headless_chromium import Chromium  # noqa: E402
from review_fixtures import SIGNALS, synthetic_rows  # noqa: E402

from pipeline.quality.review import write_review  # noqa: E402


def folder_bytes(folder: Path) -> tuple[int, int]:
    total = files = 0
    for root, _, names in os.walk(folder):
        for name in names:
            total += os.path.getsize(os.path.join(root, name))
            files += 1
    return total, files


def measure_load(browser: Chromium, url: str) -> dict:
    start = time.perf_counter()
    browser.navigate(url)
    browser.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
    wall = time.perf_counter() - start
    timing = browser.evaluate("""(() => { const n = performance.getEntriesByType('navigation')[0];
        return {rendered: window.palumReview.renderedAt, dcl: n.domContentLoadedEventEnd, load: n.loadEventEnd,
                rows: document.querySelectorAll('tbody tr').length}; })()""")
    sort = browser.evaluate("""(() => { const t = performance.now(); window.palumReview.sortBy('foot_skate');
        return performance.now() - t; })()""")
    browser.evaluate("window.__t0 = performance.now()")
    browser.click("tbody tr:nth-child(3) td.clip")
    browser.wait_for("window.palumReview.player.clip !== null")
    player = browser.evaluate("performance.now() - window.__t0")
    return {**timing, "wall": wall * 1000, "sort": sort, "player": player}


def save_screenshot(browser: Chromium, path: Path) -> None:
    """The viewport with row 2 (turning 25 degrees a second) open, paused at its 46th frame."""
    browser.navigate(browser.evaluate("location.href"))
    browser.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
    browser.click("tbody tr:nth-child(3) td.clip")
    browser.wait_for("window.palumReview.player.clip !== null")
    browser.click("#p-play")
    browser.evaluate("(() => { const r = document.getElementById('p-scrub'); r.value = '45';"
                     " r.dispatchEvent(new Event('input')); })()")
    browser.send("Emulation.setDeviceMetricsOverride", width=1100, height=760, deviceScaleFactor=1, mobile=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(browser.screenshot())
    print(f"  screenshot: {path} ({path.stat().st_size:,} bytes)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, default=10_000)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--fps", type=float, default=30.0, help="clip rate (above 30 the page keeps every n-th frame)")
    parser.add_argument("--loads", type=int, default=3, help="page opens to take the median of")
    parser.add_argument("--out", type=Path, default=None, help="where to write the page (default: a temporary folder)")
    parser.add_argument("--keep", action="store_true", help="keep the page (with --out)")
    parser.add_argument("--screenshot", type=Path, default=None,
                        help="also save a PNG of the page with the player open (a turning row, paused)")
    args = parser.parse_args()

    out = args.out or Path(tempfile.mkdtemp(prefix="review-bench-"))
    try:
        rows = synthetic_rows(args.rows, frames=args.frames, fps=args.fps, errors=max(1, args.rows // 100),
                              shared=args.screenshot is None)
        start = time.perf_counter()
        index = write_review(rows, out, signals=SIGNALS, title=f"benchmark: {args.rows} rows")
        write_s = time.perf_counter() - start
        total, files = folder_bytes(out)
        clip_sizes = [p.stat().st_size for p in (out / "clips").iterdir()]
        with Chromium(width=1400, height=1000, timeout=120) as browser:
            loads = [measure_load(browser, index.resolve().as_uri()) for _ in range(args.loads)]
            if args.screenshot:
                save_screenshot(browser, args.screenshot)
            errors = browser.errors()
        med = {k: statistics.median(load[k] for load in loads) for k in loads[0]}
        print(f"review page: {args.rows} rows x {args.frames} frames at {args.fps:g} fps, "
              f"{rows[0].load()[0].positions.shape[1]} + {rows[0].load()[1].positions.shape[1]} joints")
        print(f"  code {git_state()}; {cpu_model()}; {machine_load()}")
        print(f"  write_review: {write_s:.1f} s ({1000 * write_s / args.rows:.2f} ms a row)")
        print(f"  index.html: {index.stat().st_size:,} bytes; folder: {total:,} bytes in {files:,} files; "
              f"clip asset: {statistics.median(clip_sizes):,.0f} bytes (median of {len(clip_sizes):,})")
        print(f"  open in headless Chromium (median of {args.loads}): table rendered {med['rendered']:.0f} ms, "
              f"DOMContentLoaded {med['dcl']:.0f} ms, load {med['load']:.0f} ms after navigation start "
              f"({med['wall']:.0f} ms wall, navigate -> rendered, over CDP); {int(med['rows'])} rows in the DOM")
        print(f"  sort {args.rows:,} rows by a signal: {med['sort']:.0f} ms; open a row's player: {med['player']:.0f} ms")
        print(f"  console errors: {errors or 'none'}")
    finally:
        if not (args.out and args.keep):
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
