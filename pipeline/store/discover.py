"""Finding a library's motion files (BVH; FBX, GLB and glTF, read through Blender): the tasks an
ingest run works through.

A task's ``path`` is the file's resolved path as the dataset records it (valid UTF-8:
undecodable bytes of a file name become ``\\xNN`` escapes, :func:`recorded_name`);
``character`` comes from the parent folder's name (or the file name), ``clip`` from
the file name without its suffix (``.bvh``, ``.fbx``, ``.glb``, ``.gltf``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

MOTION_SUFFIXES = (".bvh", ".fbx", ".glb", ".gltf")  # the last three need bpy (pipeline.scene.read)


class IngestError(RuntimeError):
    """A problem with the run itself (not with one input file)."""


@dataclass(frozen=True)
class FileTask:
    path: str             # as recorded in the dataset (valid UTF-8, see :func:`recorded_name`)
    character: str
    clip: str
    read_path: str = ""   # the file system's name when it differs from ``path`` (a non-UTF-8 name)

    @property
    def file(self) -> str:
        """The path to open."""
        return self.read_path or self.path


def recorded_name(name: str) -> str:
    """``name`` as the dataset records it. File names are bytes; Python hands undecodable ones
    over with lone surrogates, which Parquet (UTF-8) cannot store. Those bytes become ``\\xNN``
    escapes (``Caf\\xe9``): the file is ingested under that name, and every other name is kept as is."""
    try:
        name.encode("utf-8")
        return name
    except UnicodeEncodeError:
        try:
            return os.fsencode(name).decode("utf-8", "backslashreplace")
        except UnicodeError:
            return name.encode("utf-8", "backslashreplace").decode("utf-8")


#: File names that are archives (ingest reads unpacked motion files; these are skipped and named).
ARCHIVE_SUFFIXES = (".tar.xz", ".txz", ".tar.gz", ".tgz", ".tar.bz2", ".tbz2", ".tar.zst", ".tar", ".zip", ".7z",
                    ".rar")


def is_archive(path: Path) -> bool:
    return path.name.lower().endswith(ARCHIVE_SUFFIXES)


def _bvh_files(root: Path, archives: list[Path]) -> list[Path]:
    """``*.bvh`` (and ``*.fbx``, ``*.glb``, ``*.gltf``) under ``root``, recursively, following symbolic
    links to folders (a link back to a folder of its own path is a loop and is not followed). Regular files, and broken links
    named ``*.bvh`` (they become reject rows); no FIFOs or devices. Archives found on the way
    (:data:`ARCHIVE_SUFFIXES`) are appended to ``archives``."""
    found: list[Path] = []
    top = os.stat(root)
    stack = [(Path(root), frozenset({(top.st_dev, top.st_ino)}))]
    while stack:
        folder, ancestors = stack.pop()
        try:
            with os.scandir(folder) as scan:
                entries = sorted(scan, key=lambda e: e.name)
        except OSError:
            continue
        subfolders = []
        for entry in entries:
            path = folder / entry.name
            try:
                is_dir = entry.is_dir()  # follows links
            except OSError:
                is_dir = False
            if is_dir:
                try:
                    info = os.stat(path)
                except OSError:
                    continue
                key = (info.st_dev, info.st_ino)
                if key not in ancestors:
                    subfolders.append((path, ancestors | {key}))
            elif path.suffix.lower() in MOTION_SUFFIXES and (path.is_file() or (path.is_symlink() and not path.exists())):
                found.append(path)
            elif is_archive(path) and path.is_file():
                archives.append(path)
        stack.extend(reversed(subfolders))
    return sorted(found)


def discover(libraries: Iterable[str | Path], character_from: str = "folder") -> list[FileTask]:
    """BVH files under the given folders (recursively, following symbolic links) or given
    directly, sorted."""
    return discover_library(libraries, character_from)[0]


def discover_library(libraries: Iterable[str | Path],
                     character_from: str = "folder") -> tuple[list[FileTask], list[str]]:
    """:func:`discover`'s tasks, and the archives it skipped (found in the folders, or given
    directly), as recorded names, sorted."""
    if character_from not in ("folder", "file"):
        raise IngestError(f"--character-from must be 'folder' or 'file', got {character_from!r}")
    tasks: dict[str, FileTask] = {}
    archives: list[Path] = []
    for library in libraries:
        root = Path(library)
        if root.is_file() and is_archive(root):
            files = []
            archives.append(root)
        elif root.is_file():
            files = [root]
        elif root.is_dir():
            files = _bvh_files(root, archives)
        else:
            raise IngestError(f"{recorded_name(str(library))}: no such file or folder")
        for f in files:
            real = str(f.resolve()) if f.exists() else os.path.abspath(f)  # a broken link: the link itself
            character = f.parent.name if character_from == "folder" else f.stem
            path = recorded_name(real)
            tasks.setdefault(real, FileTask(path, recorded_name(character), recorded_name(f.stem),
                                            read_path=real if path != real else ""))  # first found wins
    skipped = sorted({recorded_name(os.path.abspath(a)) for a in archives})
    return sorted(tasks.values(), key=lambda t: t.path), skipped
