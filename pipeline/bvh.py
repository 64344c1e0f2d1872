"""BVH reading and writing.

``read_bvh(path)`` returns a :class:`~pipeline.skeleton.Skeleton` and a
:class:`~pipeline.skeleton.Motion`; ``write_bvh(path, skeleton, motion)``
writes them back, keeping each joint's channel layout and Euler order.

Supported: any per-joint channel layout of 0, 3 or 6 channels (3 rotation
channels in any Euler order, 3 position channels on any joint), End Sites,
tabs, CRLF line ends, scientific notation, namespaced names (``mixamorig:``).
Euler angles are degrees; a joint with ``CHANNELS 3 Zrotation Xrotation
Yrotation`` has local rotation ``Rz @ Rx @ Ry``. A joint with position
channels takes its local translation from them (the root's global position),
the others from their OFFSET.

Malformed input raises :class:`BvhError` whose message starts with
``path:line:`` (or names the frame) and says what was expected. The parser is
iterative (no recursion, so deep hierarchies are fine) and never allocates for
the declared ``Frames:`` count, only for the frame lines actually present.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from . import rotations
from .skeleton import Motion, Skeleton

_ROTATION_CHANNELS = {"xrotation", "yrotation", "zrotation"}
_POSITION_CHANNELS = {"xposition", "yposition", "zposition"}
_LOADTXT_ROW = re.compile(r"at row (\d+)")


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


def _fail(path, line_no, message):
    location = f"{path}:{line_no}" if line_no else f"{path}"
    raise BvhError(f"{location}: {message}")


def _parse_floats(tokens, path, line_no, count, what):
    if len(tokens) != count:
        _fail(path, line_no, f"expected {count} {what} values, got {len(tokens)}")
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        _fail(path, line_no, f"expected {count} numbers for {what}, got {' '.join(tokens)!r}")
    if not np.all(np.isfinite(values)):
        _fail(path, line_no, f"{what} contains NaN or infinity")
    return values


def _validate_channels(channels, path, line_no):
    lowered = [c.lower() for c in channels]
    unknown = [c for c, low in zip(channels, lowered) if low not in _ROTATION_CHANNELS | _POSITION_CHANNELS]
    if unknown:
        _fail(path, line_no, f"unknown channel {unknown[0]!r} (expected X/Y/Z position or rotation)")
    n_rot = sum(low in _ROTATION_CHANNELS for low in lowered)
    n_pos = sum(low in _POSITION_CHANNELS for low in lowered)
    if n_rot not in (0, 3) or n_pos not in (0, 3) or len(set(lowered)) != len(lowered):
        _fail(path, line_no, f"expected 0 or 3 distinct rotation and 0 or 3 position channels, got {' '.join(channels)}")


def parse_bvh_text(text: str, path: str = "<string>") -> tuple[Skeleton, Motion]:
    """Parse BVH text. ``path`` is only used in error messages."""
    if not text.strip():
        _fail(path, 0, "empty file (expected HIERARCHY)")
    lines = text.splitlines()

    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    seen_names: dict[str, int] = {}

    # Each stack entry is the joint index a "{" opened (-2 for an End Site).
    stack: list[int] = []
    pending: int | None = None  # joint (or -2) waiting for its "{"
    motion_line = None
    i = 0
    first = None
    while i < len(lines):
        raw = lines[i]
        line_no = i + 1
        i += 1
        stripped = raw.strip()
        if not stripped:
            continue
        if first is None:
            first = stripped
            if stripped.split()[0].upper() != "HIERARCHY":
                _fail(path, line_no, f"expected HIERARCHY, got {stripped[:40]!r}")
            continue
        keyword, _, rest = stripped.partition(" ")
        if "\t" in keyword:
            keyword, _, rest2 = keyword.partition("\t")
            rest = (rest2 + " " + rest).strip()
        rest = rest.strip()
        upper = keyword.upper()
        if upper in ("ROOT", "JOINT"):
            if upper == "ROOT" and (names or stack):
                _fail(path, line_no, "a second ROOT (only one skeleton per file is supported)")
            if upper == "JOINT" and not stack:
                _fail(path, line_no, "JOINT outside of any ROOT block")
            if stack and stack[-1] == -2:
                _fail(path, line_no, "JOINT inside an End Site block")
            opens = rest.endswith("{")
            name = rest[:-1].strip() if opens else rest
            if not name:
                _fail(path, line_no, f"{keyword} without a name")
            if name in seen_names:
                _fail(path, line_no, f"duplicate joint name {name!r} (first at joint {seen_names[name]})")
            seen_names[name] = len(names)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append(None)
            pending = len(names) - 1
            if opens:
                stack.append(pending)
                pending = None
        elif upper == "END":
            if not stack or stack[-1] == -2:
                _fail(path, line_no, "End Site outside of a joint")
            if stack[-1] in end_sites:
                _fail(path, line_no, f"second End Site under joint {names[stack[-1]]!r}")
            end_sites[stack[-1]] = None
            pending = -2
            if rest.endswith("{"):
                stack.append(-2)
                pending = None
        elif stripped == "{":
            if pending is None:
                _fail(path, line_no, "'{' without a ROOT, JOINT or End Site before it")
            stack.append(pending)
            pending = None
        elif stripped == "}":
            if not stack:
                _fail(path, line_no, "unmatched '}'")
            closed = stack.pop()
            if closed >= 0:
                if offsets[closed] is None:
                    _fail(path, line_no, f"joint {names[closed]!r} has no OFFSET")
                if channels[closed] is None:
                    _fail(path, line_no, f"joint {names[closed]!r} has no CHANNELS")
            elif closed == -2 and end_sites[stack[-1]] is None:
                _fail(path, line_no, "End Site has no OFFSET")
        elif upper == "OFFSET":
            if not stack:
                _fail(path, line_no, "OFFSET outside of a joint")
            values = _parse_floats(rest.split(), path, line_no, 3, "OFFSET")
            if stack[-1] == -2:
                end_sites[stack[-2]] = values
            else:
                offsets[stack[-1]] = values
        elif upper == "CHANNELS":
            if not stack or stack[-1] == -2:
                _fail(path, line_no, "CHANNELS outside of a joint")
            tokens = rest.split()
            if not tokens or not tokens[0].isdigit():
                _fail(path, line_no, "expected CHANNELS <count> <names...>")
            count = int(tokens[0])
            if count != len(tokens) - 1:
                _fail(path, line_no, f"CHANNELS says {count} but lists {len(tokens) - 1} names")
            _validate_channels(tokens[1:], path, line_no)
            channels[stack[-1]] = tuple(tokens[1:])
        elif upper == "MOTION":
            if stack:
                _fail(path, line_no, f"MOTION before the hierarchy closed ({len(stack)} '{{' still open)")
            motion_line = line_no
            break
        else:
            _fail(path, line_no, f"unexpected {stripped[:40]!r} in HIERARCHY")
    if stack:
        _fail(path, len(lines), f"file ends inside the hierarchy ({len(stack)} '{{' still open)")
    if not names:
        _fail(path, len(lines), "no ROOT joint")
    if motion_line is None:
        _fail(path, len(lines), "no MOTION section")

    skeleton = Skeleton(names, np.array(parents), np.stack(offsets), channels,
                        {j: v for j, v in end_sites.items()})
    motion = _parse_motion(lines, i, skeleton, path)
    return skeleton, motion


def _header_value(lines, i, key, path):
    """Find the next non-empty line, which must start with ``key``; return (value, next i)."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        _fail(path, i, f"MOTION block ends before '{key}'")
    stripped = lines[i].strip()
    if not stripped.lower().startswith(key.lower()):
        _fail(path, i + 1, f"expected '{key} <value>', got {stripped[:40]!r}")
    return stripped[len(key):].strip(), i + 1


def _parse_motion(lines, i, skeleton, path) -> Motion:
    frames_text, i = _header_value(lines, i, "Frames:", path)
    if not frames_text.isdigit():
        _fail(path, i, f"expected a whole number of frames, got {frames_text!r}")
    declared = int(frames_text)
    time_text, i = _header_value(lines, i, "Frame Time:", path)
    try:
        frame_time = float(time_text)
    except ValueError:
        _fail(path, i, f"expected a number for Frame Time, got {time_text!r}")
    if not np.isfinite(frame_time) or frame_time <= 0:
        _fail(path, i, f"Frame Time must be a positive number, got {time_text!r}")

    data_start = i  # 0-based index of the first frame line
    frame_lines = [ln for ln in lines[data_start:] if ln.strip()]
    if len(frame_lines) != declared:
        what = "only" if len(frame_lines) < declared else "but"
        _fail(path, data_start, f"Frames: says {declared} but the file has {what} {len(frame_lines)} frame lines"
              + (" (truncated MOTION block?)" if len(frame_lines) < declared else ""))
    if declared == 0:
        _fail(path, data_start, "the motion has no frames")
    num_values = sum(len(c) for c in skeleton.channels)

    def frame_file_line(frame_index: int) -> int:
        seen = -1
        for k in range(data_start, len(lines)):
            if lines[k].strip():
                seen += 1
                if seen == frame_index:
                    return k + 1
        return len(lines)

    if num_values == 0:
        values = np.zeros((declared, 0))
    else:
        try:
            values = np.loadtxt(io.StringIO("\n".join(frame_lines)), dtype=np.float64, ndmin=2)
        except ValueError as error:
            match = _LOADTXT_ROW.search(str(error))
            frame = int(match.group(1)) - 1 if match else 0
            line_no = frame_file_line(frame)
            tokens = frame_lines[frame].split() if frame < len(frame_lines) else []
            if len(tokens) != num_values:
                _fail(path, line_no, f"frame {frame}: expected {num_values} values, got {len(tokens)}")
            _fail(path, line_no, f"frame {frame}: expected {num_values} numbers, got a value that is not a number")
        if values.shape[1] != num_values:
            _fail(path, frame_file_line(0), f"frame 0: expected {num_values} values, got {values.shape[1]}")
    bad = ~np.isfinite(values)
    if bad.any():
        frame = int(np.argwhere(bad)[0, 0])
        _fail(path, frame_file_line(frame), f"frame {frame}: NaN or infinite value")
    return motion_from_channels(skeleton, values, frame_time)


def motion_from_channels(skeleton: Skeleton, values: np.ndarray, frame_time: float) -> Motion:
    """Channel values (F, C) in file order -> Motion (rotation matrices, translations)."""
    num_frames = values.shape[0]
    num_joints = skeleton.num_joints
    rot = rotations.identity((num_frames, num_joints))
    trans = np.broadcast_to(skeleton.offsets, (num_frames, num_joints, 3)).copy()
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    column = 0
    for j, chans in enumerate(skeleton.channels):
        rot_cols = [column + k for k, c in enumerate(chans) if c.lower() in _ROTATION_CHANNELS]
        pos_cols = {c[0].upper(): column + k for k, c in enumerate(chans) if c.lower() in _POSITION_CHANNELS}
        if pos_cols:
            trans[:, j] = values[:, [pos_cols["X"], pos_cols["Y"], pos_cols["Z"]]]
        if rot_cols:
            joints, cols = by_order.setdefault(skeleton.rotation_order(j), ([], []))
            joints.append(j)
            cols.append(rot_cols)
        column += len(chans)
    for order, (joints, cols) in by_order.items():
        angles = values[:, np.array(cols)]  # (F, Jo, 3) in channel order
        rot[:, joints] = rotations.euler_to_matrix(angles, order)
    return Motion(rot, trans, float(frame_time))


def motion_to_channels(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Inverse of :func:`motion_from_channels`: (F, C) channel values in file order."""
    columns = []
    for j, chans in enumerate(skeleton.channels):
        if not chans:
            continue
        order = skeleton.rotation_order(j)
        euler = rotations.matrix_to_euler(motion.rotations[:, j], order) if order else None
        rot_k = 0
        for c in chans:
            low = c.lower()
            if low in _POSITION_CHANNELS:
                columns.append(motion.translations[:, j, "xyz".index(low[0])])
            else:
                columns.append(euler[:, rot_k])
                rot_k += 1
    if not columns:
        return np.zeros((motion.num_frames, 0))
    return np.stack(columns, axis=1)


def read_bvh(path: str | os.PathLike) -> tuple[Skeleton, Motion]:
    """Read a BVH file. Raises :class:`BvhError` naming the file and line."""
    path = str(path)
    with open(path, "rb") as handle:
        data = handle.read()
    return parse_bvh_bytes(data, path)


def parse_bvh_bytes(data: bytes, path: str = "<bytes>") -> tuple[Skeleton, Motion]:
    if not data.strip():
        _fail(path, 0, "empty file (expected HIERARCHY)")
    if b"\x00" in data[:65536]:
        _fail(path, 0, "binary data (NUL bytes), not a BVH text file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        line_no = data[: error.start].count(b"\n") + 1
        _fail(path, line_no, "text is not valid UTF-8 (joint names must be UTF-8)")
    return parse_bvh_text(text, path)


def _format(values: np.ndarray, decimals: int) -> str:
    return " ".join(f"{v:.{decimals}f}" for v in values)


def format_bvh(skeleton: Skeleton, motion: Motion, decimals: int = 6) -> str:
    """BVH text for ``skeleton`` and ``motion`` (tabs, LF, ``decimals`` decimals)."""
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
    # Iterative pre-order walk; ("close", depth) entries emit the closing brace.
    todo: list[tuple[str, int, int]] = [("open", 0, 0)]
    while todo:
        action, j, depth = todo.pop()
        tab = "\t" * depth
        if action == "close":
            out.write(f"{tab}}}\n")
            continue
        keyword = "ROOT" if j == 0 else "JOINT"
        out.write(f"{tab}{keyword} {skeleton.names[j]}\n{tab}{{\n")
        out.write(f"{tab}\tOFFSET {_format(skeleton.offsets[j], decimals)}\n")
        chans = skeleton.channels[j]
        out.write(f"{tab}\tCHANNELS {len(chans)}{(' ' + ' '.join(chans)) if chans else ''}\n")
        todo.append(("close", j, depth))
        for child in reversed(children[j]):
            todo.append(("open", child, depth + 1))
        if j in skeleton.end_sites:
            inner = tab + "\t"
            out.write(f"{inner}End Site\n{inner}{{\n{inner}\tOFFSET {_format(skeleton.end_sites[j], decimals)}\n{inner}}}\n")
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {motion.frame_time:.6f}\n")
    for row in values:
        out.write(_format(row, decimals))
        out.write("\n")
    return out.getvalue()


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, motion: Motion, decimals: int = 6) -> None:
    """Write a BVH file atomically (a temporary file renamed into place)."""
    path = Path(path)
    text = format_bvh(skeleton, motion, decimals)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
