"""A small skinned character made with bpy: the project's own FBX/GLB test assets and examples.

:func:`add_box_mesh` gives an armature a mesh: one box around each bone (from its head to its
tail, a tenth of the rig's size thick), each vertex weighted 1 to that bone, an Armature modifier,
one material. Nothing here comes from elsewhere; the files are made at test time.
"""

from __future__ import annotations

import numpy as np

_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (0, 1) for z in (-1, 1)], dtype=np.float64)
_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def add_box_mesh(bpy, obj, color=(0.8, 0.45, 0.2, 1.0)):
    """Add a mesh skinned to armature object ``obj``: a box per bone (vertex group = bone name)."""
    bones = list(obj.data.bones)
    heads = np.array([b.head_local for b in bones], dtype=np.float64)
    size = float(np.ptp(heads, axis=0).max()) if len(bones) > 1 else 1.0
    verts, faces, groups = [], [], []
    for k, bone in enumerate(bones):
        rest = np.array(bone.matrix_local, dtype=np.float64)
        length = max(float(bone.length), 1e-6)
        width = min(0.05 * size, 0.3 * length + 0.01 * size)
        corners = _CORNERS * np.array([width, length, width])  # bone space: Y along the bone
        world = corners @ rest[:3, :3].T + rest[:3, 3]
        base = len(verts)
        verts.extend(world.tolist())
        faces.extend(tuple(base + i for i in face) for face in _FACES)
        groups.append((bone.name, list(range(base, base + 8))))
    mesh = bpy.data.meshes.new(f"{obj.name}_mesh")
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    body = bpy.data.objects.new(f"{obj.name}_body", mesh)
    bpy.context.scene.collection.objects.link(body)
    body.parent = obj
    for name, members in groups:
        group = body.vertex_groups.new(name=name)
        group.add(members, 1.0, "REPLACE")
    modifier = body.modifiers.new("Armature", "ARMATURE")
    modifier.object = obj
    material = bpy.data.materials.new(f"{obj.name}_skin")
    material.diffuse_color = color
    principled = material.node_tree.nodes.get("Principled BSDF") if material.node_tree else None
    if principled is not None:
        principled.inputs["Base Color"].default_value = color
    mesh.materials.append(material)
    return body
