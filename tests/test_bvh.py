"""BVH reader and writer: channel layouts, Euler orders, End Sites, text quirks,
round trips, and the errors malformed input raises.

Skeletons and motions are made here at random (fixed seeds); BVH text is
written by hand (independently of the writer) where the reader is under test,
and rotations / FK are checked against an independent implementation.
"""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest

from bad_inputs import HUMANOID_NAMES, bad_cases, deep_chain_bvh_text, humanoid_bvh_text, write_humanoid_bvh
from pipeline.bvh.read import BvhError, parse_bvh_bytes, parse_bvh_text, read_bvh
from pipeline.bvh.write import format_bvh, write_bvh
from pipeline.rig.skeleton import Motion, Skeleton, end_site_positions, motion_positions

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


# ---------------------------------------------------------------- independent reference maths

def _axis(axis: str, degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def reference_matrix(angles, order: str) -> np.ndarray:
    """``CHANNELS ... Zrotation Xrotation Yrotation`` means Rz @ Rx @ Ry (CONVENTIONS.md)."""
    return _axis(order[0], angles[0]) @ _axis(order[1], angles[1]) @ _axis(order[2], angles[2])


def reference_fk(parents, rotations, translations) -> np.ndarray:
    """P[j] = P[p] + G[p] @ t[j], G[j] = G[p] @ L[j], one frame at a time."""
    frames, joints = rotations.shape[:2]
    out = np.zeros((frames, joints, 3))
    for f in range(frames):
        g = [None] * joints
        for j in range(joints):
            p = parents[j]
            if p < 0:
                g[j], out[f, j] = rotations[f, j], translations[f, j]
            else:
                g[j] = g[p] @ rotations[f, j]
                out[f, j] = out[f, p] + g[p] @ translations[f, j]
    return out


def wrapped(a, b):
    """Angle difference in degrees, in [-180, 180)."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


# ---------------------------------------------------------------- procedural skeletons and text

class Spec:
    """A skeleton and its channel values, independent of pipeline code: joints in
    depth-first order, per-joint channel names and an (F, C) value table."""

    def __init__(self, names, parents, offsets, channels, end_sites, values, frame_time=1 / 30):
        self.names, self.parents, self.offsets = names, parents, offsets
        self.channels, self.end_sites, self.values, self.frame_time = channels, end_sites, values, frame_time

    @property
    def columns(self):
        out, k = [], 0
        for chans in self.channels:
            out.append(list(range(k, k + len(chans))))
            k += len(chans)
        return out

    def joint_values(self, j):
        return self.values[:, self.columns[j]]

    def expected_local(self):
        """(F, J, 3, 3) rotations and (F, J, 3) translations, computed here."""
        frames, joints = self.values.shape[0], len(self.names)
        rot = np.tile(np.eye(3), (frames, joints, 1, 1))
        trans = np.tile(np.asarray(self.offsets, float), (frames, 1, 1))
        for j, chans in enumerate(self.channels):
            vals = self.joint_values(j)
            r = [k for k, c in enumerate(chans) if c.endswith("rotation")]
            p = {c[0]: k for k, c in enumerate(chans) if c.endswith("position")}
            if r:
                order = "".join(chans[k][0] for k in r)
                for f in range(frames):
                    rot[f, j] = reference_matrix(vals[f, r], order)
            if p:
                trans[:, j] = vals[:, [p["X"], p["Y"], p["Z"]]]
        return rot, trans


def random_tree(rng, joints: int) -> list[int]:
    """Random parents, relabelled depth first (the order a BVH file lists joints)."""
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, joints)]
    children = [[] for _ in range(joints)]
    for j in range(1, joints):
        children[parents[j]].append(j)
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    new = {old: k for k, old in enumerate(order)}
    return [-1 if parents[old] < 0 else new[parents[old]] for old in order]


def random_spec(seed: int, joints: int = 12, frames: int = 6, orders=ORDERS, position_joints=0.0,
                shuffle_channels=False, end_site_fraction=0.5, namespace="", names=None) -> Spec:
    """A random rig: each joint's rotation order drawn from ``orders``; a fraction
    ``position_joints`` of non-root joints also get position channels (6 channels);
    ``shuffle_channels`` interleaves position and rotation channels at random."""
    rng = np.random.default_rng(seed)
    parents = random_tree(rng, joints)
    offsets = rng.uniform(-20, 20, (joints, 3))
    offsets[0] = rng.uniform(-5, 5, 3)
    channels = []
    for j in range(joints):
        order = orders[int(rng.integers(len(orders)))]
        rot = [f"{a}rotation" for a in order]
        pos = ["Xposition", "Yposition", "Zposition"]
        chans = pos + rot if j == 0 or rng.random() < position_joints else rot
        if shuffle_channels and len(chans) == 6:
            # any interleaving that keeps the rotation order
            slots = sorted(rng.choice(6, 3, replace=False))
            it_r, it_p = iter(rot), iter(pos)
            chans = [next(it_r) if k in slots else next(it_p) for k in range(6)]
        channels.append(tuple(chans))
    children = [[] for _ in range(joints)]
    for j in range(1, joints):
        children[parents[j]].append(j)
    end_sites = {j: rng.uniform(-10, 10, 3) for j in range(joints)
                 if not children[j] or rng.random() < end_site_fraction * 0.3}
    values = np.zeros((frames, sum(len(c) for c in channels)))
    k = 0
    for chans in channels:
        rot_k = 0
        for c in chans:
            if c.endswith("position"):
                values[:, k] = rng.uniform(-50, 50, frames)
            else:  # principal ranges: outer angles in (-180, 180), the middle one in (-90, 90)
                values[:, k] = rng.uniform(-89, 89, frames) if rot_k == 1 else rng.uniform(-179.9, 179.9, frames)
                rot_k += 1
            k += 1
    if names is None:
        names = [f"{namespace}Joint{j}" for j in range(joints)]
    return Spec(names, parents, offsets, channels, end_sites, values)


def spec_text(spec: Spec, newline="\n", indent="\t", number=repr, sep=" ") -> str:
    """BVH text for ``spec``, written here (not by pipeline.bvh.read)."""
    children = [[] for _ in spec.names]
    for j in range(1, len(spec.names)):
        children[spec.parents[j]].append(j)
    out = ["HIERARCHY"]

    def nums(values):
        return sep.join(number(float(v)) for v in values)

    def joint(j, depth):
        pad = indent * depth
        out.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {spec.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}{indent}OFFSET{sep}{nums(spec.offsets[j])}")
        out.append(f"{pad}{indent}CHANNELS{sep}{len(spec.channels[j])}{sep}{sep.join(spec.channels[j])}")
        for c in children[j]:
            joint(c, depth + 1)
        if j in spec.end_sites:
            out.extend([f"{pad}{indent}End Site", f"{pad}{indent}{{",
                        f"{pad}{indent}{indent}OFFSET{sep}{nums(spec.end_sites[j])}", f"{pad}{indent}}}"])
        out.append(pad + "}")

    joint(0, 0)
    out.extend(["MOTION", f"Frames:{sep}{len(spec.values)}", f"Frame Time:{sep}{number(spec.frame_time)}"])
    out.extend(nums(row) for row in spec.values)
    return newline.join(out) + newline


def channel_table(skeleton: Skeleton, text: str) -> np.ndarray:
    """The (F, C) value table of BVH text (what the file says, not what was parsed)."""
    lines = re.split(r"\r\n|\r|\n", text.strip())
    start = next(k for k, ln in enumerate(lines) if ln.strip().startswith("Frame Time:")) + 1
    return np.array([[float(v) for v in ln.split()] for ln in lines[start:] if ln.strip()])


def check_read(spec: Spec, skeleton: Skeleton, motion: Motion, atol=1e-9):
    """What the reader returned matches the spec, checked with the reference maths."""
    assert skeleton.names == spec.names
    assert skeleton.parents.tolist() == spec.parents
    np.testing.assert_allclose(skeleton.offsets, spec.offsets, atol=atol)
    assert skeleton.channels == [tuple(c) for c in spec.channels]
    assert sorted(skeleton.end_sites) == sorted(spec.end_sites)
    for j, off in spec.end_sites.items():
        np.testing.assert_allclose(skeleton.end_sites[j], off, atol=atol)
    rot, trans = spec.expected_local()
    np.testing.assert_allclose(motion.rotations, rot, atol=1e-12 + atol)
    np.testing.assert_allclose(motion.translations, trans, atol=atol)
    assert motion.frame_time == pytest.approx(spec.frame_time, rel=1e-12)
    np.testing.assert_allclose(motion_positions(skeleton, motion), reference_fk(spec.parents, rot, trans),
                               atol=1e-9 + 100 * atol)


def check_round_trip(spec: Spec, skeleton: Skeleton, motion: Motion):
    """format_bvh -> parse gives the same layout, the same angles (1e-4 degrees),
    the same positions and the same FK (End Sites included)."""
    text = format_bvh(skeleton, motion)
    again, motion2 = parse_bvh_text(text, "round-trip")
    assert again.names == skeleton.names
    assert again.parents.tolist() == skeleton.parents.tolist()
    assert again.channels == skeleton.channels  # each joint's channel order kept
    np.testing.assert_allclose(again.offsets, skeleton.offsets, atol=1e-6)
    written = channel_table(again, text)
    for j, chans in enumerate(spec.channels):
        cols = spec.columns[j]
        for k, c in zip(cols, chans):
            if c.endswith("rotation"):
                assert np.abs(wrapped(written[:, k], spec.values[:, k])).max() < 1e-4, (j, c)
            else:
                np.testing.assert_allclose(written[:, k], spec.values[:, k], atol=1e-6)
    np.testing.assert_allclose(motion2.rotations, motion.rotations, atol=1e-7)
    np.testing.assert_allclose(motion_positions(again, motion2), motion_positions(skeleton, motion), atol=1e-4)
    ends, ends2 = end_site_positions(skeleton, motion), end_site_positions(again, motion2)
    assert sorted(ends) == sorted(ends2)
    for j in ends:
        np.testing.assert_allclose(ends2[j], ends[j], atol=1e-4)
    assert motion2.frame_time == motion.frame_time
    return again, motion2


# ---------------------------------------------------------------- layouts and Euler orders

@pytest.mark.parametrize("order", ORDERS)
def test_each_euler_order_reads_and_round_trips(order):
    for seed in range(3):
        spec = random_spec(seed=10 * ORDERS.index(order) + seed, orders=[order])
        skeleton, motion = parse_bvh_text(spec_text(spec))
        assert {skeleton.rotation_order(j) for j in range(skeleton.num_joints)} == {order}
        check_read(spec, skeleton, motion)
        check_round_trip(spec, skeleton, motion)


def test_mixed_orders_in_one_file_like_cmu():
    spec = random_spec(seed=1, joints=30, orders=["ZYX", "ZXY"])
    skeleton, motion = parse_bvh_text(spec_text(spec))
    assert {skeleton.rotation_order(j) for j in range(30)} == {"ZYX", "ZXY"}
    check_read(spec, skeleton, motion)
    check_round_trip(spec, skeleton, motion)
    spec = random_spec(seed=2, joints=40, orders=ORDERS)
    skeleton, motion = parse_bvh_text(spec_text(spec))
    assert {skeleton.rotation_order(j) for j in range(40)} == set(ORDERS)
    check_read(spec, skeleton, motion)
    check_round_trip(spec, skeleton, motion)


@pytest.mark.parametrize("shuffle", [False, True], ids=["positions-first", "interleaved"])
def test_six_channel_non_root_joints(shuffle):
    spec = random_spec(seed=3, joints=15, position_joints=0.5, shuffle_channels=shuffle)
    six = [j for j in range(1, 15) if len(spec.channels[j]) == 6]
    assert six, "the seed must give some 6-channel non-root joints"
    skeleton, motion = parse_bvh_text(spec_text(spec))
    check_read(spec, skeleton, motion)
    for j in six:  # their translation is the position channels, not the OFFSET
        assert skeleton.has_position_channels(j)
        assert not np.allclose(motion.translations[:, j], skeleton.offsets[j])
    check_round_trip(spec, skeleton, motion)


def test_position_only_and_channelless_joints():
    spec = random_spec(seed=4, joints=8)
    spec.channels[2] = ("Zposition", "Xposition", "Yposition")
    spec.channels[3] = ()
    frames = spec.values.shape[0]
    rng = np.random.default_rng(0)
    blocks = [rng.uniform(-30, 30, (frames, len(c))) if c and c[0].endswith("position") else
              rng.uniform(-80, 80, (frames, len(c))) for c in spec.channels]
    for j, block in enumerate(blocks):
        if j != 2 and len(spec.channels[j]) == 6:
            block[:, 3:] = rng.uniform(-80, 80, (frames, 3))
    spec.values = np.concatenate(blocks, axis=1)
    skeleton, motion = parse_bvh_text(spec_text(spec))
    assert skeleton.rotation_order(2) == "" and skeleton.rotation_order(3) == ""
    np.testing.assert_allclose(motion.rotations[:, 2:4], np.tile(np.eye(3), (frames, 2, 1, 1)))
    check_read(spec, skeleton, motion)
    text = format_bvh(skeleton, motion)
    assert "CHANNELS 3 Zposition Xposition Yposition\n" in text and "CHANNELS 0\n" in text
    again, motion2 = parse_bvh_text(text)
    assert again.channels == skeleton.channels
    np.testing.assert_allclose(motion_positions(again, motion2), motion_positions(skeleton, motion), atol=1e-4)


def test_end_sites_are_kept_and_move_with_their_joint():
    spec = random_spec(seed=5, joints=14, end_site_fraction=1.0)
    leaves = {j for j in range(14) if j not in spec.parents}
    assert leaves <= set(spec.end_sites) and len(spec.end_sites) > len(leaves)  # inner joints too
    skeleton, motion = parse_bvh_text(spec_text(spec))
    check_read(spec, skeleton, motion)
    rot, trans = spec.expected_local()
    positions = reference_fk(spec.parents, rot, trans)
    ends = end_site_positions(skeleton, motion)
    for j, off in spec.end_sites.items():
        for f in range(len(spec.values)):
            g = np.eye(3)
            k = j
            chain = []
            while k >= 0:
                chain.append(k)
                k = spec.parents[k]
            for a in reversed(chain):
                g = g @ rot[f, a]
            np.testing.assert_allclose(ends[j][f], positions[f, j] + g @ off, atol=1e-9)
    check_round_trip(spec, skeleton, motion)


def test_crlf_tabs_and_scientific_notation():
    spec = random_spec(seed=6, joints=10, position_joints=0.3)
    plain = parse_bvh_text(spec_text(spec))
    quirky_text = spec_text(spec, newline="\r\n", indent="\t \t", sep="\t", number=lambda v: f"{v:.17e}")
    assert "\r\n" in quirky_text and "e+01" in quirky_text and "e-0" in quirky_text
    quirky = parse_bvh_text(quirky_text)
    check_read(spec, *quirky)
    np.testing.assert_allclose(quirky[1].rotations, plain[1].rotations, atol=1e-12)
    check_round_trip(spec, *quirky)
    # the literal form from the issue, on an OFFSET and a frame value
    text = spec_text(spec).replace("OFFSET ", "OFFSET 1.5e+01 ", 1)
    text = re.sub(r"OFFSET 1\.5e\+01 (\S+) ", "OFFSET 1.5e+01 ", text, count=1)
    text_lines = text.splitlines()
    last = text_lines[-1].split()
    last[0] = "1.5e+01"
    text_lines[-1] = " ".join(last)
    skeleton, motion = parse_bvh_text("\n".join(text_lines))
    assert skeleton.offsets[0, 0] == 15.0 and motion.translations[-1, 0, 0] == 15.0


def test_mixed_line_endings_and_lone_cr_keep_line_numbers():
    good = humanoid_bvh_text(frames=3)
    lines = good.splitlines()
    mixed = "".join(ln + ("\r\n" if k % 3 else "\n") for k, ln in enumerate(lines))  # CMU mixes them
    assert parse_bvh_text(mixed)[0].names == HUMANOID_NAMES
    assert parse_bvh_text("\r".join(lines))[0].names == HUMANOID_NAMES
    # a form feed inside a line is not a line break: the error still names the right line
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "JOINT LeftLeg")
    broken = list(lines)
    broken[k - 2] = broken[k - 2] + " \x0c"
    broken[k + 3] = broken[k + 3].replace("Xrotation", "Qrotation")
    with pytest.raises(BvhError, match=rf"^f\.bvh:{k + 4}: unknown channel 'Qrotation'"):
        parse_bvh_text("\r\n".join(broken), "f.bvh")


def test_utf8_bom_is_accepted():
    data = humanoid_bvh_text(frames=2).encode("utf-8")
    skeleton, _ = parse_bvh_bytes(b"\xef\xbb\xbf" + data, "bom.bvh")
    assert skeleton.names == HUMANOID_NAMES


def test_namespaced_and_unicode_names_kept_exactly():
    names = ["mixamorig:Hips", "mixamorig:Spine", "rig:sub:Ünïcödé_Jöint", "mixamorig1:LeftArm", "Bone.001",
             "Left Arm With Spaces"]
    spec = random_spec(seed=7, joints=len(names), names=names)
    skeleton, motion = parse_bvh_text(spec_text(spec))
    assert skeleton.names == names
    assert skeleton.stripped_names == ["Hips", "Spine", "Ünïcödé_Jöint", "LeftArm", "Bone.001",
                                       "Left Arm With Spaces"]
    assert skeleton.index("LeftArm") == 3
    again, _ = check_round_trip(spec, skeleton, motion)
    assert again.names == names
    text = format_bvh(skeleton, motion)
    for name in names[1:]:
        assert f"JOINT {name}\n" in text


def test_writer_keeps_each_joints_channel_lines():
    spec = random_spec(seed=8, joints=16, position_joints=0.4, shuffle_channels=True)
    skeleton, motion = parse_bvh_text(spec_text(spec))
    written = [ln.strip() for ln in format_bvh(skeleton, motion).splitlines() if ln.strip().startswith("CHANNELS")]
    assert written == [f"CHANNELS {len(c)} {' '.join(c)}" for c in spec.channels]


def test_writer_handles_a_joint_order_that_is_not_depth_first():
    # parents-before-children but breadth first: root, A, B, then A's child C.
    skeleton = Skeleton(["Root", "A", "B", "C"], [-1, 0, 0, 1], [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                        [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                         ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Zrotation"),
                         ("Yrotation", "Zrotation", "Xrotation")], {2: np.array([0, 2.0, 0]), 3: np.array([0, 0, 3.0])})
    rng = np.random.default_rng(0)
    from pipeline.rig.rotations import euler_to_matrix
    rot = np.stack([euler_to_matrix(rng.uniform(-60, 60, (4, 3)), o) for o in ("ZXY", "ZXY", "XYZ", "YZX")], axis=1)
    trans = np.broadcast_to(skeleton.offsets, (4, 4, 3)).copy()
    trans[:, 0] = rng.uniform(-5, 5, (4, 3))
    motion = Motion(rot, trans, 1 / 60)
    again, motion2 = parse_bvh_text(format_bvh(skeleton, motion))
    assert again.names == ["Root", "A", "C", "B"]  # the file is depth first
    index = [again.names.index(n) for n in skeleton.names]
    assert [again.channels[k] for k in index] == skeleton.channels
    np.testing.assert_allclose(motion2.rotations[:, index], rot, atol=1e-7)
    np.testing.assert_allclose(motion_positions(again, motion2)[:, index], motion_positions(skeleton, motion),
                               atol=1e-5)
    assert {again.names[j] for j in again.end_sites} == {"B", "C"}


@pytest.mark.parametrize("frame_time", [1 / 120, 1 / 30, 0.0333333, 1 / 24])
def test_frame_time_round_trips_exactly(frame_time):
    spec = random_spec(seed=9, joints=4)
    spec.frame_time = frame_time
    skeleton, motion = parse_bvh_text(spec_text(spec))
    _, motion2 = parse_bvh_text(format_bvh(skeleton, motion))
    assert motion2.frame_time == frame_time


def test_gimbal_lock_still_gives_the_same_rotation():
    spec = random_spec(seed=11, joints=6, orders=ORDERS)
    spec.values[:, spec.columns[2][1]] = 90.0  # joint 2's middle angle at the lock
    spec.values[:, spec.columns[3][1]] = -90.0
    skeleton, motion = parse_bvh_text(spec_text(spec))
    _, motion2 = parse_bvh_text(format_bvh(skeleton, motion))
    np.testing.assert_allclose(motion2.rotations, motion.rotations, atol=1e-7)


def test_read_and_write_files(tmp_path):
    path = write_humanoid_bvh(tmp_path / "walk.bvh", frames=5, seed=3, namespace="mixamorig:")
    skeleton, motion = read_bvh(path)
    assert skeleton.stripped_names == HUMANOID_NAMES and motion.num_frames == 5
    out = tmp_path / "copy.bvh"
    write_bvh(out, skeleton, motion)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.bvh", "walk.bvh"]  # no temporary left
    again, motion2 = read_bvh(out)
    assert again.names == skeleton.names and again.channels == skeleton.channels
    np.testing.assert_allclose(motion_positions(again, motion2), motion_positions(skeleton, motion), atol=1e-4)
    assert out.read_bytes() == format_bvh(skeleton, motion).encode()


def test_writer_refuses_nan_and_mismatched_motion():
    spec = random_spec(seed=12, joints=4)
    skeleton, motion = parse_bvh_text(spec_text(spec))
    bad = motion.copy()
    bad.translations[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        format_bvh(skeleton, bad)
    with pytest.raises(ValueError, match="joints"):
        format_bvh(skeleton, Motion(motion.rotations[:, :3], motion.translations[:, :3], motion.frame_time))


def test_deep_hierarchy_reads_and_writes_without_recursion():
    depth = 20_000
    skeleton, motion = parse_bvh_text(deep_chain_bvh_text(depth, "bare"))
    assert skeleton.num_joints == depth + 1
    assert skeleton.parents.tolist() == list(range(-1, depth))
    text = format_bvh(skeleton, motion)
    assert len(text) < 600 * depth  # linear: indentation does not grow with depth (depth**2 tabs = 10**9)
    again, motion2 = parse_bvh_text(text)
    assert again.parents.tolist() == skeleton.parents.tolist()
    np.testing.assert_allclose(motion2.rotations, motion.rotations, atol=1e-7)


# ---------------------------------------------------------------- malformed input

READER_CASES = [c for c in bad_cases(include_deep=False) if c.name not in ("no_hips", "no_arms", "huge_offset")]


@pytest.mark.parametrize("case", READER_CASES, ids=[c.name for c in READER_CASES])
def test_corpus_errors_name_file_line_and_expectation(case):
    with pytest.raises(BvhError) as error:
        parse_bvh_bytes(case.data, f"lib/{case.name}.bvh")
    message = str(error.value)
    assert message.startswith(f"lib/{case.name}.bvh")
    for expected in case.expected:
        assert expected in message, message


def _good_lines(frames=3):
    return humanoid_bvh_text(frames=frames, seed=1).splitlines()


def _error(lines) -> str:
    with pytest.raises(BvhError) as error:
        parse_bvh_text("\n".join(lines) + "\n", "x.bvh")
    return str(error.value)


def _at(lines, text):
    return next(k for k, ln in enumerate(lines) if ln.strip() == text)


def test_more_malformed_inputs():
    good = _good_lines()
    motion = _at(good, "MOTION")
    values = len(good[motion + 3].split())

    def edit(k, new):
        lines = list(good)
        if new is None:
            del lines[k]
        else:
            lines[k] = new
        return lines

    assert _error(edit(motion + 1, "Frames: abc")) == f"x.bvh:{motion + 2}: expected a whole number of frames, got 'abc'"
    assert _error(edit(motion + 1, "Frames: ²")) == f"x.bvh:{motion + 2}: expected a whole number of frames, got '²'"
    assert _error(edit(motion + 1, "Frames: -3")).startswith(f"x.bvh:{motion + 2}: expected a whole number")
    assert _error(edit(motion + 1, "Frames: 0")[: motion + 3]) == (
        f"x.bvh:{motion + 2}: the motion has no frames (expected Frames: 1 or more)")
    assert _error(edit(motion + 2, None)).startswith(f"x.bvh:{motion + 3}: expected 'Frame Time: <value>'")
    assert _error(edit(motion + 2, "Frame Time: fast")) == (
        f"x.bvh:{motion + 3}: expected a number for Frame Time, got 'fast'")
    assert _error(good[: motion + 1]) == f"x.bvh:{motion + 1}: MOTION block ends before 'Frames:' " \
                                         "(expected 'Frames: <value>')"
    assert _error(good + ["1 2 3"]) == f"x.bvh:{motion + 2}: Frames: says 3 but the file has 4 frame lines"
    comment = good[: motion + 4] + ["# a comment"] + good[motion + 4:]
    assert _error(comment) == f"x.bvh:{motion + 2}: Frames: says 3 but the file has 4 frame lines"
    # every frame one value too many: frame 0 is named
    extra = good[: motion + 3] + [ln + " 1.0" for ln in good[motion + 3:]]
    assert _error(extra) == f"x.bvh:{motion + 4}: frame 0: expected {values} values, got {values + 1}"
    last = good[:-1] + [good[-1].replace(good[-1].split()[-1], "nan")]
    assert _error(last).startswith(f"x.bvh:{len(good)}: frame 2: NaN or infinite value")
    hips = _at(good, "ROOT Hips")
    assert _error(good[:hips] + ["ROOT"] + good[hips + 1:]) == (
        f"x.bvh:{hips + 1}: ROOT without a name (expected ROOT <name>)")
    second_root = good[:motion] + good[hips:motion] + good[motion:]
    assert _error(second_root) == f"x.bvh:{motion + 1}: a second ROOT (only one skeleton per file is supported)"
    assert _error(good[:motion] + ["}"] + good[motion:]) == f"x.bvh:{motion + 1}: unmatched '}}'"
    assert _error(good[:motion] + ["JOINT Extra"] + good[motion:]) == (
        f"x.bvh:{motion + 1}: JOINT outside of any ROOT block")
    head_end = _at(good, "End Site")
    assert _error(edit(head_end + 2, None)) == (
        f"x.bvh:{head_end + 3}: End Site (line {head_end + 1}) has no OFFSET (expected 'OFFSET x y z' before its '}}')")
    assert _error(edit(head_end + 2, "OFFSET 1 2")) == f"x.bvh:{head_end + 3}: expected 3 OFFSET values, got 2"
    assert _error(edit(head_end + 2, "OFFSET 1 2 x")) == (
        f"x.bvh:{head_end + 3}: expected 3 numbers for OFFSET, got '1 2 x'")
    spine = _at(good, "JOINT Spine")
    dup_offset = good[: spine + 3] + [good[spine + 2]] + good[spine + 3:]
    assert _error(dup_offset) == f"x.bvh:{spine + 4}: second OFFSET in joint 'Spine'"
    dup_channels = good[: spine + 4] + [good[spine + 3]] + good[spine + 4:]
    assert _error(dup_channels) == f"x.bvh:{spine + 5}: second CHANNELS in joint 'Spine'"
    no_channels = edit(spine + 3, None)
    assert re.fullmatch(rf"x\.bvh:\d+: joint 'Spine' \(line {spine + 1}\) has no CHANNELS "
                        r"\(expected 'CHANNELS <count> <names\.\.\.>' before its '\}'\)", _error(no_channels))
    for bad in ("CHANNELS 3 Xrotation Yrotation Xposition", "CHANNELS 3 Xrotation Xrotation Yrotation",
                "CHANNELS 2 Xrotation Yrotation"):
        assert _error(edit(spine + 3, bad)) == (
            f"x.bvh:{spine + 4}: expected 0 or 3 distinct rotation and 0 or 3 position channels, got {bad[11:]}")
    assert _error(edit(spine + 3, "CHANNELS three Xrotation")) == (
        f"x.bvh:{spine + 4}: expected CHANNELS <count> <names...>")
    assert _error(edit(spine + 3, "CHANNELS ³ Xrotation Yrotation Zrotation")) == (
        f"x.bvh:{spine + 4}: expected CHANNELS <count> <names...>")
    assert _error(edit(spine + 3, "WEIGHT 1")) == f"x.bvh:{spine + 4}: unexpected 'WEIGHT 1' in HIERARCHY"
    assert _error(good[:spine + 1]) == f"x.bvh:{spine + 1}: file ends after line {spine + 1} (expected '{{')"
    assert _error(["HIERARCHY"]) == "x.bvh:1: no ROOT joint (expected ROOT <name> after HIERARCHY)"
    # a ROOT with no '{' at all (used to crash with a non-BvhError)
    assert _error(edit(hips + 1, None)[: hips + 1] + ["MOTION", "Frames: 1", "Frame Time: 0.1", "0"]).startswith(
        f"x.bvh:{hips + 2}: expected '{{' after 'Hips' (line {hips + 1})")


def test_empty_and_whitespace_only_files():
    for data in (b"", b"   \n\r\n\t\n"):
        with pytest.raises(BvhError, match=r"^e\.bvh: empty file \(expected HIERARCHY\)$"):
            parse_bvh_bytes(data, "e.bvh")


def test_bvh_error_is_a_value_error():
    assert issubclass(BvhError, ValueError)


def test_mutated_files_raise_only_bvh_error():
    """Random damage to a good file: it parses, or raises BvhError naming the file
    and a line -- never another exception."""
    good = humanoid_bvh_text(frames=4, seed=2).encode()
    lines = good.split(b"\n")
    rng = np.random.default_rng(1234)
    outcomes = {"ok": 0, "error": 0}
    for trial in range(300):
        kind = trial % 5
        if kind == 0:  # cut at a random byte
            data = good[: int(rng.integers(0, len(good)))]
        elif kind == 1:  # drop a line
            k = int(rng.integers(len(lines)))
            data = b"\n".join(lines[:k] + lines[k + 1:])
        elif kind == 2:  # repeat a line
            k = int(rng.integers(len(lines)))
            data = b"\n".join(lines[: k + 1] + lines[k:])
        elif kind == 3:  # overwrite a byte
            k = int(rng.integers(len(good)))
            data = good[:k] + bytes([int(rng.integers(1, 256))]) + good[k + 1:]
        else:  # swap two lines
            a, b = sorted(int(v) for v in rng.integers(len(lines), size=2))
            swapped = list(lines)
            swapped[a], swapped[b] = swapped[b], swapped[a]
            data = b"\n".join(swapped)
        try:
            parse_bvh_bytes(data, "m.bvh")
            outcomes["ok"] += 1
        except BvhError as error:
            assert re.match(r"^m\.bvh(:\d+)?: \S", str(error)), str(error)
            outcomes["error"] += 1
    assert outcomes["error"] > 100 and outcomes["ok"] > 10


# ---------------------------------------------------------------- the fast frame reader against the reference

from pipeline.bvh import read as bvh_module  # noqa: E402

ROOT_LAYOUTS = {
    "pos-rot": ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
    "rot-pos": ("Yrotation", "Xrotation", "Zrotation", "Zposition", "Yposition", "Xposition"),
    "interleaved": ("Xrotation", "Zposition", "Zrotation", "Xposition", "Yrotation", "Yposition"),
    "rot-only": ("Xrotation", "Zrotation", "Yrotation"),
    "pos-only": ("Yposition", "Xposition", "Zposition"),
}


def reference_parse(text: str, path: str = "ref.bvh"):
    """The straightforward reader: the whole file split into lines, the hierarchy and header,
    then the frame lines by numpy.loadtxt / Python (never the pyarrow fast path)."""
    lines = bvh_module._split_lines(text.lstrip("\ufeff"))
    skeleton, declared, frames_line, frame_time, i = bvh_module._read_header(lines, path)
    num_values = sum(len(c) for c in skeleton.channels)
    values = bvh_module._frame_values_reference(lines, i, declared, frames_line, num_values, path)
    return skeleton, values, frame_time


def _spy_fast(monkeypatch):
    """Record what the fast frame reader returned (None: it handed over to the reference)."""
    calls = []
    real = bvh_module._frame_values_fast

    def spy(*args):
        out = real(*args)
        calls.append(out)
        return out
    monkeypatch.setattr(bvh_module, "_frame_values_fast", spy)
    return calls


def _quirky_text(spec, newline, sep, number, trailing):
    text = spec_text(spec, newline=newline, indent="\t" if sep == " " else " \t", number=number, sep=sep)
    lines = text.split(newline)
    start = next(k for k, ln in enumerate(lines) if ln.startswith("Frame Time:")) + 1
    lines[start:-1] = [ln + trailing for ln in lines[start:-1]]
    return newline.join(lines)


@pytest.mark.parametrize("layout", list(ROOT_LAYOUTS))
@pytest.mark.parametrize("newline,sep,trailing", [("\n", " ", ""), ("\n", " ", " "), ("\r\n", "\t", "\t "),
                                                  ("\r", "  ", " \t"), ("\r\n", " \t ", "")],
                         ids=["lf", "lf-trailing-space", "crlf-tabs", "cr-double-space", "crlf-mixed-blanks"])
def test_fast_frame_reader_equals_the_reference(monkeypatch, layout, newline, sep, trailing):
    calls = _spy_fast(monkeypatch)
    for seed, number in ((21, repr), (22, lambda v: f"{v:.6f}"), (23, lambda v: f"{v:.17e}"), (24, lambda v: f"{v:g}")):
        spec = random_spec(seed=seed, joints=11, frames=7, position_joints=0.3, shuffle_channels=True,
                           end_site_fraction=1.0)
        spec.channels[0] = ROOT_LAYOUTS[layout]
        rng = np.random.default_rng(seed)
        spec.values = rng.uniform(-179, 179, (7, sum(len(c) for c in spec.channels)))
        text = _quirky_text(spec, newline, sep, number, trailing)
        skeleton, motion = parse_bvh_text(text, "fast.bvh")
        assert calls[-1] is not None, "the fast path must take this text"
        ref_skeleton, ref_values, ref_time = reference_parse(text)
        assert np.array_equal(calls[-1], ref_values)  # bit for bit
        assert np.array_equal(ref_values, channel_table(ref_skeleton, text))  # Python's float() of every token
        assert skeleton.names == ref_skeleton.names and skeleton.channels == ref_skeleton.channels
        assert skeleton.parents.tolist() == ref_skeleton.parents.tolist()
        assert np.array_equal(skeleton.offsets, ref_skeleton.offsets)
        assert sorted(skeleton.end_sites) == sorted(ref_skeleton.end_sites)
        assert motion.frame_time == ref_time
        ref_motion = bvh_module.motion_from_channels(ref_skeleton, ref_values, ref_time)
        assert np.array_equal(motion.rotations, ref_motion.rotations)
        assert np.array_equal(motion.translations, ref_motion.translations)
        if number is repr:  # the other formats round the values and the frame time
            check_read(spec, skeleton, motion)


@pytest.mark.parametrize("token,fast", [("1_0", False), ("\u0663", False), ("nan(1)", False), ("1e400", False),
                                        ("+.5", True), ("-0", True), ("5.", True), ("1E-3", True)])
def test_tokens_the_fast_reader_leaves_to_the_reference(monkeypatch, token, fast):
    """Whatever the fast reader refuses, the reference decides, so the outcome (values or the
    error message) is the reference's."""
    calls = _spy_fast(monkeypatch)
    lines = humanoid_bvh_text(frames=3, seed=4).splitlines()
    k = len(lines) - 2
    parts = lines[k].split()
    parts[5] = token
    lines[k] = " ".join(parts)
    text = "\n".join(lines) + "\n"
    try:
        expected = reference_parse(text, "t.bvh")
    except BvhError as error:
        with pytest.raises(BvhError) as got:
            parse_bvh_text(text, "t.bvh")
        assert str(got.value) == str(error)
    else:
        skeleton, motion = parse_bvh_text(text, "t.bvh")
        ref_motion = bvh_module.motion_from_channels(expected[0], expected[1], expected[2])
        assert np.array_equal(motion.rotations, ref_motion.rotations)
        assert np.array_equal(motion.translations, ref_motion.translations)
    assert (calls[-1] is not None) == fast


def test_frame_lines_with_blank_lines_and_odd_blanks(monkeypatch):
    calls = _spy_fast(monkeypatch)
    lines = humanoid_bvh_text(frames=4, seed=5).splitlines()
    start = next(k for k, ln in enumerate(lines) if ln.startswith("Frame Time:")) + 1
    blank = lines[:start + 1] + ["", "   \t"] + lines[start + 1:] + ["", ""]
    text = "\n".join(blank) + "\n"
    skeleton, motion = parse_bvh_text(text)
    assert calls[-1] is not None
    assert np.array_equal(calls[-1], reference_parse(text)[1])
    # a form feed or vertical tab between values: the reference reads those (as str.split does)
    odd = "\n".join(lines[:start] + [lines[start].replace(" ", "\f", 1)] + lines[start + 1:]) + "\n"
    _, motion2 = parse_bvh_text(odd)
    assert calls[-1] is None
    np.testing.assert_array_equal(motion2.rotations, motion.rotations)


def test_head_cut_never_changes_the_outcome():
    """A joint named like the MOTION keyword, 'Frame Time:' in a name, a lower-case header:
    the head read alone is refused, and the whole file is read the reference way."""
    text = humanoid_bvh_text(frames=3, seed=6)
    tricky = [text.replace("JOINT Spine\n", "JOINT MOTIONSpine\n", 1),
              text.replace("JOINT Cape\n", "JOINT Frame Time: Cape\n", 1),
              text.replace("Frame Time:", "frame time:", 1),
              text.replace("MOTION", "motion", 1)]
    for t in tricky:
        skeleton, motion = parse_bvh_text(t)
        ref_skeleton, ref_values, ref_time = reference_parse(t)
        assert skeleton.names == ref_skeleton.names
        ref_motion = bvh_module.motion_from_channels(ref_skeleton, ref_values, ref_time)
        assert np.array_equal(motion.rotations, ref_motion.rotations)


def test_hierarchy_cache_gives_copies_and_the_same_outcome():
    """Clips sharing a rig reuse its parsed hierarchy: each gets its own copy, its own header
    and frames, and a file whose MOTION line differs still gets the reference's outcome."""
    first = humanoid_bvh_text(frames=3, seed=7)
    second = humanoid_bvh_text(frames=5, seed=8)
    skeleton, _ = parse_bvh_text(first)
    skeleton.offsets[:] = 0.0  # a caller's change must not reach the next parse
    skeleton.names[0] = "Changed"
    for text in (second, second.replace("\n", "\r\n")):
        again, motion = parse_bvh_text(text)
        ref_skeleton, ref_values, ref_time = reference_parse(text)
        assert again.names == ref_skeleton.names and np.array_equal(again.offsets, ref_skeleton.offsets)
        ref_motion = bvh_module.motion_from_channels(ref_skeleton, ref_values, ref_time)
        assert np.array_equal(motion.rotations, ref_motion.rotations) and motion.num_frames == 5
    for broken in (second.replace("MOTION\n", "MOTIONS\n"), second.replace("MOTION\n", "MOTION\n\n\nFrames: 2\n"),
                   second.replace("Frames: 5", "Frames: 4")):
        with pytest.raises(BvhError) as got:
            parse_bvh_text(broken, "b.bvh")
        with pytest.raises(BvhError) as want:
            reference_parse(broken, "b.bvh")
        assert str(got.value) == str(want.value)
