"""The T5 name encoder (transformers' ``T5EncoderModel``; docs/NAMES.md, "Encoders").

transformers, sentencepiece and torch are imported inside the functions that need them, so
importing this module stays light.
"""

from __future__ import annotations

import hashlib
import inspect
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline.names.errors import EncoderUnavailable
from pipeline.names.normalise import normalize_name

__all__ = ["T5NameEncoder", "load_t5_encoder"]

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
