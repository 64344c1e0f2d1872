"""Checking a split manifest (a JSON object): the JSON types of its values first, then every
invariant (:func:`validate_manifest`). Messages name the manifest key at fault."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from .base import (
    KINDS, MANIFEST_FORMAT, SCENARIOS, SplitManifestError, _PAIR_KEYS, _pair_sort_key, _scenario,
)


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
    if "validation" in motions:
        strings("motions.validation", motions["validation"])
    if "validation" in manifest:
        if not isinstance(manifest["validation"], list):
            raise wrong("validation", "a list", manifest["validation"])
        for i, pair in enumerate(manifest["validation"]):
            fields(f"validation[{i}]", pair, _PAIR_KEYS)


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
