"""The split manifest as a file and as a type: canonical JSON text, atomic write, a read that
validates, and :class:`SplitManifest`, what readers get (its parts by name)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

from pipeline.splits.base import SCENARIOS, SplitManifestError
from pipeline.splits.validate import validate_manifest
from pipeline.store.atomic import atomic_write_text


def manifest_to_json(manifest: Mapping[str, Any]) -> str:
    """The manifest's canonical text: ``json.dumps(indent=1, sort_keys=True)`` plus a newline."""
    return json.dumps(manifest, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def write_manifest(manifest: SplitManifest | Mapping[str, Any], path: str | os.PathLike) -> None:
    """Validate and write the manifest atomically (pipeline.store.atomic)."""
    if isinstance(manifest, SplitManifest):
        manifest = manifest.raw
    validate_manifest(manifest)
    text = manifest_to_json(manifest)
    atomic_write_text(path, text, mode=0o644)  # a manifest is meant to be shared


def read_manifest(path: str | os.PathLike, *, validate: bool = True) -> SplitManifest:
    """Read a split manifest written by :func:`write_manifest`: a :class:`SplitManifest`, validated
    by default (``validate=False`` wraps the JSON unchecked)."""
    shown = os.fspath(path)
    try:
        manifest = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SplitManifestError(f"{shown}: split manifest not found") from None
    except UnicodeDecodeError as exc:
        raise SplitManifestError(f"{shown}: not a split manifest (not UTF-8 JSON text: byte {exc.start} "
                                 f"is {exc.object[exc.start:exc.start + 1]!r})") from None
    except json.JSONDecodeError as exc:
        raise SplitManifestError(f"{shown}: invalid JSON: {exc}") from None
    except OSError as exc:
        raise SplitManifestError(f"{shown}: cannot read the split manifest: {exc.strerror or exc}") from None
    try:
        return SplitManifest(manifest, validate=validate)
    except SplitManifestError as exc:
        raise SplitManifestError(f"{shown}: {exc}") from None


class SplitPair(NamedTuple):
    """One pair of a manifest: ``source_character``'s ``clip`` retargeted to ``target_character``.
    ``scenario`` is one of :data:`SCENARIOS`, or ``"validation"`` for a validation pair."""

    scenario: str
    kind: str
    source_character: str
    clip: str
    target_character: str


class ExcludedPair(NamedTuple):
    """A pair the manifest leaves out, with the reason (frame counts differ, a character and its
    own split variant). ``kind`` is None where the row does not give it."""

    scenario: str
    kind: str | None
    source_character: str
    clip: str
    target_character: str
    reason: str


class SplitManifest:
    """A split manifest that passed :func:`validate_manifest`: what readers need, by name.

    ``raw`` is the JSON object itself (what :func:`write_manifest` writes); the JSON file format
    is that object's, unchanged. Build one with :func:`read_manifest`, or with
    :meth:`of` from a manifest dict (e.g. :func:`build_split_manifest`'s).
    """

    __slots__ = ("raw",)

    def __init__(self, raw: Mapping[str, Any], *, validate: bool = True):
        if validate:
            validate_manifest(raw)
        self.raw = raw

    @classmethod
    def of(cls, manifest: SplitManifest | Mapping[str, Any]) -> SplitManifest:
        """``manifest`` itself if it is one, else the dict validated and wrapped."""
        return manifest if isinstance(manifest, SplitManifest) else cls(manifest)

    def __repr__(self) -> str:
        return (f"SplitManifest({len(self.characters_train)} training and {len(self.characters_test)} "
                f"test characters, {len(self.training_clips)} training clips)")

    @property
    def header(self) -> Mapping[str, Any]:
        return self.raw.get("header") or {}

    @property
    def dataset_id(self) -> str:
        """The id of the dataset the manifest was built from ("" when it records none)."""
        return str(self.header.get("dataset_id") or "")

    @property
    def recorded_dataset(self) -> str | None:
        """The dataset path the manifest records (``header.dataset_path``; older manifests:
        ``header.dataset`` or a top-level ``dataset``), None when it records none."""
        for recorded in (self.header.get("dataset_path"), self.header.get("dataset"), self.raw.get("dataset")):
            if isinstance(recorded, str) and recorded:
                return recorded
        return None

    @property
    def characters_train(self) -> list[str]:
        return list(self.raw["characters"]["train"])

    @property
    def characters_test(self) -> list[str]:
        return list(self.raw["characters"]["test"])

    @property
    def characters_absent_optional(self) -> list[str]:
        """Optional characters of the spec that the dataset lacks."""
        return list(self.raw["characters"].get("absent_optional", []))

    @property
    def characters_ignored(self) -> list[str]:
        """Characters of the dataset that the spec does not name."""
        return list(self.raw["characters"].get("ignored", []))

    @property
    def counts(self) -> Mapping[str, Any]:
        """``header.counts``: characters, motions, training clips, pairs and excluded pairs."""
        return self.header.get("counts") or {}

    @property
    def missing_clips(self) -> dict[str, list[str]]:
        """character -> the motions of the split it has no clip of."""
        return {c: list(v) for c, v in self.raw["missing_clips"].items()}

    @property
    def training_clips(self) -> list[tuple[str, str]]:
        """(character, clip) of every training clip, in manifest order."""
        return [(row["character"], row["clip"]) for row in self.raw["training_clips"]]

    @property
    def validation_pairs(self) -> list[SplitPair]:
        """The validation pairs (training characters, held-out seen motions), scenario
        ``"validation"``; empty when the spec has no validation motions."""
        return [SplitPair("validation", p["kind"], p["source_character"], p["source_clip"], p["target_character"])
                for p in self.raw.get("validation") or []]

    def pairs(self, scenarios: Sequence[str] = SCENARIOS) -> list[SplitPair]:
        """The evaluation pairs of ``scenarios`` (default: all four), scenario by scenario in
        manifest order."""
        return [SplitPair(scenario, p["kind"], p["source_character"], p["source_clip"], p["target_character"])
                for scenario in scenarios for p in self.raw["scenarios"].get(scenario, [])]

    def excluded(self) -> list[ExcludedPair]:
        """The pairs the manifest leaves out, in manifest order."""
        return [ExcludedPair(e.get("scenario"), e.get("kind"), e.get("source_character"), e.get("source_clip"),
                             e.get("target_character"), e.get("reason", "")) for e in self.raw.get("excluded", [])]

    def to_json(self) -> str:
        """The canonical text (:func:`manifest_to_json`)."""
        return manifest_to_json(self.raw)
