"""The static review page (issue 18, item 4): one HTML file and its assets, opened from file://
with no server and no network.

    write_review(rows, "review", signals=[("foot_skate", "foot sliding in contact, heights/s")])

writes::

    review/index.html   the table: every row's fields as JSON inside the page (no motion)
    review/review.js    the page's code, review.css its style (copied from review_page/)
    review/clips/<n>.js the motion of the n-th row (0-based, in the order given), one file per row
                        with motion, loaded by the page only when the row is opened

The table is sortable by every column (nulls, i.e. NaN signals, last either way), filtered by
verdict, target, source character and mark, and drawn one page of :data:`PAGE_ROWS` rows at a
time, so 10,000 rows open as fast as 100. Clicking a row opens the player: source and output side
by side on one <canvas>, in sync, as stick figures (bones from ``parents``, coloured by body part
as palum.evaluate.render colours them, :data:`GROUP_COLOURS`), each in palum.evaluate.render's
fixed three-quarter view (35 degrees of yaw, 15 of elevation, orthographic), the camera following
its root over a floor grid, each scaled by its own ``height`` so both stand the same size on
screen. Marks (accepted / rejected) persist in the browser's localStorage under a key made of the
page's title and row ids, and export as CSV or JSON.

Asset format (``clips/<n>.js``): one call ``palumReviewClip(n, {...})`` with

    fps       playback rate of the stored frames (the row's fps divided by ``step``)
    step      every step-th frame is stored: ``ceil(fps / MAX_FPS)``, so at most 30 frames a second
    frames    stored frame count
    figures   [source, output], each {name, height, parents, groups, lo, span, q}:
              ``q`` is base64 of (frames, joints, 3) little-endian uint16 in C order,
              position = lo + q / 65535 * span per axis, where lo and span are the figure's
              bounding box over the clip (display-world units: Y up, +Z forward, BVH units of
              its rig). Decoding is within half a step, span / 131070 per axis
              (:data:`QUANT_TOLERANCE`): 0.04 mm on a 5 m box. Non-finite positions are stored as lo.
              ``groups`` (J,) index into GROUP_NAMES: the figure's own ``groups`` attribute where
              it has one, else :func:`figure_groups` from the first frame's geometry.

Pure numpy and the standard library; the page loads its clips with <script> tags (Chromium
refuses fetch() of file:// URLs), and references nothing outside its folder.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import shutil
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from pipeline.quality.review_rows import ReviewFigure, ReviewRow
from pipeline.rig.groups import GROUP_COLOURS
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.store.atomic import atomic_write_text

__all__ = ["GROUP_COLOURS", "MAX_FPS", "PAGE_ROWS", "QUANT_TOLERANCE", "TABLE_FIELDS", "decode_positions",
           "encode_positions", "figure_groups", "write_review"]

#: Stored frames per second at most: faster clips keep every ``ceil(fps / MAX_FPS)``-th frame.
MAX_FPS = 30.0
#: Rows the table draws at a time.
PAGE_ROWS = 100
#: Largest decoding error, as a fraction of the figure's bounding-box span on each axis.
QUANT_TOLERANCE = 0.5 / 65535
#: The text columns of the table, before the signals (``flags`` is a list, shown joined).
TABLE_FIELDS = (("source_character", "source character"), ("clip", "clip"), ("target", "target character"),
                ("verdict", "ok | review | bad | error"), ("flags", "signals past their thresholds"))

_ASSETS = Path(__file__).with_name("review_page")
_ASSET_FILES = ("review.js", "review.css")


# ----------------------------------------------------------------------------
# Positions


def encode_positions(positions: np.ndarray) -> dict:
    """(F, J, 3) positions -> {"lo": [3], "span": [3], "q": base64 of uint16 LE (F, J, 3)}.

    Each axis is mapped onto 0..65535 over the clip's bounding box (finite values only; a
    zero-width axis gets span 0 and q 0); non-finite positions are stored as ``lo``."""
    p = np.asarray(positions, dtype=np.float64)
    finite = np.isfinite(p).all(axis=-1)
    if finite.any():
        flat = p[finite]
        lo, hi = flat.min(axis=0), flat.max(axis=0)
    else:
        lo = hi = np.zeros(3)
    span = hi - lo
    safe = np.where(span > 0, span, 1.0)
    q = np.where(finite[..., None], np.round((p - lo) / safe * 65535.0), 0.0)
    q = np.clip(q, 0, 65535).astype("<u2")
    return {"lo": [float(v) for v in lo], "span": [float(v) for v in span],
            "q": base64.b64encode(np.ascontiguousarray(q).tobytes()).decode("ascii")}


def decode_positions(encoded: dict, joints: int) -> np.ndarray:
    """The inverse of :func:`encode_positions`: (F, J, 3) float64, within ``QUANT_TOLERANCE * span``."""
    q = np.frombuffer(base64.b64decode(encoded["q"]), dtype="<u2").astype(np.float64)
    q = q.reshape(-1, joints, 3)
    return np.asarray(encoded["lo"]) + q / 65535.0 * np.asarray(encoded["span"])


# ----------------------------------------------------------------------------
# Body parts without names


def _subtree(children: list[list[int]], j: int) -> list[int]:
    out, todo = [], [j]
    while todo:
        k = todo.pop()
        out.append(k)
        todo.extend(children[k])
    return out


def figure_groups(parents: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(J,) body-part group per joint (index into GROUP_NAMES) from the hierarchy and the first
    frame's geometry alone, for figures that carry no groups of their own.

    The hips are the first joint from the root with two or more children; of their branches the
    one reaching highest is the spine, the two reaching lowest below the hips are the legs (or,
    with one other branch, a pelvis, its first fork's branches). The spine top is the first
    joint up the spine with three or more children: the two whose subtrees reach farthest
    sideways are the arms, the highest of the others the head. Of a pair, the left one is the
    one whose mean position lies farther along ``up x forward`` (Y up), forward read off the
    feet (a leg's deepest joint minus its parent, horizontally: toe minus foot; +Z where that
    is nothing). Everything else, and every figure this does not fit, is torso (0)."""
    parents = np.asarray(parents, dtype=np.int64)
    p0 = np.asarray(positions, dtype=np.float64)[0]
    n = len(parents)
    groups = np.zeros(n, dtype=np.int64)
    if n < 5 or not np.isfinite(p0).all():
        return groups
    children: list[list[int]] = [[] for _ in range(n)]
    roots = [j for j in range(n) if parents[j] < 0]
    for j in range(n):
        if parents[j] >= 0:
            children[int(parents[j])].append(j)
    if len(roots) != 1:
        return groups
    hips = roots[0]
    while len(children[hips]) == 1:
        hips = children[hips][0]
    if len(children[hips]) < 2:
        return groups
    spine = max(children[hips], key=lambda b: p0[_subtree(children, b), 1].max())
    legs = [b for b in children[hips] if b != spine]
    if len(legs) == 1:  # a pelvis joint between the hips and the thighs
        fork = legs[0]
        while len(children[fork]) == 1:
            fork = children[fork][0]
        legs = children[fork]
    legs = sorted((b for b in legs if p0[_subtree(children, b), 1].min() < p0[hips, 1]),
                  key=lambda b: p0[_subtree(children, b), 1].min())[:2]
    forward = np.zeros(3)
    depth = np.zeros(n, dtype=np.int64)
    for j in _subtree(children, roots[0]):  # parents before children
        depth[children[j]] = depth[j] + 1
    for leg in legs:
        end = max(_subtree(children, leg), key=lambda j: depth[j])  # the toe, or the foot
        if end != leg:
            forward += (p0[end] - p0[parents[end]]) * [1.0, 0.0, 1.0]
    if np.linalg.norm(forward) < 1e-9:
        forward = np.array([0.0, 0.0, 1.0])
    left = np.cross([0.0, 1.0, 0.0], forward)

    def assign(pair: list[int], anchor: int, first: int) -> None:
        """The left one of ``pair`` gets group ``first``, the right one ``first + 1``."""
        members = [_subtree(children, b) for b in pair]
        d = [float(np.dot(p0[m].mean(axis=0) - p0[anchor], left)) for m in members]
        order = [0, 1] if d[0] >= d[1] else [1, 0]
        for m, s in zip(members, order):
            groups[m] = first + s

    if len(legs) == 2:
        assign(legs, hips, 1)
    top = spine
    while len(children[top]) == 1:
        top = children[top][0]
    if len(children[top]) >= 3:
        kids = {b: _subtree(children, b) for b in children[top]}
        reach = {b: float(np.linalg.norm((p0[m] - p0[top]) * [1.0, 0.0, 1.0], axis=1).max()) for b, m in kids.items()}
        arms = sorted(kids, key=lambda b: -reach[b])[:2]
        assign(arms, top, 3)
        rest = [b for b in kids if b not in arms]
        head = max(rest, key=lambda b: p0[kids[b], 1].max())
        groups[kids[head]] = 5
    return groups


# ----------------------------------------------------------------------------
# The page


def _figure_asset(figure: ReviewFigure, step: int) -> dict:
    positions = np.asarray(figure.positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] == 0:
        raise ValueError(f"figure {figure.name!r}: positions must be (frames, joints, 3), got {positions.shape}")
    parents = np.asarray(figure.parents, dtype=np.int64).reshape(-1)
    if parents.shape[0] != positions.shape[1]:
        raise ValueError(f"figure {figure.name!r}: {positions.shape[1]} joints but {parents.shape[0]} parents")
    groups = getattr(figure, "groups", None)
    groups = figure_groups(parents, positions) if groups is None else np.asarray(groups, dtype=np.int64)
    height = float(figure.height)
    if not math.isfinite(height) or height <= 0:
        ys = positions[..., 1][np.isfinite(positions[..., 1])]
        height = float(ys.max() - ys.min()) if ys.size else 1.0
    return {"name": str(figure.name), "height": height or 1.0, "parents": [int(p) for p in parents],
            "groups": [int(g) % len(GROUP_NAMES) for g in groups], **encode_positions(positions[::step])}


def _frame_step(fps: float) -> int:
    return max(1, math.ceil(fps / MAX_FPS - 1e-9)) if fps and math.isfinite(fps) and fps > 0 else 1


def clip_asset(row: ReviewRow, index: int) -> str | None:
    """The text of ``clips/<index>.js`` for ``row`` (None for a row with no motion)."""
    if row.load is None:
        return None
    source, output = row.load()
    fps = float(row.fps) if row.fps and math.isfinite(float(row.fps)) and row.fps > 0 else 30.0
    step = _frame_step(fps)
    figures = [_figure_asset(source, step), _figure_asset(output, step)]
    frames = max(len(base64.b64decode(f["q"])) // (6 * len(f["parents"])) for f in figures)
    body = {"fps": fps / step, "step": step, "frames": frames, "figures": figures}
    return f"palumReviewClip({index}, {json.dumps(body, separators=(',', ':'), allow_nan=False)});\n"


def _cell(value, kind: str):
    if kind == "number":
        try:
            v = float(value)
        except (TypeError, ValueError):
            return None
        return v if math.isfinite(v) else None
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, (list, tuple, set, np.ndarray)):
        return ", ".join(str(v) for v in value)
    return str(value)


def _script_json(data) -> str:
    """JSON safe inside <script>: no ``</``, no ``<!--``, no U+2028/2029 surprises."""
    text = json.dumps(data, separators=(",", ":"), allow_nan=False, ensure_ascii=False)
    return (text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def _html_text(text: str) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;"))


_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="icon" href="data:,">
<link rel="stylesheet" href="review.css">
</head>
<body>
<header><h1>{title}</h1><p id="summary">{summary}</p></header>
<section id="player" hidden></section>
<section id="controls"></section>
<main id="table-area">{empty}</main>
<noscript><p>This page needs JavaScript to show its table.</p></noscript>
<script id="review-data" type="application/json">{data}</script>
<script src="review.js"></script>
</body>
</html>
"""


def write_review(rows: Iterable[ReviewRow], out_dir, *, signals: Sequence[tuple[str, str]],
                 title: str = "palum-batch review", progress: Callable[[int], None] | None = None) -> Path:
    """Write the review page of ``rows`` into ``out_dir`` (created; an earlier page's clips/ is
    replaced) and return the path of its ``index.html``.

    ``signals``: (column, description with units) of the numeric columns shown after
    :data:`TABLE_FIELDS`; a row's value is ``row.fields[column]`` (missing or NaN: shown empty,
    sorted last). Each row with ``load`` is loaded once, here, and written as ``clips/<n>.js``
    (n: the row's 0-based position in ``rows``); ``progress(done)`` is called after each row.
    Row ids must be unique. index.html is written last, atomically: a page that opens is complete."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clips = out / "clips"
    if clips.exists():
        shutil.rmtree(clips)
    clips.mkdir()
    for name in _ASSET_FILES:
        shutil.copyfile(_ASSETS / name, out / name)
    columns = [{"key": key, "label": key.replace("_", " "), "kind": "text", "description": desc}
               for key, desc in TABLE_FIELDS]
    columns += [{"key": str(key), "label": str(key).replace("_", " "), "kind": "number", "description": str(desc)}
                for key, desc in signals]
    table, seen = [], set()
    for n, row in enumerate(rows):
        row_id = str(row.row_id)
        if row_id in seen:
            raise ValueError(f"review rows: row id {row_id!r} appears twice")
        seen.add(row_id)
        text = clip_asset(row, n)
        if text is not None:
            (clips / f"{n}.js").write_text(text, encoding="utf-8")
        fields = row.fields or {}
        table.append([row_id, n if text is not None else -1]
                     + [_cell(fields.get(c["key"]), c["kind"]) for c in columns])
        if progress is not None:
            progress(n + 1)
    key = hashlib.sha1("\n".join([title, *(r[0] for r in table)]).encode("utf-8")).hexdigest()[:16]
    data = {"title": title, "page_key": key, "page_rows": PAGE_ROWS, "columns": columns, "rows": table,
            "group_names": list(GROUP_NAMES), "group_colours": [list(GROUP_COLOURS[g]) for g in GROUP_NAMES]}
    summary = f"{len(table)} row{'' if len(table) == 1 else 's'}" if table else "No rows to review."
    empty = "" if table else '<p class="empty">There are no rows to review.</p>'
    page = _PAGE.format(title=_html_text(title), summary=summary, empty=empty, data=_script_json(data))
    atomic_write_text(out / "index.html", page)
    return out / "index.html"
