"""Checking a split manifest (a JSON object): the JSON types of its values first, then every
invariant (:func:`validate_manifest`). Messages name the manifest key at fault."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from pipeline.splits.base import (
    KINDS, MANIFEST_FORMAT, SCENARIOS, SplitManifestError, _PAIR_KEYS, pair_sort_key, _scenario,
)


def manifest_counts(manifest: Mapping[str, Any]) -> dict:
    """The ``header.counts`` a manifest must record: pairs per scenario and kind, and the totals."""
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


def _wrong(key: str, expected: str, value: Any) -> SplitManifestError:
    return SplitManifestError(f"manifest key {key!r} must be {expected}, got {_json_type(value)}")


def _object(key: str, value: Any) -> Mapping[str, Any]:
    """``value`` when it is a JSON object, else the error naming ``key``."""
    if not isinstance(value, Mapping):
        raise _wrong(key, "an object", value)
    return value


def _strings(key: str, value: Any) -> None:
    """Raise unless ``value`` is a list of strings."""
    if not isinstance(value, list):
        raise _wrong(key, "a list of strings", value)
    for i, item in enumerate(value):
        if not isinstance(item, str):
            raise _wrong(f"{key}[{i}]", "a string", item)


def _string_fields(key: str, value: Any, names: Sequence[str], required: bool = True) -> None:
    """Raise unless ``value`` is an object whose ``names`` (present ones, or all when
    ``required``) are strings."""
    row = _object(key, value)
    for name in names:
        if name in row and not isinstance(row[name], str):
            raise _wrong(f"{key}.{name}", "a string", row[name])
        if required and name not in row:
            raise SplitManifestError(f"manifest key {key!r} lacks {name!r}")


def _rows(key: str, value: Any) -> list:
    """``value`` when it is a list, else the error naming ``key``."""
    if not isinstance(value, list):
        raise _wrong(key, "a list", value)
    return value


def _check_manifest_types(manifest: Mapping[str, Any]) -> None:
    """Raise :class:`SplitManifestError` naming the key of the first value of a wrong JSON type
    (a string where a list belongs, a null, ...), so that the invariant checks that follow (and
    every reader after them) only meet the types the manifest format has."""
    _check_header_and_character_types(manifest)
    _check_motion_types(manifest)
    _check_topology_and_frame_types(manifest)
    _check_row_types(manifest)
    for character, clips in _object("missing_clips", manifest["missing_clips"]).items():
        _strings(f"missing_clips.{character}", clips)
    _check_validation_types(manifest)


def _check_header_and_character_types(manifest: Mapping[str, Any]) -> None:
    """``header`` (and its ``counts``) objects; ``characters`` with ``train`` and ``test``, its
    lists lists of strings."""
    header = _object("header", manifest["header"])
    if "counts" in header:
        _object("header.counts", header["counts"])
    characters = _object("characters", manifest["characters"])
    for name in ("train", "test"):
        if name not in characters:
            raise SplitManifestError(f"manifest key 'characters' lacks {name!r}")
    for name in ("train", "test", "absent_optional", "ignored"):
        if name in characters:
            _strings(f"characters.{name}", characters[name])


def _check_motion_types(manifest: Mapping[str, Any]) -> None:
    """``motions`` with lists of strings ``seen``, ``unseen`` and ``excluded``."""
    motions = _object("motions", manifest["motions"])
    for name in ("seen", "unseen", "excluded"):
        if name not in motions:
            raise SplitManifestError(f"manifest key 'motions' lacks {name!r}")
        _strings(f"motions.{name}", motions[name])


def _check_topology_and_frame_types(manifest: Mapping[str, Any]) -> None:
    """``topology``: character -> string; ``frames``: clip -> character -> whole number."""
    for character, signature in _object("topology", manifest["topology"]).items():
        if not isinstance(signature, str):
            raise _wrong(f"topology.{character}", "a string", signature)
    for clip, per in _object("frames", manifest["frames"]).items():
        for character, count in _object(f"frames.{clip}", per).items():
            if isinstance(count, bool) or not isinstance(count, int):
                raise _wrong(f"frames.{clip}.{character}", "a whole number", count)


def _check_row_types(manifest: Mapping[str, Any]) -> None:
    """The rows of ``training_clips``, of each scenario and of ``excluded``: objects whose
    names are strings."""
    for i, row in enumerate(_rows("training_clips", manifest["training_clips"])):
        _string_fields(f"training_clips[{i}]", row, ("character", "clip"))
    for scenario, pairs in _object("scenarios", manifest["scenarios"]).items():
        for i, pair in enumerate(_rows(f"scenarios.{scenario}", pairs)):
            _string_fields(f"scenarios.{scenario}[{i}]", pair, _PAIR_KEYS, required=False)
    for i, row in enumerate(_rows("excluded", manifest["excluded"])):
        _string_fields(f"excluded[{i}]", row, (*_PAIR_KEYS, "scenario", "reason"), required=False)


def _check_validation_types(manifest: Mapping[str, Any]) -> None:
    """The optional validation parts: ``motions.validation`` strings, ``validation`` pairs."""
    if "validation" in manifest["motions"]:
        _strings("motions.validation", manifest["motions"]["validation"])
    if "validation" in manifest:
        for i, pair in enumerate(_rows("validation", manifest["validation"])):
            _string_fields(f"validation[{i}]", pair, _PAIR_KEYS)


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
    # ---- layout and JSON types: the first problem raises
    _check_layout(manifest)
    _check_manifest_types(manifest)
    # ---- invariants: every problem is collected, the first ten are shown
    check = _InvariantCheck(manifest)
    check.characters_and_motions()
    check.training_clips()
    evaluated = check.scenarios()
    check.excluded_pairs(evaluated)
    if not check.problems:
        check.counts()
    if check.problems:
        shown = "; ".join(check.problems[:10])
        more = f" (and {len(check.problems) - 10} more)" if len(check.problems) > 10 else ""
        raise SplitManifestError(f"invalid split manifest: {shown}{more}")


def _check_layout(manifest: Any) -> None:
    """A JSON object with every required key and this format."""
    if not isinstance(manifest, Mapping):
        raise SplitManifestError(f"manifest must be a JSON object, got {_json_type(manifest)}")
    required = ("format", "header", "characters", "topology", "motions", "frames",
                "training_clips", "scenarios", "excluded", "missing_clips")
    absent = [k for k in required if k not in manifest]
    if absent:
        raise SplitManifestError(f"manifest lacks key(s) {', '.join(absent)}")
    if manifest["format"] != MANIFEST_FORMAT:
        raise SplitManifestError(f"manifest format is {manifest['format']!r}, expected {MANIFEST_FORMAT!r}")


class _InvariantCheck:
    """The invariant checks of a manifest of the right layout and types; each phase (a method)
    adds its problems to ``problems``, in the order the manifest's parts are checked."""

    def __init__(self, manifest: Mapping[str, Any]):
        self.manifest = manifest
        self.problems: list[str] = []
        try:
            chars = manifest["characters"]
            self.train, self.test = list(chars["train"]), list(chars["test"])
            motions = manifest["motions"]
            self.seen, self.unseen = list(motions["seen"]), list(motions["unseen"])
            self.excl = list(motions["excluded"])
            self.held_out = list(motions.get("validation", []))
            self.validation_pairs = list(manifest.get("validation", []))
            self.topology = manifest["topology"]
            self.frames = manifest["frames"]
            self.scenario_pairs = manifest["scenarios"]
        except (KeyError, TypeError) as exc:
            raise SplitManifestError(f"manifest layout: missing or malformed {exc}") from None
        self.train_set, self.test_set = set(self.train), set(self.test)
        self.split = self.train_set | self.test_set
        self.seen_set, self.unseen_set = set(self.seen), set(self.unseen)
        self.validation_set = set(self.held_out)

    def fail(self, msg: str) -> None:
        self.problems.append(msg)

    def characters_and_motions(self) -> None:
        """Sorted unique lists; disjoint characters and motions; the validation motions and
        pairs; ``frames`` covering the motions; a topology for every character."""
        fail = self.fail
        for name, values in (("characters.train", self.train), ("characters.test", self.test),
                             ("motions.seen", self.seen), ("motions.unseen", self.unseen),
                             ("motions.excluded", self.excl)):
            if values != sorted(set(values)):
                fail(f"{name} is not sorted and unique")
        for c in sorted(self.train_set & self.test_set):
            fail(f"character {c} is both a training and a test character")
        seen_set, unseen_set, validation_set = self.seen_set, self.unseen_set, self.validation_set
        for m in sorted(seen_set & unseen_set):
            fail(f"motion {m!r} is both seen and unseen")
        for m in sorted(set(self.excl) & (seen_set | unseen_set)):
            fail(f"excluded clip {m!r} is also a seen or unseen motion")
        if self.held_out != sorted(validation_set):
            fail("motions.validation is not sorted and unique")
        for m in sorted(validation_set & (seen_set | unseen_set | set(self.excl))):
            fail(f"validation motion {m!r} is also a seen, unseen or excluded motion")
        if set(self.frames) != seen_set | unseen_set | validation_set:
            fail("frames does not cover exactly the seen, unseen and validation motions")
        for p in self.validation_pairs:
            src, clip, tgt = p.get("source_character"), p.get("source_clip"), p.get("target_character")
            if src not in self.train_set or tgt not in self.train_set:
                fail(f"validation pair {src} -> {tgt} {clip!r}: validation uses training characters only")
            if clip not in validation_set:
                fail(f"validation pair {src} -> {tgt} {clip!r}: the clip is not a validation motion")
        for c in sorted(self.split - set(self.topology)):
            fail(f"character {c} has no topology")

    def training_clips(self) -> None:
        """Training characters x seen motions that the character has, each once, sorted."""
        fail, rows = self.fail, self.manifest["training_clips"]
        seen_training = set()
        for row in rows:
            c, m = row.get("character"), row.get("clip")
            if c in self.test_set:
                fail(f"unseen (test) character {c} in training clips ({m!r})")
            elif c not in self.train_set:
                fail(f"training clip {c}/{m!r}: {c} is not a training character")
            if m in self.unseen_set:
                fail(f"unseen motion {m!r} in training clips ({c})")
            elif m not in self.seen_set:
                fail(f"training clip {c}/{m!r}: {m!r} is not a seen motion")
            elif c not in self.frames.get(m, {}):
                fail(f"training clip {c}/{m!r}: the character has no such clip")
            if (c, m) in seen_training:
                fail(f"training clip {c}/{m!r} listed twice")
            seen_training.add((c, m))
        keys = [(r.get("character"), r.get("clip")) for r in rows]
        if keys != sorted(keys, key=lambda k: (str(k[0]), str(k[1]))):
            fail("training_clips is not sorted by (character, clip)")

    def scenarios(self) -> set[tuple]:
        """The four scenarios, each a sorted list of valid pairs (:meth:`_pair`); returns the
        evaluated (source, clip, target) keys."""
        scenarios = self.scenario_pairs
        if set(scenarios) != set(SCENARIOS):
            self.fail(f"scenarios must be exactly {', '.join(SCENARIOS)}, got {', '.join(sorted(scenarios))}")
        evaluated: set[tuple] = set()
        for s in SCENARIOS:
            pairs = scenarios.get(s, [])
            for p in pairs:
                self._pair(s, p, evaluated)
            if [pair_sort_key(p) for p in pairs if set(p) == set(_PAIR_KEYS)] != sorted(
                    pair_sort_key(p) for p in pairs if set(p) == set(_PAIR_KEYS)):
                self.fail(f"{s}: pairs are not sorted by (target_character, source_clip, source_character)")
        return evaluated

    def _pair(self, s: str, p: Mapping[str, Any], evaluated: set[tuple]) -> None:
        """One pair of scenario ``s``: its keys, two characters of the split, a seen or unseen
        clip both have with equal frame counts, its scenario and kind, listed once."""
        fail = self.fail
        if set(p) != set(_PAIR_KEYS):
            fail(f"{s}: pair {p} must have exactly the keys {', '.join(_PAIR_KEYS)}")
            return
        src, clip, tgt, kind = (p[k] for k in _PAIR_KEYS)
        label = f"{s}: {src} -> {tgt} {clip!r}"
        if src == tgt:
            fail(f"{label}: source and target are the same character")
        for role, c in (("source", src), ("target", tgt)):
            if c not in self.split:
                fail(f"{label}: {role} {c} is not a character of the split")
        if clip not in self.seen_set | self.unseen_set:
            fail(f"{label}: clip is not a seen or unseen motion")
            return
        per = self.frames.get(clip, {})
        if src not in per or tgt not in per:
            fail(f"{label}: clip missing for the source or the target")
        elif per[src] != per[tgt]:
            fail(f"{label}: frame counts differ ({per[src]} vs {per[tgt]})")
        expected = _scenario(tgt in self.train_set, clip not in self.unseen_set)
        if expected != s:
            fail(f"{label}: belongs to scenario {expected}")
        topology = self.topology
        if src in topology and tgt in topology:
            expected_kind = "intra" if topology[src] == topology[tgt] else "cross"
            if kind != expected_kind:
                fail(f"{label}: kind is {kind!r}, topology says {expected_kind!r}")
        key = (src, clip, tgt)
        if key in evaluated:
            fail(f"{label}: listed twice")
        evaluated.add(key)

    def excluded_pairs(self, evaluated: set[tuple]) -> None:
        """Excluded pairs: not evaluated, with a reason and a scenario."""
        for e in self.manifest["excluded"]:
            key = (e.get("source_character"), e.get("source_clip"), e.get("target_character"))
            if key in evaluated:
                self.fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} is also evaluated")
            if not e.get("reason"):
                self.fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} has no reason")
            if e.get("scenario") not in SCENARIOS:
                self.fail(f"excluded pair {key[0]} -> {key[2]} {key[1]!r} has scenario {e.get('scenario')!r}")

    def counts(self) -> None:
        """``header.counts`` equal to the counts of the manifest's contents."""
        try:
            expected_counts = manifest_counts(self.manifest)
        except (KeyError, TypeError) as exc:
            self.fail(f"cannot count pairs: {exc}")
        else:
            if self.manifest["header"].get("counts") != expected_counts:
                self.fail("header.counts does not match the manifest's contents")
