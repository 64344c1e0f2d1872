"""Building a split manifest from a dataset's clip table, topology and a split spec
(no I/O): training clips, the four scenarios' evaluation pairs, the validation pairs and
the excluded pairs with their reasons."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import pandas as pd

from pipeline.splits.base import MANIFEST_FORMAT, SCENARIOS, SplitDatasetError, pair_sort_key, _scenario
from pipeline.splits.spec import SplitSpec, _spec_error, choose_unseen_motions
from pipeline.splits.validate import manifest_counts, validate_manifest


def _clip_frames(clips: pd.DataFrame) -> dict[str, dict[str, int]]:
    """``{character: {clip: frames}}`` from the clip table, validated."""
    if not isinstance(clips, pd.DataFrame):
        raise SplitDatasetError(f"clip table must be a pandas.DataFrame, got {type(clips).__name__}")
    missing = [c for c in ("character", "clip", "frames") if c not in clips.columns]
    if missing:
        raise SplitDatasetError(f"clip table lacks column(s) {', '.join(missing)}")
    out: dict[str, dict[str, int]] = {}
    for character, clip, frames in zip(clips["character"], clips["clip"], clips["frames"]):
        if not isinstance(character, str) or not isinstance(clip, str) or not character or not clip:
            raise SplitDatasetError(f"clip table: character and clip must be non-empty strings, "
                                    f"got {character!r}, {clip!r}")
        try:
            n = int(frames)
            valid = not isinstance(frames, (bool, str)) and float(frames) == n and n >= 0
        except (TypeError, ValueError, OverflowError):
            valid = False
        if not valid:
            raise SplitDatasetError(f"clip table: {character}/{clip}: frames must be a non-negative "
                                    f"integer, got {frames!r}")
        per = out.setdefault(character, {})
        if clip in per:
            raise SplitDatasetError(f"clip table: {character}/{clip} appears more than once")
        per[clip] = n
    return out


def build_split_manifest(clips: pd.DataFrame, topology: Mapping[str, str], spec: SplitSpec,
                         dataset_id: str = "") -> dict:
    """Apply ``spec`` to a clip table; return the split manifest (a JSON-ready dict).

    ``clips`` has one row per clip with columns ``character``, ``clip`` and
    ``frames``; ``topology`` maps each character to its topology signature (two
    characters with equal signatures are intra-structural). Row order does not
    matter. Raises :class:`SplitSpecError` when a required spec character is
    absent (or, with ``unlisted_characters = "error"``, when the dataset has a
    character the spec does not name), :class:`SplitDatasetError` on a bad
    clip table or a character without topology.
    """
    # ---- the clip table: frames per character and clip
    frames_of = _clip_frames(clips)
    # ---- characters: training, test, absent optional and unlisted ones
    characters = _split_characters(frames_of, topology, spec)
    # ---- motions: the clips of the split's characters, held out as unseen or validation motions
    motions = _split_motions(frames_of, characters.used, spec)
    # ---- training clips, validation pairs, evaluation pairs and excluded pairs
    training_clips = [{"character": c, "clip": m} for c in characters.train for m in motions.seen
                      if m in frames_of[c]]
    base_character = _base_character_of(spec, set(frames_of))
    validation_pairs = _validation_pairs(motions, set(characters.train), topology, base_character)
    scenarios, excluded = _evaluation_pairs(motions, set(characters.train), topology, base_character, spec)
    # ---- the manifest, counted and checked
    manifest = {
        "format": MANIFEST_FORMAT,
        "header": {
            "spec_path": spec.path,
            "spec_sha256": spec.sha256,
            "dataset_id": dataset_id,
            "counts": {},
        },
        "characters": {
            "train": characters.train,
            "test": characters.test,
            "absent_optional": characters.absent_optional,
            "ignored": characters.unlisted,
        },
        "topology": {c: topology[c] for c in characters.used},
        "motions": {
            "seen": motions.seen,
            "unseen": sorted(motions.unseen),
            "validation": sorted(motions.validation),
            "excluded": sorted(motions.excluded_clips & motions.all_names),
        },
        "frames": motions.frames,
        "training_clips": training_clips,
        "scenarios": scenarios,
        "validation": validation_pairs,
        "excluded": excluded,
        "missing_clips": _missing_clips(characters.used, motions),
    }
    manifest["header"]["counts"] = manifest_counts(manifest)
    validate_manifest(manifest)
    return manifest


@dataclass(frozen=True)
class _SplitCharacters:
    """The characters of a split (sorted lists): ``used`` = ``train`` + ``test``."""

    train: list[str]
    test: list[str]
    used: list[str]
    absent_optional: list[str]
    unlisted: list[str]  # in the dataset, named by the spec neither way (manifest: "ignored")


def _split_characters(frames_of: Mapping[str, Mapping[str, int]], topology: Mapping[str, str],
                      spec: SplitSpec) -> _SplitCharacters:
    """The spec's characters that the dataset has. Raises when a required one is absent, when
    ``unlisted_characters = "error"`` meets an unlisted one, and when a used one has no topology."""
    present = set(frames_of)
    for key, names in (("train_characters", spec.train_characters), ("test_characters", spec.test_characters)):
        absent = sorted(n for n in names if n not in present and n not in spec.optional_characters)
        if absent:
            raise _spec_error(
                spec.path, key,
                f"names character(s) absent from the dataset: {', '.join(absent)} "
                f"(dataset has: {', '.join(sorted(present)) or 'no characters'}; "
                f"list a character in 'optional_characters' if it may be absent)")
    listed = set(spec.train_characters) | set(spec.test_characters)
    unlisted = sorted(present - listed)
    if unlisted and spec.unlisted_characters == "error":
        raise _spec_error(spec.path, "unlisted_characters",
                          f"is \"error\" and the dataset has character(s) the spec does not name: "
                          f"{', '.join(unlisted)}")
    train = sorted(c for c in spec.train_characters if c in present)
    test = sorted(c for c in spec.test_characters if c in present)
    used = sorted(train + test)
    no_topology = [c for c in used if not isinstance(topology.get(c), str)]
    if no_topology:
        raise SplitDatasetError(f"no topology signature (string) for character(s) {', '.join(no_topology)}")
    return _SplitCharacters(train, test, used, sorted(listed - present), unlisted)


@dataclass(frozen=True)
class _SplitMotions:
    """The split's motions: ``frames`` (clip -> character -> frames, the used characters' clips
    but the excluded ones), ``motions`` (its clips, sorted), and how they divide."""

    frames: dict[str, dict[str, int]]
    motions: list[str]
    unseen: set[str]
    validation: set[str]
    seen: list[str]
    excluded_clips: set[str]  # the spec's exclude_clips
    all_names: set[str]       # every clip name of the used characters, excluded ones included


def _split_motions(frames_of: Mapping[str, Mapping[str, int]], used: list[str], spec: SplitSpec) -> _SplitMotions:
    """The used characters' clips (less ``exclude_clips``) divided into unseen, validation and
    seen motions by the spec's rules. Raises when the spec names a clip no character has, or a
    validation motion that is an unseen one."""
    excluded_clips = set(spec.exclude_clips)
    frames: dict[str, dict[str, int]] = {}  # clip -> character -> frames (used characters only)
    all_names: set[str] = set()
    for c in used:
        for clip, n in frames_of[c].items():
            all_names.add(clip)
            if clip not in excluded_clips:
                frames.setdefault(clip, {})[c] = n
    motions = sorted(frames)
    unknown_unseen = sorted(set(spec.unseen_motions.clips) - set(motions))
    if unknown_unseen:
        raise _spec_error(spec.path, "unseen_motions.clips",
                          f"names clip(s) no character of the split has: {', '.join(unknown_unseen)}")
    unseen = choose_unseen_motions(motions, spec.unseen_motions)
    unknown_validation = sorted(set(spec.validation_motions.clips) - set(motions))
    if unknown_validation:
        raise _spec_error(spec.path, "validation_motions.clips",
                          f"names clip(s) no character of the split has: {', '.join(unknown_validation)}")
    clash = sorted(set(spec.validation_motions.clips) & unseen)
    if clash:
        raise _spec_error(spec.path, "validation_motions.clips",
                          f"names unseen motion(s) {', '.join(clash)}: a validation motion is a held-out seen one")
    validation = choose_unseen_motions([m for m in motions if m not in unseen], spec.validation_motions)
    seen = [m for m in motions if m not in unseen and m not in validation]
    return _SplitMotions(frames, motions, unseen, validation, seen, excluded_clips, all_names)


def _base_character_of(spec: SplitSpec, present: set[str]) -> Callable[[str], str]:
    """``name`` -> the character it is a split variant of (``name`` less one of the spec's
    ``variant_suffixes``, when the dataset has that character), else ``name`` itself."""

    def base_character(name: str) -> str:
        for suffix in spec.variant_suffixes:
            if name.endswith(suffix) and name[: -len(suffix)] in present:
                return name[: -len(suffix)]
        return name

    return base_character


def _validation_pairs(motions: _SplitMotions, train_set: set[str], topology: Mapping[str, str],
                      base_character: Callable[[str], str]) -> list[dict]:
    """Model selection: pairs of training characters only, on the held-out seen (validation)
    motions, for two different characters (not one and its split variant) of equal frame counts."""
    validation_pairs: list[dict] = []
    for clip in sorted(motions.validation):
        per = {c: n for c, n in motions.frames[clip].items() if c in train_set}
        for target in sorted(per):
            for source in sorted(per):
                if source == target or base_character(source) == base_character(target) or per[source] != per[target]:
                    continue
                kind = "intra" if topology[source] == topology[target] else "cross"
                validation_pairs.append({"source_character": source, "source_clip": clip,
                                         "target_character": target, "kind": kind})
    validation_pairs.sort(key=pair_sort_key)
    return validation_pairs


def _evaluation_pairs(motions: _SplitMotions, train_set: set[str], topology: Mapping[str, str],
                      base_character: Callable[[str], str],
                      spec: SplitSpec) -> tuple[dict[str, list[dict]], list[dict]]:
    """(scenario -> evaluation pairs, excluded pairs): every source -> target pair of two
    characters with the clip, on every motion but the validation ones, each pair sorted into the
    scenario of its target and clip, or excluded with its reason (:func:`_exclusion_reason`)."""
    scenarios: dict[str, list[dict]] = {s: [] for s in SCENARIOS}
    excluded: list[dict] = []
    for clip in motions.motions:
        if clip in motions.validation:
            continue
        per = motions.frames[clip]
        counts = sorted(set(per.values()))
        for target in sorted(per):
            scenario = _scenario(target in train_set, clip not in motions.unseen)
            for source in sorted(per):
                if source == target:
                    continue
                kind = "intra" if topology[source] == topology[target] else "cross"
                pair = {"source_character": source, "source_clip": clip,
                        "target_character": target, "kind": kind}
                fs, ft = per[source], per[target]
                reason = _exclusion_reason(source, target, fs, ft, counts, base_character, spec)
                if reason is None:
                    scenarios[scenario].append(pair)
                    continue
                excluded.append({**pair, "scenario": scenario, "source_frames": fs,
                                 "target_frames": ft, "reason": reason})
    for pairs in scenarios.values():
        pairs.sort(key=pair_sort_key)
    excluded.sort(key=pair_sort_key)
    return scenarios, excluded


def _exclusion_reason(source: str, target: str, fs: int, ft: int, counts: list[int],
                      base_character: Callable[[str], str], spec: SplitSpec) -> str | None:
    """Why the pair ``source`` -> ``target`` (``fs`` and ``ft`` frames; ``counts``: the clip's
    frame counts across the split) is no evaluation pair, or None when it is one."""
    if base_character(source) == base_character(target):
        # A split variant carries its base character's exact motion (the split
        # only adds identity-rotation joints): a trivial pair for any method.
        return (f"same character: {source} and {target} are one character and its "
                f"split variant ({', '.join(spec.variant_suffixes)})")
    if fs != ft:
        return (f"frame counts differ: source {source} has {fs} frames, "
                f"target {target} has {ft} frames")
    if spec.frame_mismatch == "clip" and len(counts) > 1:
        return (f"clip has different frame counts across characters "
                f"({', '.join(map(str, counts))}) and frame_mismatch = \"clip\"; "
                f"source {source} and target {target} both have {fs} frames")
    return None


def _missing_clips(used: list[str], motions: _SplitMotions) -> dict[str, list[str]]:
    """Per used character that lacks some of the split's motions: those motions."""
    missing_clips = {}
    for c in used:
        lacking = [m for m in motions.motions if c not in motions.frames[m]]
        if lacking:
            missing_clips[c] = lacking
    return missing_clips
