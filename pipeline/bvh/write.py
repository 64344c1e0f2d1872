"""Writing BVH: channel values from a motion (:func:`motion_to_channels`) and the file text.

Conventions are pipeline/bvh/read.py's (the reader): Euler angles in degrees, in each joint's
own channel order; translations in the file's units; joints written depth first.
"""

from __future__ import annotations

import io
import os

import numpy as np

from pipeline.rig import rotations
from pipeline.rig.skeleton import Motion, Skeleton
from pipeline.store.atomic import atomic_write_text

POSITION_CHANNELS = {"xposition", "yposition", "zposition"}


def motion_to_channels(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Inverse of :func:`pipeline.bvh.read.motion_from_channels`: (F, C) channel values in file order."""
    columns = []
    for j, chans in enumerate(skeleton.channels):
        if not chans:
            continue
        order = skeleton.rotation_order(j)
        euler = rotations.matrix_to_euler(motion.rotations[:, j], order) if order else None
        rot_k = 0
        for c in chans:
            low = c.lower()
            if low in POSITION_CHANNELS:
                columns.append(motion.translations[:, j, "xyz".index(low[0])])
            else:
                columns.append(euler[:, rot_k])
                rot_k += 1
    if not columns:
        return np.zeros((motion.num_frames, 0))
    return np.stack(columns, axis=1)


_MAX_INDENT = 64


def _format(values: np.ndarray, decimals: int) -> str:
    return " ".join(f"{v:.{decimals}f}" for v in values)


def format_bvh(skeleton: Skeleton, motion: Motion, decimals: int = 6) -> str:
    """BVH text for ``skeleton`` and ``motion`` (tabs, LF, ``decimals`` decimals).

    Joints are written depth first (the only order a BVH hierarchy can have), and
    each frame's values in that same order, whatever the skeleton's joint order."""
    if motion.rotations.shape[1] != skeleton.num_joints:
        raise ValueError(
            f"motion has {motion.rotations.shape[1]} joints, skeleton has {skeleton.num_joints}"
        )
    values = motion_to_channels(skeleton, motion)
    if not np.all(np.isfinite(values)):
        raise ValueError("motion contains NaN or infinite values; refusing to write BVH")
    out = io.StringIO()
    out.write("HIERARCHY\n")
    children = skeleton.children()
    written: list[int] = []  # joints in file (pre-order) order
    # Iterative pre-order walk; "end" entries emit an End Site after the joint's
    # children and "close" entries the closing brace.
    # Indentation stops growing at _MAX_INDENT levels, so a very deep hierarchy
    # does not cost depth**2 tab characters.
    todo: list[tuple[str, int, int]] = [("open", 0, 0)]
    while todo:
        action, j, depth = todo.pop()
        tab = "\t" * min(depth, _MAX_INDENT)
        if action == "close":
            out.write(f"{tab}}}\n")
            continue
        if action == "end":  # after the children, as exporters write it
            inner = tab + "\t"
            out.write(f"{inner}End Site\n{inner}{{\n{inner}\tOFFSET {_format(skeleton.end_sites[j], decimals)}\n"
                      f"{inner}}}\n")
            continue
        written.append(j)
        keyword = "ROOT" if j == 0 else "JOINT"
        out.write(f"{tab}{keyword} {skeleton.names[j]}\n{tab}{{\n")
        out.write(f"{tab}\tOFFSET {_format(skeleton.offsets[j], decimals)}\n")
        chans = skeleton.channels[j]
        out.write(f"{tab}\tCHANNELS {len(chans)}{(' ' + ' '.join(chans)) if chans else ''}\n")
        todo.append(("close", j, depth))
        if j in skeleton.end_sites:
            todo.append(("end", j, depth))
        for child in reversed(children[j]):
            todo.append(("open", child, depth + 1))
    if written != list(range(skeleton.num_joints)):
        first = np.cumsum([0] + [len(c) for c in skeleton.channels])
        columns = [np.arange(first[j], first[j + 1]) for j in written]
        values = values[:, np.concatenate(columns) if columns else np.zeros(0, dtype=np.int64)]
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {float(motion.frame_time)!r}\n")
    for row in values:
        out.write(_format(row, decimals))
        out.write("\n")
    return out.getvalue()


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, motion: Motion, decimals: int = 6) -> None:
    """Write a BVH file atomically (a temporary file renamed into place)."""
    atomic_write_text(path, format_bvh(skeleton, motion, decimals))
