"""FBX and glTF/GLB through Blender itself (``bpy``, the optional ``blender`` extra).

Blender's own importers and exporters read and write the files; this module only moves
armatures and actions between them and the project's BVH-like :class:`~pipeline.rig.skeleton.Skeleton`
and :class:`~pipeline.rig.skeleton.Motion` (the conversion is numpy, :mod:`pipeline.rig.armature`).
``bpy`` is imported inside the functions, never at module level, so the core install and
``palum-batch --help`` never load it; without it :func:`require_bpy` says how to add it.

Coordinates are armature space, as Blender's BVH exporter writes them: bone heads and the bones'
posed frames relative to the armature object, so a rig keeps the numbers of the file it came from
(an FBX armature node's units and axes, e.g. Mixamo's centimetres, Y up: the importer puts its
unit scale and axis conversion on the armature object, not into the bones; glTF's metres in
Blender's Z-up axes). The world convention of the body is read from it afterwards
(pipeline/rig/world.py). An animated armature object's motion, relative to its unanimated transform, is
composed into the root.

Blender's state is global: every read and write starts from empty factory settings.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.rig.armature import depth_first, motion_from_pose, skeleton_from_rest
from pipeline.rig.skeleton import Motion, Skeleton

SUFFIXES = (".fbx", ".glb", ".gltf")
INSTALL_HINT = ("reading and writing FBX and glTF needs Blender's Python module, best in its own environment "
                "(bpy 5.0.1 pins numpy < 2): python3.11 -m venv .venv-blender && .venv-blender/bin/pip install -e "
                "\".[test,blender]\" (about 370 MB; README, FBX and glTF)")


class BlenderMissing(RuntimeError):
    """bpy is not installed."""


class SceneError(ValueError):
    """An FBX or glTF file that cannot be used (unreadable, no armature, several armatures ...)."""


def is_scene_file(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() in SUFFIXES


@contextlib.contextmanager
def quiet():
    """Blender's importers, exporters and start-up print to stdout and stderr (also from C): send
    file descriptors 1 and 2 to /dev/null meanwhile. Errors still come back as exceptions."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    streams = sys.stdout, sys.stderr
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        with open(os.devnull, "w") as sink:  # Python's own prints, also where sys.stdout is not fd 1
            sys.stdout = sys.stderr = sink
            try:
                yield
            finally:
                sys.stdout, sys.stderr = streams
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [null]:
            os.close(fd)


def require_bpy():
    """The ``bpy`` module, or :class:`BlenderMissing` saying how to install it."""
    try:
        with quiet():
            import bpy  # noqa: PLC0415  (optional, heavy: imported where an FBX or glTF file is met)
    except ImportError as error:
        if error.name != "_bpy" or not _drop_blender_script_paths():
            raise BlenderMissing(INSTALL_HINT) from None
        try:
            with quiet():
                import bpy  # noqa: PLC0415
        except ImportError:
            raise BlenderMissing(INSTALL_HINT) from None
    return bpy


def _drop_blender_script_paths() -> bool:
    """Take Blender's own scripts folders off ``sys.path``; True when there were any.

    Blender puts them there as it starts, and one holds a pure-Python ``bpy`` package that only
    works inside a running Blender. A process spawned by one that had loaded bpy (a Dask worker,
    any multiprocessing child: they start with the parent's ``sys.path``) finds that package
    before the ``bpy`` extension module and fails on ``import _bpy``; without those folders it
    imports the real one, which puts them back."""
    scripts = {Path(p).parent for p in sys.path if p and os.path.isfile(os.path.join(p, "bpy", "__init__.py"))}
    if not scripts:
        return False
    sys.path[:] = [p for p in sys.path if not any(Path(p) == root or root in Path(p).parents for root in scripts)]
    for name in [n for n in sys.modules if n == "bpy" or n.startswith("bpy.")]:
        del sys.modules[name]
    return True


def _reset(bpy) -> None:
    with quiet():
        bpy.ops.wm.read_factory_settings(use_empty=True)


@dataclass
class SceneRead:
    """An armature read from a file: the BVH-like skeleton (joints in pre-order), the bones' rest
    ``matrix_local`` (J, 4, 4), one (name, motion) per action, and what was read from the file."""
    skeleton: Skeleton
    rest: np.ndarray
    clips: list[tuple[str, Motion]]
    info: dict = field(default_factory=dict)

    @property
    def is_rest_file(self) -> bool:
        """A file with an armature and no animation: a character's rest (bind) pose."""
        return not self.clips


# ---------------------------------------------------------------- glTF frame rate

def gltf_frame_rate(path: str | os.PathLike) -> float | None:
    """The key rate of a glTF/GLB file's animations (glTF stores times in seconds, no rate): the
    largest ``(keys - 1) / (last - first)`` of its samplers' input accessors; None without animation."""
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise SceneError(f"{path}: truncated GLB file ({len(data)} bytes)")
        length, kind = struct.unpack_from("<I4s", data, 12)
        if kind != b"JSON" or 20 + length > len(data):
            raise SceneError(f"{path}: truncated or malformed GLB file (no complete JSON chunk)")
        text = data[20:20 + length]
    else:
        text = data
    try:
        doc = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise SceneError(f"{path}: not a glTF file ({error})") from None
    accessors = doc.get("accessors", [])
    best = None
    for animation in doc.get("animations", []):
        for sampler in animation.get("samplers", []):
            try:
                acc = accessors[sampler["input"]]
                count, low, high = acc["count"], acc["min"][0], acc["max"][0]
            except (KeyError, IndexError, TypeError):
                continue
            if count > 1 and high > low:
                rate = (count - 1) / (high - low)
                best = rate if best is None else max(best, rate)
    return best


# ---------------------------------------------------------------- reading

def _import(bpy, path: str) -> None:
    suffix = Path(path).suffix.lower()
    if not os.path.isfile(path):
        raise SceneError(f"{path}: cannot read: no such file")
    if os.path.getsize(path) == 0:
        raise SceneError(f"{path}: empty file")
    try:
        if suffix == ".fbx":
            with quiet():
                result = bpy.ops.import_scene.fbx(filepath=path)
        else:
            rate = gltf_frame_rate(path)
            if rate is not None:  # the importer places keys at time * the scene's rate
                bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = max(1, round(rate)), 1.0
            with quiet():  # glTF has no bone tails: TEMPERANCE gives a leaf its parent's length, where
                # the default heuristic's came back 100x in an exported cm rig (its End Sites, so its height)
                result = bpy.ops.import_scene.gltf(filepath=path, bone_heuristic="TEMPERANCE")
    except RuntimeError as error:
        message = str(error).strip().removeprefix("Error:").strip()
        raise SceneError(f"{path}: Blender cannot import it ({message.splitlines()[0] if message else 'no reason'})") \
            from None
    if "FINISHED" not in result:
        raise SceneError(f"{path}: Blender cannot import it (the importer returned {sorted(result)})")


def _armature(bpy, path: str):
    armatures = sorted((o for o in bpy.context.scene.objects if o.type == "ARMATURE"), key=lambda o: o.name)
    if not armatures:
        raise SceneError(f"{path}: no armature (a skeleton to animate) in the file")
    if len(armatures) > 1:
        names = ", ".join(f"{o.name!r} ({len(o.data.bones)} bones)" for o in armatures)
        raise SceneError(f"{path}: {len(armatures)} armatures ({names}); give a file with one character's armature")
    return armatures[0]


def _matrices(flat: np.ndarray, count: int) -> np.ndarray:
    """Blender's flattened (column-major) 4x4 matrices -> (count, 4, 4) float64, column vectors."""
    return np.swapaxes(np.asarray(flat, dtype=np.float64).reshape(count, 4, 4), -1, -2)


def _bones(obj, path: str):
    """(names, parents, pose-bone indices) of an armature's bones in pre-order."""
    bones = list(obj.data.bones)
    if not bones:
        raise SceneError(f"{path}: armature {obj.name!r} has no bones")
    index = {b.name: k for k, b in enumerate(bones)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    roots = [b.name for b, p in zip(bones, parents) if p < 0]
    if len(roots) > 1:
        raise SceneError(f"{path}: armature {obj.name!r} has {len(roots)} root bones ({', '.join(roots[:6])}); "
                         "a skeleton needs one")
    order = depth_first(parents)
    new = {b: k for k, b in enumerate(order)}
    return [bones[b].name for b in order], [new[parents[b]] if parents[b] >= 0 else -1 for b in order], order


def _actions_of(bpy, obj) -> list:
    """The actions that animate this armature: ones with a slot for objects whose channels key its
    pose bones or its own transform."""
    out = []
    for action in sorted(bpy.data.actions, key=lambda a: a.name):
        slots = [s for s in action.slots if s.target_id_type == "OBJECT"]
        for slot in slots:
            paths = [fc.data_path for layer in action.layers for strip in layer.strips
                     for bag in [strip.channelbag(slot)] if bag is not None for fc in bag.fcurves]
            if any(p.startswith("pose.bones[") or p in ("location", "rotation_quaternion", "rotation_euler",
                                                      "rotation_axis_angle", "scale") for p in paths):
                out.append((action, slot))
                break
    return out


def _action_name(name: str, armature: str) -> str:
    """An action's name without the ``<armature>|`` prefixes Blender's FBX importer (and exporter) add
    to a take's name (``Armature|mixamo.com`` -> ``mixamo.com``)."""
    while name.startswith(f"{armature}|") and len(name) > len(armature) + 1:
        name = name[len(armature) + 1:]
    return name


def _without_mesh_evaluation(bpy):
    """Switch off mesh modifiers (skinning) while sampling bones: the depsgraph need not deform meshes."""
    for obj in bpy.context.scene.objects:
        for modifier in getattr(obj, "modifiers", []):
            modifier.show_viewport = False


def read_scene(path: str | os.PathLike) -> SceneRead:
    """Read the one armature of an FBX / GLB / glTF file and each of its actions as a motion, every
    frame of the action's range at the file's frame rate. :class:`SceneError` for a file that cannot
    be used; :class:`BlenderMissing` without bpy."""
    bpy = require_bpy()
    path = str(path)
    _reset(bpy)
    _import(bpy, path)
    obj = _armature(bpy, path)
    names, parents, order = _bones(obj, path)
    count = len(order)
    flat = np.zeros(count * 16, dtype=np.float32)
    obj.data.bones.foreach_get("matrix_local", flat)
    rest = _matrices(flat, count)[order]
    tails = np.array([obj.data.bones[b].tail_local for b in order], dtype=np.float64)
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    _without_mesh_evaluation(bpy)
    actions = _actions_of(bpy, obj)
    data = obj.animation_data or obj.animation_data_create()
    for track in data.nla_tracks:  # only the assigned action plays
        track.mute = True
    data.action = None
    scene.frame_set(scene.frame_start)
    reference = np.linalg.inv(np.array(obj.matrix_world, dtype=np.float64))  # the unanimated object
    sampled = []
    for action, slot in actions:
        data.action = action
        data.action_slot = slot
        start, end = (int(round(v)) for v in action.frame_range)
        poses = np.empty((end - start + 1, count, 4, 4))
        for k, frame in enumerate(range(start, end + 1)):
            scene.frame_set(frame)
            obj.pose.bones.foreach_get("matrix", flat)
            relative = reference @ np.array(obj.matrix_world, dtype=np.float64)
            poses[k] = relative @ _matrices(flat, count)[order]
        sampled.append((_action_name(action.name, obj.name), poses))
    base = skeleton_from_rest(names, parents, rest, tails)
    moving = np.zeros(count, dtype=bool)
    motions = []
    for name, poses in sampled:
        motion, moves = motion_from_pose(base, rest, poses, 1.0 / fps)
        motions.append((name, motion))
        moving |= moves
    skeleton = skeleton_from_rest(names, parents, rest, tails, moving) if moving.any() else base
    info = {"format": "fbx" if path.lower().endswith(".fbx") else "gltf", "armature": obj.name,
            "bones": count, "fps": fps, "actions": [n for n, _ in motions],
            "object_scale": [float(v) for v in obj.matrix_world.to_scale()]}
    return SceneRead(skeleton, rest, motions, info)


def read_scene_heads(path: str | os.PathLike) -> tuple[list[str], dict[str, np.ndarray]]:
    """Blender's own posed bone heads of a file's one armature, per action, every frame: (bone names,
    action name -> (F, J, 3) armature-space ``pose_bone.head``). The independent check of a write."""
    bpy = require_bpy()
    path = str(path)
    _reset(bpy)
    _import(bpy, path)
    obj = _armature(bpy, path)
    names = [b.name for b in obj.pose.bones]
    scene = bpy.context.scene
    _without_mesh_evaluation(bpy)
    data = obj.animation_data or obj.animation_data_create()
    for track in data.nla_tracks:
        track.mute = True
    out = {}
    for action, slot in _actions_of(bpy, obj):
        data.action, data.action_slot = action, slot
        start, end = (int(round(v)) for v in action.frame_range)
        heads = []
        for frame in range(start, end + 1):
            scene.frame_set(frame)
            heads.append([tuple(pb.head) for pb in obj.pose.bones])
        out[action.name] = np.array(heads, dtype=np.float64)
    return names, out
