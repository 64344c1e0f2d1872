"""The one way the project writes a file (issue 19): into a temporary beside it, flushed to disk,
then renamed onto it in one step, so a reader sees the old file or the new one, never a part,
and a killed writer leaves only a temporary (``.<name>.<hex>.tmp``, which
:func:`pipeline.store.shards.remove_stale_temporaries` clears in a dataset or results folder; one
that keeps its suffix, ``.<name>.<hex>.tmp.gif``, for a render or a Blender export, it does not). No heavy imports: the BVH writer
and the checkpoint writer use it too."""

from __future__ import annotations

import errno
import os
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def temporary_path(path: Path, keep_suffix: bool = False) -> Path:
    """A fresh temporary name beside ``path``: ``.<name>.<hex>.tmp`` (``keep_suffix``: with the
    file's own suffix after it, for writers that choose the format by it: Pillow, ffmpeg)."""
    path = Path(path)
    name = f".{path.name}.{uuid.uuid4().hex}.tmp"
    return path.with_name(name + path.suffix if keep_suffix else name)


def fsync_file(path: str | os.PathLike) -> None:
    """Flush the file at ``path`` to disk (what a rename needs first to be durable)."""
    with open(path, "rb+") as handle:
        os.fsync(handle.fileno())


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int | None = None, keep_suffix: bool = False) -> Iterator[Path]:
    """A temporary path for a writer to fill (``pq.write_table``, ``torch.save``, Pillow: anything
    that writes to a path); when the block ends without error the file is flushed to disk
    (``fsync``), given ``mode`` (permission bits; default: what ``open`` gives, 0o666 less the
    umask) and renamed onto ``path``. When the block raises, the temporary is removed, and an
    OSError without a file name (pyarrow's, a full disk's) is re-raised naming ``path``. The
    parent folder is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path, keep_suffix)
    try:
        yield tmp
        fsync_file(tmp)
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException as error:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(error, OSError) and not error.filename:
            code = error.errno if error.errno is not None else errno.EIO
            raise OSError(code, error.strerror or str(error) or os.strerror(code), str(path)) from error
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, mode: int | None = None) -> None:
    """``data`` at ``path``, atomically (:func:`atomic_path`)."""
    with atomic_path(path, mode) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, mode: int | None = None) -> None:
    """UTF-8 ``text`` at ``path`` (line ends as given), atomically (:func:`atomic_path`)."""
    atomic_write_bytes(path, text.encode("utf-8"), mode)
