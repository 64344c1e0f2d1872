"""The per-dataset Parquet cache of name embeddings and the embed-names stage (docs/NAMES.md)."""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.names.encoders import load_encoder
from pipeline.names.errors import MissingNameEmbeddings, NameCacheError, NameEmbeddingError, NameEncoder
from pipeline.names.normalise import normalize_name
from pipeline.store.atomic import atomic_path

__all__ = ["CACHE_FILENAME", "SKELETONS_FILENAME", "NameEmbeddingCache", "cache_path",
           "read_skeleton_joint_names", "embed_dataset_names"]

CACHE_FILENAME = "name_embeddings.parquet"
SKELETONS_FILENAME = "skeletons.parquet"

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
                # One thread: pyarrow's threaded read from a Python file object leaves pool
                # work running after it returns, and a process exiting then aborts
                # ("terminate called without an active exception", 1 exit in 4 measured).
                table = pq.read_table(handle, use_threads=False, pre_buffer=False)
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
        with atomic_path(self.path) as tmp:  # created as open() does: shared like the dataset
            pq.write_table(table, tmp, compression="zstd")
        self._mtime = self._version()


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
