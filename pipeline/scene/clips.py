"""FBX and glTF/GLB files in ``ingest``: each action of the file's armature as a BVH-like clip.

:func:`scene_clips` reads a file through Blender (:func:`pipeline.scene.read.read_scene`) and hands
``process_file`` what a BVH file would give it: per clip the skeleton and its channel values (F, C)
in the skeleton's own channel layout (:func:`pipeline.bvh.read.motion_to_channels`, float64, no text in
between), so everything after reading is the BVH path. Clip names: the file name (without its
suffix) for a file with one action, ``<file name>@<action>`` for each action of a file with
several; a file with an armature and no animation is its character's rest file, one clip of one
frame, the rest (bind) pose, named by the file. The rate is the file's (FBX: its time mode; glTF:
its key times).
"""

from __future__ import annotations

from pipeline.scene.read import read_scene
from pipeline.bvh.write import motion_to_channels
from pipeline.store.discover import FileTask
from pipeline.rig.skeleton import rest_motion


def action_clip_names(stem: str, actions: list[str]) -> list[str]:
    """Clip names for a file's actions: the file's stem for one, ``stem@action`` for several."""
    if len(actions) == 1:
        return [stem]
    return [f"{stem}@{action}" for action in actions]


def scene_clips(task: FileTask) -> list[tuple]:
    """(clip name, skeleton, channel values (F, C), frame time, None) per action of ``task``'s file."""
    scene = read_scene(task.file)
    skeleton = scene.skeleton
    if scene.is_rest_file:
        motions = [rest_motion(skeleton, 1, 1.0 / scene.info["fps"])]
        names = [task.clip]
    else:
        motions = [m for _, m in scene.clips]
        names = action_clip_names(task.clip, [n for n, _ in scene.clips])
    return [(name, skeleton, motion_to_channels(skeleton, motion), motion.frame_time, None)
            for name, motion in zip(names, motions)]
