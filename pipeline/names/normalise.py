"""Joint-name normalisation: the tokeniser, the synonym tables, :func:`normalize_name` and
:func:`parse_joint_name` (docs/NAMES.md, "Normalisation" and "How builtin is built")."""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from pipeline.rig.skeleton import strip_namespace

__all__ = ["PARTS", "PART_SYNONYMS", "MODIFIERS", "JointName", "strip_namespace", "split_words",
           "normalize_name", "parse_joint_name"]

SIDE_WORDS = {"left": "left", "l": "left", "lt": "left", "lft": "left",
              "right": "right", "r": "right", "rt": "right", "rgt": "right"}
CENTRE_WORDS = frozenset({"m", "c", "center", "centre"})
_RIG_PREFIXES = frozenset({"def", "org", "mch", "mixamorig", "mixamo"})

# Canonical part of each word or word sequence (after splitting). Tuples are
# matched longest first. "hip"/"hips" and "hip joint" depend on the side and
# are resolved in parse_joint_name.
PARTS = ("root", "spine", "neck", "head", "jaw", "eye", "shoulder", "arm", "forearm",
         "hand", "finger", "hip_joint", "upleg", "leg", "foot", "toe", "other")
PART_SYNONYMS: dict[tuple[str, ...], str] = {}
for _part, _phrases in {
    "root": ["pelvis", "root", "cog", "hips root"],
    "spine": ["spine", "chest", "torso", "back", "lower back", "upper back", "upper chest",
              "lower chest", "chest upper", "chest lower", "abdomen", "abdomen lower",
              "abdomen upper", "waist", "belly", "lumbar", "thorax"],
    "neck": ["neck", "neck lower", "neck upper"],
    "head": ["head", "skull", "cranium"],
    "jaw": ["jaw", "chin", "mandible"],
    "eye": ["eye", "eyes"],
    "shoulder": ["shoulder", "collar", "clavicle", "clav", "collar bone", "scapula", "shldr"],
    "arm": ["arm", "upper arm", "up arm", "humerus"],
    "forearm": ["fore arm", "lower arm", "low arm", "elbow", "ulna"],
    "hand": ["hand", "wrist", "palm"],
    "finger": ["finger", "fingers", "finger base", "thumb", "index", "middle", "ring",
               "pinky", "pinkie", "metacarpal", "carpal"],
    "upleg": ["up leg", "upper leg", "thigh", "femur"],
    "leg": ["leg", "lower leg", "low leg", "knee", "shin", "calf", "tibia", "crus"],
    "foot": ["foot", "ankle", "heel", "tarsal"],
    "toe": ["toe", "toes", "toe base", "ball", "metatarsal"],
}.items():
    for _p in _phrases:
        PART_SYNONYMS[tuple(_p.split())] = _part
_HIP = "<hip>"  # side-dependent: sided -> upleg, centre -> root
_HIP_JOINT = "<hip joint>"  # side-dependent: sided -> hip_joint, centre -> root
PART_SYNONYMS[("hip",)] = _HIP
PART_SYNONYMS[("hips",)] = _HIP
PART_SYNONYMS[("hip", "joint")] = _HIP_JOINT
PART_SYNONYMS[("head", "top")] = "head+end"

MODIFIERS = ("none", "end", "twist", "split", "extra")
MODIFIER_WORDS = {"end": "end", "nub": "end", "tip": "end", "top": "end", "site": "end",
                  "twist": "twist", "roll": "twist", "split": "split"}
FILLER_WORDS = frozenset({"joint", "jnt", "bone", "bn"})

# Words that glued lower-case tokens are split into ("forearm" -> "fore arm").
_SEGMENT_WORDS = frozenset(
    {w for phrase in PART_SYNONYMS for w in phrase}
    | {"left", "right", "up", "upper", "low", "lower", "fore", "base", "mid"}
    | set(MODIFIER_WORDS) | FILLER_WORDS
)
_BODY_WORDS = frozenset(w for phrase in PART_SYNONYMS for w in phrase) - {
    "up", "upper", "low", "lower", "fore", "base", "joint", "bone", "root"}
_MAX_WORD = max(len(w) for w in _SEGMENT_WORDS)


def split_words(name: str, *, ascii_only: bool = False) -> list[str]:
    """The one joint-name tokeniser: lower-case words split at separators, camelCase
    (``fooBar``, ``LHip`` -> ``l hip``) and letter/digit boundaries. The namespace is not
    stripped here (callers pass :func:`strip_namespace`'s result).

    ``ascii_only=False`` (normalisation): any non-word character or ``_`` separates and
    non-ASCII letters and digits are kept (``Ärm`` -> ``ärm``). ``ascii_only=True``
    (:func:`pipeline.rig.groups.name_tokens`): after lower-casing, every character outside
    ``[A-Za-z0-9]`` separates, so non-ASCII letters and digits are dropped (``Ärm`` -> ``rm``).
    The two agree on ASCII names.
    """
    s = name if ascii_only else re.sub(r"[\W_]+", " ", name)  # separators (unicode letters survive)
    s = re.sub(r"(?<=[a-z])(?=[A-Z])", " ", s)  # fooBar
    s = re.sub(r"(?<=[A-Z])(?=[A-Z][a-z])", " ", s)  # LHip -> L Hip
    s = re.sub(r"(?<=[^\W\d])(?=\d)|(?<=\d)(?=[^\W\d])", " ", s)  # letters | digits
    if ascii_only:
        return [t for t in re.split(r"[^A-Za-z0-9]+", s.lower()) if t]
    return s.lower().split()

@lru_cache(maxsize=4096)
def _segment(token: str) -> tuple[str, ...] | None:
    """Split a glued token into known words with the fewest pieces, or None."""
    n = len(token)
    best: list[tuple[str, ...] | None] = [None] * (n + 1)
    best[0] = ()
    for i in range(n):
        if best[i] is None:
            continue
        for j in range(i + 1, min(n, i + _MAX_WORD) + 1):
            piece = token[i:j]
            if piece in _SEGMENT_WORDS:
                cand = best[i] + (piece,)
                if best[j] is None or len(cand) < len(best[j]):
                    best[j] = cand
    return best[n]


def _expand_token(token: str) -> list[str]:
    if token.isdigit() or token in SIDE_WORDS or token in CENTRE_WORDS:
        return [token]
    seg = _segment(token)
    if seg is not None:
        return list(seg)
    # lShldr / rthigh: a one-letter side glued to body words
    if len(token) > 2 and token[0] in "lr":
        seg = _segment(token[1:])
        if seg is not None and any(w in _BODY_WORDS for w in seg):
            return [token[0], *seg]
    return [token]



def _normalized_tokens(raw: str) -> tuple[str | None, list[str]]:
    tokens = split_words(strip_namespace(raw))
    if len(tokens) >= 2 and tokens[0] in {"bip", "biped"} and tokens[1].isdigit():
        tokens = tokens[2:]  # 3ds Max "Bip01 L Thigh"
    if len(tokens) >= 2 and tokens[0] in _RIG_PREFIXES:
        tokens = tokens[1:]  # Rigify "DEF-upper_arm.L", "mixamorig_Hips"
    words = [w for t in tokens for w in _expand_token(t)]
    side = None
    rest: list[str] = []
    for w in words:
        if w in SIDE_WORDS and side is None and len(words) > 1:
            side = SIDE_WORDS[w]
        elif w in CENTRE_WORDS and len(words) > 1:
            continue
        elif w.isdigit():
            rest.append(str(int(w)))
        else:
            rest.append(w)
    return side, rest


def normalize_name(raw: str) -> str:
    """Raw joint name -> lower-case words with the side first.

    ``mixamorig:LeftForeArm`` -> ``left fore arm``; ``L_Clavicle`` ->
    ``left clavicle``; ``thigh.R`` -> ``right thigh``; ``Spine1`` -> ``spine 1``.
    A name with no letters or digits normalises to its stripped lower-case self.
    """
    side, rest = _normalized_tokens(raw)
    words = ([side] if side else []) + rest
    return " ".join(words) if words else raw.strip().lower()


@dataclass(frozen=True)
class JointName:
    """A joint name parsed into the features the builtin encoder uses."""

    raw: str
    text: str  # normalize_name(raw)
    side: str  # "left" | "right" | "centre"
    part: str  # one of PARTS
    index: int  # last number in the name, 0 when none
    modifiers: tuple[str, ...]  # subset of MODIFIERS minus "none"
    words: tuple[str, ...]  # normalised words without side and numbers


def parse_joint_name(raw: str) -> JointName:
    """Canonicalise a name: side, body part (synonym table), chain index, modifiers."""
    side, rest = _normalized_tokens(raw)
    side = side or "centre"
    words = [w for w in rest if not w.isdigit()]
    numbers = [int(w) for w in rest if w.isdigit()]
    parts: list[str] = []
    mods: set[str] = set()
    i = 0
    while i < len(words):
        for n in (3, 2, 1):
            key = tuple(words[i:i + n])
            if len(key) == n and key in PART_SYNONYMS:
                part = PART_SYNONYMS[key]
                if part == "head+end":
                    part = "head"
                    mods.add("end")
                elif part == _HIP:
                    part = "upleg" if side != "centre" else "root"
                elif part == _HIP_JOINT:
                    part = "hip_joint" if side != "centre" else "root"
                parts.append(part)
                i += n
                break
        else:
            w = words[i]
            if w in MODIFIER_WORDS:
                mods.add(MODIFIER_WORDS[w])
            elif w not in FILLER_WORDS:
                mods.add("extra")
            i += 1
    if "finger" in parts:
        part = "finger"
    elif parts:
        part = parts[-1]
    else:
        part = "other"
    return JointName(
        raw=raw,
        text=normalize_name(raw),
        side=side,
        part=part,
        index=numbers[-1] if numbers else 0,
        modifiers=tuple(m for m in MODIFIERS if m in mods),
        words=tuple(words),
    )
