"""Writing FBX and glTF/GLB through Blender (``bpy``, the optional ``blender`` extra).

:func:`write_scene` puts motions, as actions, on an armature and has Blender's own exporter write
the file. The armature is either a target file's (its mesh, skin and materials come along: the
output is that file with the retargeted animation as its action) or one built from a BVH-like
skeleton (bones from joint to child, no mesh). Every frame is keyed (linear, no key reduction), the
scene's rate is the motion's, so the exporters bake exactly the poses given.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pipeline.rig.armature import bone_tails, matrix_to_quaternion, pose_basis, pose_matrices
from pipeline.scene.read import SceneError, _armature, _bones, _import, _matrices, _reset, quiet, require_bpy
from pipeline.rig.skeleton import Motion, Skeleton
from pipeline.store.atomic import atomic_path

FORMATS = {"fbx": ".fbx", "glb": ".glb", "gltf": ".gltf"}


def _build_armature(bpy, skeleton: Skeleton, name: str, object_matrix: np.ndarray | None):
    heads = skeleton.rest_positions() + skeleton.offsets[0]
    tails = bone_tails(skeleton) + skeleton.offsets[0]
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    if object_matrix is not None:
        from mathutils import Matrix  # noqa: PLC0415  (bpy's)
        obj.matrix_world = Matrix(np.asarray(object_matrix, dtype=np.float64).tolist())
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    bones = []
    for j in range(skeleton.num_joints):
        bone = data.edit_bones.new(skeleton.names[j])
        bone.head, bone.tail = heads[j].tolist(), tails[j].tolist()
        bone.use_connect = False
        if skeleton.parents[j] >= 0:
            bone.parent = bones[skeleton.parents[j]]
        bones.append(bone)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _continuous(quaternions: np.ndarray) -> np.ndarray:
    """Quaternions (F, J, 4) with each frame's sign nearest the previous frame's (no flips between keys)."""
    q = quaternions.copy()
    for f in range(1, len(q)):
        flip = np.sum(q[f] * q[f - 1], axis=-1) < 0
        q[f, flip] *= -1
    return q


def _add_action(bpy, obj, name: str, bone_names: list[str], locations: np.ndarray, quaternions: np.ndarray,
                first_frame: int = 1):
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type="OBJECT", name=obj.name)
    strip = action.layers.new("Layer").strips.new(type="KEYFRAME")
    bag = strip.channelbags.new(slot)
    frames = np.arange(first_frame, first_frame + len(locations), dtype=np.float64)
    for j, bone in enumerate(bone_names):
        obj.pose.bones[bone].rotation_mode = "QUATERNION"
        for prop, values in (("location", locations[:, j]), ("rotation_quaternion", quaternions[:, j])):
            for axis in range(values.shape[1]):
                curve = bag.fcurves.new(f'pose.bones["{bone}"].{prop}', index=axis, group_name=bone)
                curve.keyframe_points.add(len(frames))
                curve.keyframe_points.foreach_set("co", np.column_stack([frames, values[:, axis]]).ravel().tolist())
                curve.keyframe_points.foreach_set("interpolation", [1] * len(frames))  # LINEAR
                curve.update()
    return action, slot


def write_scene(out: str | os.PathLike, skeleton: Skeleton, clips: list[tuple[str, Motion]],
                target: str | os.PathLike | None = None, object_matrix: np.ndarray | None = None,
                skin: bool = False) -> Path:
    """Write ``clips`` (name, motion on ``skeleton``) as actions to ``out`` (.fbx, .glb or .gltf).
    ``target``: an FBX/glTF file whose armature (bones in pre-order named as ``skeleton``'s joints)
    and everything else is kept; without one an armature is built from ``skeleton``, its object
    placed by ``object_matrix`` (4x4: armature space -> Blender's world, e.g. Y-up centimetres to
    Z-up metres). All clips must share one frame time. A .fbx or .glb is written atomically
    (pipeline.store.atomic); a .gltf, which refers to its .bin by name, in place. ``skin``: give a built armature a box mesh skinned to it
    (:func:`pipeline.scene.assets.add_box_mesh`, the project's own test character)."""
    bpy = require_bpy()
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS.values():
        raise ValueError(f"{out}: write .fbx, .glb or .gltf")
    if not clips:
        raise ValueError(f"{out}: no motion to write")
    frame_time = clips[0][1].frame_time
    if any(abs(m.frame_time - frame_time) > 1e-9 for _, m in clips):
        raise ValueError(f"{out}: the clips have different frame times; write one file per rate")
    _reset(bpy)
    if target is not None:
        target = str(target)
        _import(bpy, target)
        obj = _armature(bpy, target)
        names, _, order = _bones(obj, target)
        if names != list(skeleton.names):
            raise SceneError(f"{target}: its armature's bones ({len(names)}) are not the skeleton's joints "
                             f"({skeleton.num_joints}) in the same order")
        for action in list(bpy.data.actions):
            bpy.data.actions.remove(action)
        if obj.animation_data is not None:
            for track in list(obj.animation_data.nla_tracks):
                obj.animation_data.nla_tracks.remove(track)
    else:
        obj = _build_armature(bpy, skeleton, Path(out).stem or "Armature", object_matrix)
        if skin:
            from pipeline.scene.assets import add_box_mesh  # noqa: PLC0415
            add_box_mesh(bpy, obj)
        order = list(range(skeleton.num_joints))
    count = len(order)
    flat = np.zeros(count * 16, dtype=np.float32)
    obj.data.bones.foreach_get("matrix_local", flat)
    rest = _matrices(flat, count)[order]
    scene = bpy.context.scene
    fps = 1.0 / frame_time
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    data = obj.animation_data or obj.animation_data_create()
    made = []
    for name, motion in clips:
        basis = pose_basis(skeleton.parents, rest, pose_matrices(skeleton, motion, rest))
        quaternions = _continuous(matrix_to_quaternion(basis[..., :3, :3]))
        made.append((_add_action(bpy, obj, name, list(skeleton.names), basis[..., :3, 3], quaternions),
                     motion.num_frames))
    # No action assigned and every bone at rest while exporting: the FBX exporter writes the bones'
    # current pose as the file's rest (bind) pose, and bakes each action in turn (all-actions mode).
    data.action = None
    for bone in obj.pose.bones:
        bone.matrix_basis.identity()
    if suffix != ".fbx":  # the glTF exporter takes the actions stashed on the armature's NLA tracks
        for (action, _slot), _ in made:
            track = data.nla_tracks.new()
            track.name = action.name
            track.strips.new(action.name, 1, action)
            track.mute = True
    scene.frame_start, scene.frame_end = 1, max(n for _, n in made)
    if suffix == ".gltf":  # it refers to its .bin by name: written in place
        out.parent.mkdir(parents=True, exist_ok=True)
        _export(bpy, out, out, suffix)
    else:
        with atomic_path(out, keep_suffix=True) as tmp:  # the exporters take the format from the suffix
            _export(bpy, tmp, out, suffix)
    return out


def _export(bpy, tmp: Path, out: Path, suffix: str) -> None:
    """Blender's FBX or glTF exporter writing the open scene to ``tmp`` (``out``: for the message)."""
    if suffix == ".fbx":
        with quiet():
            result = bpy.ops.export_scene.fbx(
                filepath=str(tmp), use_selection=False, add_leaf_bones=False, bake_anim=True,
                bake_anim_use_all_actions=True, bake_anim_use_nla_strips=False,
                bake_anim_force_startend_keying=True, bake_anim_simplify_factor=0.0, bake_anim_step=1.0,
                use_armature_deform_only=False)
    else:
        with quiet():
            result = bpy.ops.export_scene.gltf(
                filepath=str(tmp), export_format="GLB" if suffix == ".glb" else "GLTF_SEPARATE",
                export_animations=True, export_animation_mode="ACTIONS", export_force_sampling=True,
                export_optimize_animation_size=False, export_frame_range=False, export_def_bones=False,
                export_yup=True)
    if "FINISHED" not in result:
        raise SceneError(f"{out}: Blender's exporter returned {sorted(result)}")
