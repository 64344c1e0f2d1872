"""Joint-name embeddings: normalisation, pluggable encoders, a Parquet cache.

How names are normalised and encoded, and what no name encoder can know: docs/NAMES.md.

Modules: :mod:`.normalise` (the tokeniser, :func:`normalize_name`, :func:`parse_joint_name`),
:mod:`.builtin` (the offline 64-D encoder), :mod:`.t5` (the transformers T5 encoder, imported
lazily), :mod:`.encoders` (:func:`load_encoder`, checkpoint compatibility), :mod:`.cache` (the
Parquet cache, :func:`embed_dataset_names`), :mod:`.errors`. Everything public is re-exported here.
"""

from __future__ import annotations

from pipeline.names.builtin import BUILTIN_DIM, BUILTIN_ID, BuiltinNameEncoder
from pipeline.names.cache import (
    CACHE_FILENAME,
    NameEmbeddingCache,
    cache_path,
    embed_dataset_names,
    read_skeleton_joint_names,
)
from pipeline.names.encoders import check_encoder_compatible, encoder_meta, load_encoder
from pipeline.names.errors import (
    EncoderMismatch,
    EncoderSpecError,
    EncoderUnavailable,
    MissingNameEmbeddings,
    NameCacheError,
    NameEmbeddingError,
    NameEncoder,
)
from pipeline.names.normalise import PARTS, JointName, normalize_name, parse_joint_name
from pipeline.rig.skeleton import strip_namespace
from pipeline.names.t5 import T5NameEncoder, load_t5_encoder

# also importable from here, as before the split (not in __all__, as before)
from pipeline.names.cache import SKELETONS_FILENAME  # noqa: F401,E402
from pipeline.names.encoders import META_ENCODER_DIM, META_ENCODER_ID  # noqa: F401,E402
from pipeline.names.normalise import (  # noqa: F401,E402
    CENTRE_WORDS, FILLER_WORDS, MODIFIER_WORDS, MODIFIERS, PART_SYNONYMS, SIDE_WORDS, split_words,
)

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
