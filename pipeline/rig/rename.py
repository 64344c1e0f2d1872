"""Renaming a rig's joints into another convention (names only: the motion is indexed by joint).

Built-in tables map Mixamo names to the UE4/UE5 Mannequin (``ue5``) and to Blender Rigify
deform bones (``rigify``); a JSON file can give any other mapping.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.rig.skeleton import Skeleton, strip_namespace


class ReposeError(ValueError):
    """Rest rotations or a name mapping that cannot be applied to a skeleton."""



def joint_index(skeleton: Skeleton, key) -> int | None:
    """Index of the joint ``key`` names (raw name, namespace-stripped name or index), else None."""
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        return int(key) if 0 <= key < skeleton.num_joints else None
    if not isinstance(key, str):
        return None
    if key in skeleton.names:
        return skeleton.names.index(key)
    stripped = skeleton.stripped_names
    key = strip_namespace(key)
    return stripped.index(key) if key in stripped else None


# ---------------------------------------------------------------------------------------------
# Renaming

def _sides(left: dict[str, str]) -> dict[str, str]:
    """A left-side table plus its right side (Left -> Right, _l -> _r, .L -> .R)."""
    out = dict(left)
    for key, value in left.items():
        if key.startswith("Left"):
            out["Right" + key[4:]] = re.sub(r"_l(?=$|_)", "_r", value).replace(".L", ".R")
    return out


_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")

#: Mixamo -> UE4/UE5 Mannequin names (the UE4 spine of three joints).
UE5_NAMES: dict[str, str] = _sides({
    "Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_03", "Neck": "neck_01",
    "Head": "head",
    "LeftShoulder": "clavicle_l", "LeftArm": "upperarm_l", "LeftForeArm": "lowerarm_l", "LeftHand": "hand_l",
    "LeftUpLeg": "thigh_l", "LeftLeg": "calf_l", "LeftFoot": "foot_l", "LeftToeBase": "ball_l",
    **{f"LeftHand{f}{k}": f"{f.lower()}_0{k}_l" for f in _FINGERS for k in (1, 2, 3)},
})

#: Mixamo -> Blender Rigify deform bones (DEF-spine .. DEF-spine.006 from the pelvis to the head).
RIGIFY_NAMES: dict[str, str] = _sides({
    "Hips": "DEF-spine", "Spine": "DEF-spine.001", "Spine1": "DEF-spine.002", "Spine2": "DEF-spine.003",
    "Neck": "DEF-spine.004", "Head": "DEF-spine.006",
    "LeftShoulder": "DEF-shoulder.L", "LeftArm": "DEF-upper_arm.L", "LeftForeArm": "DEF-forearm.L",
    "LeftHand": "DEF-hand.L", "LeftUpLeg": "DEF-thigh.L", "LeftLeg": "DEF-shin.L", "LeftFoot": "DEF-foot.L",
    "LeftToeBase": "DEF-toe.L",
    **{f"LeftHand{f}{k}": f"DEF-{'thumb' if f == 'Thumb' else 'f_' + f.lower()}.0{k}.L"
       for f in _FINGERS for k in (1, 2, 3)},
})

RENAME_TABLES: dict[str, dict[str, str]] = {"ue5": UE5_NAMES, "rigify": RIGIFY_NAMES}


def _check_new_name(name, key) -> str:
    if not isinstance(name, str):
        raise ReposeError(f"new name for {key!r} must be a string, got {name!r}")
    if not name.strip() or name != name.strip() or any(c in name for c in "{}\r\n\t\v\f") \
            or not strip_namespace(name):
        raise ReposeError(f"new name {name!r} for {key!r} cannot be a BVH joint name "
                          "(empty, surrounding spaces, a tab or line break, a brace, or only a namespace)")
    return name


def rename_joints(skeleton: Skeleton, mapping: Mapping[str, str], strict: bool = True) -> Skeleton:
    """A copy of ``skeleton`` with joints renamed by ``mapping`` (old -> new name).

    Keys are raw or namespace-stripped names (``mixamorig:LeftArm`` or ``LeftArm``); the new
    name replaces the whole raw name (namespace included). Unmapped joints keep their names;
    offsets, parents, channels and End Sites are unchanged, so a motion fits both. With
    ``strict`` a key that names no joint is an error; otherwise such keys are ignored (the
    built-in tables list joints not every rig has), but a mapping that matches no joint at all
    is still one. Raises :class:`ReposeError` when two joints would end up with the same
    namespace-stripped name (what :func:`pipeline.bvh.read.read_bvh` calls duplicates)."""
    names = list(skeleton.names)
    renamed: dict[int, str] = {}
    unknown = []
    for key, new_name in mapping.items():
        j = joint_index(skeleton, key) if isinstance(key, str) else None
        if j is None:
            unknown.append(key)
            continue
        if j in renamed:
            raise ReposeError(f"joint {skeleton.names[j]!r} is renamed twice by the mapping")
        renamed[j] = _check_new_name(new_name, key)
    if strict and unknown:
        raise ReposeError(f"mapping names {len(unknown)} unknown joint(s): {', '.join(map(repr, unknown[:5]))}"
                          + (" ..." if len(unknown) > 5 else "")
                          + f" (the skeleton's joints: {', '.join(skeleton.stripped_names[:8])}, ...)")
    if mapping and not renamed:
        raise ReposeError(f"the mapping renames no joint of skeleton with root {skeleton.names[0]!r} "
                          f"(it knows {', '.join(list(map(str, mapping))[:4])}, ...)")
    for j, new_name in renamed.items():
        names[j] = new_name
    first: dict[str, int] = {}
    for j, name in enumerate(names):
        key = strip_namespace(name)
        if key in first:
            k = first[key]
            raise ReposeError(f"renaming gives two joints the name {key!r}: {skeleton.names[k]!r} "
                              f"{'-> ' + repr(names[k]) if k in renamed else '(unmapped)'} and "
                              f"{skeleton.names[j]!r} {'-> ' + repr(names[j]) if j in renamed else '(unmapped)'}")
        first[key] = j
    out = skeleton.copy()
    out.names = names
    return out


#: The Mixamo joints a rig must have for a built-in table to apply (a CMU rig's LeftShoulder is
#: an upper arm, not the clavicle the tables take it for).
MIXAMO_BODY = ("Hips", "Spine", "Neck", "Head") + tuple(
    f"{side}{part}" for side in ("Left", "Right") for part in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot"))


@dataclass(frozen=True)
class RenameSpec:
    """A name mapping and how to apply it: ``strict`` (every key must name a joint) or, for the
    built-in tables, ``required`` joints that must exist (the rest of the table is optional)."""

    mapping: dict[str, str]
    strict: bool
    required: tuple[str, ...] = ()
    label: str = ""

    def apply(self, skeleton: Skeleton) -> Skeleton:
        """:func:`rename_joints` with this spec; raises :class:`ReposeError`."""
        missing = [name for name in self.required if joint_index(skeleton, name) is None]
        if missing:
            raise ReposeError(f"the {self.label} table renames Mixamo rigs, and this skeleton has no "
                              f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''} (for a rig in "
                              "another convention give a JSON file of old -> new names)")
        return rename_joints(skeleton, self.mapping, strict=self.strict)


def load_rename_mapping(spec: str | os.PathLike) -> RenameSpec:
    """The :class:`RenameSpec` for ``spec``: ``ue5`` or ``rigify`` (a built-in Mixamo table: the
    rig must have the :data:`MIXAMO_BODY` joints, other entries are optional) or a JSON file
    holding one object of old -> new names (strict: every old name must be a joint). Raises
    :class:`ReposeError` naming the file."""
    if isinstance(spec, str) and spec in RENAME_TABLES:
        return RenameSpec(dict(RENAME_TABLES[spec]), strict=False, required=MIXAMO_BODY, label=spec)
    path = Path(spec)
    if not path.is_file():
        raise ReposeError(f"{path}: no such rename mapping (expected {' or '.join(RENAME_TABLES)}, or a JSON "
                          "file of {\"OldName\": \"new_name\", ...})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ReposeError(f"{path}: cannot read the rename mapping: {error}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ReposeError(f"{path}: a rename mapping must be one JSON object of joint name -> new name (strings)")
    if not data:
        raise ReposeError(f"{path}: the rename mapping is empty")
    return RenameSpec(data, strict=True, label=str(path))


