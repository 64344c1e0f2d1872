"""The words a run ends with: verdict counts, the worst row, counts per target and per flag.

Rows are dicts with at least ``source_character``, ``clip``, ``target``, ``status``, ``verdict``
and ``flags`` (results rows, qa rows). Error rows (status != "ok") count as ``error``; rows
written without scoring (verdict "") as ``unscored``.
"""

from __future__ import annotations

import collections
from typing import Iterable, Mapping, Sequence

__all__ = ["verdict_of", "verdict_counts", "worst_rows", "quality_summary", "counts_by", "results_quality"]

_ORDER = ("ok", "review", "bad", "error", "unscored")


def verdict_of(row: Mapping) -> str:
    """``ok`` | ``review`` | ``bad`` | ``error`` | ``unscored`` of one row."""
    if (row.get("status") or "ok") != "ok":
        return "error"
    return row.get("verdict") or "unscored"


def verdict_counts(rows: Iterable[Mapping]) -> dict[str, int]:
    """{verdict: rows}, every verdict of :data:`_ORDER` present (0 where none)."""
    counts = collections.Counter(verdict_of(r) for r in rows)
    return {v: int(counts.get(v, 0)) for v in _ORDER}


def worst_rows(rows: Sequence[Mapping], limit: int = 10) -> list[Mapping]:
    """The bad rows, then the review rows, most flags first (ties: plan order)."""
    rank = {"bad": 0, "review": 1}
    scored = [(rank[verdict_of(r)], -len(r.get("flags") or ()), i) for i, r in enumerate(rows)
              if verdict_of(r) in rank]
    return [rows[i] for _, _, i in sorted(scored)[:limit]]


def _describe(row: Mapping) -> str:
    flags = ", ".join(row.get("flags") or ()) or "no flags"
    return f"{row['source_character']}/{row['clip']} -> {row['target']}: {flags}"


def quality_summary(rows: Sequence[Mapping]) -> str:
    """``3,812 rows: 3,790 ok, 19 review, 3 bad (worst: Aj/Walk -> Goblin_m: upright, pose)``; error
    and unscored rows are counted where there are any."""
    counts = verdict_counts(rows)
    parts = [f"{counts[v]:,} {v}" for v in ("ok", "review", "bad")]
    parts += [f"{counts[v]:,} {v}" for v in ("error", "unscored") if counts[v]]
    line = f"{len(rows):,} row{'s' if len(rows) != 1 else ''}: " + ", ".join(parts)
    worst = worst_rows(rows, 1)
    return line + (f" (worst: {_describe(worst[0])})" if worst else "")


def counts_by(rows: Iterable[Mapping], key: str) -> dict[str, dict[str, int]]:
    """{value: verdict counts} per ``key`` ("target", "source_character") or, with ``key="flag"``,
    {flag: verdict counts of the rows that carry it}."""
    out: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for row in rows:
        values = (row.get("flags") or ()) if key == "flag" else (row.get(key),)
        for value in values:
            out[str(value)][verdict_of(row)] += 1
    return {k: {v: int(c.get(v, 0)) for v in _ORDER} for k, c in sorted(out.items())}


def results_quality(results_dir, worst: int = 10) -> dict:
    """A results (or qa) folder's quality as plain data: ``rows``, ``summary`` (the line of
    :func:`quality_summary`), ``verdicts``, ``by_target`` and ``by_flag`` (:func:`counts_by`) and
    ``worst`` (up to ``worst`` rows: source_character, clip, target, verdict, flags)."""
    from pipeline.store.results import read_results

    columns = ["source_character", "clip", "target", "status", "error", "verdict", "flags"]
    rows = [{"verdict": "", "flags": [], **r} for r in read_results(results_dir, columns=columns, missing_ok=True)]
    return {"results": str(results_dir), "rows": len(rows), "summary": quality_summary(rows),
            "verdicts": verdict_counts(rows), "by_target": counts_by(rows, "target"),
            "by_flag": counts_by(rows, "flag"),
            "worst": [{k: r[k] for k in ("source_character", "clip", "target", "verdict", "flags")}
                      for r in worst_rows(rows, worst)]}
