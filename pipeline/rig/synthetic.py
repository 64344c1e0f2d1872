"""Procedural humanoid skeletons and motions: the built-in example and test fixtures.

Nothing here comes from real mocap. ``humanoid_skeleton`` builds a
Mixamo-named rig (optionally with fingers, accessories and a namespace);
``procedural_motion`` drives it with smooth periodic joint rotations (a
stylised walk with arm swing, turning and bobbing), so the same motion
exists on every generated character, as Mixamo exports the same clip for
every character: one character's clip is the ground truth for another's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.bvh.write import write_bvh
from pipeline.rig.rotations import euler_to_matrix
from pipeline.rig.skeleton import Motion, Skeleton

_ROT = ("Xrotation", "Yrotation", "Zrotation")
_ROOT = ("Xposition", "Yposition", "Zposition") + _ROT

# Built-in example characters: (name, overall scale, limb scale, namespace, extras).
BUILTIN_CHARACTERS = {
    "Robo": dict(scale=1.0, limb_scale=1.0, namespace="", fingers=True, accessories=True),
    "Stretch": dict(scale=1.15, limb_scale=1.25, namespace="mixamorig:", fingers=True, accessories=False),
}
BUILTIN_CLIPS = {"Walk": dict(speed=1.0, turn=0.0), "Turn Walk": dict(speed=0.8, turn=25.0),
                 "Wave Walk": dict(speed=0.6, turn=-15.0, wave=1.0)}


def humanoid_skeleton(scale: float = 1.0, limb_scale: float = 1.0, namespace: str = "", fingers: bool = True,
                      accessories: bool = True, spine_joints: int = 3, pelvis: bool = False) -> Skeleton:
    """A Y-up humanoid in T-pose, centimetres, Mixamo joint names.

    ``spine_joints`` Spine, Spine1, ...; fingers add LeftHandIndex1..2 (removed by
    the mixamo policy); accessories add a Pelvis-free ``Hat`` and ``LeftSleeve``; ``pelvis`` puts a
    ``Pelvis`` joint between the hips and the thighs (as BigVegas's rig has; the policies remove it).
    """
    names, parents, offsets, channels = [], [], [], []

    def add(name, parent, offset, chans=_ROT):
        names.append(namespace + name)
        parents.append(parent)
        offsets.append(np.asarray(offset, dtype=np.float64) * scale)
        channels.append(chans)
        return len(names) - 1

    hips = add("Hips", -1, [0, 95 * limb_scale, 0], _ROOT)
    spine = hips
    for k in range(spine_joints):
        spine = add("Spine" if k == 0 else f"Spine{k}", spine, [0, 10, 0.5])
    neck = add("Neck", spine, [0, 14, 1])
    head = add("Head", neck, [0, 9, 1])
    if accessories:
        add("Hat", head, [0, 18, 0])
    ends: dict[int, np.ndarray] = {head: np.array([0.0, 18.0, 0.0]) * scale}
    for side, sign in (("Left", 1), ("Right", -1)):
        shoulder = add(f"{side}Shoulder", spine, [sign * 6, 10, -1])
        arm = add(f"{side}Arm", shoulder, [sign * 12, 0, 0])
        forearm = add(f"{side}ForeArm", arm, [sign * 27 * limb_scale, 0, 0])
        hand = add(f"{side}Hand", forearm, [sign * 25 * limb_scale, 0, 0])
        ends[hand] = np.array([sign * 8.0, 0, 0]) * scale
        if fingers:
            index1 = add(f"{side}HandIndex1", hand, [sign * 9, 0, 2])
            add(f"{side}HandIndex2", index1, [sign * 3, 0, 0])
        if accessories and side == "Left":
            add(f"{side}Sleeve", forearm, [sign * 10, -3, 0])
    legs_from = add("Pelvis", hips, [0, -1, 0]) if pelvis else hips
    for side, sign in (("Left", 1), ("Right", -1)):
        upleg = add(f"{side}UpLeg", legs_from, [sign * 9, -6 + (1 if pelvis else 0), 0])
        leg = add(f"{side}Leg", upleg, [0, -42 * limb_scale, 0])
        foot = add(f"{side}Foot", leg, [0, -40 * limb_scale, -2])
        toe = add(f"{side}ToeBase", foot, [0, -7, 12])
        ends[toe] = np.array([0.0, 0, 7]) * scale
    # Depth-first order with children right after parents is what add() produced,
    # except joints appended to an earlier parent later (arms after head): reorder.
    skeleton = Skeleton(names, np.array(parents), np.array(offsets), channels, {})
    return _topological(skeleton, ends)


def _topological(skeleton: Skeleton, ends: dict[int, np.ndarray]) -> Skeleton:
    children = skeleton.children()
    order, todo = [], [0]
    while todo:
        j = todo.pop()
        order.append(j)
        todo.extend(reversed(children[j]))
    new = {old: k for k, old in enumerate(order)}
    return Skeleton([skeleton.names[j] for j in order],
                    np.array([new[skeleton.parents[j]] if skeleton.parents[j] >= 0 else -1 for j in order]),
                    skeleton.offsets[order], [skeleton.channels[j] for j in order],
                    {new[j]: off for j, off in ends.items()})


def procedural_motion(skeleton: Skeleton, frames: int = 120, fps: float = 60.0, speed: float = 1.0,
                      turn: float = 0.0, wave: float = 0.0, seed: int = 0) -> Motion:
    """A smooth walk-like motion. Joint rotations depend only on stripped joint names,
    so every humanoid_skeleton rig gets the same motion; the root's forward travel
    scales with the rig's hip height."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    phase = 2 * np.pi * 1.2 * speed * t + rng.uniform(0, 0.2)
    euler = np.zeros((frames, skeleton.num_joints, 3))  # degrees, channel order XYZ
    for j, name in enumerate(skeleton.stripped_names):
        sign = 1.0 if name.startswith("Left") else -1.0
        if name.endswith("UpLeg"):
            euler[:, j, 0] = 25 * np.sin(phase) * sign
        elif name.endswith("Leg") and not name.endswith("UpLeg"):
            euler[:, j, 0] = 30 * (1 - np.cos(phase + (0 if sign > 0 else np.pi))) / 2
        elif name.endswith("Foot"):
            euler[:, j, 0] = -10 * np.sin(phase) * sign
        elif name.endswith("ForeArm"):
            euler[:, j, 1] = -20 * sign - 10 * np.sin(phase) * sign
        elif name.endswith("Arm"):
            euler[:, j, 2] = -sign * 70 + 5 * np.sin(2 * phase)
            euler[:, j, 0] = -20 * np.sin(phase) * sign
            if wave and sign < 0:
                euler[:, j, 2] = 60 + 20 * np.sin(4 * phase)
        elif name.startswith("Spine"):
            euler[:, j, 1] = 4 * np.sin(phase)
        elif name == "Head":
            euler[:, j, 0] = 5 * np.sin(2 * phase)
    hips_height = skeleton.offsets[0, 1]
    heading = np.deg2rad(turn) * t
    euler[:, 0, 1] = np.rad2deg(heading)
    forward = np.cumsum(np.full(frames, 0.9 * speed * hips_height / fps))
    root = np.stack([forward * np.sin(heading), hips_height + 2 * np.cos(2 * phase), forward * np.cos(heading)], 1)
    rotations = euler_to_matrix(euler, "XYZ")
    translations = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    translations[:, 0] = root
    return Motion(rotations, translations, 1.0 / fps)


def write_example_library(folder: str | Path, frames: int = 120, characters=None, clips=None) -> Path:
    """Write the built-in example library: ``folder/<Character>/<Clip>.bvh`` at 60 fps."""
    folder = Path(folder)
    for name, params in (characters or BUILTIN_CHARACTERS).items():
        skeleton = humanoid_skeleton(**params)
        (folder / name).mkdir(parents=True, exist_ok=True)
        for k, (clip, motion_params) in enumerate((clips or BUILTIN_CLIPS).items()):
            motion = procedural_motion(skeleton, frames=frames, seed=k, **motion_params)
            write_bvh(folder / name / f"{clip}.bvh", skeleton, motion)
    return folder


def build_example_dataset(folder: str | Path, frames: int = 240, unseen_clip: str = "Wave Walk") -> tuple[str, str]:
    """The example library ingested (SAN split), its names embedded (built-in encoder) and a
    split manifest (:func:`write_example_splits`). Returns (dataset directory, manifest path)."""
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy

    folder = Path(folder)
    library = write_example_library(folder / "library", frames=frames)
    dataset = folder / "dataset"
    ingest([library], dataset, load_policy("mixamo"), split="san")
    embed_dataset_names(dataset)
    return str(dataset), write_example_splits(dataset, folder / "splits.json", unseen_clip)


def write_example_splits(dataset: str | Path, path: str | Path, unseen_clip: str = "Wave Walk") -> str:
    """A split manifest that trains on every character of ``dataset`` but the last and holds
    out ``unseen_clip``. Returns the manifest path."""
    from pipeline.splits import build_split_manifest, parse_split_spec, read_split_inputs, write_manifest

    clips, topology, dataset_id = read_split_inputs(dataset)
    characters = sorted(topology)
    spec = parse_split_spec({"train_characters": characters[:-1], "test_characters": characters[-1:],
                             "unseen_motions": {"clips": [unseen_clip]}})
    write_manifest(build_split_manifest(clips, topology, spec, dataset_id), path)
    return str(path)
