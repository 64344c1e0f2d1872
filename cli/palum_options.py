"""Options of the palum method's output that `retarget` and `evaluate` share."""

from __future__ import annotations

import click


def palum_output_options(command):
    """``--foot-lock/--no-foot-lock``, ``--t-pose/--no-t-pose`` and ``--role-names/--raw-names``
    (all on by default)."""
    command = click.option(
        "--role-names/--raw-names", default=True, show_default=True,
        help="palum only: the name encoder reads each body-role joint under its Mixamo name (UE5 thigh_l, "
             "Rigify DEF-thigh.L and CMU LeftHip read as LeftUpLeg; pipeline/rig/roles.py). Mixamo rigs' names are "
             "unchanged either way.")(command)
    command = click.option(
        "--t-pose/--no-t-pose", default=True, show_default=True,
        help="palum only: a rig resting away from a T-pose (an A-pose, CMU's hanging arms) is re-posed exactly "
             "onto one for the model, and the output put back on the target's own rest pose. Mixamo rigs are "
             "untouched either way.")(command)
    return click.option(
        "--foot-lock/--no-foot-lock", default=True, show_default=True,
        help="palum only: hold the target's feet still on the frames where the source's feet are planted "
             "(two-bone IK on the legs; the root is not moved). The copy baseline is never locked.")(command)
