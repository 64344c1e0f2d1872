"""The built-in name encoder: offline, weight-free, 64-D (docs/NAMES.md, "How builtin is built")."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from typing import Sequence

import numpy as np

from pipeline.names.normalise import MODIFIERS, PARTS, parse_joint_name

__all__ = ["BUILTIN_ID", "BUILTIN_DIM", "BuiltinNameEncoder"]

BUILTIN_ID = "builtin:v1"
BUILTIN_DIM = 64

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
    """Offline, weight-free 64-D name encoder (docs/NAMES.md)."""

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
