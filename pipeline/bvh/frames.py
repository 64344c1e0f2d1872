"""Phase 2b of the BVH reader, fast path: the MOTION block's frame lines parsed in C++ by pyarrow.

:func:`_frame_values_fast` reads the frame lines of plain ASCII numbers, the common case, and
returns None for everything it cannot vouch for; ``pipeline.bvh.read`` then reads the block with its
reference reader (``numpy.loadtxt``, then Python line by line), which names the bad line. Both
give the same float64 values (each decimal string correctly rounded).
"""

from __future__ import annotations

import numpy as np

_OTHER_BLANKS = "\v\f\x1c\x1d\x1e\x1f"  # ASCII characters str.split/strip treat as blanks, pyarrow's ascii kernels not all


def _frame_values_fast(body: str, declared: int, num_values: int) -> np.ndarray | None:
    """The frame lines ``body`` as a (declared, num_values) float64 array, parsed in C++
    (pyarrow: split at line breaks, trim, split at blanks, cast to float64), or None whenever it
    cannot vouch for the result (non-ASCII text, unusual blanks, a wrong frame or value count, a
    token that is not a number, NaN or infinity): the reference path then reads the block and
    names the bad line. Never allocates for the declared count.

    Values are split at single spaces first (the usual layout, and a cheaper kernel): with no tab
    in the block, a trimmed line's tokens are then exactly ``str.split()``'s whenever none is
    empty, and an empty one (two blanks in a row) is not a number, so the cast fails; only then,
    or for a block with tabs, the lines are split at runs of blanks instead.

    Before any of that, :func:`_plain_layout_values` tries the commonest layout (decimal
    numbers with a point, single spaces or runs of them, LF line ends: every Mixamo file),
    which needs no split at all."""
    if declared <= 0 or num_values <= 0 or not body.isascii():
        return None
    values = _plain_layout_values(body, declared, num_values)  # it declines _OTHER_BLANKS (control bytes)
    if values is not None or any(c in body for c in _OTHER_BLANKS):
        return values
    import pyarrow as pa
    import pyarrow.compute as pc

    if "\r" in body:  # CRLF and lone CR are line breaks too
        body = body.replace("\r\n", "\n").replace("\r", "\n")
    kind = pa.string() if len(body) < 2**31 - 1 else pa.large_string()  # ASCII: characters are bytes
    lines = pc.ascii_trim_whitespace(pc.split_pattern(pa.array([body], kind), "\n").flatten())
    blank = pc.equal(pc.binary_length(lines), 0)
    if pc.any(blank).as_py():
        lines = lines.filter(pc.invert(blank))
    if len(lines) != declared:
        return None
    values = None
    if "\t" not in body:
        values = _cast_tokens(pc.split_pattern(lines, " "), num_values)
    if values is None:
        values = _cast_tokens(pc.ascii_split_whitespace(lines), num_values)
    if values is None:
        return None
    values = values.reshape(declared, num_values)
    return values if np.isfinite(values).all() else None


def _cast_tokens(tokens, num_values: int) -> np.ndarray | None:
    """The tokens (a list array, one list per frame line) as float64, or None when a line does
    not have ``num_values`` of them or one is not a number."""
    import pyarrow as pa
    import pyarrow.compute as pc

    counts = pc.min_max(pc.list_value_length(tokens)).as_py()
    if counts["min"] != num_values or counts["max"] != num_values:
        return None
    try:
        return _as_numpy(pc.cast(tokens.flatten(), pa.float64()))
    except pa.ArrowInvalid:
        return None


def _as_numpy(doubles) -> np.ndarray:
    """A pyarrow float64 array without nulls (a cast's result: a bad token raises instead) as a
    read-only numpy view of its buffer (which the view keeps alive), as ``Array.to_numpy()`` gave;
    not that: its first call imports pandas (0.17 s of a fresh process)."""
    values = np.frombuffer(doubles.buffers()[1], dtype=np.float64, count=len(doubles), offset=doubles.offset * 8)
    values.flags.writeable = False
    return values


def _plain_layout_values(body: str, declared: int, num_values: int) -> np.ndarray | None:
    """The frame lines as a (declared, num_values) float64 array when they have the plain layout:
    only spaces and LF line ends as blanks, every token a decimal number with one point and no
    exponent (``-12.345678``); None otherwise (the caller then splits the lines). Same values, bit
    for bit, as Python's ``float()`` of each token.

    No split: every blank byte becomes a ``0`` and each token runs up to the next one, so
    ``"-0.5 12.25 \\n"`` is cast as the strings ``"-0.50"``, ``"12.2500"``: zeros appended after
    a decimal point leave the decimal value, and so its correctly rounded float64, unchanged.
    That holds only for tokens with a point and no exponent, hence the checks: no byte above
    ``9`` (no letter: no exponent, NaN or infinity), no control byte but LF, as many points as
    tokens (a token with two fails the cast, so none has none), no point right before a blank
    (``"."`` would become the number ``".0"``), and each line's tokens counted from where the
    LFs fall. The caller has checked that the text is ASCII; ``declared`` and ``num_values`` are ints."""
    if declared <= 0 or num_values <= 0:
        return None
    raw = body.encode("ascii")
    b = np.frombuffer(raw, np.uint8)  # (bytes,)
    if not raw or raw[0] <= 32 or b.max() > 57:
        return None
    newlines = np.count_nonzero(b == 10)
    if np.count_nonzero(b < 32) != newlines:
        return None
    blank = b <= 32  # space or LF
    point = b == 46
    if (point[:-1] & blank[1:]).any():
        return None
    after_blank = np.flatnonzero(blank[:-1] > blank[1:])  # the last blank before each token but the first
    tokens = after_blank.size + 1
    if tokens != declared * num_values or np.count_nonzero(point) != tokens:
        return None
    # offsets[k]: where token k starts (a blank, then a byte that is not); offsets[-1]: the end
    offsets = np.empty(tokens + 1, np.int32 if b.size < 2**31 else np.int64)
    offsets[0], offsets[1:-1], offsets[-1] = 0, after_blank, b.size
    offsets[1:-1] += 1
    # Line k+1 starts at token (k+1) * num_values: the blanks before it end in an LF, and no other
    # blanks hold one (the LFs after the last token aside), so each line has num_values tokens.
    line_starts = offsets[num_values:-1:num_values]
    trailing = raw.count(b"\n", int(offsets[-2]))
    if newlines != line_starts.size + trailing or not (b[line_starts - 1] == 10).all():
        return None
    import pyarrow as pa
    import pyarrow.compute as pc

    text = np.maximum(b, blank.view(np.uint8) * np.uint8(48))  # each blank a "0"
    kind = pa.string() if offsets.dtype == np.int32 else pa.large_string()
    strings = pa.Array.from_buffers(kind, tokens, [None, pa.py_buffer(offsets), pa.py_buffer(text)])
    try:
        values = _as_numpy(pc.cast(strings, pa.float64()))
    except pa.ArrowInvalid:
        return None
    values = values.reshape(declared, num_values)
    return values if np.isfinite(values).all() else None
