"""Evaluation splits (SAN / PALUM Table 1: sc/uc x sm/um) as data.

A *split spec* (TOML, see ``data_manifests/mixamo.toml``) names the training
characters, the test (unseen) characters and the unseen motions. Together with a
dataset's clip table it yields a *split manifest* (JSON): the training clips and,
for each of the four scenarios, the explicit evaluation pairs.

Definitions (SPEC.md, Evaluation):

- A character is *seen* when it is a training character; every test character
  is unseen. A motion (clip name) is *seen* unless the spec holds it out.
- The scenario of a pair is decided by its TARGET character and its clip:
  ``sc+sm``, ``sc+um``, ``uc+sm``, ``uc+um`` (``s``/``u`` = seen/unseen,
  ``c``/``m`` = character/motion).
- Source characters: any *other* character of the split (training or test) that
  has the clip. Retargeting evaluates a source motion against the target's own
  export of the same clip (Mixamo exports the same motion for every character),
  so the source may be unseen even when the target is seen and vice versa.
- ``kind`` is ``"intra"`` when source and target have the same topology
  signature (after the joint policy) and ``"cross"`` otherwise.
- A pair whose source and target clips differ in frame count is no pair: it is
  listed in ``excluded`` with the reason (``frame_mismatch = "pair"``, the
  default). With ``frame_mismatch = "clip"`` a clip whose frame count differs
  between any two characters of the split gives no evaluation pair at all.
- Training clips are training characters x seen motions, nothing else: unseen
  motions and test characters never appear there.

Readers get a :class:`SplitManifest` (:func:`read_manifest`, or
:meth:`SplitManifest.of` on a manifest dict): the validated JSON object (``raw``)
with its parts by name: ``characters_train``, ``characters_test``,
``training_clips``, ``validation_pairs``, :meth:`~SplitManifest.pairs` and
:meth:`~SplitManifest.excluded`. The file format is that JSON object's.

The core (:func:`parse_split_spec`, :func:`build_split_manifest`,
:func:`validate_manifest`) does no I/O; :func:`load_split_spec`,
:func:`write_manifest`, :func:`read_manifest`, :func:`read_split_inputs` and
:func:`split_dataset` are the file-level glue. The manifest is deterministic:
the same clip table, topology and spec give byte-identical JSON
(:func:`manifest_to_json`: sorted keys, sorted lists, no timestamps).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

import pandas as pd

__all__ = [
    "MANIFEST_FORMAT",
    "SCENARIOS",
    "KINDS",
    "SplitError",
    "SplitSpecError",
    "SplitDatasetError",
    "SplitManifestError",
    "UnseenMotions",
    "SplitSpec",
    "SplitPair",
    "ExcludedPair",
    "SplitManifest",
    "clip_hash_unit",
    "choose_unseen_motions",
    "parse_split_spec",
    "load_split_spec",
    "build_split_manifest",
    "validate_manifest",
    "manifest_to_json",
    "write_manifest",
    "read_manifest",
    "read_split_inputs",
    "split_dataset",
]

MANIFEST_FORMAT = "palum-batch/split-manifest/1"
SCENARIOS = ("sc+sm", "sc+um", "uc+sm", "uc+um")
KINDS = ("intra", "cross")

UNSEEN_RULES = ("hash", "hash_rank")
UNLISTED_POLICIES = ("ignore", "error")
FRAME_MISMATCH_POLICIES = ("pair", "clip")

_SPEC_KEYS = {
    "description",
    "train_characters",
    "test_characters",
    "validation_motions",
    "optional_characters",
    "exclude_clips",
    "unlisted_characters",
    "frame_mismatch",
    "variant_suffixes",
    "unseen_motions",
}
_REQUIRED_SPEC_KEYS = ("train_characters", "test_characters", "unseen_motions")
_UNSEEN_KEYS = {"rule", "fraction", "seed", "clips"}

_PAIR_KEYS = ("source_character", "source_clip", "target_character", "kind")


# ----------------------------------------------------------------------------
# Errors


class SplitError(ValueError):
    """Base class of every error this module raises on bad input."""


class SplitSpecError(SplitError):
    """The split spec is malformed or does not fit the dataset (names file and key)."""


class SplitDatasetError(SplitError):
    """The dataset directory or clip table cannot be split."""


class SplitManifestError(SplitError):
    """A split manifest violates an invariant."""


# ----------------------------------------------------------------------------
# Spec


@dataclass(frozen=True)
class UnseenMotions:
    """How the held-out (unseen) motions are chosen.

    ``clips`` are held out by name. ``rule`` adds clips chosen by a seeded,
    stable hash (:func:`clip_hash_unit`):

    - ``"hash"``: every clip whose hash value falls below ``fraction``. A clip's
      membership depends only on its name and the seed, so adding clips to a
      dataset never moves an existing clip between seen and unseen; the count is
      ``fraction`` of the clips on average.
    - ``"hash_rank"``: exactly ``round(fraction * n)`` clips with the lowest
      hash values among the dataset's ``n`` clips (membership depends on which
      clips exist).
    """

    clips: tuple[str, ...] = ()
    rule: str | None = None
    fraction: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class SplitSpec:
    """A validated split spec. Build with :func:`load_split_spec` or :func:`parse_split_spec`.

    ``path`` is the spec's path as given (``"<spec>"`` for an in-memory spec) and
    ``sha256`` the hash of its bytes; both go into the manifest header.
    """

    path: str
    sha256: str
    train_characters: tuple[str, ...]
    test_characters: tuple[str, ...]
    unseen_motions: UnseenMotions
    optional_characters: tuple[str, ...] = ()
    # Seen motions held out of training for model selection (never a test cell); same
    # rules as unseen_motions. Empty: no validation set.
    validation_motions: UnseenMotions = UnseenMotions()
    exclude_clips: tuple[str, ...] = ()
    unlisted_characters: str = "ignore"
    frame_mismatch: str = "pair"
    variant_suffixes: tuple[str, ...] = ()
    description: str = ""


def _spec_error(path: str, key: str | None, message: str) -> SplitSpecError:
    where = f"{path}: key '{key}'" if key else path
    return SplitSpecError(f"{where}: {message}")


def _string_list(data: Mapping[str, Any], key: str, path: str, *, prefix: str = "",
                 required: bool = False, nonempty: bool = False) -> tuple[str, ...]:
    full = prefix + key
    if key not in data:
        if required:
            raise _spec_error(path, None, f"missing required key '{full}'")
        return ()
    value = data[key]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise _spec_error(path, full, f"must be a list of non-empty strings, got {value!r}")
    if nonempty and not value:
        raise _spec_error(path, full, "must name at least one entry")
    duplicates = sorted({v for v in value if value.count(v) > 1})
    if duplicates:
        raise _spec_error(path, full, f"lists {', '.join(duplicates)} more than once")
    return tuple(value)


def _choice(data: Mapping[str, Any], key: str, path: str, choices: Sequence[str], default: str) -> str:
    value = data.get(key, default)
    if value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        raise _spec_error(path, key, f"must be one of {allowed}, got {value!r}")
    return value


def _parse_unseen(table: Any, path: str, key: str = "unseen_motions") -> UnseenMotions:
    if not isinstance(table, dict):
        raise _spec_error(path, key, f"must be a table ([{key}]), got {table!r}")
    unknown = sorted(set(table) - _UNSEEN_KEYS)
    if unknown:
        raise _spec_error(path, f"{key}.{unknown[0]}",
                          f"unknown key (allowed: {', '.join(sorted(_UNSEEN_KEYS))})")
    clips = _string_list(table, "clips", path, prefix=f"{key}.")
    rule = table.get("rule")
    if rule is None:
        for k in ("fraction", "seed"):
            if k in table:
                raise _spec_error(path, f"{key}.{k}", f"is set but '{key}.rule' is not")
        if "clips" not in table:
            raise _spec_error(path, key, "needs 'rule' (e.g. rule = \"hash\") or 'clips', or both")
        return UnseenMotions(clips=clips)
    if rule not in UNSEEN_RULES:
        allowed = ", ".join(repr(r) for r in UNSEEN_RULES)
        raise _spec_error(path, f"{key}.rule", f"must be one of {allowed}, got {rule!r}")
    if "fraction" not in table:
        raise _spec_error(path, None, f"missing required key '{key}.fraction' (rule = {rule!r})")
    fraction = table["fraction"]
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0.0 <= fraction <= 1.0:
        raise _spec_error(path, f"{key}.fraction", f"must be a number in [0, 1], got {fraction!r}")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise _spec_error(path, f"{key}.seed", f"must be an integer, got {seed!r}")
    return UnseenMotions(clips=clips, rule=rule, fraction=float(fraction), seed=seed)


def parse_split_spec(data: Mapping[str, Any], path: str = "<spec>", sha256: str | None = None) -> SplitSpec:
    """Validate a split spec given as a mapping (a parsed TOML document).

    ``path`` names the spec in error messages and in the manifest header;
    ``sha256`` defaults to the hash of the mapping's canonical JSON. Raises
    :class:`SplitSpecError` naming ``path`` and the offending key.
    """
    path = os.fspath(path)
    if not isinstance(data, Mapping):
        raise _spec_error(path, None, f"must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - _SPEC_KEYS)
    if unknown:
        raise _spec_error(path, unknown[0], f"unknown key (allowed: {', '.join(sorted(_SPEC_KEYS))})")
    for key in _REQUIRED_SPEC_KEYS:
        if key not in data:
            raise _spec_error(path, None, f"missing required key '{key}'")

    train = _string_list(data, "train_characters", path, required=True, nonempty=True)
    test = _string_list(data, "test_characters", path, required=True, nonempty=True)
    optional = _string_list(data, "optional_characters", path)
    exclude = _string_list(data, "exclude_clips", path)
    suffixes = _string_list(data, "variant_suffixes", path)
    unseen = _parse_unseen(data["unseen_motions"], path)
    validation = (_parse_unseen(data["validation_motions"], path, "validation_motions")
                  if "validation_motions" in data else UnseenMotions())
    unlisted = _choice(data, "unlisted_characters", path, UNLISTED_POLICIES, "ignore")
    frame_mismatch = _choice(data, "frame_mismatch", path, FRAME_MISMATCH_POLICIES, "pair")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _spec_error(path, "description", f"must be a string, got {description!r}")

    both = sorted(set(train) & set(test))
    if both:
        raise _spec_error(path, "test_characters",
                          f"names training character(s) {', '.join(both)}: a character is seen or unseen, not both")
    stray = sorted(set(optional) - set(train) - set(test))
    if stray:
        raise _spec_error(path, "optional_characters",
                          f"names {', '.join(stray)}, which is in neither 'train_characters' nor 'test_characters'")
    clash = sorted(set(unseen.clips) & set(exclude))
    if clash:
        raise _spec_error(path, "unseen_motions.clips",
                          f"names excluded clip(s) {', '.join(clash)} (see 'exclude_clips')")
    # A split variant of an unseen character (BigVegas -> BigVegas_m) is the same
    # body in another joint layout: training on it would leak the unseen character.
    for t in train:
        for u in test:
            for s in suffixes:
                if t == u + s or u == t + s:
                    variant, original = (t, u) if t == u + s else (u, t)
                    raise _spec_error(
                        path, "train_characters",
                        f"names {t}, but {variant} is the '{s}' split variant of {original} and "
                        f"{u} is a test character: a variant of an unseen character is unseen too")

    if sha256 is None:
        canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        sha256 = hashlib.sha256(canonical.encode("utf-8")).hexdigest()
    return SplitSpec(
        path=path, sha256=sha256, train_characters=train, test_characters=test,
        unseen_motions=unseen, validation_motions=validation, optional_characters=optional, exclude_clips=exclude,
        unlisted_characters=unlisted, frame_mismatch=frame_mismatch,
        variant_suffixes=suffixes, description=description,
    )


def load_split_spec(path: str | os.PathLike) -> SplitSpec:
    """Read and validate a TOML split spec. Errors name the file and the key."""
    shown = os.fspath(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise SplitSpecError(f"{shown}: split spec not found") from None
    except OSError as exc:
        raise SplitSpecError(f"{shown}: cannot read split spec: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SplitSpecError(f"{shown}: invalid TOML: {exc}") from None
    return parse_split_spec(data, shown, hashlib.sha256(raw).hexdigest())


# ----------------------------------------------------------------------------
# Unseen motions


def clip_hash_unit(clip: str, seed: int) -> float:
    """The clip's stable hash as a number in [0, 1).

    The first 8 bytes (big-endian) of ``sha256(f"{seed}:{clip}")`` (UTF-8)
    divided by 2**64: independent of Python's hash seed, platform and of the
    other clips.
    """
    digest = hashlib.sha256(f"{seed}:{clip}".encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def choose_unseen_motions(clips: Sequence[str] | set[str], unseen: UnseenMotions) -> set[str]:
    """The held-out clips among ``clips``: the explicit ones plus those the rule picks."""
    universe = sorted(set(clips))
    chosen = set(unseen.clips) & set(universe)
    if unseen.rule == "hash":
        chosen |= {c for c in universe if clip_hash_unit(c, unseen.seed) < unseen.fraction}
    elif unseen.rule == "hash_rank":
        count = math.floor(unseen.fraction * len(universe) + 0.5)
        ranked = sorted(universe, key=lambda c: (clip_hash_unit(c, unseen.seed), c))
        chosen |= set(ranked[:count])
    return chosen


# ----------------------------------------------------------------------------
# Manifest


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


def _scenario(target_seen: bool, motion_seen: bool) -> str:
    return ("sc" if target_seen else "uc") + "+" + ("sm" if motion_seen else "um")


def _pair_sort_key(p: Mapping[str, Any]) -> tuple:
    return (p["target_character"], p["source_clip"], p["source_character"])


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


def _counts(manifest: Mapping[str, Any]) -> dict:
    pairs = {}
    for s in SCENARIOS:
        per_kind = {k: 0 for k in KINDS}
        for p in manifest["scenarios"][s]:
            per_kind[p["kind"]] += 1
        per_kind["total"] = sum(per_kind.values())
        pairs[s] = per_kind
    excluded = {s: 0 for s in SCENARIOS}
    for e in manifest["excluded"]:
        excluded[e["scenario"]] += 1
    return {
        "characters": {"train": len(manifest["characters"]["train"]),
                       "test": len(manifest["characters"]["test"])},
        "motions": {k: len(manifest["motions"].get(k, [])) for k in ("seen", "unseen", "validation", "excluded")},
        "training_clips": len(manifest["training_clips"]),
        "validation_pairs": len(manifest.get("validation", [])),
        "pairs": pairs,
        "excluded_pairs": excluded,
    }


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"a string ({shown!r})"
    if isinstance(value, (int, float)):
        return f"a number ({value!r})"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, Mapping):
        return "an object"
    return type(value).__name__


def _check_manifest_types(manifest: Mapping[str, Any]) -> None:
    """Raise :class:`SplitManifestError` naming the key of the first value of a wrong JSON type
    (a string where a list belongs, a null, ...), so that the invariant checks that follow (and
    every reader after them) only meet the types the manifest format has."""

    def wrong(key: str, expected: str, value: Any) -> SplitManifestError:
        return SplitManifestError(f"manifest key {key!r} must be {expected}, got {_json_type(value)}")

    def obj(key: str, value: Any) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise wrong(key, "an object", value)
        return value

    def strings(key: str, value: Any) -> None:
        if not isinstance(value, list):
            raise wrong(key, "a list of strings", value)
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise wrong(f"{key}[{i}]", "a string", item)

    def fields(key: str, value: Any, names: Sequence[str], required: bool = True) -> None:
        row = obj(key, value)
        for name in names:
            if name in row and not isinstance(row[name], str):
                raise wrong(f"{key}.{name}", "a string", row[name])
            if required and name not in row:
                raise SplitManifestError(f"manifest key {key!r} lacks {name!r}")

    header = obj("header", manifest["header"])
    if "counts" in header:
        obj("header.counts", header["counts"])
    characters = obj("characters", manifest["characters"])
    for name in ("train", "test"):
        if name not in characters:
            raise SplitManifestError(f"manifest key 'characters' lacks {name!r}")
    for name in ("train", "test", "absent_optional", "ignored"):
        if name in characters:
            strings(f"characters.{name}", characters[name])
    motions = obj("motions", manifest["motions"])
    for name in ("seen", "unseen", "excluded"):
        if name not in motions:
            raise SplitManifestError(f"manifest key 'motions' lacks {name!r}")
        strings(f"motions.{name}", motions[name])
    for character, signature in obj("topology", manifest["topology"]).items():
        if not isinstance(signature, str):
            raise wrong(f"topology.{character}", "a string", signature)
    for clip, per in obj("frames", manifest["frames"]).items():
        for character, count in obj(f"frames.{clip}", per).items():
            if isinstance(count, bool) or not isinstance(count, int):
                raise wrong(f"frames.{clip}.{character}", "a whole number", count)
    if not isinstance(manifest["training_clips"], list):
        raise wrong("training_clips", "a list", manifest["training_clips"])
    for i, row in enumerate(manifest["training_clips"]):
        fields(f"training_clips[{i}]", row, ("character", "clip"))
    for scenario, pairs in obj("scenarios", manifest["scenarios"]).items():
        if not isinstance(pairs, list):
            raise wrong(f"scenarios.{scenario}", "a list", pairs)
        for i, pair in enumerate(pairs):
            fields(f"scenarios.{scenario}[{i}]", pair, _PAIR_KEYS, required=False)
    if not isinstance(manifest["excluded"], list):
        raise wrong("excluded", "a list", manifest["excluded"])
    for i, row in enumerate(manifest["excluded"]):
        fields(f"excluded[{i}]", row, (*_PAIR_KEYS, "scenario", "reason"), required=False)
    for character, clips in obj("missing_clips", manifest["missing_clips"]).items():
        strings(f"missing_clips.{character}", clips)


def validate_manifest(manifest: Mapping[str, Any]) -> None:
    """Raise :class:`SplitManifestError` on any invariant violation.

    Checked: the layout; train and test characters disjoint; seen, unseen and
    excluded motions disjoint; training clips use only training characters and
    seen motions present in ``frames``; every evaluation pair has source !=
    target, both characters in the split, the clip present for both with the
    same frame count, the right scenario label (target seen/unseen, motion
    seen/unseen) and the right kind (topology); no pair is both evaluated and
    excluded; no duplicates; lists sorted; header counts match.
    """
    problems: list[str] = []

    def fail(msg: str) -> None:
        problems.append(msg)

    if not isinstance(manifest, Mapping):
        raise SplitManifestError(f"manifest must be a JSON object, got {_json_type(manifest)}")
    required = ("format", "header", "characters", "topology", "motions", "frames",
                "training_clips", "scenarios", "excluded", "missing_clips")
    absent = [k for k in required if k not in manifest]
    if absent:
        raise SplitManifestError(f"manifest lacks key(s) {', '.join(absent)}")
    if manifest["format"] != MANIFEST_FORMAT:
        raise SplitManifestError(f"manifest format is {manifest['format']!r}, expected {MANIFEST_FORMAT!r}")
    _check_manifest_types(manifest)
    try:
        chars = manifest["characters"]
        train, test = list(chars["train"]), list(chars["test"])
        motions = manifest["motions"]
        seen, unseen, excl = list(motions["seen"]), list(motions["unseen"]), list(motions["excluded"])
        held_out = list(motions.get("validation", []))
        validation_pairs = list(manifest.get("validation", []))
        topology = manifest["topology"]
        frames = manifest["frames"]
        scenarios = manifest["scenarios"]
    except (KeyError, TypeError) as exc:
        raise SplitManifestError(f"manifest layout: missing or malformed {exc}") from None

    for name, values in (("characters.train", train), ("characters.test", test),
                         ("motions.seen", seen), ("motions.unseen", unseen), ("motions.excluded", excl)):
        if values != sorted(set(values)):
            fail(f"{name} is not sorted and unique")
    train_set, test_set = set(train), set(test)
    split = train_set | test_set
    for c in sorted(train_set & test_set):
        fail(f"character {c} is both a training and a test character")
    seen_set, unseen_set = set(seen), set(unseen)
    for m in sorted(seen_set & unseen_set):
        fail(f"motion {m!r} is both seen and unseen")
    for m in sorted(set(excl) & (seen_set | unseen_set)):
        fail(f"excluded clip {m!r} is also a seen or unseen motion")
    validation_set = set(held_out)
    if held_out != sorted(validation_set):
        fail("motions.validation is not sorted and unique")
    for m in sorted(validation_set & (seen_set | unseen_set | set(excl))):
        fail(f"validation motion {m!r} is also a seen, unseen or excluded motion")
    if set(frames) != seen_set | unseen_set | validation_set:
        fail("frames does not cover exactly the seen, unseen and validation motions")
    for p in validation_pairs:
        src, clip, tgt = p.get("source_character"), p.get("source_clip"), p.get("target_character")
        if src not in train_set or tgt not in train_set:
            fail(f"validation pair {src} -> {tgt} {clip!r}: validation uses training characters only")
        if clip not in validation_set:
            fail(f"validation pair {src} -> {tgt} {clip!r}: the clip is not a validation motion")
    for c in sorted(split - set(topology)):
        fail(f"character {c} has no topology")

    seen_training = set()
    for row in manifest["training_clips"]:
        c, m = row.get("character"), row.get("clip")
        if c in test_set:
            fail(f"unseen (test) character {c} in training clips ({m!r})")
        elif c not in train_set:
            fail(f"training clip {c}/{m!r}: {c} is not a training character")
        if m in unseen_set:
            fail(f"unseen motion {m!r} in training clips ({c})")
        elif m not in seen_set:
            fail(f"training clip {c}/{m!r}: {m!r} is not a seen motion")
        elif c not in frames.get(m, {}):
            fail(f"training clip {c}/{m!r}: the character has no such clip")
        if (c, m) in seen_training:
            fail(f"training clip {c}/{m!r} listed twice")
        seen_training.add((c, m))
    keys = [(r.get("character"), r.get("clip")) for r in manifest["training_clips"]]
    if keys != sorted(keys, key=lambda k: (str(k[0]), str(k[1]))):
        fail("training_clips is not sorted by (character, clip)")

    if set(scenarios) != set(SCENARIOS):
        fail(f"scenarios must be exactly {', '.join(SCENARIOS)}, got {', '.join(sorted(scenarios))}")
    evaluated = set()
    for s in SCENARIOS:
        pairs = scenarios.get(s, [])
        for p in pairs:
            if set(p) != set(_PAIR_KEYS):
                fail(f"{s}: pair {p} must have exactly the keys {', '.join(_PAIR_KEYS)}")
                continue
            src, clip, tgt, kind = (p[k] for k in _PAIR_KEYS)
            label = f"{s}: {src} -> {tgt} {clip!r}"
            if src == tgt:
                fail(f"{label}: source and target are the same character")
            for role, c in (("source", src), ("target", tgt)):
                if c not in split:
                    fail(f"{label}: {role} {c} is not a character of the split")
            if clip not in seen_set | unseen_set:
                fail(f"{label}: clip is not a seen or unseen motion")
                continue
            per = frames.get(clip, {})
            if src not in per or tgt not in per:
                fail(f"{label}: clip missing for the source or the target")
            elif per[src] != per[tgt]:
                fail(f"{label}: frame counts differ ({per[src]} vs {per[tgt]})")
            expected = _scenario(tgt in train_set, clip not in unseen_set)
            if expected != s:
                fail(f"{label}: belongs to scenario {expected}")
            if src in topology and tgt in topology:
                expected_kind = "intra" if topology[src] == topology[tgt] else "cross"
                if kind != expected_kind:
                    fail(f"{label}: kind is {kind!r}, topology says {expected_kind!r}")
            key = (src, clip, tgt)
            if key in evaluated:
                fail(f"{label}: listed twice")
            evaluated.add(key)
        if [_pair_sort_key(p) for p in pairs if set(p) == set(_PAIR_KEYS)] != sorted(
                _pair_sort_key(p) for p in pairs if set(p) == set(_PAIR_KEYS)):
            fail(f"{s}: pairs are not sorted by (target_character, source_clip, source_character)")
    for e in manifest["excluded"]:
        key = (e.get("source_character"), e.get("source_clip"), e.get("target_character"))
        if key in evaluated:
            fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} is also evaluated")
        if not e.get("reason"):
            fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} has no reason")
        if e.get("scenario") not in SCENARIOS:
            fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} has scenario {e.get('scenario')!r}")

    if not problems:
        try:
            expected_counts = _counts(manifest)
        except (KeyError, TypeError) as exc:
            fail(f"cannot count pairs: {exc}")
        else:
            if manifest["header"].get("counts") != expected_counts:
                fail("header.counts does not match the manifest's contents")
    if problems:
        shown = "; ".join(problems[:10])
        more = f" (and {len(problems) - 10} more)" if len(problems) > 10 else ""
        raise SplitManifestError(f"invalid split manifest: {shown}{more}")


def manifest_to_json(manifest: Mapping[str, Any]) -> str:
    """The manifest's canonical text: ``json.dumps(indent=1, sort_keys=True)`` plus a newline."""
    return json.dumps(manifest, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def write_manifest(manifest: SplitManifest | Mapping[str, Any], path: str | os.PathLike) -> None:
    """Validate and write the manifest atomically (temporary file + ``os.replace``)."""
    if isinstance(manifest, SplitManifest):
        manifest = manifest.raw
    validate_manifest(manifest)
    text = manifest_to_json(manifest)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a manifest is meant to be shared
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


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


# ----------------------------------------------------------------------------
# The manifest as a type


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


# ----------------------------------------------------------------------------
# Dataset glue


def read_split_inputs(dataset_dir: str | os.PathLike) -> tuple[pd.DataFrame, dict[str, str], str]:
    """Read what a split needs from an ingested dataset: ``(clips, topology, dataset_id)``.

    Only the columns ``character, clip, frames`` of ``DATASET/clips/*.parquet``
    and ``character, topology`` of ``DATASET/skeletons.parquet`` are read.
    ``dataset_id`` is the ``dataset_id`` field of ``DATASET/manifest.json``,
    or the sha256 of that file when it has none.
    """
    import pyarrow as pa
    import pyarrow.dataset as pads
    import pyarrow.parquet as pq

    root = Path(dataset_dir)
    shown = os.fspath(dataset_dir)
    if not root.is_dir():
        raise SplitDatasetError(f"{shown}: dataset directory not found")
    manifest_path = root / "manifest.json"
    try:
        raw = manifest_path.read_bytes()
    except FileNotFoundError:
        raise SplitDatasetError(f"{manifest_path}: not found (is {shown} an ingested dataset?)") from None
    try:
        info = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SplitDatasetError(f"{manifest_path}: invalid JSON: {exc}") from None
    dataset_id = info.get("dataset_id") if isinstance(info, dict) else None
    if not isinstance(dataset_id, str) or not dataset_id:
        dataset_id = hashlib.sha256(raw).hexdigest()

    clip_files = sorted((root / "clips").glob("*.parquet"))
    if not clip_files:
        raise SplitDatasetError(f"{root / 'clips'}: no *.parquet clip files")
    columns = ["character", "clip", "frames"]
    try:
        table = pads.dataset([os.fspath(f) for f in clip_files], format="parquet").to_table(columns=columns)
    except (pa.ArrowInvalid, KeyError, OSError) as exc:
        raise SplitDatasetError(f"{root / 'clips'}: cannot read columns {', '.join(columns)}: {exc}") from None
    clips = table.to_pandas()

    skeletons_path = root / "skeletons.parquet"
    if not skeletons_path.is_file():
        raise SplitDatasetError(f"{skeletons_path}: not found")
    try:
        skel = pq.read_table(skeletons_path, columns=["character", "topology"]).to_pandas()
    except (pa.ArrowInvalid, KeyError, OSError) as exc:
        raise SplitDatasetError(f"{skeletons_path}: cannot read columns character, topology: {exc}") from None
    topology: dict[str, str] = {}
    for character, signature in zip(skel["character"], skel["topology"]):
        if character in topology and topology[character] != signature:
            raise SplitDatasetError(f"{skeletons_path}: character {character} has two topologies")
        topology[character] = signature
    return clips, topology, dataset_id


def split_dataset(dataset_dir: str | os.PathLike, spec_path: str | os.PathLike) -> dict:
    """Load the spec, read the dataset and build its split manifest."""
    spec = load_split_spec(spec_path)
    clips, topology, dataset_id = read_split_inputs(dataset_dir)
    try:
        manifest = build_split_manifest(clips, topology, spec, dataset_id)
    except SplitDatasetError as exc:
        raise SplitDatasetError(f"{os.fspath(dataset_dir)}: {exc}") from None
    # Where the dataset was, as given (so evaluate can find it); not part of any invariant.
    manifest["header"]["dataset_path"] = os.fspath(dataset_dir)
    return manifest
