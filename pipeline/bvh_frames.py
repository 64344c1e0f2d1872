"""Phase 2b of the BVH reader, fast path: the MOTION block's frame lines parsed in C++ by pyarrow.

:func:`_frame_values_fast` reads the frame lines of plain ASCII numbers, the common case, and
returns None for everything it cannot vouch for; ``pipeline.bvh`` then reads the block with its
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
    or for a block with tabs, the lines are split at runs of blanks instead."""
    if declared == 0 or num_values == 0 or not body.isascii() or any(c in body for c in _OTHER_BLANKS):
        return None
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
        return pc.cast(tokens.flatten(), pa.float64()).to_numpy(zero_copy_only=False)
    except pa.ArrowInvalid:
        return None
