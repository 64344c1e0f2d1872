"""``palum-batch repose`` on files: a BVH file rewritten onto another rest pose, naming convention,
rest layout and/or world, and read back to measure that every global position was kept.

The math lives in :mod:`pipeline.rig.repose` (rest poses, world rotations), :mod:`pipeline.rig.rename`
(names) and :mod:`pipeline.rig.no_pose` (the MotionBuilder layout); this module only chains them on one
file.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.rig.rename import ReposeError, load_rename_mapping
from pipeline.rig.repose import a_pose_rotations, positions_with_end_sites, limb_elevation, parse_world_rotation, repose, rest_extent, \
    rotate_world


def repose_bvh_file(source: str | os.PathLike, out: str | os.PathLike, a_pose: float | None = None,
                    rename: str | os.PathLike | None = None, decimals: int = 6,
                    world_rotate: Sequence[str] = (), rest: str | None = None, floor: str = "still",
                    twist_seed: int | None = 0) -> dict:
    """Read the BVH ``source``, lower its arms by ``a_pose`` degrees (:func:`a_pose_rotations`),
    rename its joints by ``rename`` (``ue5``, ``rigify`` or a JSON file, :func:`load_rename_mapping`),
    with ``rest="none"`` rewrite it into the MotionBuilder layout (:func:`pipeline.rig.no_pose.no_pose_layout`:
    a ``floor`` root "still" or "moving", 6 channels a joint, bones along their parents' X axes, a
    random twist per joint from ``twist_seed``), turn its world by each ``world_rotate`` spec in turn
    (:func:`parse_world_rotation`, :func:`rotate_world`; after the re-pose), write ``out`` and read it back to measure how far any
    joint or End Site moved from where it was (times the world rotation).

    Returns a summary: joints, frames, ``rest_rotations`` (joint -> degrees), arm elevations
    before and after, ``renamed`` (old -> new), ``max_position_change`` (BVH units, over all
    frames, joints and End Sites, after the write / read round trip) and ``extent`` (BVH units,
    :func:`rest_extent`). Raises :class:`pipeline.bvh.read.BvhError` or :class:`ReposeError` whose
    message starts with the file it is about."""
    from pipeline.bvh.read import parse_bvh_text, read_bvh
    from pipeline.bvh.write import write_bvh

    source = str(source)
    folder = Path(out).resolve().parent
    try:
        folder.mkdir(parents=True, exist_ok=True)  # as every other command makes its output's folder
    except OSError as error:
        raise ReposeError(f"{out}: cannot write there: the folder {folder} cannot be made "
                          f"({error.strerror or error})") from None
    renaming = load_rename_mapping(rename) if rename is not None else None
    world = np.eye(3)
    for spec in world_rotate:
        world = parse_world_rotation(spec) @ world
    skeleton, motion = read_bvh(source)
    new_skeleton, new_motion = skeleton, motion
    summary: dict = {"source": source, "out": str(out), "joints": skeleton.num_joints, "frames": motion.num_frames,
                     "rest_rotations": {}, "renamed": {}}
    if a_pose is not None:
        try:
            rest_rotations = a_pose_rotations(skeleton, a_pose)
        except ReposeError as error:
            raise ReposeError(f"{source}: cannot lower the arms: {error}") from None
        summary["arm_elevation_before"] = [limb_elevation(skeleton, s) for s in ("left_arm", "right_arm")]
        new_skeleton, new_motion = repose(skeleton, motion, rest_rotations)
        summary["arm_elevation_after"] = [limb_elevation(new_skeleton, s) for s in ("left_arm", "right_arm")]
        summary["rest_rotations"] = {name: float(np.rad2deg(np.arccos(np.clip((np.trace(m) - 1) / 2, -1, 1))))
                                     for name, m in rest_rotations.items()}
    if rest is not None:
        from pipeline.rig.no_pose import no_pose_layout

        if rest != "none":
            raise ReposeError(f"rest must be 'none' (the MotionBuilder layout), got {rest!r}")
        try:
            new_skeleton, new_motion = no_pose_layout(new_skeleton, new_motion, floor, twist_seed)
        except ValueError as error:
            raise ReposeError(f"{source}: cannot write the no-pose layout: {error}") from None
        summary["rest"] = {"layout": "none", "floor_root": floor, "twist_seed": twist_seed}
    if world_rotate:
        new_skeleton, new_motion = rotate_world(new_skeleton, new_motion, world)
        summary["world_rotation"] = world.tolist()
    if renaming is not None:
        try:
            renamed = renaming.apply(new_skeleton)
        except ReposeError as error:
            where = f"{source} (mapping {rename})" if renaming.strict else source
            raise ReposeError(f"{where}: {error}") from None
        summary["renamed"] = {old: new for old, new in zip(new_skeleton.names, renamed.names) if old != new}
        new_skeleton = renamed
    write_bvh(out, new_skeleton, new_motion, decimals)
    check_skeleton, check_motion = parse_bvh_text(Path(out).read_text(encoding="utf-8"), str(out))
    written = positions_with_end_sites(check_skeleton, check_motion)
    if rest is not None and floor != "none":
        written = written[:, 1:]  # the floor joint added above the root is no joint of the original
    summary["max_position_change"] = float(np.abs(written - positions_with_end_sites(skeleton, motion) @ world.T).max())
    summary["extent"] = rest_extent(skeleton)
    return summary
