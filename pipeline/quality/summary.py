"""The one-line quality summary that ``palum-batch qa`` and ``retarget`` print, and the per-key
tables ``inspect`` shows, from rows of verdicts (pipeline.quality.verdict).

A row is a mapping with at least ``source_character``, ``clip``, ``target``, ``status`` ("ok" |
"error"), ``verdict`` ("ok" | "review" | "bad" | "error") and ``flags`` (a list of rule names). A
row whose status is "error" counts as ``error`` whatever its verdict. Pure Python, no imports
beyond the standard library.
"""

from __future__ import annotations

from typing import Iterable, Mapping

__all__ = ["row_verdict", "quality_summary", "worst_row", "counts_by"]

_ORDER = ("ok", "review", "bad", "error")


def row_verdict(row: Mapping) -> str:
    """The row's verdict: "error" for an error row (status "error" or verdict "error"), else its
    verdict ("ok" when it has none)."""
    if row.get("status", "ok") == "error":
        return "error"
    return str(row.get("verdict") or "ok")


def _flags(row: Mapping) -> list[str]:
    return [str(f) for f in (row.get("flags") or [])]


def worst_row(rows: Iterable[Mapping]) -> Mapping | None:
    """The bad row with the most flags (else the review row with the most), ties by the first;
    None when every row is ok or an error."""
    best, best_key = None, None
    for row in rows:
        level = {"bad": 2, "review": 1}.get(row_verdict(row), 0)
        if not level:
            continue
        key = (level, len(_flags(row)))
        if best_key is None or key > best_key:
            best, best_key = row, key
    return best


def quality_summary(rows: Iterable[Mapping]) -> str:
    """``3,812 rows: 3,790 ok, 19 review, 3 bad (worst: <source>/<clip> -> <target>: <flags>)``;
    ``, N error`` after ``bad`` when there are error rows; no ``(worst: ...)`` when no row is bad
    or review."""
    rows = list(rows)
    counts = dict.fromkeys(_ORDER, 0)
    for row in rows:
        counts[row_verdict(row)] = counts.get(row_verdict(row), 0) + 1
    parts = [f"{counts['ok']:,} ok", f"{counts['review']:,} review", f"{counts['bad']:,} bad"]
    if counts["error"]:
        parts.append(f"{counts['error']:,} error")
    text = f"{len(rows):,} {'row' if len(rows) == 1 else 'rows'}: {', '.join(parts)}"
    worst = worst_row(rows)
    if worst is not None:
        text += (f" (worst: {worst.get('source_character', '')}/{worst.get('clip', '')} -> "
                 f"{worst.get('target', '')}: {', '.join(_flags(worst)) or row_verdict(worst)})")
    return text


def counts_by(rows: Iterable[Mapping], key: str) -> dict[str, dict[str, int]]:
    """{value of ``key``: {"rows": n, "ok": .., "review": .., "bad": .., "error": ..}}, most rows
    first (ties by value). ``key`` "flags" counts each row once under each of its flags (rows
    without flags do not appear); any other key is a column (``target``, ``source_character``)."""
    table: dict[str, dict[str, int]] = {}
    for row in rows:
        values = _flags(row) if key == "flags" else [str(row.get(key, ""))]
        verdict = row_verdict(row)
        for value in values:
            entry = table.setdefault(value, {"rows": 0, **dict.fromkeys(_ORDER, 0)})
            entry["rows"] += 1
            entry[verdict] = entry.get(verdict, 0) + 1
    return dict(sorted(table.items(), key=lambda item: (-item[1]["rows"], item[0])))
