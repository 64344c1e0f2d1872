"""What every part of :mod:`pipeline.splits` shares: the manifest format id, the scenario and
kind names, the pair keys and order, and the errors."""

from __future__ import annotations

from typing import Any, Mapping

MANIFEST_FORMAT = "palum-batch/split-manifest/1"
SCENARIOS = ("sc+sm", "sc+um", "uc+sm", "uc+um")
KINDS = ("intra", "cross")

_PAIR_KEYS = ("source_character", "source_clip", "target_character", "kind")


# ----------------------------------------------------------------------------
# Errors


class SplitError(ValueError):
    """Base class of every error :mod:`pipeline.splits` raises on bad input."""


class SplitSpecError(SplitError):
    """The split spec is malformed or does not fit the dataset (names file and key)."""


class SplitDatasetError(SplitError):
    """The dataset directory or clip table cannot be split."""


class SplitManifestError(SplitError):
    """A split manifest violates an invariant."""


# ----------------------------------------------------------------------------
# Pairs


def _scenario(target_seen: bool, motion_seen: bool) -> str:
    return ("sc" if target_seen else "uc") + "+" + ("sm" if motion_seen else "um")


def pair_sort_key(p: Mapping[str, Any]) -> tuple:
    return (p["target_character"], p["source_clip"], p["source_character"])
