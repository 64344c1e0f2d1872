"""Split specs (TOML): which characters train, which test, which motions are held out.

:func:`parse_split_spec` checks a spec's data and names the file and key of every problem;
:func:`load_split_spec` reads the file. :func:`choose_unseen_motions` applies a spec's
held-out rule (by name, or a seeded hash: :func:`clip_hash_unit`) to a dataset's clips.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from pipeline.splits.base import SplitSpecError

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
