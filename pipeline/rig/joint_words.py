"""Words of joint names that body-part grouping (pipeline.rig.groups) and body roles (pipeline.rig.roles)
both read: name tokens, the side a name says, and the six group names. (Its own module so that
pipeline.rig.groups can fall back to pipeline.rig.roles without an import cycle.)"""

from __future__ import annotations

import re

from pipeline.names.normalise import split_words
from pipeline.rig.skeleton import strip_namespace

GROUP_NAMES = ("torso", "left_leg", "right_leg", "left_arm", "right_arm", "head")


def name_tokens(name: str) -> list[str]:
    """``mixamorig:LeftForeArm`` -> ["left", "fore", "arm"]; ``L_Clavicle`` -> ["l", "clavicle"].

    :func:`pipeline.names.normalise.split_words` in its ASCII mode (non-ASCII letters separate)."""
    return split_words(strip_namespace(name), ascii_only=True)


def joint_side(name: str) -> str:
    """'left', 'right' or 'centre' from a joint name."""
    raw = strip_namespace(name)
    tokens = name_tokens(raw)
    if not tokens:
        return "centre"
    if tokens[0] in ("left", "l") or tokens[-1] in ("left", "l") or re.match(r"^l[A-Z]", raw):
        return "left"
    if tokens[0] in ("right", "r") or tokens[-1] in ("right", "r") or re.match(r"^r[A-Z]", raw):
        return "right"
    return "centre"
