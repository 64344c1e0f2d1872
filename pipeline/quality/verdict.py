"""Verdicts from signals: ``ok``, ``review`` or ``bad`` per row, with the signals that caused it.

The thresholds are data: a TOML file (default ``data_manifests/quality.toml``, its header says how
they were calibrated), one table per rule::

    [rules.upright_deviation]       # the rule's name: the flag a row gets
    signal = "upright_deviation"    # a column of pipeline.quality.signals.SIGNALS
    minus = "source_..."            # optional: the rule reads signal - minus
    above = [25.0, 45.0]            # review above the first, bad above the second
    below = [0.5, 0.0]              # or: review below the first, bad below the second
    outside = [[0.55, 1.8], [0.33, 3.0]]  # or: review outside the first range, bad outside the second

A rule whose value is NaN (the signal does not apply) raises nothing. A row is ``bad`` when any
rule says bad, else ``review`` when any says review, else ``ok``; its flags are the names of the
rules that fired, in file order. Rows that failed (status error) get the verdict ``error``.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from pipeline.quality.signals import SIGNALS

__all__ = ["VERDICTS", "DEFAULT_THRESHOLDS", "QualityError", "Rule", "Thresholds", "load_thresholds", "verdict"]

VERDICTS = ("ok", "review", "bad", "error")
DEFAULT_THRESHOLDS = Path(__file__).resolve().parents[2] / "data_manifests" / "quality.toml"


class QualityError(ValueError):
    """A thresholds file that cannot be used (the message names the file and the rule)."""


@dataclass(frozen=True)
class Rule:
    """One threshold rule (see the module docstring). ``kind``: "above" | "below" | "outside";
    ``review`` / ``bad``: a number, or a (low, high) range for "outside"."""

    name: str
    signal: str
    kind: str
    review: object
    bad: object
    minus: str = ""

    def value(self, signals: Mapping) -> float:
        value = float(signals.get(self.signal, math.nan))
        if self.minus:
            value -= float(signals.get(self.minus, math.nan))
        return value

    def level(self, signals: Mapping) -> str:
        """"bad", "review" or "" for one row's signals."""
        value = self.value(signals)
        if math.isnan(value):
            return ""
        for level, limit in (("bad", self.bad), ("review", self.review)):
            if limit is None:
                continue
            if ((self.kind == "above" and value > limit) or (self.kind == "below" and value < limit)
                    or (self.kind == "outside" and not limit[0] <= value <= limit[1])):
                return level
        return ""


@dataclass(frozen=True)
class Thresholds:
    """The rules of one thresholds file, and where it came from (``source``, ``digest``)."""

    rules: tuple[Rule, ...]
    source: str
    digest: str


def load_thresholds(path: str | os.PathLike | None = None) -> Thresholds:
    """The rules of ``path`` (default :data:`DEFAULT_THRESHOLDS`). Raises :class:`QualityError`
    naming the file and what is wrong."""
    import hashlib

    path = Path(path) if path is not None else DEFAULT_THRESHOLDS
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
    except OSError as error:
        raise QualityError(f"{path}: cannot read the quality thresholds: {error.strerror or error}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise QualityError(f"{path}: not a valid TOML file: {error}") from None
    tables = data.get("rules")
    if not isinstance(tables, dict) or not tables:
        raise QualityError(f"{path}: no [rules.NAME] tables")
    rules = []
    for name, table in tables.items():
        where = f"{path}: [rules.{name}]"
        if not isinstance(table, dict):
            raise QualityError(f"{where} is not a table")
        signal = table.get("signal", name)
        minus = table.get("minus", "")
        for column in (signal, minus):
            if column and column not in SIGNALS:
                raise QualityError(f"{where}: unknown signal {column!r} (known: {', '.join(SIGNALS)})")
        kinds = [k for k in ("above", "below", "outside") if k in table]
        if len(kinds) != 1:
            raise QualityError(f"{where}: give exactly one of above, below, outside (got {kinds or 'none'})")
        kind = kinds[0]
        limits = table[kind]
        if not isinstance(limits, list) or len(limits) != 2:
            raise QualityError(f"{where}: {kind} must be [review, bad]")
        review, bad = (_limit(where, kind, limit) for limit in limits)
        rules.append(Rule(name=name, signal=signal, kind=kind, review=review, bad=bad, minus=minus))
    return Thresholds(tuple(rules), str(path), hashlib.sha256(raw).hexdigest()[:16])


def _limit(where: str, kind: str, limit):
    if kind == "outside":
        if (not isinstance(limit, list) or len(limit) != 2
                or not all(isinstance(x, (int, float)) for x in limit) or limit[0] > limit[1]):
            raise QualityError(f"{where}: each outside limit is a [low, high] range, got {limit!r}")
        return (float(limit[0]), float(limit[1]))
    if not isinstance(limit, (int, float)) or isinstance(limit, bool):
        raise QualityError(f"{where}: {kind} limits are numbers, got {limit!r}")
    return float(limit)


def verdict(signals: Mapping, thresholds: Thresholds) -> tuple[str, list[str]]:
    """(``ok`` | ``review`` | ``bad``, flags) of one row's signals."""
    flags, worst = [], ""
    for rule in thresholds.rules:
        level = rule.level(signals)
        if level:
            flags.append(rule.name)
            worst = "bad" if level == "bad" else (worst or "review")
    return (worst or "ok"), flags

