"""Joint-name embeddings: normalisation, pluggable encoders, a Parquet cache.

PALUM adds an embedding of each joint's *name* to its motion tokens so that
``LeftShoulder``, ``left_shoulder``, ``L_Shoulder`` and
``mixamorig:LeftShoulder`` land close together. This module turns raw BVH
joint names into such vectors and caches them per dataset.

Flow::

    raw name --normalize_name--> "left fore arm" --encoder.encode--> (D,) float32
                                                     |
    DATASET/name_embeddings.parquet  <--NameEmbeddingCache.fill--+
        (encoder_id, raw_name) -> text, vector, dim

Normalisation (shared by every encoder)
---------------------------------------
:func:`normalize_name` strips a namespace (``mixamorig:``, ``newVegas:``, a
Maya ``a|b`` path) and rig prefixes (``Bip01``, ``DEF-``, a bare
``mixamorig``), splits camelCase, separators and digits, splits glued
lower-case words it knows (``forearm`` -> ``fore arm``, ``leftupleg`` ->
``left up leg``), expands side markers (``Left``, ``L_``, ``_l``, ``.L``,
``L`` suffix, the lower-case ``l``/``r`` prefix of ``lShldr``/``rThigh``,
``lt``/``rt``) and moves the side word to the front, drops centre markers
(``_M``, ``C_``), writes numbers without leading zeros, and lower-cases:
``mixamorig:LeftForeArm`` -> ``left fore arm``, ``upper_arm.L`` ->
``left upper arm``, ``Spine01`` -> ``spine 1``, ``LHipJoint`` ->
``left hip joint``. The function is idempotent.

Encoders
--------
Every encoder has ``encoder_id`` (str), ``dim`` (int) and
``encode(names) -> np.ndarray (N, dim) float32``; ``encode`` takes *raw*
names and normalises them itself. :func:`load_encoder` parses a spec:

``builtin`` (id ``builtin:v1``, dim 64)
    Offline, no weights, deterministic across processes and machines.
``t5:HUB_ID`` (id ``t5:HUB_ID``) / ``t5:/path/to/dir`` (id ``t5:DIRNAME@FP``)
    transformers' ``T5EncoderModel`` and its sentencepiece tokenizer. The
    embedding is the mean of the last hidden states over the name's tokens
    (the closing ``</s>`` included, padding masked), so it does not depend on
    what else is in the batch. Nothing is downloaded unless
    ``allow_download=True``; offline, a model that is neither a directory nor
    in the local Hugging Face cache raises :class:`EncoderUnavailable`, which
    says how to point at a local copy. ``FP`` is a 12-hex fingerprint of
    ``config.json``, the tokenizer files and the weight files' names and
    sizes, so the id survives moving the directory but not changing it.
    Weights run in float32 (T5 is unstable in fp16).

How ``builtin`` is built
------------------------
The normalised words are parsed (:func:`parse_joint_name`) into semantic
features through a synonym table (:data:`PART_SYNONYMS`):

* side: left / right / centre;
* part: one of :data:`PARTS`; e.g. shoulder = collar = clavicle; arm = upper
  arm = humerus; forearm = lower arm = elbow; hand = wrist; up leg = thigh =
  femur = a *sided* hip (``left_hip``); leg = knee = shin = calf; foot =
  ankle; toe = toe base = ball; spine = chest = torso = lower back; hips =
  pelvis = root = an unsided hip. ``LHipJoint`` (CMU's pelvis-to-hip bone, a
  separate joint above ``LeftUpLeg``) is its own part, ``hip_joint``.
  Finger words win over ``hand`` (``LeftHandIndex1`` is a finger); otherwise
  the last part word wins;
* index along the chain: the last number (``Spine2`` -> 2, none -> 0);
* modifiers: end (``End``, ``Top``, ``Nub``, ``Tip``), twist (``Twist``,
  ``Roll``), split (SAN's ``Spine1_split``), extra (unknown words).

The vector concatenates, each block L2-normalised and weighted: side one-hot
(3, weight 1.0), part one-hot (17, 1.0), index as Gaussian bumps on 0..5 (6,
0.8: neighbouring indices are closer than distant ones), modifier multi-hot
(5, 0.6), and hashed character trigrams of the joined words (33, 0.4; each
trigram maps to a fixed pseudo-random vector from a keyed BLAKE2b digest, i.e.
a fixed-seed random projection of the trigram counts). The whole 64-D vector
is L2-normalised. The weights make any change of side or part cost more than
the largest possible trigram disagreement, so spelling variants of one joint
are always nearer than a different joint, while trigrams still separate names
that share features (``Spine`` vs ``Chest``, ``RightArmour3`` vs
``RightArm``).

Where ``builtin`` is weaker than T5: it only knows the words in its tables
(an unknown name falls back to trigrams, part ``other``); it has no notion
that parts relate (arm is not closer to forearm than to foot); it does not
understand other languages or free text; it cannot generalise to new
naming conventions the way a pretrained language model may. Where T5 is
weaker: nothing forces its variants apart from neighbours, and a random or
small T5 only preserves what its tokenizer and weights give it.

Limitation shared by every name encoder
---------------------------------------
A name cannot tell which convention a dataset follows. CMU's (and SMPL's)
``LeftShoulder`` is Mixamo's ``LeftArm`` (the upper-arm joint) and CMU's
``LeftCollar`` is Mixamo's ``LeftShoulder``; SMPL's ``left_foot`` is Mixamo's
``LeftToeBase`` and SMPL's ``left_hand`` lies past Mixamo's ``LeftHand``.
Names map by their words (``shoulder`` -> the clavicle part), so such joints
get the embedding of the other convention's joint of the same name; the
model's T-pose input is what disambiguates them. Chain indices are taken by
name too: SMPL's ``spine1`` (the first spine joint) meets Mixamo's ``Spine1``
(the second).

Checkpoints record ``name_encoder_id`` and ``name_encoder_dim``
(:func:`encoder_meta`); :func:`check_encoder_compatible` raises
:class:`EncoderMismatch` when they meet embeddings of another encoder.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import inspect
import os
import re
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Protocol, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = [
    "BUILTIN_ID",
    "BUILTIN_DIM",
    "CACHE_FILENAME",
    "PARTS",
    "NameEmbeddingError",
    "EncoderUnavailable",
    "EncoderSpecError",
    "EncoderMismatch",
    "NameCacheError",
    "MissingNameEmbeddings",
    "NameEncoder",
    "JointName",
    "strip_namespace",
    "normalize_name",
    "parse_joint_name",
    "BuiltinNameEncoder",
    "T5NameEncoder",
    "load_encoder",
    "load_t5_encoder",
    "encoder_meta",
    "check_encoder_compatible",
    "NameEmbeddingCache",
    "cache_path",
    "read_skeleton_joint_names",
    "embed_dataset_names",
]

BUILTIN_ID = "builtin:v1"
BUILTIN_DIM = 64
CACHE_FILENAME = "name_embeddings.parquet"
SKELETONS_FILENAME = "skeletons.parquet"
META_ENCODER_ID = "name_encoder_id"
META_ENCODER_DIM = "name_encoder_dim"


# --------------------------------------------------------------------------- errors


class NameEmbeddingError(Exception):
    """Base class of this module's errors; messages say what and where."""


class EncoderUnavailable(NameEmbeddingError):
    """The requested encoder's weights or tokenizer cannot be loaded."""


class EncoderSpecError(NameEmbeddingError, ValueError):
    """An encoder spec string that is not ``builtin``, ``t5:HUB_ID`` or ``t5:/path``."""


class EncoderMismatch(NameEmbeddingError):
    """A checkpoint meets name embeddings made by another encoder."""


class NameCacheError(NameEmbeddingError):
    """The name-embedding cache file (or the dataset input) is unreadable or malformed."""


class MissingNameEmbeddings(NameEmbeddingError, LookupError):
    """Names asked of the cache that it does not hold for that encoder."""


class NameEncoder(Protocol):
    encoder_id: str
    dim: int

    def encode(self, names: Sequence[str]) -> np.ndarray:  # (N, dim) float32
        ...


# --------------------------------------------------------------------------- normalisation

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


def strip_namespace(name: str) -> str:
    """``mixamorig:Hips`` -> ``Hips``; also Maya paths (``|root|hips`` -> ``hips``)."""
    return re.split(r"[:|]", name.strip())[-1]


def _split_raw(name: str) -> list[str]:
    s = re.sub(r"[\W_]+", " ", name)  # separators (unicode letters survive)
    s = re.sub(r"(?<=[a-z])(?=[A-Z])", " ", s)  # fooBar
    s = re.sub(r"(?<=[A-Z])(?=[A-Z][a-z])", " ", s)  # LHip -> L Hip
    s = re.sub(r"(?<=[^\W\d])(?=\d)|(?<=\d)(?=[^\W\d])", " ", s)  # letters | digits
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
    tokens = _split_raw(strip_namespace(raw))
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


# --------------------------------------------------------------------------- builtin encoder

_SIDES = ("left", "right", "centre")
_INDEX_CENTRES = np.arange(6, dtype=np.float64)
_INDEX_SIGMA = 0.6
_NGRAM_DIM = BUILTIN_DIM - len(_SIDES) - len(PARTS) - len(_INDEX_CENTRES) - len(MODIFIERS)
# block weights: side and part dominate; index, modifiers, then trigrams
_W_SIDE, _W_PART, _W_INDEX, _W_MOD, _W_NGRAM = 1.0, 1.0, 0.8, 0.6, 0.4


@lru_cache(maxsize=8192)
def _ngram_vector(ngram: str) -> np.ndarray:
    """Fixed pseudo-random vector in [-1, 1]^k for one trigram (keyed BLAKE2b)."""
    digest = hashlib.blake2b(ngram.encode("utf-8"), digest_size=_NGRAM_DIM,
                             key=b"palum-builtin-v1").digest()
    return (np.frombuffer(digest, dtype=np.uint8).astype(np.float64) - 127.5) / 127.5


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


class BuiltinNameEncoder:
    """Offline, weight-free 64-D name encoder (see the module docstring)."""

    encoder_id = BUILTIN_ID
    dim = BUILTIN_DIM

    def encode_one(self, raw: str) -> np.ndarray:
        j = parse_joint_name(raw)
        side = np.zeros(len(_SIDES))
        side[_SIDES.index(j.side)] = 1.0
        part = np.zeros(len(PARTS))
        part[PARTS.index(j.part)] = 1.0
        index = np.exp(-((min(j.index, 5) - _INDEX_CENTRES) ** 2) / (2 * _INDEX_SIGMA ** 2))
        mods = np.zeros(len(MODIFIERS))
        for m in j.modifiers or ("none",):
            mods[MODIFIERS.index(m)] = 1.0
        joined = "#" + "".join(j.words) + "#"
        ngram = np.zeros(_NGRAM_DIM)
        if len(joined) > 2:
            for k in range(len(joined) - 2):
                ngram += _ngram_vector(joined[k:k + 3])
        vec = np.concatenate([
            _W_SIDE * side, _W_PART * part, _W_INDEX * _unit(index),
            _W_MOD * _unit(mods), _W_NGRAM * _unit(ngram),
        ])
        return _unit(vec).astype(np.float32)

    def encode(self, names: Sequence[str]) -> np.ndarray:
        out = np.zeros((len(names), self.dim), dtype=np.float32)
        for i, name in enumerate(names):
            out[i] = self.encode_one(name)
        return out

    def __repr__(self) -> str:
        return f"BuiltinNameEncoder(id={self.encoder_id!r}, dim={self.dim})"


# --------------------------------------------------------------------------- T5 encoder

_WEIGHT_PATTERNS = ("*.safetensors", "*.bin", "*.safetensors.index.json", "*.bin.index.json")
_TOKENIZER_FILES = ("spiece.model", "tokenizer.json")


def _dir_fingerprint(path: Path) -> str:
    """12 hex chars over config.json + tokenizer contents + weight names and sizes."""
    h = hashlib.sha256()
    for name in ("config.json", *_TOKENIZER_FILES):
        f = path / name
        if f.is_file():
            h.update(name.encode() + b"\0" + hashlib.sha256(f.read_bytes()).digest())
    weights = sorted({p for pat in _WEIGHT_PATTERNS for p in path.glob(pat) if p.is_file()})
    for p in weights:
        h.update(f"{p.name}\0{p.stat().st_size}\0".encode())
    return h.hexdigest()[:12]


def _tokenizer_from_spiece(spiece: Path):
    """A T5 tokenizer built straight from ``spiece.model``.

    transformers 5 converts ``spiece.model`` to its fast tokenizer only when
    protobuf is installed; reading the pieces with sentencepiece needs no
    protobuf. (The model's NFKC char map is not applied; normalised joint
    names are plain lower-case words, where it is the identity.)
    """
    from transformers import T5Tokenizer

    params = inspect.signature(T5Tokenizer.__init__).parameters
    if "vocab_file" in params:  # transformers 4.x: the sentencepiece-backed class
        return T5Tokenizer(vocab_file=str(spiece), extra_ids=0, legacy=False)
    import sentencepiece as spm

    sp = spm.SentencePieceProcessor(model_file=str(spiece))
    vocab = [(sp.id_to_piece(i), float(sp.get_score(i))) for i in range(sp.get_piece_size())]
    return T5Tokenizer(vocab=vocab, extra_ids=0)


def _unavailable_message(source: str, local_dir: bool, allow_download: bool, err: Exception) -> str:
    how = ("point at a local copy with --encoder t5:/path/to/dir (in Python "
           "load_encoder('t5:/path/to/dir')): a save_pretrained directory holding "
           "config.json, the weights and spiece.model or tokenizer.json; or use the "
           "offline --encoder builtin")
    if local_dir:
        return f"cannot load the T5 encoder from {source}: {err}. Fix the directory, or {how}."
    if not allow_download:
        return (f"T5 model {source!r} is not a local directory and is not in the local "
                f"Hugging Face cache, and downloads are off (allow_download=False). "
                f"To use it, {how}; or fetch it with --allow-download "
                f"(allow_download=True). Cause: {type(err).__name__}: {err}")
    return (f"cannot download or load T5 model {source!r} from the hub: "
            f"{type(err).__name__}: {err}. Offline, {how}.")


class T5NameEncoder:
    """Mean-pooled last hidden states of a T5 encoder over a normalised name's tokens."""

    def __init__(self, model, tokenizer, encoder_id: str, *, batch_size: int = 64,
                 device: str = "cpu", max_length: int = 64):
        self.model = model.float().to(device).eval()
        self.tokenizer = tokenizer
        self.encoder_id = encoder_id
        self.dim = int(model.config.d_model)
        self.batch_size = int(batch_size)
        self.device = device
        self.max_length = int(max_length)

    def encode(self, names: Sequence[str]) -> np.ndarray:
        return self.encode_texts([normalize_name(n) for n in names])

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        """Encode already normalised texts; (N, dim) float32."""
        import torch

        out = np.zeros((len(texts), self.dim), dtype=np.float32)
        with torch.no_grad():
            for start in range(0, len(texts), self.batch_size):
                batch = list(texts[start:start + self.batch_size])
                enc = self.tokenizer(batch, padding=True, truncation=True,
                                     max_length=self.max_length, return_tensors="pt")
                ids = enc["input_ids"].to(self.device)  # (B, L)
                mask = enc["attention_mask"].to(self.device)  # (B, L)
                hidden = self.model(input_ids=ids, attention_mask=mask).last_hidden_state  # (B, L, D)
                m = mask.unsqueeze(-1).to(hidden.dtype)  # (B, L, 1)
                mean = (hidden * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)  # (B, D)
                out[start:start + len(batch)] = mean.float().cpu().numpy()
        return out

    def __repr__(self) -> str:
        return f"T5NameEncoder(id={self.encoder_id!r}, dim={self.dim})"


def _looks_like_path(source: str) -> bool:
    return source.startswith(("/", "./", "../", "~", ".\\", "..\\")) or bool(
        re.match(r"^[A-Za-z]:[\\/]", source))


def load_t5_encoder(source: str, allow_download: bool = False, *, batch_size: int = 64,
                    device: str = "cpu") -> T5NameEncoder:
    """T5 name encoder from a local directory or a hub id (no download by default)."""
    path = Path(source).expanduser()
    local_dir = path.is_dir()
    if not local_dir and _looks_like_path(source):
        raise EncoderUnavailable(
            f"T5 model directory {path} does not exist; pass --encoder t5:/path/to/dir "
            f"with a save_pretrained directory, or --encoder builtin")
    if local_dir and not (path / "config.json").is_file():
        raise EncoderUnavailable(
            f"{path} has no config.json: not a T5 save_pretrained directory "
            f"(expected config.json, the weights and spiece.model or tokenizer.json)")
    try:
        from transformers import AutoTokenizer, T5EncoderModel
    except ImportError as e:  # pragma: no cover - transformers is a dependency
        raise EncoderUnavailable(f"the T5 encoder needs transformers: {e}") from e

    src = str(path.resolve()) if local_dir else source
    local_only = local_dir or not allow_download
    try:
        model = T5EncoderModel.from_pretrained(src, local_files_only=local_only)
    except Exception as e:  # any failure to load means the encoder is unavailable
        raise EncoderUnavailable(_unavailable_message(src, local_dir, allow_download, e)) from e
    try:
        tokenizer = AutoTokenizer.from_pretrained(src, local_files_only=local_only)
    except Exception as e:
        spiece = path / "spiece.model"
        if not (local_dir and spiece.is_file()):
            raise EncoderUnavailable(_unavailable_message(src, local_dir, allow_download, e)) from e
        try:
            tokenizer = _tokenizer_from_spiece(spiece)
        except Exception as e2:
            raise EncoderUnavailable(
                f"cannot build a tokenizer from {spiece}: {type(e2).__name__}: {e2}") from e2
    if tokenizer.pad_token_id is None:
        raise EncoderUnavailable(f"the tokenizer of T5 model {src} has no pad token")
    encoder_id = f"t5:{path.resolve().name}@{_dir_fingerprint(path)}" if local_dir else f"t5:{source}"
    return T5NameEncoder(model, tokenizer, encoder_id, batch_size=batch_size, device=device)


def load_encoder(spec: str, allow_download: bool = False, *, batch_size: int = 64,
                 device: str = "cpu") -> NameEncoder:
    """Parse an encoder spec: ``builtin``, ``t5:HUB_ID`` or ``t5:/path/to/dir``.

    Raises :class:`EncoderSpecError` for an unknown spec and
    :class:`EncoderUnavailable` when the T5 model cannot be loaded offline.
    """
    s = spec.strip()
    if s in ("builtin", BUILTIN_ID):
        return BuiltinNameEncoder()
    kind, _, arg = s.partition(":")
    if kind == "t5" and arg.strip():
        return load_t5_encoder(arg.strip(), allow_download, batch_size=batch_size, device=device)
    raise EncoderSpecError(
        f"unknown name encoder {spec!r}: expected 'builtin', 't5:HUB_ID' (e.g. t5:t5-base) "
        f"or 't5:/path/to/dir'")


# --------------------------------------------------------------------------- checkpoints


def encoder_meta(encoder_id: str, dim: int) -> dict:
    """The entries a checkpoint stores about its name encoder."""
    return {META_ENCODER_ID: str(encoder_id), META_ENCODER_DIM: int(dim)}


def check_encoder_compatible(checkpoint_meta: dict, encoder_id: str, dim: int) -> None:
    """Raise :class:`EncoderMismatch` unless the checkpoint used this encoder and dim.

    ``checkpoint_meta`` holds ``name_encoder_id`` and ``name_encoder_dim``
    (see :func:`encoder_meta`); plain ``encoder_id``/``dim`` keys are read
    when those are absent. A checkpoint that records no encoder is a
    mismatch too: it is never assumed compatible.
    """
    ck_id = checkpoint_meta.get(META_ENCODER_ID, checkpoint_meta.get("encoder_id"))
    ck_dim = checkpoint_meta.get(META_ENCODER_DIM, checkpoint_meta.get("dim"))
    if ck_id is None or ck_dim is None:
        raise EncoderMismatch(
            f"the checkpoint does not record its name encoder ({META_ENCODER_ID!r}, "
            f"{META_ENCODER_DIM!r}); cannot check it against {encoder_id!r} (dim {dim})")
    if str(ck_id) != str(encoder_id) or int(ck_dim) != int(dim):
        raise EncoderMismatch(
            f"the checkpoint was trained with name encoder {ck_id!r} (dim {ck_dim}) but the "
            f"embeddings come from {encoder_id!r} (dim {dim}); re-run "
            f"`palum-batch embed-names DATASET --encoder <the checkpoint's encoder>` "
            f"(t5:... ids name the model) or retrain")


# --------------------------------------------------------------------------- cache

_CACHE_SCHEMA = pa.schema([
    ("encoder_id", pa.string()),
    ("raw_name", pa.string()),
    ("text", pa.string()),
    ("vector", pa.list_(pa.float32())),
    ("dim", pa.int32()),
])


def cache_path(dataset_dir: str | os.PathLike) -> Path:
    return Path(dataset_dir) / CACHE_FILENAME


class NameEmbeddingCache:
    """Parquet cache of name embeddings keyed by (encoder_id, raw_name).

    Columns: encoder_id (str), raw_name (str), text (normalised str), vector
    (list<float32>), dim (int32); rows sorted by (encoder_id, raw_name).
    Writes go to a temporary file beside the cache and are moved in place
    with ``os.replace``, so readers never see a half-written file. Writers
    take turns (a blocking ``flock`` on the cache's folder while they encode
    and write), so two processes filling at once (embed-names, training ranks,
    retargeting) never drop each other's rows. The file is written with the
    permissions of any other new file (0644 under the usual umask).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._rows: dict[tuple[str, str], tuple[str, np.ndarray]] = {}
        self._mtime: tuple | None = None  # the file version read: (inode, mtime_ns, size)
        self._reload()

    # -- reading
    def _reload(self) -> None:
        try:
            handle = open(self.path, "rb")
        except FileNotFoundError:
            self._rows, self._mtime = {}, None
            return
        except OSError as e:
            raise NameCacheError(f"{self.path}: cannot read the name-embedding cache: {e}") from e
        try:
            with handle:
                # the version of the file read, not of whatever replaced it since
                version = self._version(os.fstat(handle.fileno()))
                table = pq.read_table(handle)
        except Exception as e:
            raise NameCacheError(f"{self.path}: cannot read the name-embedding cache: {e}") from e
        missing = [c for c in _CACHE_SCHEMA.names if c not in table.column_names]
        if missing:
            raise NameCacheError(f"{self.path}: name-embedding cache lacks column(s) {missing}")
        cols = {c: table.column(c).to_pylist() for c in ("encoder_id", "raw_name", "text", "dim")}
        vectors = table.column("vector").to_pylist()
        rows = {}
        for i, (eid, raw, text, dim) in enumerate(zip(cols["encoder_id"], cols["raw_name"],
                                                       cols["text"], cols["dim"])):
            vec = np.asarray(vectors[i], dtype=np.float32)
            if vec.shape != (dim,):
                raise NameCacheError(
                    f"{self.path}: row {i} ({eid!r}, {raw!r}) has a vector of length "
                    f"{vec.size} but dim {dim}")
            rows[(eid, raw)] = (text, vec)
        self._rows = rows
        self._mtime = version

    def _version(self, info: os.stat_result | None = None) -> tuple | None:
        """(inode, mtime_ns, size): a replaced file has a new inode even within one mtime tick."""
        if info is None:
            try:
                info = self.path.stat()
            except FileNotFoundError:
                return None
        return (info.st_ino, info.st_mtime_ns, info.st_size)

    def _refresh(self) -> None:
        if self._version() != self._mtime:
            self._reload()

    def __len__(self) -> int:
        return len(self._rows)

    def encoder_ids(self) -> list[str]:
        return sorted({eid for eid, _ in self._rows})

    def names(self, encoder_id: str) -> list[str]:
        return sorted(raw for eid, raw in self._rows if eid == encoder_id)

    def dim(self, encoder_id: str) -> int | None:
        for (eid, _), (_, vec) in self._rows.items():
            if eid == encoder_id:
                return int(vec.size)
        return None

    def missing(self, encoder_id: str, names: Iterable[str]) -> list[str]:
        """Distinct names (first-seen order) not cached for ``encoder_id``."""
        seen: dict[str, None] = {}
        for n in names:
            if (encoder_id, n) not in self._rows:
                seen.setdefault(n)
        return list(seen)

    def get(self, encoder_id: str, names: Sequence[str]) -> np.ndarray:
        """(N, dim) float32 embeddings of ``names`` (in order, repeats allowed).

        Raises :class:`MissingNameEmbeddings` listing names not cached for this
        encoder (run ``palum-batch embed-names``).
        """
        self._refresh()
        absent = self.missing(encoder_id, names)
        if absent:
            shown = ", ".join(repr(n) for n in absent[:10])
            more = f" and {len(absent) - 10} more" if len(absent) > 10 else ""
            raise MissingNameEmbeddings(
                f"{self.path}: no {encoder_id!r} embedding for {len(absent)} name(s): "
                f"{shown}{more}; run `palum-batch embed-names DATASET --encoder ...` first")
        dim = self.dim(encoder_id) or 0
        out = np.zeros((len(names), dim), dtype=np.float32)
        for i, n in enumerate(names):
            out[i] = self._rows[(encoder_id, n)][1]
        return out

    def texts(self, encoder_id: str, names: Sequence[str]) -> list[str]:
        return [self._rows[(encoder_id, n)][0] for n in names]

    # -- writing
    def fill(self, encoder: NameEncoder, names: Iterable[str]) -> int:
        """Encode and store the names not yet cached for ``encoder``; returns how many."""
        names = list(names)
        for n in names:
            if not isinstance(n, str):
                raise TypeError(f"joint names must be str, got {type(n).__name__}: {n!r}")
        self._refresh()
        if not self.missing(encoder.encoder_id, names):
            return 0
        with _folder_write_lock(self.path.parent):
            return self._fill_locked(encoder, names)

    def _fill_locked(self, encoder: NameEncoder, names: list[str]) -> int:
        self._refresh()  # another writer may have filled them while this one waited
        for stale in self.path.parent.glob(f".{self.path.name}.*.tmp"):  # a killed writer's
            stale.unlink(missing_ok=True)
        todo = self.missing(encoder.encoder_id, names)
        if not todo:
            return 0
        known_dim = self.dim(encoder.encoder_id)
        if known_dim is not None and known_dim != encoder.dim:
            raise NameCacheError(
                f"{self.path}: holds {encoder.encoder_id!r} vectors of dim {known_dim} but "
                f"the encoder gives dim {encoder.dim}; delete those rows or the file")
        vectors = np.asarray(encoder.encode(todo), dtype=np.float32)
        if vectors.shape != (len(todo), encoder.dim):
            raise NameEmbeddingError(
                f"encoder {encoder.encoder_id!r} returned shape {vectors.shape}, expected "
                f"({len(todo)}, {encoder.dim})")
        if not np.isfinite(vectors).all():
            raise NameEmbeddingError(f"encoder {encoder.encoder_id!r} returned non-finite values")
        for n, v in zip(todo, vectors):
            self._rows[(encoder.encoder_id, n)] = (normalize_name(n), v.copy())
        self._write()
        return len(todo)

    def _write(self) -> None:
        keys = sorted(self._rows)
        table = pa.table({
            "encoder_id": pa.array([k[0] for k in keys], pa.string()),
            "raw_name": pa.array([k[1] for k in keys], pa.string()),
            "text": pa.array([self._rows[k][0] for k in keys], pa.string()),
            "vector": pa.array([self._rows[k][1].tolist() for k in keys], pa.list_(pa.float32())),
            "dim": pa.array([self._rows[k][1].size for k in keys], pa.int32()),
        }, schema=_CACHE_SCHEMA)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        try:
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; the cache is shared like the dataset
            pq.write_table(table, tmp, compression="zstd")
            os.replace(tmp, self.path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        self._mtime = self._version()


def _umask() -> int:
    try:  # read it without setting it (os.umask is process-wide)
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _folder_write_lock(folder: Path):
    """A blocking exclusive ``flock`` on the folder itself (no lock file to leave behind);
    released when the block ends or the process dies."""
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- dataset stage


def read_skeleton_joint_names(dataset_dir: str | os.PathLike) -> tuple[list[str], list[list[str]]]:
    """(characters, joint names per character) from ``DATASET/skeletons.parquet``."""
    root = Path(dataset_dir)
    if not root.is_dir():
        raise NameCacheError(f"dataset directory {root} does not exist (or is not a directory)")
    path = root / SKELETONS_FILENAME
    if not path.is_file():
        raise NameCacheError(f"{path} not found: run `palum-batch ingest` to write it first")
    try:
        schema = pq.read_schema(path)
        if "joint_names" not in schema.names:
            raise NameCacheError(f"{path}: has no 'joint_names' column (columns: {schema.names})")
        cols = ["joint_names"] + (["character"] if "character" in schema.names else [])
        table = pq.read_table(path, columns=cols)
    except NameCacheError:
        raise
    except Exception as e:
        raise NameCacheError(f"{path}: cannot read: {e}") from e
    joint_names = table.column("joint_names").to_pylist()
    characters = (table.column("character").to_pylist() if "character" in table.column_names
                  else [str(i) for i in range(len(joint_names))])
    for row, (ch, names) in enumerate(zip(characters, joint_names)):
        if names is None or any(not isinstance(n, str) for n in names):
            raise NameCacheError(f"{path}: row {row} ({ch!r}) has a null or non-string joint name")
    return [str(c) for c in characters], joint_names


def embed_dataset_names(dataset_dir: str | os.PathLike, encoder_spec: str = "builtin",
                        allow_download: bool = False, extra_names: Iterable[str] = (),
                        *, encoder: NameEncoder | None = None) -> dict:
    """Fill ``DATASET/name_embeddings.parquet`` for every kept joint name.

    Reads ``DATASET/skeletons.parquet`` (``character``, ``joint_names``), adds
    ``extra_names``, encodes the names the cache lacks for this encoder, and
    returns a summary: dataset, cache, encoder_id, dim, characters, names
    (distinct), computed, cached, rows (in the file, all encoders).
    ``encoder`` (an already loaded one) overrides ``encoder_spec``.
    """
    characters, joint_names = read_skeleton_joint_names(dataset_dir)
    distinct: dict[str, None] = {}
    for names in joint_names:
        for n in names:
            distinct.setdefault(n)
    for n in extra_names:
        distinct.setdefault(n)
    enc = encoder if encoder is not None else load_encoder(encoder_spec, allow_download)
    cache = NameEmbeddingCache(cache_path(dataset_dir))
    computed = cache.fill(enc, distinct)
    return {
        "dataset": str(Path(dataset_dir)),
        "cache": str(cache.path),
        "encoder_id": enc.encoder_id,
        "dim": int(enc.dim),
        "characters": len(characters),
        "names": len(distinct),
        "computed": computed,
        "cached": len(distinct) - computed,
        "rows": len(cache),
    }
