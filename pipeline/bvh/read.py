"""BVH reading and writing.

``read_bvh(path)`` returns a :class:`~pipeline.rig.skeleton.Skeleton` and a
:class:`~pipeline.rig.skeleton.Motion`; ``write_bvh(path, skeleton, motion)``
writes them back, keeping each joint's channel layout and Euler order.

Supported: any per-joint channel layout of 0, 3 or 6 channels (3 rotation
channels in any Euler order, 3 position channels on any joint), End Sites,
tabs, LF / CRLF / CR line ends (mixed too), a UTF-8 byte-order mark,
scientific notation, namespaced names (``mixamorig:``, kept exactly; two
joints whose names are equal once stripped of it are duplicates).
Euler angles are degrees; a joint with ``CHANNELS 3 Zrotation Xrotation
Yrotation`` has local rotation ``Rz @ Rx @ Ry``. A joint with position
channels takes its local translation from them (the root's global position),
the others from their OFFSET.

Malformed input raises :class:`BvhError` whose message starts with
``path:line:`` (or names the frame) and says what was expected. The parser is
iterative (no recursion, so deep hierarchies are fine) and never allocates for
the declared ``Frames:`` count, only for the frame lines actually present.

Reading runs in phases (:func:`parse_bvh_text`): the HIERARCHY block line by
line, the MOTION header, then the frame lines, which pyarrow's C++ kernels
split and convert when they are plain ASCII numbers (the common case), with a
numpy.loadtxt / Python reference reader for everything else; both give the
same float64 values, and every malformed block goes to the reference reader,
which names the bad line.

The writer lists joints depth first (and each frame's values in that order,
whatever the skeleton's joint order), writes the frame time exactly
(``repr``) and angles with 6 decimals, so a read-write-read round trip keeps
rotations to about 1e-6 degrees.
"""

from __future__ import annotations

import functools
import io
import math
import os
import re

import numpy as np

from pipeline.rig import rotations
from pipeline.bvh.frames import _frame_values_fast  # noqa: F401  (phase 2b's fast path; tests spy on it here)
from pipeline.bvh.write import POSITION_CHANNELS as _POSITION_CHANNELS
from pipeline.rig.skeleton import Motion, Skeleton, strip_namespace

_ROTATION_CHANNELS = {"xrotation", "yrotation", "zrotation"}
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_OTHER_BREAKS = "\v\f\x1c\x1d\x1e\x85\u2028\u2029"  # where str.splitlines also splits
_WHOLE_NUMBER = re.compile(r"[0-9]+")
_END_SITE = -2  # stack entry of an End Site block


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


def _fail(path, line_no, message):
    location = f"{path}:{line_no}" if line_no else f"{path}"
    raise BvhError(f"{location}: {message}")


def _split_lines(text: str) -> list[str]:
    """Lines split at LF, CRLF or CR only (``str.splitlines`` also splits at form
    feeds, U+2028 and others, which would put line numbers off from an editor's)."""
    if not any(c in text for c in _OTHER_BREAKS):
        return text.splitlines()  # the same lines, faster
    lines = _LINE_BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def _parse_floats(tokens, path, line_no, count, what):
    if len(tokens) != count:
        _fail(path, line_no, f"expected {count} {what} values, got {len(tokens)}")
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        _fail(path, line_no, f"expected {count} numbers for {what}, got {' '.join(tokens)!r}")
    if not all(map(math.isfinite, values)):
        _fail(path, line_no, f"{what} contains NaN or infinity")
    return values


@functools.lru_cache(maxsize=256)
def _channel_problem(channels: tuple[str, ...]) -> str | None:
    """What is wrong with a CHANNELS list (None when it is fine); cached, as
    nearly every joint of a file repeats one of a few layouts."""
    lowered = [c.lower() for c in channels]
    unknown = [c for c, low in zip(channels, lowered) if low not in _ROTATION_CHANNELS | _POSITION_CHANNELS]
    if unknown:
        return f"unknown channel {unknown[0]!r} (expected X/Y/Z position or rotation)"
    n_rot = sum(low in _ROTATION_CHANNELS for low in lowered)
    n_pos = sum(low in _POSITION_CHANNELS for low in lowered)
    if n_rot not in (0, 3) or n_pos not in (0, 3) or len(set(lowered)) != len(lowered):
        return f"expected 0 or 3 distinct rotation and 0 or 3 position channels, got {' '.join(channels)}"
    return None


def _validate_channels(channels, path, line_no):
    problem = _channel_problem(tuple(channels))
    if problem:
        _fail(path, line_no, problem)


@functools.lru_cache(maxsize=256)
def channel_layout(channels: tuple[str, ...]) -> tuple[str, tuple[int, ...], tuple[int, ...]]:
    """(rotation order, rotation columns, X/Y/Z position columns) within one joint's channels."""
    rot = tuple(k for k, c in enumerate(channels) if c.lower() in _ROTATION_CHANNELS)
    pos = {c[0].upper(): k for k, c in enumerate(channels) if c.lower() in _POSITION_CHANNELS}
    order = "".join(channels[k][0].upper() for k in rot)
    return order, rot, tuple(pos[a] for a in "XYZ") if pos else ()


def parse_bvh_text(text: str, path: str = "<string>", rotations_for=None) -> tuple[Skeleton, Motion]:
    """Parse BVH text. ``path`` is only used in error messages.

    Two phases: the HIERARCHY block, line by line (:class:`_HierarchyReader`), then the
    MOTION block: its ``Frames:`` / ``Frame Time:`` header (:func:`_read_motion_header`) and
    the frame lines. Frame lines of plain ASCII numbers are read by pyarrow's C++ string
    kernels (:func:`_frame_values_fast`), which check the frame count and every line's value
    count; anything else, and every malformed block, goes to :func:`_frame_values_reference`
    (``numpy.loadtxt``, then Python line by line), which names the bad line. Both give the same
    float64 values (each decimal string correctly rounded)."""
    skeleton, values, frame_time, joints = _read_values(text, path, rotations_for)
    return skeleton, motion_from_channels(skeleton, values, frame_time, joints)


def _read_values(text: str, path: str, after_hierarchy=None):
    """(skeleton, channel values (F, C) in file order, frame time, ``after_hierarchy(skeleton)``):
    the phases of :func:`parse_bvh_text` without the conversion to a Motion. ``after_hierarchy``
    runs once the hierarchy is read, before the frames (so its errors come first, as they always have)."""
    text = text.lstrip("\ufeff")
    if not text or text.isspace():
        _fail(path, 0, "empty file (expected HIERARCHY)")
    head = _read_head(text, path)
    if head is None:  # split the whole file into lines; the frames are lines[i:]
        lines, body = _split_lines(text), None
        skeleton, declared, frames_line, frame_time, i = _read_header(lines, path)
    else:
        (skeleton, declared, frames_line, frame_time, i), body = head
    hooked = after_hierarchy(skeleton) if after_hierarchy is not None else None
    num_values = sum(len(c) for c in skeleton.channels)
    values = _frame_values_fast(body, declared, num_values) if body is not None else None
    if values is None:
        if body is not None:  # only the head was read: split the whole file for the line numbers
            lines = _split_lines(text)
        values = _frame_values_reference(lines, i, declared, frames_line, num_values, path)
    return skeleton, values, frame_time, hooked


def _read_header(lines: list[str], path: str):
    """Phases 1 and 2a: the skeleton, then (declared frames, the Frames: line number, frame
    time, index of the first frame line)."""
    skeleton, i = _HierarchyReader(path).read(lines)
    return (skeleton, *_read_motion_header(lines, i, path))


_HIERARCHIES: dict[str, tuple[Skeleton, int]] = {}  # hierarchy text -> (skeleton, lines up to MOTION)
_HIERARCHIES_KEPT = 32


def _read_head(text: str, path: str):
    """The file's head read alone: everything up to and including the first ``Frame Time:``
    line after the first ``MOTION``. Returns (what :func:`_read_header` gives, numbered as in
    the whole file; the frame text after the head), or None when that cut does not give a
    well-formed head ending exactly at its ``Frame Time:`` line: the caller then splits and
    reads the whole file, which also gives a malformed file its error message.

    The skeleton of a hierarchy text read before (a library's clips share their rig) comes
    from a small cache, as a copy: the same text always gives the same skeleton."""
    start = text.find("MOTION")
    at = text.find("Frame Time:", start) if start >= 0 else -1
    if at < 0:
        return None
    newline = text.find("\n", at)
    cr = text.find("\r", at, newline if newline >= 0 else len(text))
    if cr >= 0:
        cut = cr + 2 if text.startswith("\n", cr + 1) else cr + 1
    elif newline >= 0:
        cut = newline + 1
    else:
        return None
    # The hierarchy is text[:start] when "MOTION" there is a whole keyword at the start of a line.
    after = text[start + 6:start + 7]
    line_start = max(text.rfind("\n", 0, start), text.rfind("\r", 0, start)) + 1
    keyword_line = (after == "" or after.isspace()) and (start == line_start or text[line_start:start].isspace())
    key = text[:start] if keyword_line else None
    try:
        cached = _HIERARCHIES.get(key) if key is not None else None
        if cached is not None:
            skeleton, i = cached[0].unchecked_copy(), cached[1]
            tail = _split_lines(text[line_start:cut])  # the MOTION line to the Frame Time line
            declared, frames_line, frame_time, k = _read_motion_header(tail, 1, path)
            if k != len(tail):
                return None
            return (skeleton, declared, frames_line + i - 1, frame_time, k + i - 1), text[cut:]
        lines = _split_lines(text[:cut])
        skeleton, i = _HierarchyReader(path).read(lines)
        header = _read_motion_header(lines, i, path)
    except BvhError:
        return None
    if header[-1] != len(lines):
        return None
    if key is not None and len(_split_lines(text[:line_start] + "MOTION")) == i:  # it stopped at that line
        if len(_HIERARCHIES) >= _HIERARCHIES_KEPT:  # drop the oldest (tolerant of another thread doing so)
            _HIERARCHIES.pop(next(iter(_HIERARCHIES), None), None)
        _HIERARCHIES[key] = (skeleton.copy(), i)
    return (skeleton, *header), text[cut:]


class _HierarchyReader:
    """Phase 1: the HIERARCHY block, read line by line up to ``MOTION``, with one method per
    keyword. Each stack entry is the joint index a ``{`` opened (``_END_SITE`` for an End Site)."""

    def __init__(self, path: str):
        self.path = path
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float] | None] = []
        self.channels: list[tuple[str, ...] | None] = []
        self.starts: list[int] = []  # line of each joint's ROOT / JOINT keyword
        self.end_sites: dict[int, list[float] | None] = {}
        self.end_site_start = 0
        self.seen_names: dict[str, int] = {}  # namespace-stripped name -> joint
        self.stack: list[int] = []
        self.pending: int | None = None  # joint (or _END_SITE) waiting for its "{"
        self.pending_line = 0

    def fail(self, line_no, message):
        _fail(self.path, line_no, message)

    def read(self, lines: list[str]) -> tuple[Skeleton, int]:
        """The skeleton, and the index of the line after ``MOTION``."""
        keywords = {"ROOT": self.joint, "JOINT": self.joint, "END": self.end_site, "OFFSET": self.offset,
                    "CHANNELS": self.channel_list}
        motion_line = None
        first = True
        for i, line in enumerate(lines):
            stripped = line.strip()
            if not stripped:
                continue
            line_no = i + 1
            if first:
                if stripped.split()[0].upper() != "HIERARCHY":
                    self.fail(line_no, f"expected HIERARCHY, got {stripped[:40]!r}")
                first = False
                continue
            if self.pending is not None and stripped != "{":
                what = "End Site" if self.pending == _END_SITE else repr(self.names[self.pending])
                self.fail(line_no, f"expected '{{' after {what} (line {self.pending_line}), got {stripped[:40]!r}")
            if stripped == "{":
                self.open_brace(line_no)
                continue
            if stripped == "}":
                self.close_brace(line_no)
                continue
            parts = stripped.split(None, 1)
            keyword = parts[0]
            upper = keyword.upper()
            if upper == "MOTION":
                if self.stack:
                    self.fail(line_no, f"MOTION before the hierarchy closed ({len(self.stack)} '{{' still open; "
                              "expected '}')")
                motion_line = line_no
                break
            handler = keywords.get(upper)
            if handler is None:
                self.fail(line_no, f"unexpected {stripped[:40]!r} in HIERARCHY")
            handler(line_no, keyword, upper, parts[1].strip() if len(parts) > 1 else "")
        return self.finish(len(lines), motion_line), motion_line

    def joint(self, line_no, keyword, upper, rest):
        names, stack = self.names, self.stack
        if upper == "ROOT" and (names or stack):
            self.fail(line_no, "a second ROOT (only one skeleton per file is supported)")
        if upper == "JOINT" and not stack:
            self.fail(line_no, "JOINT outside of any ROOT block")
        if stack and stack[-1] == _END_SITE:
            self.fail(line_no, "JOINT inside an End Site block")
        opens = rest.endswith("{")
        name = rest[:-1].strip() if opens else rest
        if not name:
            self.fail(line_no, f"{keyword} without a name (expected {keyword} <name>)")
        key = strip_namespace(name)
        if key in self.seen_names:
            first_j = self.seen_names[key]
            self.fail(line_no, f"duplicate joint name {name!r} (first at line {self.starts[first_j]}"
                      + ("" if names[first_j] == name else f" as {names[first_j]!r}") + ")")
        self.seen_names[key] = len(names)
        names.append(name)
        self.parents.append(stack[-1] if stack else -1)
        self.offsets.append(None)
        self.channels.append(None)
        self.starts.append(line_no)
        self.pending, self.pending_line = len(names) - 1, line_no
        if opens:
            stack.append(self.pending)
            self.pending = None

    def end_site(self, line_no, keyword, upper, rest):
        stack = self.stack
        if not stack or stack[-1] == _END_SITE:
            self.fail(line_no, "End Site outside of a joint")
        if stack[-1] in self.end_sites:
            self.fail(line_no, f"second End Site under joint {self.names[stack[-1]]!r}")
        self.end_sites[stack[-1]] = None
        self.end_site_start = line_no
        self.pending, self.pending_line = _END_SITE, line_no
        if rest.endswith("{"):
            stack.append(_END_SITE)
            self.pending = None

    def open_brace(self, line_no):
        if self.pending is None:
            self.fail(line_no, "'{' without a ROOT, JOINT or End Site before it")
        self.stack.append(self.pending)
        self.pending = None

    def close_brace(self, line_no):
        stack = self.stack
        if not stack:
            self.fail(line_no, "unmatched '}'")
        closed = stack.pop()
        if closed >= 0:
            if self.offsets[closed] is None:
                self.fail(line_no, f"joint {self.names[closed]!r} (line {self.starts[closed]}) has no OFFSET "
                          "(expected 'OFFSET x y z' before its '}')")
            if self.channels[closed] is None:
                self.fail(line_no, f"joint {self.names[closed]!r} (line {self.starts[closed]}) has no CHANNELS "
                          "(expected 'CHANNELS <count> <names...>' before its '}')")
        elif self.end_sites[stack[-1]] is None:
            self.fail(line_no, f"End Site (line {self.end_site_start}) has no OFFSET "
                      "(expected 'OFFSET x y z' before its '}')")

    def offset(self, line_no, keyword, upper, rest):
        stack = self.stack
        if not stack:
            self.fail(line_no, "OFFSET outside of a joint")
        values = _parse_floats(rest.split(), self.path, line_no, 3, "OFFSET")
        if stack[-1] == _END_SITE:
            if self.end_sites[stack[-2]] is not None:
                self.fail(line_no, "second OFFSET in an End Site")
            self.end_sites[stack[-2]] = values
        else:
            if self.offsets[stack[-1]] is not None:
                self.fail(line_no, f"second OFFSET in joint {self.names[stack[-1]]!r}")
            self.offsets[stack[-1]] = values

    def channel_list(self, line_no, keyword, upper, rest):
        stack = self.stack
        if not stack or stack[-1] == _END_SITE:
            self.fail(line_no, "CHANNELS outside of a joint")
        if self.channels[stack[-1]] is not None:
            self.fail(line_no, f"second CHANNELS in joint {self.names[stack[-1]]!r}")
        tokens = rest.split()
        if not tokens or not _WHOLE_NUMBER.fullmatch(tokens[0]):
            self.fail(line_no, "expected CHANNELS <count> <names...>")
        count = int(tokens[0])
        if count != len(tokens) - 1:
            self.fail(line_no, f"CHANNELS says {count} but lists {len(tokens) - 1} names "
                      f"(expected {count} channel names)")
        _validate_channels(tokens[1:], self.path, line_no)
        self.channels[stack[-1]] = tuple(tokens[1:])

    def finish(self, num_lines, motion_line) -> Skeleton:
        if self.pending is not None:
            self.fail(num_lines, f"file ends after line {self.pending_line} (expected '{{')")
        if self.stack:
            self.fail(num_lines, f"file ends inside the hierarchy ({len(self.stack)} '{{' still open; "
                      "expected '}')")
        if not self.names:
            self.fail(num_lines, "no ROOT joint (expected ROOT <name> after HIERARCHY)")
        if motion_line is None:
            self.fail(num_lines, "no MOTION section (expected MOTION after the hierarchy)")
        return Skeleton(self.names, np.array(self.parents), np.array(self.offsets, dtype=np.float64).reshape(-1, 3),
                        self.channels, {j: np.array(v, dtype=np.float64) for j, v in self.end_sites.items()})


def _header_value(lines, i, key, path):
    """Find the next non-empty line, which must start with ``key``; return (value, its line number, next i)."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        _fail(path, len(lines), f"MOTION block ends before '{key}' (expected '{key} <value>')")
    stripped = lines[i].strip()
    if not stripped.lower().startswith(key.lower()):
        _fail(path, i + 1, f"expected '{key} <value>', got {stripped[:40]!r}")
    return stripped[len(key):].strip(), i + 1, i + 1


def _read_motion_header(lines, i, path) -> tuple[int, int, float, int]:
    """Phase 2a: ``Frames:`` and ``Frame Time:`` from line index ``i`` (after ``MOTION``).
    Returns (declared frames, the Frames: line number, frame time in seconds, index of the next line)."""
    frames_text, frames_line, i = _header_value(lines, i, "Frames:", path)
    if not _WHOLE_NUMBER.fullmatch(frames_text):
        _fail(path, frames_line, f"expected a whole number of frames, got {frames_text!r}")
    declared = int(frames_text)
    time_text, time_line, i = _header_value(lines, i, "Frame Time:", path)
    try:
        frame_time = float(time_text)
    except ValueError:
        _fail(path, time_line, f"expected a number for Frame Time, got {time_text!r}")
    if not np.isfinite(frame_time) or frame_time <= 0:
        _fail(path, time_line, f"Frame Time must be a positive number, got {time_text!r}")
    return declared, frames_line, frame_time, i


def _frame_values_reference(lines, i, declared, frames_line, num_values, path) -> np.ndarray:
    """Phase 2b, reference path: the frame lines ``lines[i:]`` as a (declared, num_values) float64
    array, by ``numpy.loadtxt`` and, where that fails, Python line by line; raises
    :class:`BvhError` naming the first bad line."""
    # Only the lines present are ever looked at: a huge declared count costs nothing.
    data = [(k + 1, ln) for k, ln in enumerate(lines[i:], start=i) if ln.strip()]
    if len(data) != declared:
        if len(data) < declared:
            _fail(path, frames_line, f"Frames: says {declared} but the file has only {len(data)} frame lines "
                  "(truncated MOTION block?)")
        _fail(path, frames_line, f"Frames: says {declared} but the file has {len(data)} frame lines")
    if declared == 0:
        _fail(path, frames_line, "the motion has no frames (expected Frames: 1 or more)")

    values = None
    if num_values:
        try:
            values = np.loadtxt(io.StringIO("\n".join(ln for _, ln in data)), dtype=np.float64, ndmin=2,
                                comments=None)
        except ValueError:
            values = None  # located below, line by line
        if values is not None and values.shape != (declared, num_values):
            values = None
    if values is None:
        # Find the first bad frame (loadtxt's messages are not a stable interface).
        for frame, (line_no, ln) in enumerate(data):
            tokens = ln.split()
            if len(tokens) != num_values:
                _fail(path, line_no, f"frame {frame}: expected {num_values} values, got {len(tokens)}")
            for column, token in enumerate(tokens):
                try:
                    float(token)
                except ValueError:
                    _fail(path, line_no, f"frame {frame}: expected {num_values} numbers, value {column + 1} "
                          f"is {token[:40]!r}")
        if num_values:  # every line looks fine to Python: read them the slow way
            values = np.array([[float(t) for t in ln.split()] for _, ln in data], dtype=np.float64)
        else:
            values = np.zeros((declared, 0))
    bad = ~np.isfinite(values)
    if bad.any():
        frame, column = (int(v) for v in np.argwhere(bad)[0])
        _fail(path, data[frame][0], f"frame {frame}: NaN or infinite value (value {column + 1})")
    return values


def motion_from_channels(skeleton: Skeleton, values: np.ndarray, frame_time: float, joints=None) -> Motion:
    """Channel values (F, C) in file order -> Motion (rotation matrices, translations).

    Euler angles are degrees, applied in channel order (``Zrotation Xrotation Yrotation``
    gives ``Rz @ Rx @ Ry``); all joints of one Euler order are converted in one closed-form
    call. ``joints`` (optional): convert Euler angles only for these joint indices; the
    others keep identity rotations (ingest passes the joints a policy keeps and
    their ancestors, and never looks at the rest)."""
    wanted = None if joints is None else tuple(sorted(set(int(j) for j in joints)))
    num_frames = values.shape[0]
    num_joints = skeleton.num_joints
    rot = rotations.identity((num_frames, num_joints))
    trans = np.broadcast_to(skeleton.offsets, (num_frames, num_joints, 3)).copy()
    pos_joints, pos_cols, by_order = _value_columns(tuple(skeleton.channels), wanted)
    if len(pos_joints):
        trans[:, pos_joints] = values[:, pos_cols]
    for order, (members, cols) in by_order:
        rot[:, members] = rotations.euler_to_matrix(values[:, cols], order)  # angles (F, Jo, 3) in channel order
    return Motion(rot, trans, float(frame_time))


def motion_of_joints(skeleton: Skeleton, values: np.ndarray, frame_time: float, joints) -> Motion:
    """The Motion of ``joints`` only (sorted indices, every ancestor of a joint included, as
    :meth:`Skeleton.subset` takes them): (F, len(joints)) rotations and translations, each joint's
    exactly as :func:`motion_from_channels` gives it. Ingest converts no other joint."""
    joints = np.asarray(joints, dtype=np.int64)
    num_frames = values.shape[0]
    rot = rotations.identity((num_frames, len(joints)))
    trans = np.broadcast_to(skeleton.offsets[joints], (num_frames, len(joints), 3)).copy()
    pos_joints, pos_cols, by_order = _value_columns(tuple(skeleton.channels[j] for j in joints), None,
                                                    tuple(_first_columns(tuple(skeleton.channels))[joints]))
    if len(pos_joints):
        trans[:, pos_joints] = values[:, pos_cols]
    for order, (members, cols) in by_order:
        rot[:, members] = rotations.euler_to_matrix(values[:, cols], order)
    return Motion(rot, trans, float(frame_time))


@functools.lru_cache(maxsize=256)
def _first_columns(channels: tuple[tuple[str, ...], ...]) -> np.ndarray:
    """Each joint's first column in the (F, C) value table."""
    return np.cumsum([0] + [len(c) for c in channels[:-1]]).astype(np.int64)


@functools.lru_cache(maxsize=256)
def _value_columns(channels: tuple[tuple[str, ...], ...], wanted: tuple[int, ...] | None,
                   first: tuple[int, ...] | None = None):
    """Where each joint's values are: (joints with position channels, their X/Y/Z columns,
    ((Euler order, (joints, their rotation columns in channel order)), ...)); cached per rig.
    ``first``: each joint's first column (default: the joints' channels laid out one after another)."""
    wanted_set = None if wanted is None else set(wanted)
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    pos_joints, pos_cols = [], []
    column = 0
    for j, chans in enumerate(channels):
        if first is not None:
            column = first[j]
        order, rot_k, pos_k = channel_layout(chans)
        if pos_k:
            pos_joints.append(j)
            pos_cols.append([column + k for k in pos_k])
        if rot_k and (wanted_set is None or j in wanted_set):
            members, cols = by_order.setdefault(order, ([], []))
            members.append(j)
            cols.append([column + k for k in rot_k])
        column += len(chans)
    as_index = lambda v, shape: np.array(v, dtype=np.int64).reshape(shape)  # noqa: E731
    return (as_index(pos_joints, (-1,)), as_index(pos_cols, (-1, 3)),
            tuple((order, (as_index(m, (-1,)), as_index(c, (-1, 3)))) for order, (m, c) in by_order.items()))


def read_bvh(path: str | os.PathLike) -> tuple[Skeleton, Motion]:
    """Read a BVH file. Raises :class:`BvhError` naming the file and line."""
    path = str(path)
    with open(path, "rb") as handle:
        data = handle.read()
    return parse_bvh_bytes(data, path)


def parse_bvh_bytes(data: bytes, path: str = "<bytes>", rotations_for=None) -> tuple[Skeleton, Motion]:
    """Parse BVH bytes (UTF-8). ``rotations_for(skeleton) -> joint indices`` limits
    which joints get rotation matrices (the others stay identity)."""
    return parse_bvh_text(_decode(data, path), path, rotations_for)


def read_bvh_values(data: bytes, path: str = "<bytes>", after_hierarchy=None):
    """BVH bytes -> (skeleton, channel values (F, C) float64 in file order, frame time in seconds,
    ``after_hierarchy(skeleton)``): everything :func:`parse_bvh_bytes` checks, without building a
    Motion (see :func:`motion_of_joints`). ``after_hierarchy`` runs before the frames are read."""
    return _read_values(_decode(data, path), path, after_hierarchy)


def _decode(data: bytes, path: str) -> str:
    if not data or data.isspace():
        _fail(path, 0, "empty file (expected HIERARCHY)")
    nul = data.find(b"\x00", 0, 65536)
    if nul >= 0:
        _fail(path, data[:nul].count(b"\n") + 1, "binary data (NUL bytes), not a BVH text file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line_no = data[: error.start].count(b"\n") + 1
        _fail(path, line_no, f"text is not valid UTF-8 (byte 0x{data[error.start]:02x}; joint names must be UTF-8)")
