"""How much a cell of the evaluation table can be trusted: its number of pairs, the standard error
of its value and whether palum's lead over copy is beyond the noise (issue 21, item 10).

A cell's value is the mean over its character pairs of the mean over each character pair's clips
(:func:`palum.evaluate.run.aggregate_cells`), i.e. a weighted mean ``sum_i w_i y_i`` of the per-pair
errors ``y_i`` with ``w_i = 1 / (K n_k)`` (``K`` character pairs in the cell, ``n_k`` pairs in the
character pair of pair ``i``). Its standard error, the pairs taken as ``n`` independent draws::

    se = sqrt(n / (n - 1) * sum_i w_i**2 (y_i - mean)**2)

which is the usual ``std(y, ddof=1) / sqrt(n)`` when every character pair has the same number of
pairs (undefined, NaN, with fewer than 2 pairs). Pairs that share a clip or a character are not
independent, so read it as the size of the noise, not as an exact interval.

The difference ``copy - palum`` of a cell is the same weighted mean of the per-pair differences
on the pairs both methods scored (so it is the difference of the two cell values when neither
failed a pair), with the same standard error: the two methods are scored on the same pairs, and
the paired error is far smaller than either method's own. A ``mean`` column's value is the mean
of the non-empty scenario cells; its standard error ``sqrt(sum se**2) / cells``. A difference is
*within the noise* when ``|difference| < NOISE_Z * se``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd

from pipeline.splits import KINDS, SCENARIOS

__all__ = ["NOISE_Z", "weighted_mean_se", "cell_statistics", "confidence_metrics"]

#: A difference below this many standard errors is "within the noise" (about a 95% interval).
NOISE_Z = 2.0
AHEAD, BEHIND, NOISE, TOO_FEW = "palum ahead", "copy ahead", "within the noise", "too few pairs"


def weighted_mean_se(values: Sequence[float], groups: Sequence) -> tuple[float, float, int]:
    """(mean over the groups of each group's mean, its standard error, pairs) of ``values``
    (each pair's group in ``groups``); see the module docstring. NaN values are left out."""
    frame = pd.DataFrame({"y": np.asarray(values, dtype=float), "g": list(groups)})
    frame = frame[np.isfinite(frame["y"])]
    n = len(frame)
    if n == 0:
        return math.nan, math.nan, 0
    sizes = frame.groupby("g", sort=False)["y"].transform("size").to_numpy(dtype=float)
    weights = 1.0 / (sizes * frame["g"].nunique())
    y = frame["y"].to_numpy()
    mean = float(np.sum(weights * y))
    if n < 2:
        return mean, math.nan, n
    return mean, float(math.sqrt(n / (n - 1) * np.sum(weights ** 2 * (y - mean) ** 2))), n


def cell_statistics(scores: pd.DataFrame, value: str = "error") -> pd.DataFrame:
    """One row per (method, scenario, kind) of the ok pairs: ``mean`` (the cell value),
    ``standard_error`` and ``pairs``."""
    ok = scores[(scores["status"] == "ok") & np.isfinite(scores[value].astype(float))]
    rows = []
    for (method, scenario, kind), part in ok.groupby(["method", "scenario", "kind"], sort=True):
        mean, se, n = weighted_mean_se(part[value], list(zip(part["source_character"], part["target_character"])))
        rows.append({"method": method, "scenario": scenario, "kind": kind, "mean": mean, "standard_error": se,
                     "pairs": n})
    return pd.DataFrame(rows, columns=["method", "scenario", "kind", "mean", "standard_error", "pairs"])


def _paired_differences(scores: pd.DataFrame, minuend: str, subtrahend: str, value: str) -> pd.DataFrame:
    key = ["scenario", "kind", "source_character", "clip", "target_character"]
    ok = scores[(scores["status"] == "ok") & np.isfinite(scores[value].astype(float))]
    both = ok[ok["method"] == minuend][key + [value]].merge(ok[ok["method"] == subtrahend][key + [value]], on=key,
                                                          suffixes=("_a", "_b"))
    both[value] = both[f"{value}_a"] - both[f"{value}_b"]
    both["method"], both["status"] = "difference", "ok"
    return cell_statistics(both, value)


def _none(x: float):
    return None if x is None or not math.isfinite(x) else float(x)


def _columns(stats: pd.DataFrame) -> dict:
    """{kind: {scenario | "mean": (value, se, pairs)}} of one method's cell statistics."""
    out = {}
    for kind in KINDS:
        cells = {s: (math.nan, math.nan, 0) for s in SCENARIOS}
        for r in stats[stats["kind"] == kind].itertuples(index=False):
            if r.scenario in cells:
                cells[r.scenario] = (r.mean, r.standard_error, int(r.pairs))
        filled = [cells[s] for s in SCENARIOS if cells[s][2] > 0]
        if filled:
            se = math.sqrt(sum(c[1] ** 2 for c in filled)) / len(filled)  # NaN if any cell's is
            cells["mean"] = (float(np.mean([c[0] for c in filled])), se, sum(c[2] for c in filled))
        else:
            cells["mean"] = (math.nan, math.nan, 0)
        out[kind] = cells
    return out


def verdict(difference: float, se: float, pairs: int) -> str | None:
    """palum ahead / copy ahead / within the noise / too few pairs (None for an empty cell) of a
    ``copy - palum`` difference."""
    if pairs == 0:
        return None
    if not math.isfinite(se):
        return TOO_FEW
    if abs(difference) < NOISE_Z * se:
        return NOISE
    return AHEAD if difference > 0 else BEHIND


def confidence_metrics(scores: pd.DataFrame, methods: Sequence[str], value: str = "error") -> dict:
    """The metrics.json entries of the module docstring: ``standard_error`` and ``scored_pairs``
    ({method: {kind: {column: ...}}}, the mean column counting the pairs of its cells), and, when
    both palum and copy were run, ``difference`` (copy - palum: value, standard error, pairs and
    verdict per column)."""
    stats = cell_statistics(scores, value)
    per = {m: _columns(stats[stats["method"] == m]) for m in methods}
    out = {
        "confidence": {"standard_error": "of each cell's value, its pairs taken as independent draws "
                                         "(palum/evaluate/confidence.py); a difference within "
                                         f"{NOISE_Z:g} standard errors is within the noise",
                       "noise_z": NOISE_Z},
        "standard_error": {m: {k: {c: _none(v[1]) for c, v in cols.items()} for k, cols in per[m].items()}
                           for m in methods},
        "scored_pairs": {m: {k: {c: int(v[2]) for c, v in cols.items()} for k, cols in per[m].items()}
                         for m in methods},
    }
    if "palum" in methods and "copy" in methods:
        diff = _columns(_paired_differences(scores, "copy", "palum", value))
        out["difference"] = {
            "of": "copy - palum (positive: palum lower, i.e. ahead)",
            "value": {k: {c: _none(v[0]) for c, v in cols.items()} for k, cols in diff.items()},
            "standard_error": {k: {c: _none(v[1]) for c, v in cols.items()} for k, cols in diff.items()},
            "pairs": {k: {c: int(v[2]) for c, v in cols.items()} for k, cols in diff.items()},
            "verdict": {k: {c: verdict(*v) for c, v in cols.items()} for k, cols in diff.items()},
        }
    return out
