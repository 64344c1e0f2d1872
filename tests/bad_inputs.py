"""Test inputs built in code (no binary fixtures in the repository).

``write_humanoid_bvh(path, frames=..., seed=...)`` writes a good Mixamo-named
humanoid clip (Hips, Spine..Spine2, Neck, Head, shoulders, arms, hands, legs,
toes, a finger joint ``LeftHandIndex1`` and a ``Cape`` accessory).

``write_bad_inputs(folder)`` writes the bad-input corpus, one file per case,
as ``folder/<character>/<name>.bvh``, and returns the cases with the reject
reason each must get (``path:line: what was expected``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.bvh.write import format_bvh
from pipeline.rig.rotations import euler_to_matrix
from pipeline.rig.skeleton import Motion, Skeleton

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")

# name, parent, rest offset (cm, Y up), End Site offset or None
HUMANOID = [
    ("Hips", None, (0.0, 100.0, 0.0), None),
    ("Spine", "Hips", (0.0, 10.0, 0.5), None),
    ("Spine1", "Spine", (0.0, 10.0, 0.0), None),
    ("Spine2", "Spine1", (0.0, 10.0, 0.0), None),
    ("Neck", "Spine2", (0.0, 15.0, 0.0), None),
    ("Head", "Neck", (0.0, 10.0, 1.0), (0.0, 18.0, 0.0)),
    ("Cape", "Spine2", (0.0, 5.0, -8.0), (0.0, -40.0, -2.0)),
    ("LeftShoulder", "Spine2", (5.0, 12.0, 0.0), None),
    ("LeftArm", "LeftShoulder", (10.0, 0.0, 0.0), None),
    ("LeftForeArm", "LeftArm", (25.0, 0.0, 0.0), None),
    ("LeftHand", "LeftForeArm", (25.0, 0.0, 0.0), None),
    ("LeftHandIndex1", "LeftHand", (8.0, 0.0, 1.5), (3.0, 0.0, 0.0)),
    ("RightShoulder", "Spine2", (-5.0, 12.0, 0.0), None),
    ("RightArm", "RightShoulder", (-10.0, 0.0, 0.0), None),
    ("RightForeArm", "RightArm", (-25.0, 0.0, 0.0), None),
    ("RightHand", "RightForeArm", (-25.0, 0.0, 0.0), (-8.0, 0.0, 0.0)),
    ("LeftUpLeg", "Hips", (9.0, -5.0, 0.0), None),
    ("LeftLeg", "LeftUpLeg", (0.0, -45.0, 0.0), None),
    ("LeftFoot", "LeftLeg", (0.0, -45.0, 0.0), None),
    ("LeftToeBase", "LeftFoot", (0.0, -5.0, 12.0), (0.0, 0.0, 6.0)),
    ("RightUpLeg", "Hips", (-9.0, -5.0, 0.0), None),
    ("RightLeg", "RightUpLeg", (0.0, -45.0, 0.0), None),
    ("RightFoot", "RightLeg", (0.0, -45.0, 0.0), None),
    ("RightToeBase", "RightFoot", (0.0, -5.0, 12.0), (0.0, 0.0, 6.0)),
]
HUMANOID_NAMES = [row[0] for row in HUMANOID]


def humanoid_skeleton(namespace: str = "", drop: tuple[str, ...] = (), root: str = "Hips") -> Skeleton:
    """The humanoid rig; ``drop`` removes joints (with their subtrees), ``root`` renames Hips."""
    rows, kept = [], set()
    for row in HUMANOID:  # parents come first, so a dropped joint's subtree goes too
        if row[0] not in drop and (row[1] is None or row[1] in kept):
            rows.append(row)
            kept.add(row[0])
    index = {r[0]: k for k, r in enumerate(rows)}
    rename = {"Hips": root}
    return Skeleton(
        names=[namespace + rename.get(r[0], r[0]) for r in rows],
        parents=np.array([index[r[1]] if r[1] else -1 for r in rows]),
        offsets=np.array([r[2] for r in rows]),
        channels=[ROOT_CHANNELS if r[1] is None else JOINT_CHANNELS for r in rows],
        end_sites={k: np.array(r[3]) for k, r in enumerate(rows) if r[3] is not None},
    )


def random_motion(skeleton: Skeleton, frames: int, seed: int, frame_time: float = 1 / 30,
                  amplitude: float = 25.0) -> Motion:
    """Smooth random motion: per-joint sinusoids in each joint's own Euler order,
    a root that walks forward and bobs. Angles stay inside the principal range."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] * frame_time
    n = skeleton.num_joints
    phase = rng.uniform(0, 2 * np.pi, (1, n, 3))
    freq = rng.uniform(0.5, 2.0, (1, n, 3))
    amp = rng.uniform(0.2, 1.0, (1, n, 3)) * amplitude
    angles = amp * np.sin(2 * np.pi * freq * t + phase)  # (F, J, 3) degrees, channel order
    rotations = np.empty((frames, n, 3, 3))
    translations = np.broadcast_to(skeleton.offsets, (frames, n, 3)).copy()
    for j in range(n):
        order = skeleton.rotation_order(j)
        rotations[:, j] = euler_to_matrix(angles[:, j], order) if order else np.eye(3)
    for j in range(n):
        if skeleton.has_position_channels(j):
            walk = np.stack([np.sin(t[:, 0, 0]) * 3.0, 2.0 * np.sin(4 * np.pi * t[:, 0, 0]),
                             40.0 * t[:, 0, 0]], axis=1)
            translations[:, j] = skeleton.offsets[j] + walk + rng.normal(0, 0.1, (frames, 3))
    return Motion(rotations, translations, frame_time)


def humanoid_bvh_text(frames: int = 8, seed: int = 0, namespace: str = "", frame_time: float = 1 / 30,
                      **skeleton_options) -> str:
    skeleton = humanoid_skeleton(namespace, **skeleton_options)
    return format_bvh(skeleton, random_motion(skeleton, frames, seed, frame_time))


def write_humanoid_bvh(path: str | os.PathLike, frames: int = 8, seed: int = 0, namespace: str = "",
                       frame_time: float = 1 / 30, **skeleton_options) -> Path:
    """Write a good humanoid clip to ``path`` (folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(humanoid_bvh_text(frames, seed, namespace, frame_time, **skeleton_options), encoding="utf-8")
    return path


def deep_chain_bvh_text(depth: int, chain: str = "neck") -> str:
    """A hierarchy more than ``depth`` joints deep, written without indentation.

    ``chain="neck"``: a humanoid whose neck is ``depth`` joints (``Neck000001``
    ...), so the head group is that long; ``"spine"``: the spine is (``Spine000001``
    ..., arms and neck on its last joint); ``"bare"``: a chain of ``Bone...``
    joints with no body parts. Every stage must handle these in linear time."""
    lines = ["HIERARCHY", "ROOT Hips", "{", "OFFSET 0 100 0", "CHANNELS 6 " + " ".join(ROOT_CHANNELS)]
    values = ["0 100 0 0 0 0"]

    def open_joint(name, offset, angles="1 2 3"):
        lines.extend([f"JOINT {name}", "{", "OFFSET " + " ".join(f"{v:.9g}" for v in offset),
                      "CHANNELS 3 " + " ".join(JOINT_CHANNELS)])
        values.append(angles)

    def end_site(offset):
        lines.extend(["End Site", "{", "OFFSET " + " ".join(f"{v:.9g}" for v in offset), "}"])

    def limb(names, offsets, end):
        for name, off in zip(names, offsets):
            open_joint(name, off)
        end_site(end)
        lines.extend(["}"] * len(names))

    def chain_of(prefix, length, total):
        for k in range(1, length + 1):
            open_joint(f"{prefix}{k:06d}", (0.0, total / length, 0.0), "0.5 0 0")

    if chain == "bare":
        chain_of("Bone", depth, 60.0)
        end_site((0, 1, 0))
        lines.extend(["}"] * depth)
    else:
        if chain == "spine":
            chain_of("Spine", depth, 30.0)
        else:
            limb_names = ["Spine", "Spine1", "Spine2"]
            for name in limb_names:
                open_joint(name, (0, 10, 0))
        if chain == "neck":
            chain_of("Neck", depth, 15.0)
            limb(["Head"], [(0, 10, 0)], (0, 18, 0))
            lines.extend(["}"] * depth)
        else:
            limb(["Neck", "Head"], [(0, 15, 0), (0, 10, 0)], (0, 18, 0))
        for side, sign in (("Left", 1), ("Right", -1)):
            limb([f"{side}Shoulder", f"{side}Arm", f"{side}ForeArm", f"{side}Hand"],
                 [(5 * sign, 12, 0), (10 * sign, 0, 0), (25 * sign, 0, 0), (25 * sign, 0, 0)], (8 * sign, 0, 0))
        lines.extend(["}"] * (depth if chain == "spine" else 3))
        for side, sign in (("Left", 1), ("Right", -1)):
            limb([f"{side}UpLeg", f"{side}Leg", f"{side}Foot", f"{side}ToeBase"],
                 [(9 * sign, -5, 0), (0, -45, 0), (0, -45, 0), (0, -5, 12)], (0, 0, 6))
    lines.extend(["}", "MOTION", "Frames: 1", "Frame Time: 0.0333333", " ".join(values)])
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- the bad-input corpus

GOOD_CHARACTER = "Hero"
DEEP_CHARACTER = "Deep"
DEEP_LEVELS = 100_000
HUGE_FRAMES = 10**12


@dataclass
class Case:
    """One corpus file: ``expected`` substrings of its reject reason (the first
    one starts with ``path:line:``), or ``clip=True`` when it must become a clip."""

    name: str
    data: bytes
    expected: list[str] = field(default_factory=list)
    character: str = GOOD_CHARACTER
    clip: bool = False
    path: Path | None = None


def _find(lines: list[str], text: str, start: int = 0) -> int:
    """Index of the first line at or after ``start`` whose stripped text is ``text``."""
    for k in range(start, len(lines)):
        if lines[k].strip() == text:
            return k
    raise AssertionError(f"no line {text!r}")


def _closing_brace(lines: list[str], opening: int) -> int:
    """Index of the '}' matching the '{' at ``opening``."""
    depth = 0
    for k in range(opening, len(lines)):
        s = lines[k].strip()
        depth += s == "{"
        depth -= s == "}"
        if depth == 0:
            return k
    raise AssertionError("unbalanced braces")


def _text(lines: list[str]) -> bytes:
    return ("\n".join(lines) + "\n").encode("utf-8")


def bad_cases(frames: int = 8, seed: int = 7, include_deep: bool = True) -> list[Case]:
    """The corpus, in memory. Line numbers in ``expected`` are 1-based, as an editor shows them."""
    if frames < 6:
        raise ValueError("the corpus edits frames 0 to 5: frames must be at least 6")
    good = humanoid_bvh_text(frames=frames, seed=seed).splitlines()
    motion = _find(good, "MOTION")
    frames_line = motion + 2  # 1-based line of "Frames:"
    first_frame = motion + 3  # 0-based index of frame 0's line
    num_values = len(good[first_frame].split())
    hierarchy = good[:motion]
    cases: list[Case] = []

    def add(name, data, *expected, **options):
        cases.append(Case(name, data, list(expected), **options))

    add("empty", b"", ": empty file (expected HIERARCHY)")

    cut = good[: first_frame + 5]
    cut[-1] = cut[-1][: len(cut[-1]) // 2]  # the file ends in the middle of frame 4
    add("truncated_motion", "\n".join(cut).encode(),
        f":{frames_line}: Frames: says {frames} but the file has only 5 frame lines (truncated MOTION block?)")

    lines = list(good)
    lines[first_frame + 3] = " ".join(lines[first_frame + 3].split()[:-1])
    add("wrong_value_count", _text(lines),
        f":{first_frame + 4}: frame 3: expected {num_values} values, got {num_values - 1}")

    lines = list(good)
    lines[motion + 1] = f"Frames: {frames + 4}"
    add("frames_larger_than_data", _text(lines),
        f":{frames_line}: Frames: says {frames + 4} but the file has only {frames} frame lines")

    lines = list(good)
    values = lines[first_frame + 2].split()
    values[10] = "nan"
    lines[first_frame + 2] = " ".join(values)
    add("nan_value", _text(lines), f":{first_frame + 3}: frame 2: NaN or infinite value (value 11)")

    lines = list(good)
    values = lines[first_frame + 5].split()
    values[0] = "-inf"
    lines[first_frame + 5] = "\t".join(values)
    add("inf_value", _text(lines), f":{first_frame + 6}: frame 5: NaN or infinite value (value 1)")

    lines = list(good)
    k = _find(lines, "JOINT LeftLeg") + 2
    lines[k] = "\t\tOFFSET 0 inf 0"
    add("inf_offset", _text(lines), f":{k + 1}: OFFSET contains NaN or infinity")

    lines = list(good)
    first = _find(lines, "JOINT LeftHand")
    k = _find(lines, "JOINT RightHand")
    lines[k] = lines[k].replace("RightHand", "LeftHand")
    add("duplicate_joint_name", _text(lines),
        f":{k + 1}: duplicate joint name 'LeftHand' (first at line {first + 1})")

    lines = list(good)
    k = _find(lines, "JOINT RightFoot")
    lines[k] = lines[k].replace("RightFoot", "mixamorig:LeftFoot")
    add("duplicate_after_namespace", _text(lines),
        f":{k + 1}: duplicate joint name 'mixamorig:LeftFoot' (first at line "
        f"{_find(lines, 'JOINT LeftFoot') + 1} as 'LeftFoot')")

    add("no_motion_section", _text(hierarchy),
        f":{len(hierarchy)}: no MOTION section (expected MOTION after the hierarchy)")

    rng = np.random.default_rng(seed)
    garbage = b"\x89PNG\r\n\x1a\n" + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    nul_line = garbage[: garbage.index(b"\x00")].count(b"\n") + 1
    add("binary_garbage", garbage, f":{nul_line}: binary data (NUL bytes), not a BVH text file")

    data = _text(good)
    k = _find(good, "JOINT LeftArm")
    data = data.replace(b"JOINT LeftArm\n", b"JOINT Left\xe9Arm\n")
    add("non_utf8_name", data, f":{k + 1}: text is not valid UTF-8 (byte 0xe9; joint names must be UTF-8)")

    lines = list(good)
    lines[motion + 1] = f"Frames: {HUGE_FRAMES}"
    add("huge_frame_count", _text(lines),
        f":{frames_line}: Frames: says {HUGE_FRAMES} but the file has only {frames} frame lines")

    if include_deep:
        add("deep_hierarchy", deep_chain_bvh_text(DEEP_LEVELS, "neck").encode(), character=DEEP_CHARACTER, clip=True)

    no_hips = humanoid_bvh_text(frames=frames, seed=seed, root="Pelvis").encode()
    add("no_hips", no_hips, ": policy 'mixamo' removes the root joint 'Pelvis'; the root must match one of "
        "keep_substrings")

    no_arms = humanoid_bvh_text(frames=frames, seed=seed, drop=("LeftShoulder", "RightShoulder")).encode()
    add("no_arms", no_arms, ": cannot find the left arm, right arm of skeleton with root 'Hips'",
        "LeftHand / LeftWrist")

    lines = list(good)
    k = _find(lines, "JOINT LeftLeg") + 3
    lines[k] = lines[k].replace("Xrotation", "Wrotation")
    add("unknown_channel", _text(lines),
        f":{k + 1}: unknown channel 'Wrotation' (expected X/Y/Z position or rotation)")

    lines = list(good)
    k = _find(lines, "JOINT LeftFoot") + 3
    lines[k] = "CHANNELS 3 Zrotation Xrotation"
    add("channels_count_mismatch", _text(lines),
        f":{k + 1}: CHANNELS says 3 but lists 2 names (expected 3 channel names)")

    add("missing_brace_at_eof", _text(hierarchy[:-1]),
        f":{len(hierarchy) - 1}: file ends inside the hierarchy (1 '{{' still open; expected '}}')")

    lines = hierarchy[:-1] + good[motion:]
    add("missing_brace_before_motion", _text(lines),
        f":{motion}: MOTION before the hierarchy closed (1 '{{' still open; expected '}}')")

    lines = list(good)
    k = _find(lines, "JOINT LeftForeArm")
    assert lines[k + 2].strip().startswith("OFFSET")
    del lines[k + 2]
    close = _closing_brace(lines, k + 1)
    add("joint_without_offset", _text(lines),
        f":{close + 1}: joint 'LeftForeArm' (line {k + 1}) has no OFFSET (expected 'OFFSET x y z' before its '}}')")

    lines = list(good)
    k = _find(lines, "JOINT LeftUpLeg") + 2
    lines[k] = "\t\tOFFSET 1e39 -5 0"  # finite in the file, infinite as float32
    add("huge_offset", _text(lines), ": values too large: the clip's positions, features overflow float32 "
        "(largest |OFFSET| 1e+39 at joint 'LeftUpLeg'")

    # A few more a person would meet.
    lines = list(good)
    k = _find(lines, "JOINT RightArm")
    del lines[k + 1]  # its "{"
    add("joint_without_brace", _text(lines), f":{k + 2}: expected '{{' after 'RightArm' (line {k + 1}), got 'OFFSET")

    lines = list(good)
    values = lines[first_frame + 1].split()
    values[4] = "1.0.0"
    lines[first_frame + 1] = " ".join(values)
    add("not_a_number", _text(lines), f":{first_frame + 2}: frame 1: expected {num_values} numbers, value 5 is '1.0.0'")

    lines = list(good)
    lines[motion + 2] = "Frame Time: 0"
    add("zero_frame_time", _text(lines), f":{motion + 3}: Frame Time must be a positive number, got '0'")

    add("not_bvh", b"just some notes\nabout a clip\n", ":1: expected HIERARCHY, got 'just some notes'")
    return cases


def write_bad_inputs(folder: str | os.PathLike, frames: int = 8, seed: int = 7,
                     include_deep: bool = True) -> list[Case]:
    """Write the corpus as ``folder/<character>/<name>.bvh``; returns the cases with
    ``path`` set (resolved, as ingest reports it) and ``expected[0]`` prefixed with it."""
    folder = Path(folder)
    cases = bad_cases(frames, seed, include_deep)
    for case in cases:
        path = folder / case.character / f"{case.name}.bvh"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(case.data)
        case.path = path.resolve()
        if case.expected:
            case.expected[0] = f"{case.path}{case.expected[0]}"
    return cases


def write_good_inputs(folder: str | os.PathLike, count: int = 2, frames: int = 8) -> list[Path]:
    """``count`` good clips of the humanoid as ``folder/Hero/good_<k>.bvh``."""
    return [write_humanoid_bvh(Path(folder) / GOOD_CHARACTER / f"good_{k}.bvh", frames=frames, seed=100 + k).resolve()
            for k in range(count)]
