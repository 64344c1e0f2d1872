"""Encoder specs (:func:`load_encoder`) and what checkpoints record about their name encoder."""

from __future__ import annotations

from pipeline.names.builtin import BUILTIN_ID, BuiltinNameEncoder
from pipeline.names.errors import EncoderMismatch, EncoderSpecError, NameEncoder
from pipeline.names.t5 import load_t5_encoder

__all__ = ["META_ENCODER_ID", "META_ENCODER_DIM", "load_encoder", "encoder_meta", "check_encoder_compatible"]

META_ENCODER_ID = "name_encoder_id"
META_ENCODER_DIM = "name_encoder_dim"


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
