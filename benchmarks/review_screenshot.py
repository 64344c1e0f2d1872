"""A screenshot of a review page (`palum-batch review RESULTS --out PAGE`) in headless Chromium:
the table sorted by one signal, largest first, and the top row's player open, paused at a frame.

    python benchmarks/review_screenshot.py PAGE --out reports/review/mixamo.png [--sort pose_deviation] [--frame 40] [--clip Walk]

Needs Debian's `chromium` (tests/headless_chromium.py drives it over the DevTools protocol).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
from headless_chromium import Chromium  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("page", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--sort", default="pose_deviation")
    parser.add_argument("--frame", type=int, default=40)
    parser.add_argument("--clip", default="", help="only rows whose clip name contains this (the page's clip filter)")
    args = parser.parse_args()
    with Chromium(width=1100, height=760) as browser:
        browser.navigate((args.page / "index.html").resolve().as_uri())
        browser.wait_for("window.palumReview && window.palumReview.renderedAt !== null")
        if args.clip:
            browser.evaluate(f"(() => {{ const e = document.getElementById('f-clip'); e.value = {args.clip!r};"
                             " e.dispatchEvent(new Event('input')); })()")
        browser.evaluate(f"window.palumReview.sortBy({args.sort!r}); window.palumReview.sortBy({args.sort!r})")
        browser.click("tbody tr:nth-child(1) td.clip")
        browser.wait_for("window.palumReview.player.clip !== null")
        browser.click("#p-play")
        browser.evaluate(f"(() => {{ const r = document.getElementById('p-scrub'); r.value = '{args.frame}';"
                         " r.dispatchEvent(new Event('input')); })()")
        errors = [e for e in browser.events if e.get("method") in ("Runtime.exceptionThrown",)]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(browser.screenshot())
    print(f"{args.out}: {args.out.stat().st_size:,} bytes; {len(errors)} page errors")


if __name__ == "__main__":
    main()
