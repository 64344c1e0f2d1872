"""`palum-batch repose`: a BVH file rewritten onto another rest pose and/or naming convention."""

from __future__ import annotations

import click


@click.command("repose")
@click.argument("source", metavar="IN.bvh", type=click.Path(dir_okay=False))
@click.argument("out", metavar="OUT.bvh", type=click.Path(dir_okay=False))
@click.option("--a-pose", "a_pose", type=click.FloatRange(-180, 180), default=None, metavar="DEGREES",
              help="Lower both upper arms by DEGREES about the body's forward axis (45: T-pose -> A-pose; "
                   "negative raises them).")
@click.option("--rename", default=None, metavar="ue5|rigify|FILE.json",
              help="Rename the joints: Mixamo -> UE4/UE5 Mannequin (ue5), Mixamo -> Blender Rigify DEF- bones "
                   "(rigify), or a JSON object of old -> new names (every old name must exist).")
@click.option("--world-rotate", "world_rotate", multiple=True, metavar="AXIS:DEGREES",
              help="Turn the rig's whole world (rest pose, motion, every position) about AXIS (X, Y, Z, -Z, or "
                   "x,y,z) by DEGREES, after the re-pose; repeat to compose in order. X:90 makes a Y-up rig "
                   "Z-up, Y:90 makes a rig that faces +Z face +X. Global positions become the rotation of what "
                   "they were, so the original clip stays exact ground truth.")
@click.option("--rest", type=click.Choice(["none"]), default=None,
              help="none: the MotionBuilder / Vicon layout (a floor root joint_Root above the hips, 6 channels on "
                   "every joint, every bone along its parent's X axis at rest, -X on the right side, a random "
                   "twist per joint): a rest pose that is no pose, the pose only in the frames.")
@click.option("--floor-root", "floor", type=click.Choice(["still", "moving", "none"]), default="still",
              show_default=True, help="With --rest none: the floor root stands still (the hips carry the path), "
                                      "carries the path on the floor, or is left out.")
@click.option("--twist-seed", type=int, default=0, show_default=True,
              help="With --rest none: the seed of the per-joint twists.")
def repose_command(source, out, a_pose, rename, world_rotate, rest, floor, twist_seed):
    """Rewrite IN.bvh onto another rest pose and/or into another joint-naming convention, keeping every global position.

    The rest offsets are rotated and the local rotations conjugated, so every joint and
    End Site is where it was in every frame (to the 6 written decimals); each joint keeps
    its channel layout and Euler order (degrees). Renaming changes names only; joints a
    table does not list keep theirs. The re-pose runs before the renaming, and the file
    written is read back to report the largest change of any global position.
    The math: pipeline/rig/repose.py.

    \b
    Examples:
      palum-batch repose Aj/Walk.bvh Aj_A/Walk.bvh --a-pose 45
      palum-batch repose Aj/Walk.bvh Aj_ue5/Walk.bvh --rename ue5 --a-pose 30
      palum-batch repose Aj/Walk.bvh Aj_zup/Walk.bvh --world-rotate X:90
      palum-batch repose Aj/Walk.bvh Aj_mb/Walk.bvh --rest none --floor-root moving
    """
    from pipeline.bvh.read import BvhError
    from pipeline.rig.rename import ReposeError
    from pipeline.rig.repose_file import repose_bvh_file

    if a_pose is None and rename is None and not world_rotate and rest is None:
        raise click.UsageError("nothing to do: give --a-pose DEGREES, --rename ue5|rigify|FILE.json, "
                               "--world-rotate AXIS:DEGREES and/or --rest none")
    try:
        summary = repose_bvh_file(source, out, a_pose=a_pose, rename=rename, world_rotate=world_rotate, rest=rest,
                                  floor=floor, twist_seed=twist_seed)
    except (BvhError, ReposeError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or source}: {error.strerror or error}") from None
    lines = [f"{out}: {summary['joints']} joints, {summary['frames']} frames from {source}"]
    if summary["rest_rotations"]:
        before, after = summary["arm_elevation_before"], summary["arm_elevation_after"]
        lines.append(f"  rest pose: {', '.join(summary['rest_rotations'])} turned {a_pose:g} deg; arm elevation "
                     f"{before[0]:.1f} / {before[1]:.1f} -> {after[0]:.1f} / {after[1]:.1f} deg (left / right)")
    if rest is not None:
        lines.append(f"  rest pose: none (MotionBuilder layout: floor root {floor}, 6 channels a joint, bones along "
                     f"their parents' X axes, twists from seed {twist_seed})")
    if world_rotate:
        lines.append(f"  world turned by {' then '.join(world_rotate)}")
    if rename is not None:
        lines.append(f"  renamed {len(summary['renamed'])} of {summary['joints']} joints ({rename})")
    change, extent = summary["max_position_change"], summary["extent"]
    lines.append(f"  largest change of a global position{' (from its rotation)' if world_rotate else ''} after "
                 f"reading {out} back: {change:.2g} "
                 f"({change / extent if extent else 0:.1e} of the rest extent {extent:.4g})")
    click.echo("\n".join(lines))
