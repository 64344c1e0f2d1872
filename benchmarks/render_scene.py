"""One frame of a real clip retargeted onto a skinned GLB character, rendered by Blender (issue 20).

Needs the ``blender`` extra (bpy) and torch (``--method palum``). Everything it makes goes to a
temporary folder, except the PNG:

1. the target: the procedural humanoid of pipeline.rig.synthetic, about Aj's height with longer
   legs (hips 103 cm above the floor at rest, Aj's 83: ``humanoid_skeleton(scale=0.9,
   limb_scale=1.2)``, Mixamo joint names, fingers), a box mesh
   skinned to it (pipeline.scene.assets.add_box_mesh), written as ``Hero.glb`` by
   pipeline.scene.write.write_scene (Y-up centimetres on a Z-up metre object, as Blender imports a
   Mixamo file; a one-frame rest clip);
2. ``palum-batch retarget --motions DATASET --characters CHARACTER --clips CLIP --to Hero.glb``
   (palum.retarget.library.retarget_library, the shipped checkpoint, on the CPU), then
   ``palum-batch export RESULTS --format glb`` (pipeline.scene.export.export_scenes): Hero.glb
   with the retargeted clip as its action;
3. a new Blender scene: the exported GLB imported with Blender's glTF importer at the chosen
   frame, beside the source at that frame as a stick figure (the dataset's stored global joint
   positions of the clip, what the model reads: a rod from each kept joint to its parent), each
   moved so its hips stand over its own spot on a floor plane at height 0 (a translation, nothing
   scaled), an orthographic camera 3/4 from the front framing both, the Workbench engine,
   rendered to the PNG: the source left (blue-grey), the retargeted skinned target right (orange);
   a caption under each (Pillow), the PNG kept to a 256-colour palette.

It prints what it checked on the re-imported target at that frame: Blender's posed bone heads
against the project's FK of the result (as a fraction of the target's height); each vertex of
the skinned mesh, as Blender deformed it, against where its bone's posed frame takes its rest
position (metres); the hips' height and the lowest vertex's.

    PYTHONPATH=. python benchmarks/render_scene.py [--motions data/mixamo] [--character Aj]
        [--clip "Box Turn"] [--frame 30] [--checkpoint models/palum-small/checkpoint.pt]
        [--out reports/blender/retarget.png] [--method palum|copy]

``--motions`` is an ingested dataset (README, "Working with the real data"); as ``retarget``
does, joint names of the target not yet in its name cache are embedded into it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.rig.skeleton import motion_positions, rest_motion  # noqa: E402
from pipeline.rig.synthetic import humanoid_skeleton  # noqa: E402

Y_UP_CM_TO_Z_UP_M = np.array([[0.01, 0, 0, 0], [0, 0, -0.01, 0], [0, 0.01, 0, 0], [0, 0, 0, 1.0]])
SOURCE_COLOR = (0.42, 0.52, 0.66, 1.0)
TARGET_COLOR = (0.85, 0.47, 0.2, 1.0)


def build_character(path: Path):
    from pipeline.scene.write import write_scene

    hero = humanoid_skeleton(scale=0.9, limb_scale=1.2, fingers=True, accessories=False)
    write_scene(path, hero, [("rest", rest_motion(hero))], object_matrix=Y_UP_CM_TO_Z_UP_M, skin=True)
    return hero


def retarget_and_export(args, character: Path, work: Path):
    from palum.retarget.library import retarget_library
    from pipeline.rig.character import Rig
    from pipeline.scene.export import export_scenes
    from pipeline.store.export import result_to_bvh
    from pipeline.store.results import iter_results, read_targets

    started = time.perf_counter()
    summary = retarget_library(args.motions, [str(character)], work / "results", checkpoint=args.checkpoint,
                               method=args.method, characters=[args.character],
                               clips_glob=glob_escape(args.clip), device="cpu")
    rows = [r for r in iter_results(work / "results") if r["clip"] == args.clip]
    if summary["ok"] != 1 or len(rows) != 1:
        raise SystemExit(f"retarget gave {summary['ok']} ok rows for {args.character}/{args.clip}: "
                         f"{summary['error_rows']}")
    retargeted = time.perf_counter()
    (written,) = export_scenes(work / "results", work / "export", "glb")
    print(f"retarget ({args.method}): {rows[0]['frames']} frames in {retargeted - started:.1f}s; "
          f"export GLB: {time.perf_counter() - retargeted:.1f}s -> {written.relative_to(work)}")
    target = Rig.from_row(read_targets(work / "results")[0])
    return written, target, result_to_bvh(rows[0], target)


def glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def source_pose(args, frame: int) -> tuple[np.ndarray, list[int]]:
    """The source's stored global joint positions at ``frame`` (the clip's kept joints, what the model
    reads) in Blender's Z-up metres, and each joint's parent."""
    from pipeline.store.dataset import open_dataset

    dataset = open_dataset(args.motions)
    rig = dataset.character(args.character)
    clip = dataset.load_clip(args.character, args.clip)
    if not 0 <= frame < clip.frames:
        raise SystemExit(f"--frame {frame}: {args.character}/{args.clip} has {clip.frames} frames")
    positions = clip.positions[frame].astype(np.float64)
    return positions @ Y_UP_CM_TO_Z_UP_M[:3, :3].T, [int(p) for p in rig.skeleton.parents]


def add_stick_figure(bpy, positions: np.ndarray, parents: list[int], thickness: float):
    """A mesh: a square rod from each joint to its parent and a cube at each joint."""
    verts, faces = [], []

    def box(a, b, half):
        axis = b - a
        length = float(np.linalg.norm(axis))
        u = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        side = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        other = np.cross(u, side)
        base = len(verts)
        for end in (a, b):
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(tuple(end + half * (sx * side + sy * other)))
        faces.extend([(base, base + 1, base + 2, base + 3), (base + 7, base + 6, base + 5, base + 4)]
                     + [(base + i, base + 4 + i, base + 4 + (i + 1) % 4, base + (i + 1) % 4) for i in range(4)])

    for j, parent in enumerate(parents):
        if parent >= 0:
            box(positions[parent], positions[j], thickness / 2)
        box(positions[j] - [0, 0, thickness * 0.8], positions[j] + [0, 0, thickness * 0.8], thickness * 0.8)
    mesh = bpy.data.meshes.new("source")
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new("source", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def import_glb(bpy, path: Path):
    """Import a GLB into the current scene; (armature object, its meshes, the action's first frame)."""
    from pipeline.scene.read import gltf_frame_rate, quiet

    before = set(bpy.context.scene.objects)
    rate = gltf_frame_rate(path)
    if rate is not None:
        bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = max(1, round(rate)), 1.0
    with quiet():
        bpy.ops.import_scene.gltf(filepath=str(path))
    new = [o for o in bpy.context.scene.objects if o not in before]
    (armature,) = [o for o in new if o.type == "ARMATURE"]
    # the skinned body (not the bone-shape sphere the importer adds for the armature's display)
    meshes = [o for o in new if o.type == "MESH" and o.vertex_groups and any(m.type == "ARMATURE" for m in o.modifiers)]
    action = armature.animation_data.action
    return armature, meshes, int(round(action.frame_range[0]))


def evaluated_vertices(bpy, obj) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).to_mesh()
    world = np.array(obj.matrix_world)
    verts = np.array([v.co for v in mesh.vertices], dtype=np.float64) @ world[:3, :3].T + world[:3, 3]
    obj.evaluated_get(depsgraph).to_mesh_clear()
    return verts


def add_captions(path: Path, left: str, right: str) -> None:
    """A white strip under the render with one caption under each half (Pillow)."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.open(path).convert("RGB")
    strip = 44
    out = Image.new("RGB", (image.width, image.height + strip), "white")
    out.paste(image, (0, 0))
    draw = ImageDraw.Draw(out)
    font = ImageFont.load_default(size=max(11, image.width // 60))
    for text, x in ((left, image.width // 4), (right, 3 * image.width // 4)):
        draw.text((x, image.height + strip // 2), text, fill=(30, 30, 30), font=font, anchor="mm")
    out.quantize(colors=256, dither=Image.Dither.NONE).save(path, optimize=True)  # flat shading: a palette keeps it small


def render(args, source: tuple[np.ndarray, list[int]], target_glb: Path, fk: np.ndarray, target_height: float,
           names: list[str]):
    from mathutils import Matrix, Vector

    from pipeline.scene.read import quiet, require_bpy

    bpy = require_bpy()
    with quiet():
        bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    target_arm, target_meshes, target_start = import_glb(bpy, target_glb)
    # rest vertices: the meshes with their Armature modifiers off
    for mesh in target_meshes:
        for modifier in mesh.modifiers:
            modifier.show_viewport = modifier.show_render = False
    scene.frame_set(target_start + args.frame)
    target_rest = np.concatenate([evaluated_vertices(bpy, m) for m in target_meshes])
    for mesh in target_meshes:
        for modifier in mesh.modifiers:
            modifier.show_viewport = modifier.show_render = True
    scene.frame_set(target_start + args.frame)

    # the check: Blender's posed bone heads (armature space) against the project's FK of the result, this frame
    heads = np.array([tuple(target_arm.pose.bones[n].head) for n in names], dtype=np.float64)
    error = np.abs(heads - fk[args.frame]).max() / target_height
    posed = np.concatenate([evaluated_vertices(bpy, m) for m in target_meshes])
    # skinning: each vertex (weighted 1 to one bone) where its bone's posed frame takes its rest position
    world = np.array(target_arm.matrix_world)
    expected = []
    for mesh in target_meshes:
        group_bone = {g.index: g.name for g in mesh.vertex_groups}
        for k, vertex in enumerate(mesh.data.vertices):
            bone = target_arm.pose.bones[group_bone[max(vertex.groups, key=lambda g: g.weight).group]]
            skin = world @ np.array(bone.matrix) @ np.linalg.inv(np.array(bone.bone.matrix_local)) @ np.linalg.inv(world)
            expected.append(skin[:3, :3] @ target_rest[len(expected)] + skin[:3, 3])
    skin_error = np.abs(posed - np.array(expected)).max()
    hips = np.array(target_arm.matrix_world @ next(b for b in target_arm.pose.bones if b.parent is None).head)
    print(f"frame {args.frame}: target bone heads vs FK of the result: max {error:.1e} of its height; "
          f"skinned mesh ({len(posed)} vertices) vs its bones' posed frames: max {skin_error:.1e} m; "
          f"hips at z {hips[2]:.3f} m, lowest vertex z {posed[:, 2].min():+.3f} m")

    # each character's hips over its spot: x = -/+ gap, y = 0 (a translation only)
    gap = 0.55
    positions, parents = source
    positions = positions + [-gap - positions[0, 0], -positions[0, 1], 0.0]
    stick = add_stick_figure(bpy, positions, parents, thickness=0.035)
    stick.color = SOURCE_COLOR
    root = next(b for b in target_arm.pose.bones if b.parent is None)
    hips = target_arm.matrix_world @ root.head
    target_arm.matrix_world = Matrix.Translation(Vector((gap - hips.x, -hips.y, 0.0))) @ target_arm.matrix_world
    bpy.context.view_layer.update()
    for mesh in target_meshes:
        mesh.color = TARGET_COLOR
    every = np.concatenate([positions] + [evaluated_vertices(bpy, m) for m in target_meshes])
    low, high = every.min(axis=0), every.max(axis=0)

    floor_mesh = bpy.data.meshes.new("floor")
    half = 2.2
    floor_mesh.from_pydata([(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("floor", floor_mesh)
    scene.collection.objects.link(floor)
    floor.color = (0.86, 0.86, 0.84, 1.0)

    center = Vector(((low[0] + high[0]) / 2, (low[1] + high[1]) / 2, (min(low[2], 0.0) + high[2]) / 2))
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    direction = Vector((0.3, -1.0, 0.25)).normalized()  # front (-Y: the characters face -Y), a little right, above
    camera.location = center + 8.0 * direction
    camera.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    camera.data.type = "ORTHO"
    width, height = high[0] - low[0], high[2] - min(low[2], 0.0)
    camera.data.ortho_scale = 1.25 * max(width, 1.6 * height)
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "OBJECT"
    shading.show_shadows, shading.show_cavity = True, True
    scene.display.shadow_shift = 0.1
    scene.render.resolution_x, scene.render.resolution_y = args.width, int(args.width * 0.625)
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.compression = 90
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("world")
    scene.world.color = (1.0, 1.0, 1.0)
    out = Path(args.out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    scene.render.filepath = str(out)
    started = time.perf_counter()
    with quiet():
        bpy.ops.render.render(write_still=True)
    add_captions(out, f"source: {args.character}, \"{args.clip}\", frame {args.frame} (stored joint positions)",
                 f"Hero.glb: retarget ({args.method}), export, re-import (skinned)")
    print(f"rendered {out} ({scene.render.resolution_x}x{scene.render.resolution_y}, Workbench) in "
          f"{time.perf_counter() - started:.1f}s, {out.stat().st_size // 1024} KB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--motions", default=str(ROOT / "data" / "mixamo"))
    parser.add_argument("--character", default="Aj")
    parser.add_argument("--clip", default="Box Turn")
    parser.add_argument("--frame", type=int, default=30, help="frame of the clip (0 is the first; the dataset's rate)")
    parser.add_argument("--checkpoint", default=str(ROOT / "models" / "palum-small" / "checkpoint.pt"))
    parser.add_argument("--method", choices=["palum", "copy"], default="palum")
    parser.add_argument("--out", default=str(ROOT / "reports" / "blender" / "retarget.png"))
    parser.add_argument("--width", type=int, default=1100)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="palum-render-") as tmp:
        work = Path(tmp)
        build_character(work / "Hero.glb")
        exported, target, (skeleton, motion) = retarget_and_export(args, work / "Hero.glb", work)
        source = source_pose(args, args.frame)
        fk = motion_positions(skeleton, motion)  # the rig's centimetres: Blender's armature space (a 0.01 object)
        render(args, source, exported, fk, float(target.height), list(skeleton.names))


if __name__ == "__main__":
    main()
