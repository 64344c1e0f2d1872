"""`palum-batch rig`: what the ``auto`` joint policy finds in one BVH rig."""

from __future__ import annotations

import json

import click


@click.command("rig")
@click.argument("path", metavar="FILE.bvh", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as one JSON object.")
def rig_command(path, as_json):
    """Show every joint's body role and group in FILE.bvh, what the auto policy drops and why, and the heights.

    Roles (hips, spine, neck, head; per side clavicle, upper arm, forearm, hand, thigh,
    shin, foot, toe) are found from names, the hierarchy and the rest pose, for Mixamo,
    UE4/UE5, Rigify DEF-, CMU, 3ds Max Biped, Daz Genesis and SMPL names
    (pipeline/rig/roles.py). Heights are in the file's units: SAN's height and the
    root's rest height above the lowest joint along the rig's up axis, of the rig the auto
    policy keeps. The world line gives the up and forward axes found from the body (pelvis to
    spine top; right to left hip and shoulder), read from the rest pose when it stands, else
    from the frames (a rest pose that is no pose, as MotionBuilder exports write).
    A rig whose roles cannot all be found (no clavicles, no toes, one spine joint) is shown
    as a --to target reads it: kept and grouped by names (the mixamo policy, else cmu),
    with the missing roles as a note; only a rig neither reads is an error (exit 1), and
    needs a joint policy file (ingest --policy FILE.toml).

    \b
    Examples:
      palum-batch rig Aj/Walk.bvh
      palum-batch rig rigs/mannequin.bvh --json
    """
    from pipeline.bvh.read import BvhError, read_bvh
    from pipeline.rig.groups import GroupingError
    from pipeline.rig.policy import PolicyError
    from pipeline.rig.report import describe_rig, describe_rig_by_names
    from pipeline.rig.roles import RoleError

    try:
        skeleton, motion = read_bvh(path)
        try:
            report = describe_rig(skeleton, motion)
        except RoleError as role_error:  # what a --to target falls back on: a policy by names
            try:
                report = describe_rig_by_names(skeleton, motion, str(role_error))
            except (PolicyError, GroupingError, ValueError):
                raise role_error from None
    except (BvhError, RoleError) as error:
        message = str(error)
        raise click.ClickException(message if message.startswith(str(path)) else f"{path}: {message}") from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or path}: {error.strerror or error}") from None
    report = {"file": str(path), **report}
    if as_json:
        click.echo(json.dumps(report, indent=1))
        return
    click.echo(f"{path}: {report['joints']} joints, root {report['root']!r}; the {report['policy']} policy keeps "
               f"{report['kept']}")
    width = max(len(j["name"]) for j in report["joint_table"])
    for joint in report["joint_table"]:
        if joint["kept"]:
            unnamed = "(between roles)" if report["policy"] == "auto" else "(by name)"
            what = f"{joint['role'] or unnamed:<16} {', '.join(joint['groups'])}"
        else:
            what = f"{'dropped':<16} {joint['dropped']}"
        click.echo(f"  {joint['name']:<{width}}  {what}")
    click.echo(f"SAN height {report['san_height']:.4g}; root rest height "
               + (f"{report['root_rest_height']:.4g}" if report["root_rest_height"] is not None
                  else f"unknown ({report['height_error']})"))
    for note in report["notes"]:
        click.echo(f"note: {note}")
    world = report["world"]
    if "error" in world:
        click.echo(f"world: cannot be told ({world['error']})")
    else:
        click.echo(f"world: up {world['up']}, forward {world['forward']} (from the {world['from']}; rest pose: "
                   f"{world['rest']}; left and right from the {world['sides']})"
                   + ("" if world["axis_aligned"] else "; no coordinate axis is near, so the body's own axes are used"))
    grouping = report["name_grouping"]
    if not grouping["ok"]:
        click.echo(f"note: names alone do not give the body-part groups ({grouping['error']}); ingest and "
                   "retarget take them from the roles, as listed")
    elif not grouping["agrees"]:
        click.echo("note: grouping by names (what ingest and retarget use) finds other groups than the roles "
                   "list here")
