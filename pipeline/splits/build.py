"""Building a split manifest from a dataset's clip table, topology and a split spec
(no I/O): training clips, the four scenarios' evaluation pairs, the validation pairs and
the excluded pairs with their reasons."""

from __future__ import annotations

from typing import Mapping

import pandas as pd

from .base import MANIFEST_FORMAT, SCENARIOS, SplitDatasetError, _pair_sort_key, _scenario
from .spec import SplitSpec, _spec_error, choose_unseen_motions
from .validate import _counts, validate_manifest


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
    frames_of = _clip_frames(clips)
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
    absent_optional = sorted(listed - present)
    no_topology = [c for c in used if not isinstance(topology.get(c), str)]
    if no_topology:
        raise SplitDatasetError(f"no topology signature (string) for character(s) {', '.join(no_topology)}")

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
    validation_motions = choose_unseen_motions([m for m in motions if m not in unseen], spec.validation_motions)
    seen = [m for m in motions if m not in unseen and m not in validation_motions]
    train_set = set(train)

    training_clips = [{"character": c, "clip": m} for c in train for m in seen if m in frames_of[c]]

    def base_character(name: str) -> str:
        for suffix in spec.variant_suffixes:
            if name.endswith(suffix) and name[: -len(suffix)] in present:
                return name[: -len(suffix)]
        return name

    scenarios: dict[str, list[dict]] = {s: [] for s in SCENARIOS}
    excluded: list[dict] = []
    validation_pairs: list[dict] = []
    for clip in sorted(validation_motions):
        # Model selection: training characters only, on held-out seen motions.
        per = {c: n for c, n in frames[clip].items() if c in train_set}
        for target in sorted(per):
            for source in sorted(per):
                if source == target or base_character(source) == base_character(target) or per[source] != per[target]:
                    continue
                kind = "intra" if topology[source] == topology[target] else "cross"
                validation_pairs.append({"source_character": source, "source_clip": clip,
                                         "target_character": target, "kind": kind})
    validation_pairs.sort(key=_pair_sort_key)
    for clip in motions:
        if clip in validation_motions:
            continue
        per = frames[clip]
        counts = sorted(set(per.values()))
        clip_mismatch = spec.frame_mismatch == "clip" and len(counts) > 1
        for target in sorted(per):
            scenario = _scenario(target in train_set, clip not in unseen)
            for source in sorted(per):
                if source == target:
                    continue
                kind = "intra" if topology[source] == topology[target] else "cross"
                pair = {"source_character": source, "source_clip": clip,
                        "target_character": target, "kind": kind}
                fs, ft = per[source], per[target]
                if base_character(source) == base_character(target):
                    # A split variant carries its base character's exact motion (the split
                    # only adds identity-rotation joints): a trivial pair for any method.
                    reason = (f"same character: {source} and {target} are one character and its "
                              f"split variant ({', '.join(spec.variant_suffixes)})")
                elif fs != ft:
                    reason = (f"frame counts differ: source {source} has {fs} frames, "
                              f"target {target} has {ft} frames")
                elif clip_mismatch:
                    reason = (f"clip has different frame counts across characters "
                              f"({', '.join(map(str, counts))}) and frame_mismatch = \"clip\"; "
                              f"source {source} and target {target} both have {fs} frames")
                else:
                    scenarios[scenario].append(pair)
                    continue
                excluded.append({**pair, "scenario": scenario, "source_frames": fs,
                                 "target_frames": ft, "reason": reason})
    for pairs in scenarios.values():
        pairs.sort(key=_pair_sort_key)
    excluded.sort(key=_pair_sort_key)

    missing_clips = {}
    for c in used:
        lacking = [m for m in motions if c not in frames[m]]
        if lacking:
            missing_clips[c] = lacking

    manifest = {
        "format": MANIFEST_FORMAT,
        "header": {
            "spec_path": spec.path,
            "spec_sha256": spec.sha256,
            "dataset_id": dataset_id,
            "counts": {},
        },
        "characters": {
            "train": train,
            "test": test,
            "absent_optional": absent_optional,
            "ignored": unlisted,
        },
        "topology": {c: topology[c] for c in used},
        "motions": {
            "seen": seen,
            "unseen": sorted(unseen),
            "validation": sorted(validation_motions),
            "excluded": sorted(excluded_clips & all_names),
        },
        "frames": frames,
        "training_clips": training_clips,
        "scenarios": scenarios,
        "validation": validation_pairs,
        "excluded": excluded,
        "missing_clips": missing_clips,
    }
    manifest["header"]["counts"] = _counts(manifest)
    validate_manifest(manifest)
    return manifest
