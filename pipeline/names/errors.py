"""Errors of :mod:`pipeline.names` and the name-encoder protocol (docs/NAMES.md)."""

from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np

class NameEmbeddingError(Exception):
    """Base class of pipeline.names' errors; messages say what and where."""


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

