"""The BVH reader's plain-layout frame parser (``pipeline.bvh.frames._plain_layout_values``).

It casts each token with the blanks after it turned into ``0`` digits, which is only right for
decimal numbers with a point and no exponent; these tests check that it gives Python's
``float()`` of every token, bit for bit, wherever it answers, and that it declines (returns
None, so the splitting reader and then the reference decide) everything else.
"""

from __future__ import annotations

import numpy as np
import pytest

from bad_inputs import humanoid_bvh_text
from pipeline.bvh import read as bvh_module
from pipeline.bvh import frames as bvh_frames
from pipeline.bvh.read import BvhError, parse_bvh_text
from pipeline.bvh.frames import _plain_layout_values


def _token(rng) -> str:
    """A decimal number with a point and no exponent, in one of the forms exporters write."""
    value = float(rng.uniform(-400, 400) * 10.0 ** rng.integers(-6, 3))
    form = rng.integers(0, 6)
    if form == 0:
        return f"{value:.6f}"  # Mixamo's, also "-0.000000"
    if form == 1:
        return f"{value:.{rng.integers(1, 10)}f}"
    if form == 2:  # many significant digits (past float64's 17)
        return f"{value:.25f}"
    if form == 3:  # no digit before the point
        return ("-" if value < 0 else "") + "." + f"{abs(value):.6f}".split(".")[1]
    if form == 4:  # leading zeros and signs
        return str(rng.choice(["+", "-", ""])) + "00" + f"{abs(value):.4f}"
    return repr(round(value, 3)) if "e" not in repr(round(value, 3)) else "0.5"  # Python's shortest form


def _body(rng, frames: int, values: int, space: str, line_end: str, tail: str):
    tokens = [[_token(rng) for _ in range(values)] for _ in range(frames)]
    body = line_end.join(space.join(line) for line in tokens) + tail
    expected = np.array([[float(t) for t in line] for line in tokens])  # Python's float() of each token
    return body, expected


@pytest.mark.parametrize("space,line_end,tail", [(" ", "\n", "\n"), (" ", " \n", " \n"), ("  ", "\n", ""),
                                                 ("   ", " \n", " \n \n")],
                         ids=["lf", "mixamo-trailing-space", "no-final-newline", "trailing-blank-lines"])
def test_plain_layout_gives_float_of_every_token(space, line_end, tail):
    rng = np.random.default_rng(len(space) * 7 + len(line_end) + len(tail))
    for frames, values in ((1, 1), (1, 9), (7, 1), (40, 27)):
        body, expected = _body(rng, frames, values, space, line_end, tail)
        got = _plain_layout_values(body, frames, values)
        assert got is not None, body[:80]
        assert got.shape == (frames, values) and got.dtype == np.float64
        assert got.tobytes() == expected.tobytes()  # bit for bit, signed zeros included


@pytest.mark.parametrize("change", [
    ("-1.500000", "1.5e3"), ("-1.500000", "1E-3"), ("-1.500000", "12"), ("-1.500000", "5."), ("-1.500000", "."),
    ("-1.500000", "-."), ("-1.500000", "1.2.3"), ("-1.500000", "nan"), ("-1.500000", "inf.0"), ("-1.500000", "0x1.8"),
    ("-1.500000", "1" * 400 + ".5"), ("-1.500000", "1,5"), ("-1.500000", "1_0.5"), (" ", "\t"), ("\n", "\r\n"),
    ("\n", "\n\n"), ("\n", "\n  "), (" ", "\v"), (" ", "\f"), (" ", "\x1c"), (" ", "\x00"), ("-1.500000", "-1.5\x01"), ("-1.500000", "- 1.5"),
], ids=lambda c: repr(c[1])[:12])
def test_plain_layout_declines_what_it_cannot_vouch_for(change):
    old, new = change
    lines = [" ".join(["0.250000", "-1.500000", "3.000000"]) for _ in range(4)]
    body = "\n".join(lines) + "\n"
    assert _plain_layout_values(body, 4, 3) is not None
    changed = body.replace(old, new, 1) if old != "\n" else body.replace(old, new)
    assert _plain_layout_values(changed, 4, 3) is None


def test_plain_layout_checks_the_frame_and_value_counts():
    body = "1.0 2.0 3.0\n4.0 5.0 6.0\n"
    assert _plain_layout_values(body, 2, 3).tolist() == [[1, 2, 3], [4, 5, 6]]
    assert _plain_layout_values(body, 3, 2) is None  # the same six tokens, other lines
    assert _plain_layout_values(body, 1, 6) is None
    assert _plain_layout_values("1.0 2.0\n3.0 4.0 5.0 6.0\n", 2, 3) is None  # a value wrapped to the next line
    assert _plain_layout_values(" 1.0 2.0 3.0\n", 1, 3) is None  # a leading blank: the splitting reader's case
    assert _plain_layout_values(body, 10**15, 3) is None  # a lying Frames: count allocates nothing for it
    assert _plain_layout_values("", 1, 1) is None
    assert _plain_layout_values("1.0", -1, -1) is None and bvh_frames._frame_values_fast("1.0", -1, -1) is None


def test_a_mixamo_style_file_takes_the_plain_path_and_reads_as_the_reference(monkeypatch):
    """The whole reader on a file in Mixamo's layout (6 decimals, a blank before each LF): the plain
    parser answers, and the values are the reference reader's (numpy.loadtxt / Python)."""
    answers = []
    real = bvh_frames._plain_layout_values

    def spy(*args):
        answers.append(real(*args))
        return answers[-1]
    monkeypatch.setattr(bvh_frames, "_plain_layout_values", spy)
    lines = humanoid_bvh_text(frames=6, seed=9).splitlines()
    start = next(k for k, ln in enumerate(lines) if ln.startswith("Frame Time:")) + 1
    lines[start:] = [" ".join(f"{float(t):.6f}" for t in ln.split()) + " " for ln in lines[start:] if ln.strip()]
    text = "\n".join(lines) + "\n"
    skeleton, motion = parse_bvh_text(text, "mixamo-like.bvh")
    assert answers and answers[-1] is not None
    ref_lines = bvh_module._split_lines(text)
    ref_skeleton, declared, frames_line, frame_time, i = bvh_module._read_header(ref_lines, "r.bvh")
    num_values = sum(len(c) for c in ref_skeleton.channels)
    ref_values = bvh_module._frame_values_reference(ref_lines, i, declared, frames_line, num_values, "r.bvh")
    assert answers[-1].tobytes() == ref_values.tobytes()
    # a bad token in the same layout is declined, and the reference names its line
    tokens = lines[start + 2].split()
    tokens[4] = "1.2.3"
    bad = "\n".join(lines[:start + 2] + [" ".join(tokens) + " "] + lines[start + 3:]) + "\n"
    with pytest.raises(BvhError, match=rf"bad\.bvh:{start + 3}: frame 2: .* value 5 is '1\.2\.3'"):
        parse_bvh_text(bad, "bad.bvh")
    assert answers[-1] is None
