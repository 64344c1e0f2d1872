"""What an ingest run says beyond its counts: the options that differ from the dataset's, the
archives it skipped, and folders whose files look like something other than one character's
clips (pipeline.store.ingest puts these in ``IngestSummary.notes``; the CLI prints them)."""

from __future__ import annotations

import collections
import os
from collections.abc import Iterable, Mapping

#: Manifest option key -> the ``ingest`` option that sets it, in the order they are named.
OPTION_FLAGS = {"policy": "--policy", "split": "--split", "fps": "--fps", "character_from": "--character-from",
                "bind_frame": "--bind-frame"}


def _shown(key: str, value) -> str:
    if value is None:
        return "none" if key != "bind_frame" else "not given"
    if key == "policy" and isinstance(value, Mapping):
        return str(value.get("name", "?"))
    if key == "fps" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return "0 (the native rate)" if value == 0 else f"{value:g}"
    return str(value)


def options_difference(recorded, wanted: Mapping) -> str:
    """Only the options in which ``recorded`` (the dataset manifest's) and ``wanted`` (this run's)
    differ, each with both values: ``--split: dataset san, this run none``."""
    if not isinstance(recorded, Mapping):
        return f"the manifest records {recorded!r}"
    order = list(OPTION_FLAGS) + sorted((set(recorded) | set(wanted)) - set(OPTION_FLAGS))
    parts = []
    for key in order:
        old, new = recorded.get(key), wanted.get(key)
        if old == new:
            continue
        dataset_value, run_value = _shown(key, old), _shown(key, new)
        if key == "policy" and dataset_value == run_value and isinstance(old, Mapping) and isinstance(new, Mapping):
            fields = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            run_value += f" (another policy of that name: {', '.join(fields)} differ)"
        parts.append(f"{OPTION_FLAGS.get(key, key)}: dataset {dataset_value}, this run {run_value}")
    return "; ".join(parts)


def archive_note(archives: list[str]) -> str | None:
    """What to do about the archives an ingest skipped (None when there were none)."""
    if not archives:
        return None
    names = [os.path.basename(a) for a in archives]
    shown = ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
    folders = sorted({os.path.dirname(a) for a in archives})
    where = folders[0] if len(folders) == 1 else "FOLDER"
    suffix = next((s for s in (".tar.xz", ".tar.gz", ".tgz", ".zip") if all(n.lower().endswith(s) for n in names)),
                  None)
    unpack = ('unzip "$f" -d unpacked' if suffix == ".zip" else 'tar -xf "$f" -C unpacked')
    pattern = f"*{suffix}" if suffix else "*"
    return (f"skipped {len(names)} archive{'s' if len(names) != 1 else ''} ({shown}): ingest reads unpacked .bvh "
            f"files; unpack them first and ingest that folder, e.g. mkdir -p unpacked && for f in "
            f"'{where}'/{pattern}; do {unpack}; done")


def folder_notes(files_per_character: Mapping[str, int], other_skeleton: Mapping[str, int],
                 longest_clip: Mapping[str, int], character_from: str) -> list[str]:
    """Characters whose files look like no character's clips: most of a folder's files rejected for
    another skeleton than its first (a folder of one file per character, such as SAN's
    ``std_bvhs/``), or every clip written of one frame (rest-pose files, no motion)."""
    notes = []
    for character, rejected in sorted(other_skeleton.items()):
        files = files_per_character.get(character, 0)
        if rejected >= 2 and 2 * rejected >= files:
            hint = (" (a folder of one file per character? ingest it with --character-from file)"
                    if character_from == "folder" else "")
            notes.append(f"character {character!r}: {rejected} of its {files} files have another skeleton than "
                         f"the one it was ingested with and were rejected{hint}")
    for character, frames in sorted(longest_clip.items()):
        if frames <= 1:
            notes.append(f"character {character!r}: every clip of it written by this run has a single frame "
                         "(rest-pose or skeleton files?): there is no motion to train on or retarget")
    return notes


def characters_of(tasks: Iterable) -> dict[str, int]:
    """Files per character of a run's tasks."""
    return dict(collections.Counter(t.character for t in tasks))
