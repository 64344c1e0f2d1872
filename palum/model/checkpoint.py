"""Checkpoint files: save, load, export, convert, id and the name encoder they record.

A checkpoint is data, never code. The file is a ``torch.save`` of one dict that
``torch.load(..., weights_only=True)`` reads without running anything::

    {"format": 2,
     "config": "<JSON of PalumConfig.to_dict()>",
     "meta": "<JSON: name encoder id/dim, dataset id, split hash, ...>",
     "model": {name: tensor},                 # the state dict
     "optimizer": AdamW state_dict | None,    # None in an exported (inference) checkpoint
     "step": int,
     "rng": None | {"torch": uint8 tensor, "cuda": uint8 tensor (GPU runs),
                    "numpy": NUMPY_STATE (only in files palum.train.loop wrote before 2026-12-15),
                    "ranks": [per-rank {"torch", "cuda", "numpy"}] (DDP runs)}}

    NUMPY_STATE = {"bit_generator": "MT19937", "key": int64 tensor (the uint32 key),
                   "pos": int, "has_gauss": int, "cached_gaussian": float}

Only tensors, dicts, lists, strings, numbers, booleans and None. A file that needs
anything else (a pickle that reduces to a function call) is refused with a message
naming it, before anything in it runs; so is a file of another format. Format-1 files
(palum-batch before this module; config and meta as dicts, numpy's RNG state as an
ndarray) are converted once with :func:`convert_legacy_checkpoint`
(``palum-batch convert-checkpoint OLD NEW``), which itself reads them with
``weights_only=True`` and only numpy's array reconstructors allowed; there is no
unrestricted-pickle fallback anywhere.

:func:`load_checkpoint` returns the payload decoded: config and meta as dicts and the RNG
states as the objects ``torch.set_rng_state`` / ``np.random.set_state`` take.

torch is imported on first use, so reading a checkpoint id (``palum.evaluate.run``) stays cheap.
"""

from __future__ import annotations

from pipeline.store.atomic import atomic_write_bytes
import hashlib
import io
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from palum.model.network import PalumModel

CHECKPOINT_FORMAT = 2
LEGACY_FORMAT = 1
META_ENCODER_ID = "name_encoder_id"      # = pipeline.names.META_ENCODER_ID
META_ENCODER_DIM = "name_encoder_dim"    # = pipeline.names.META_ENCODER_DIM
CONVERT_HINT = "convert it once with `palum-batch convert-checkpoint OLD NEW`"

# What a format-1 training checkpoint's numpy RNG state (an ndarray) needs, and nothing more.
_LEGACY_GLOBAL_NAMES = ("numpy._core.multiarray._reconstruct", "numpy.core.multiarray._reconstruct",
                        "numpy._core.multiarray.scalar", "numpy.core.multiarray.scalar",
                        "numpy.ndarray", "numpy.dtype")
_PAYLOAD_KEYS = ("format", "config", "meta", "model", "optimizer", "step", "rng")
_RNG_TENSOR_KEYS = ("torch", "cuda")


class CheckpointError(RuntimeError):
    """A checkpoint file that is missing, damaged, of another format or not plain data."""


# ---------------------------------------------------------------- id and encoder meta


def checkpoint_id(path: str | os.PathLike) -> str:
    """sha256[:16] of the checkpoint file (the id retargeting results record)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def checkpoint_encoder(meta: Mapping[str, Any], path: str | os.PathLike | None = None) -> tuple[str, int]:
    """(name encoder id, embedding dim) that a checkpoint's ``meta`` records; CheckpointError
    (naming ``path``) when it records none."""
    encoder_id, dim = meta.get(META_ENCODER_ID), meta.get(META_ENCODER_DIM)
    if encoder_id is None or dim is None:
        where = f"{path}: " if path is not None else ""
        raise CheckpointError(f"{where}the checkpoint records no name encoder "
                              f"(meta {META_ENCODER_ID} / {META_ENCODER_DIM})")
    try:
        return str(encoder_id), int(dim)
    except (TypeError, ValueError):
        raise CheckpointError(f"{path}: the checkpoint's {META_ENCODER_DIM} is not an integer: {dim!r}") from None


def read_checkpoint_encoder(path: str | os.PathLike) -> tuple[str, int]:
    """(name encoder id, dim) of the checkpoint file ``path`` (loads it: format and safety checks)."""
    return checkpoint_encoder(load_checkpoint(path)["meta"], path)


# ---------------------------------------------------------------- RNG states <-> plain data


def _encode_numpy_state(state) -> dict:
    import torch

    name, key, pos, has_gauss, cached = state
    key = np.asarray(key)
    if key.dtype != np.uint32 or key.ndim != 1:
        raise CheckpointError(f"numpy RNG key must be a 1-D uint32 array, got {key.dtype} {key.shape}")
    return {"bit_generator": str(name), "key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}


def _decode_numpy_state(state: Mapping) -> tuple:
    import torch

    key = state["key"]
    if not isinstance(key, torch.Tensor) or key.dtype != torch.int64 or key.ndim != 1:
        raise ValueError("numpy key is not a 1-D int64 tensor")
    values = key.cpu().numpy()
    if values.size and (values.min() < 0 or values.max() > np.iinfo(np.uint32).max):
        raise ValueError("numpy key is out of the uint32 range")
    return (str(state["bit_generator"]), values.astype(np.uint32), int(state["pos"]), int(state["has_gauss"]),
            float(state["cached_gaussian"]))


def encode_rng_state(state: Mapping | None) -> dict | None:
    """The RNG states of palum.train.loop (torch/cuda tensors, numpy's ``get_state()`` tuple, DDP
    ``ranks``) as plain data for the file."""
    if state is None:
        return None
    import torch

    out: dict = {}
    for key, value in state.items():
        if key == "numpy":
            out[key] = _encode_numpy_state(value)
        elif key == "ranks":
            out[key] = [encode_rng_state(rank) for rank in value]
        elif key in _RNG_TENSOR_KEYS:
            if not isinstance(value, torch.Tensor):
                raise CheckpointError(f"RNG state {key!r} must be a tensor, got {type(value).__name__}")
            out[key] = value.detach().cpu()
        else:
            raise CheckpointError(f"unknown RNG state entry {key!r}")
    return out


def decode_rng_state(state: Mapping | None) -> dict | None:
    """Inverse of :func:`encode_rng_state`; raises ValueError/KeyError/TypeError on a malformed one."""
    if state is None:
        return None
    import torch

    if not isinstance(state, Mapping):
        raise TypeError(f"rng is a {type(state).__name__}, not a dict")
    out: dict = {}
    for key, value in state.items():
        if key == "numpy":
            out[key] = _decode_numpy_state(value)
        elif key == "ranks":
            out[key] = [decode_rng_state(rank) for rank in value]
        elif key in _RNG_TENSOR_KEYS:
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"rng {key!r} is not a tensor")
            out[key] = value.cpu()
        else:
            raise KeyError(f"unknown rng entry {key!r}")
    return out


# ---------------------------------------------------------------- writing


def _json_text(value: Any, what: str, path: Path) -> str:
    try:
        return json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: the checkpoint {what} is not JSON data ({error})") from None


def _write_payload(path: str | Path, payload: dict) -> None:
    """torch.save ``payload`` (already plain data) atomically."""
    import torch

    buffer = io.BytesIO()  # not the file: torch names the archive's records after the file it writes
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def _file_payload(path: Path, *, config: Mapping, meta: Mapping, model: Mapping, optimizer, step: int,
                  rng) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "config": _json_text(dict(config), "config", path),
        "meta": _json_text(dict(meta), "meta", path),
        "model": model,
        "optimizer": optimizer,
        "step": int(step),
        "rng": encode_rng_state(rng),
    }


def save_checkpoint(path: str | Path, model: "PalumModel", optimizer, step: int, meta: dict,
                    rng_state: dict | None) -> None:
    """Write a checkpoint atomically (format :data:`CHECKPOINT_FORMAT`)."""
    path = Path(path)
    _write_payload(path, _file_payload(
        path, config=model.config.to_dict(), meta=meta, model=model.state_dict(),
        optimizer=optimizer.state_dict() if optimizer is not None else None, step=step, rng=rng_state))


# ---------------------------------------------------------------- reading


def _unsafe_globals(path: Path) -> list[str]:
    """The callables the file's pickle references beyond plain data (a static scan: runs nothing)."""
    import torch

    try:
        return list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # not a zip checkpoint, damaged: torch.load's own error says enough
        return []


def _torch_reason(error: Exception) -> str:
    """torch.load's reason, without its boilerplate (which suggests weights_only=False)."""
    skip = ("weights only load failed", "check the documentation", "please file an issue")
    lines = [line.strip() for line in str(error).splitlines()]
    lines = [line for line in lines if line and not line.lower().startswith(skip)]
    return lines[0] if lines else type(error).__name__


def _read_error(path: Path, error: Exception, converting: bool = False) -> CheckpointError:
    """The message for a file torch.load(weights_only=True) refused or could not read."""
    import pickle

    unsafe = _unsafe_globals(path)
    if converting:
        unsafe = [name for name in unsafe if name not in _LEGACY_GLOBAL_NAMES]
        if not unsafe and isinstance(error, pickle.UnpicklingError) and "numpy" in str(error):
            return CheckpointError(f"{path}: refused: its numpy data is not what a format-{LEGACY_FORMAT} "
                                   f"checkpoint holds (a uint32 RNG key): {_torch_reason(error)}; nothing was run")
    elif unsafe and set(unsafe) <= set(_LEGACY_GLOBAL_NAMES):
        return CheckpointError(f"{path}: pickles numpy arrays, as format-{LEGACY_FORMAT} palum-batch checkpoints "
                               f"did (numpy's RNG state); nothing was run. If it is one, {CONVERT_HINT}")
    reason = _torch_reason(error)
    if unsafe or (isinstance(error, pickle.UnpicklingError) and "GLOBAL" in reason):
        calls = ", ".join(sorted(unsafe)[:5]) + (", ..." if len(unsafe) > 5 else "") if unsafe else reason
        return CheckpointError(f"{path}: refused: not a plain-data checkpoint, its pickle calls code ({calls}); "
                               "nothing was run (a palum-batch checkpoint holds only tensors and JSON)")
    return CheckpointError(f"{path}: not a readable checkpoint ({type(error).__name__}: {reason})")


def _torch_load(path: Path, map_location, safe_globals: list | None = None):
    import torch

    try:
        if safe_globals:
            with torch.serialization.safe_globals(safe_globals):
                return torch.load(path, map_location=map_location, weights_only=True)
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises many types for a damaged or refused file
        raise _read_error(path, error, converting=bool(safe_globals)) from None


def _check_tensors(path: Path, model) -> None:
    import torch

    if not isinstance(model, Mapping) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in model.items()):
        raise CheckpointError(f"{path}: damaged checkpoint: 'model' is not a state dict of tensors")


def _json_value(path: Path, payload: dict, key: str) -> dict:
    text = payload.get(key)
    if not isinstance(text, str):
        raise CheckpointError(f"{path}: damaged checkpoint: {key!r} is not a JSON string")
    try:
        value = json.loads(text)
    except ValueError as error:
        raise CheckpointError(f"{path}: damaged checkpoint: {key!r} is not valid JSON ({error})") from None
    if not isinstance(value, dict):
        raise CheckpointError(f"{path}: damaged checkpoint: {key!r} is not a JSON object")
    return value


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """Read a format-2 checkpoint (``torch.load(weights_only=True)``: nothing in it runs) and
    return ``{"format", "config" (dict), "meta" (dict), "model", "optimizer", "step", "rng"}``.
    Raises :class:`CheckpointError`, naming the file, for anything else."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    payload = _torch_load(path, map_location)
    version = payload.get("format") if isinstance(payload, dict) else None
    if version == LEGACY_FORMAT and isinstance(payload.get("config"), dict):
        raise CheckpointError(f"{path}: a format-{LEGACY_FORMAT} palum-batch checkpoint; {CONVERT_HINT}")
    if version != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a palum-batch checkpoint (format {CHECKPOINT_FORMAT})")
    config, meta = _json_value(path, payload, "config"), _json_value(path, payload, "meta")
    _check_tensors(path, payload.get("model"))
    step = payload.get("step")
    if not isinstance(step, int) or isinstance(step, bool):
        raise CheckpointError(f"{path}: damaged checkpoint: 'step' is not an integer")
    optimizer = payload.get("optimizer")
    if optimizer is not None and not isinstance(optimizer, dict):
        raise CheckpointError(f"{path}: damaged checkpoint: 'optimizer' is not a state dict")
    try:
        rng = decode_rng_state(payload.get("rng"))
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: damaged checkpoint: bad RNG state ({type(error).__name__}: {error})") from None
    return {"format": CHECKPOINT_FORMAT, "config": config, "meta": meta, "model": payload["model"],
            "optimizer": optimizer, "step": step, "rng": rng}


def model_from_checkpoint(payload: dict) -> "PalumModel":
    """The PalumModel a loaded payload describes, with its weights."""
    from palum.model.config import PalumConfig
    from palum.model.network import PalumModel

    model = PalumModel(PalumConfig.from_dict(payload["config"]))
    model.load_state_dict(payload["model"])
    return model


def _check_builds(src: Path, payload: dict) -> None:
    try:
        model_from_checkpoint(payload)  # refuse a checkpoint that cannot build its model
    except (RuntimeError, ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"{src}: cannot build the model from the checkpoint "
                              f"({type(error).__name__}: {error})") from None


# ---------------------------------------------------------------- export and conversion


def export_checkpoint(src: str | Path, dst: str | Path) -> dict:
    """Write an inference checkpoint from the training checkpoint ``src``: the same format
    (load_checkpoint, model_from_checkpoint and palum.retarget.library read it) with the optimiser
    state and RNG states dropped; meta is kept plus ``exported_from`` (src) and ``step``.
    Returns {"src", "dst", "step", "src_bytes", "dst_bytes"}."""
    src, dst = Path(src), Path(dst)
    if dst.resolve() == src.resolve():
        raise CheckpointError(f"{dst}: the export would overwrite its own training checkpoint")
    payload = load_checkpoint(src)
    _check_builds(src, payload)
    step = int(payload.get("step") or 0)
    meta = {**dict(payload.get("meta") or {}), "exported_from": str(src), "step": step}
    _write_payload(dst, _file_payload(dst, config=payload["config"], meta=meta, model=payload["model"],
                                      optimizer=None, step=step, rng=None))
    return {"src": str(src), "dst": str(dst), "step": step,
            "src_bytes": src.stat().st_size, "dst_bytes": dst.stat().st_size}


def _legacy_safe_globals() -> list:
    """numpy's array reconstructors, under the names numpy 1 and 2 pickle them with."""
    try:
        from numpy._core.multiarray import _reconstruct, scalar
    except ImportError:  # numpy 1.x
        from numpy.core.multiarray import _reconstruct, scalar
    return [(_reconstruct, "numpy._core.multiarray._reconstruct"),
            (_reconstruct, "numpy.core.multiarray._reconstruct"),
            # a numpy float scalar (e.g. an lr a schedule computed with numpy, in the optimiser's
            # param_groups): scalar(dtype, bytes) builds a number from its bytes, nothing else
            (scalar, "numpy._core.multiarray.scalar"), (scalar, "numpy.core.multiarray.scalar"),
            (np.ndarray, "numpy.ndarray"), (np.dtype, "numpy.dtype"),
            type(np.dtype(np.uint32)),  # numpy.dtypes.UInt32DType: the dtype's state is set on unpickling
            type(np.dtype(np.float64))]


def _plain_numbers(value):
    """``value`` with numpy scalars replaced by Python numbers, recursively through dicts and lists."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain_numbers(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain_numbers(v) for v in value)
    return value


def convert_legacy_checkpoint(src: str | Path, dst: str | Path) -> dict:
    """Rewrite the format-1 checkpoint ``src`` as format 2 at ``dst`` (``dst`` may be ``src``:
    the file is replaced atomically). ``src`` is read with ``weights_only=True`` and only
    numpy's array reconstructors allowed, so a file that would run code is refused here too.
    Returns {"src", "dst", "step", "format_from", "format", "src_bytes", "dst_bytes"}."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise CheckpointError(f"{src}: no such checkpoint")
    src_bytes = src.stat().st_size
    payload = _torch_load(src, "cpu", _legacy_safe_globals())
    version = payload.get("format") if isinstance(payload, dict) else None
    if version == CHECKPOINT_FORMAT:
        raise CheckpointError(f"{src}: already a format-{CHECKPOINT_FORMAT} checkpoint; nothing to convert")
    if version != LEGACY_FORMAT or not isinstance(payload.get("config"), dict):
        raise CheckpointError(f"{src}: not a palum-batch checkpoint of format {LEGACY_FORMAT}")
    unknown = set(payload) - set(_PAYLOAD_KEYS)
    if unknown:
        raise CheckpointError(f"{src}: unexpected entries in a format-{LEGACY_FORMAT} checkpoint: {sorted(unknown)}")
    meta = payload.get("meta") or {}
    if not isinstance(meta, dict):
        raise CheckpointError(f"{src}: damaged checkpoint: 'meta' is not a dict")
    _check_tensors(src, payload.get("model"))
    optimizer = payload.get("optimizer")
    if optimizer is not None and not isinstance(optimizer, dict):
        raise CheckpointError(f"{src}: damaged checkpoint: 'optimizer' is not a state dict")
    if optimizer is not None:
        optimizer = {**optimizer, "param_groups": _plain_numbers(optimizer.get("param_groups", []))}
    _check_builds(src, payload)
    step = int(payload.get("step") or 0)
    _write_payload(dst, _file_payload(dst, config=payload["config"], meta=meta, model=payload["model"],
                                      optimizer=optimizer, step=step, rng=payload.get("rng") or None))
    load_checkpoint(dst)  # what was written reads back
    return {"src": str(src), "dst": str(dst), "step": step, "format_from": LEGACY_FORMAT,
            "format": CHECKPOINT_FORMAT, "src_bytes": src_bytes, "dst_bytes": dst.stat().st_size}
