"""The quality signals (pipeline.quality, issue 18) beside the ground-truth error: each evaluated
row scored against its **source** clip with no ground truth, and how well those signals rank the
rows by their true error.

Per row (:class:`QualityScorer`): the source character's own clip in the dataset and the
predicted positions, both in their rig's own world, go through
``pipeline.quality.score.scoring_rig(rig).motion(positions, fps)`` into
``pipeline.quality.signals.clip_signals`` and ``pipeline.quality.verdict.verdict`` (thresholds
from data_manifests/quality.toml). The columns (:data:`QUALITY_COLUMNS`): one per signal, then
``verdict`` (ok | review | bad; ``error`` where the row was not scored or its signals could not be
computed), ``flags`` (the rules that fired) and ``quality_reason`` (why a scored row has no
signals, else "").

Per method (:func:`quality_metrics`): the Spearman rank correlation of each signal with the true
per-row error over the scored rows where both are finite (:func:`spearman`: pandas ranks, then
Pearson), and each verdict's share of the rows with its mean true error.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from pipeline.quality.score import ScoringRig, scoring_rig
from pipeline.quality.signals import SIGNALS, SIGNAL_NAMES, clip_signals, nan_signals
from pipeline.quality.verdict import VERDICTS, Thresholds, load_thresholds, verdict

from palum.evaluate.report import format_value, nan_to_none

__all__ = ["QUALITY_COLUMNS", "QUALITY_DTYPES", "DERIVED", "QualityScorer", "spearman", "quality_defaults",
           "quality_metrics", "quality_markdown"]

QUALITY_COLUMNS = (*SIGNAL_NAMES, "verdict", "flags", "quality_reason")
QUALITY_DTYPES = {**{name: dtype for name, (dtype, _) in SIGNALS.items()}, "verdict": "object",
                  "flags": "object", "quality_reason": "object"}

#: Two-sided signals (bad on either side of their ideal) ranked by their distance from it too.
DERIVED: dict[str, Callable[[pd.Series], pd.Series]] = {
    "abs(floor_height)": lambda s: s["floor_height"].abs(),
    "abs(prop_height)": lambda s: s["prop_height"].abs(),
    "abs(log(stride_ratio))": lambda s: np.log(s["stride_ratio"].where(s["stride_ratio"] > 0)).abs(),
    "hinge_violations minus source": lambda s: s["hinge_violations"] - s["source_hinge_violations"],
}


def quality_defaults(verdict_value: str = "error", reason: str = "") -> dict:
    """The quality columns of a row without signals (NaN floats, 0 counts)."""
    return {**nan_signals(), "verdict": verdict_value, "flags": [], "quality_reason": reason}


class QualityScorer:
    """Signals and verdicts of evaluated rows against their source clips. ``rig_of(name)``: the
    character's :class:`pipeline.rig.character.Rig` (raises on an unknown one); the scoring rigs
    are cached per character (their canonical world is costly for a rig whose rest is no pose), so
    share one scorer between the methods of an evaluation."""

    def __init__(self, rig_of: Callable[[str], Any], thresholds: Thresholds | None = None):
        self._rig_of = rig_of
        self.thresholds = thresholds if thresholds is not None else load_thresholds()
        self._rigs: dict[str, ScoringRig | str] = {}

    def scoring_rig(self, name: str) -> ScoringRig | str:
        """The character's scoring rig, or why it has none (a message)."""
        if name not in self._rigs:
            try:
                self._rigs[name] = scoring_rig(self._rig_of(name))
            except Exception as exc:  # a rig without a body frame must not lose the error column
                self._rigs[name] = f"{name}: {type(exc).__name__}: {exc}"
        return self._rigs[name]

    def row(self, source_character: str, target_character: str, source_positions: np.ndarray | None,
            predicted: np.ndarray, fps: float) -> dict:
        """The :data:`QUALITY_COLUMNS` of one scored row: ``source_positions`` (F, J, 3) the source's
        clip in its own world (None: not in the dataset), ``predicted`` (F, J, 3) in the target's."""
        if source_positions is None:
            return quality_defaults(reason=f"the dataset has no source clip of {source_character!r}")
        rigs = [self.scoring_rig(source_character), self.scoring_rig(target_character)]
        failed = [r for r in rigs if isinstance(r, str)]
        if failed:
            return quality_defaults(reason="no scoring rig: " + "; ".join(failed))
        source, output = rigs[0].motion(source_positions, fps), rigs[1].motion(predicted, fps)
        signals = clip_signals(source, output)
        value, flags = verdict(signals, self.thresholds)
        return {**signals, "verdict": value, "flags": flags, "quality_reason": ""}


def spearman(x, y) -> tuple[float, int]:
    """(Spearman's rank correlation, n) of ``x`` and ``y`` over the positions where both are finite:
    average ranks for ties (pandas ``rank``), then Pearson's correlation of the ranks. NaN when
    fewer than 3 such positions or either side is constant there."""
    x = pd.Series(np.asarray(x, dtype=np.float64))
    y = pd.Series(np.asarray(y, dtype=np.float64))
    if len(x) != len(y):
        raise ValueError(f"spearman: {len(x)} and {len(y)} values")
    keep = np.isfinite(x.to_numpy()) & np.isfinite(y.to_numpy())
    n = int(keep.sum())
    if n < 3:
        return float("nan"), n
    rx = x[keep].rank(method="average").to_numpy()
    ry = y[keep].rank(method="average").to_numpy()
    rx, ry = rx - rx.mean(), ry - ry.mean()
    norm = math.sqrt(float(np.dot(rx, rx)) * float(np.dot(ry, ry)))
    if norm == 0:
        return float("nan"), n
    return float(np.clip(np.dot(rx, ry) / norm, -1.0, 1.0)), n


def _shown(path: str) -> str:
    """A thresholds file as the report names it: relative to the repository when inside it (the
    default, data_manifests/quality.toml), so a committed report holds no machine's path."""
    from pathlib import Path

    from pipeline.quality.verdict import DEFAULT_THRESHOLDS

    root = DEFAULT_THRESHOLDS.parents[1]
    try:
        return Path(path).resolve().relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _mean(values: pd.Series):
    values = values[np.isfinite(values.to_numpy(dtype=np.float64))]
    return nan_to_none(float(values.mean())) if len(values) else None


def quality_metrics(scores: pd.DataFrame, methods: Sequence[str], thresholds: Thresholds | None = None) -> dict:
    """metrics.json's ``quality`` section: per method the Spearman correlation (and n) of each
    signal (and of :data:`DERIVED`) with the true ``error`` over the scored rows; each verdict's
    rows, share of the method's rows and mean true error; each flag's rows and mean true error."""
    thresholds = thresholds if thresholds is not None else load_thresholds()
    out: dict[str, Any] = {
        "thresholds": {"file": _shown(thresholds.source), "digest": thresholds.digest},
        "correlation": ("Spearman rank correlation between each signal (computed without ground truth, "
                        "against the source clip) and the true per-row error, over the scored rows where both "
                        "are finite"),
        "spearman": {}, "verdicts": {}, "flags": {}, "no_signals": {},
    }
    for m in methods:
        rows = scores[scores["method"] == m]
        scored = rows[rows["status"] == "ok"]
        error = scored["error"].astype(np.float64)
        table = {}
        for name in SIGNAL_NAMES:
            rho, n = spearman(scored[name], error)
            table[name] = {"rho": nan_to_none(rho), "n": n}
        for name, derive in DERIVED.items():
            rho, n = spearman(derive(scored.astype({c: np.float64 for c in SIGNAL_NAMES})), error)
            table[name] = {"rho": nan_to_none(rho), "n": n}
        out["spearman"][m] = table
        total = len(rows)
        out["verdicts"][m] = {
            v: {"rows": int((rows["verdict"] == v).sum()),
                "share": nan_to_none(float((rows["verdict"] == v).sum()) / total) if total else None,
                "mean_error": _mean(rows.loc[(rows["verdict"] == v) & (rows["status"] == "ok"), "error"])}
            for v in VERDICTS}
        flags = {}
        for rule in thresholds.rules:
            fired = scored["flags"].map(lambda f, name=rule.name: name in list(f))
            flags[rule.name] = {"rows": int(fired.sum()), "mean_error": _mean(scored.loc[fired, "error"])}
        out["flags"][m] = flags
        out["no_signals"][m] = int((scored["quality_reason"] != "").sum())
    return out


def quality_markdown(quality: Mapping, scores: pd.DataFrame) -> list[str]:
    """report.md's section "Quality signals against the true error" from :func:`quality_metrics`."""
    methods = list(quality["spearman"])
    lines = ["## Quality signals against the true error", "",
             "The quality signals (pipeline/quality/signals.py) and verdicts (thresholds: "
             f"`{quality['thresholds']['file']}`, digest `{quality['thresholds']['digest']}`) are computed "
             "**without ground truth**: each retargeted row against its source clip (the source character's own "
             "take), as they would be for a clip nobody has a target take of. Here the target's take exists, so "
             "they can be checked against the true error.", "",
             "Spearman ρ: the rank correlation, over each method's scored rows where both are finite (n), "
             "between a signal and the row's true error (the `error` column). +1: the rows sort the same by the "
             "signal as by the error; 0: the signal's order says nothing of the error; negative: higher values "
             "go with lower error (expected for limb_sync and root_path_corr, where 1 is best). The source_* "
             "signals measure the source clip itself (how hard it is), not the output. Two-sided signals are "
             "ranked by their distance from their ideal too (abs(…)). A constant signal has no ρ (–).", "",
             "| signal | " + " | ".join(f"{m} ρ (n)" for m in methods) + " |",
             "|---|" + "---:|" * len(methods)]
    for name in quality["spearman"][methods[0]] if methods else ():
        cells = []
        for m in methods:
            entry = quality["spearman"][m][name]
            cells.append(f"{format_value(entry['rho'], 3)} ({entry['n']})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Verdicts: each verdict's share of the method's rows and the mean true error of its scored rows "
              "(are `review` and `bad` rows really worse?). `error`: rows not scored, or whose signals could not "
              "be computed.", "",
              "| verdict | " + " | ".join(f"{m} share (rows) | {m} mean error" for m in methods) + " |",
              "|---|" + "---:|---:|" * len(methods)]
    for v in VERDICTS:
        cells = []
        for m in methods:
            entry = quality["verdicts"][m][v]
            share = "–" if entry["share"] is None else f"{100 * entry['share']:.1f}%"
            cells += [f"{share} ({entry['rows']})", format_value(entry["mean_error"])]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    all_error = {m: _mean(scores.loc[(scores["method"] == m) & (scores["status"] == "ok"), "error"]) for m in methods}
    lines.append("| all scored | " + " | ".join(f"– | {format_value(all_error[m])}" for m in methods) + " |")
    lines += ["", "Flags: how many scored rows each rule fires on, and their mean true error.", "",
              "| flag | " + " | ".join(f"{m} rows | {m} mean error" for m in methods) + " |",
              "|---|" + "---:|---:|" * len(methods)]
    for rule in quality["flags"][methods[0]] if methods else ():
        lines.append(f"| {rule} | " + " | ".join(
            f"{quality['flags'][m][rule]['rows']} | {format_value(quality['flags'][m][rule]['mean_error'])}"
            for m in methods) + " |")
    missing = {m: n for m, n in quality["no_signals"].items() if n}
    if missing:
        first = scores.loc[scores["quality_reason"] != "", "quality_reason"].iloc[0]
        lines += ["", "Scored rows without signals (verdict `error`): "
                  + ", ".join(f"{m}: {n}" for m, n in missing.items()) + f"; first reason: {first}"]
    return lines
