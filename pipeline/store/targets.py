"""Retargeting targets: which skeletons a library is retargeted onto.

A target spec (``palum-batch retarget --to SPEC``) is one of

* the name of a character of the ingested ``--motions`` dataset;
* a BVH file whose hierarchy defines the skeleton (a one-frame T-pose file
  is enough; the motion is ignored), named by the file stem;
* an FBX, GLB or glTF file (read through Blender, pipeline.scene.read): its one armature's rest
  (bind) pose is the skeleton, its animation is ignored; exports onto it keep the file's mesh;
* a folder of such files, one target per file (sorted by name).

A BVH target's body is taken by roles (the automatic role policy,
:func:`target_from_any_bvh`: any naming convention, no accessory chain named like
a body part), or, for a rig whose roles cannot all be found, by the dataset's
joint policy (``manifest.json`` options.policy) via
:func:`pipeline.rig.policy.apply_policy`; then body-part groups, SAN height and rest
root height, and becomes a :class:`pipeline.rig.character.Rig` as a dataset character
is (:meth:`pipeline.rig.character.Rig.row` gives its ``skeletons.parquet`` row), so
results and exports treat both kinds alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from pipeline.scene.read import is_scene_file, read_scene
from pipeline.bvh.read import BvhError, parse_bvh_bytes
from pipeline.store.discover import MOTION_SUFFIXES
from pipeline.rig.skeleton import rest_motion
from pipeline.store.dataset import Dataset, DatasetError, open_dataset
from pipeline.rig.groups import GroupingError, body_part_groups
from pipeline.rig.policy import JointPolicy, PolicyError, apply_policy, policy_from_dict, reduce
from pipeline.rig.world import without_floor_joints
from pipeline.rig.character import Rig
from pipeline.store.shards import sha256_bytes


class TargetError(ValueError):
    """A target spec that names no character and no readable BVH file or folder."""


def policy_from_manifest(dataset: Dataset) -> JointPolicy:
    """The joint policy a dataset was ingested with (manifest options.policy)."""
    policy = dataset.manifest.get("options", {}).get("policy")
    if not isinstance(policy, dict):
        raise DatasetError(f"{dataset.root}/manifest.json: records no joint policy (options.policy)")
    # As pipeline.store.ingest.process_file rebuilds it.
    return policy_from_dict(policy)


def _target_error(path: Path, error: Exception) -> str:
    message = str(error)
    return message if message.startswith(str(path)) else f"{path}: {message}"


def _scene_rest(path: Path):
    """(skeleton, one-frame motion holding its rest pose) of an FBX/glTF file's armature."""
    scene = read_scene(path)
    motion = rest_motion(scene.skeleton, 1)
    return scene.skeleton, motion


def target_from_bvh(path: str | Path, policy: JointPolicy, name: str | None = None,
                    fallback: JointPolicy | None = None, bind_frame: int | None = None) -> Rig:
    """A target from a BVH file's hierarchy, read once (its motion matters only to a rig whose rest
    pose is no pose, whose bind pose it gives, pipeline.rig.bind). A rig ``policy`` cannot read is read
    with ``fallback`` when given; only when both fail is it an error, with both reasons.
    ``bind_frame``: take the bind pose from the file's own frame N (a T-pose calibration frame),
    whatever its rest pose, as ``ingest --bind-frame`` does."""
    return rig_and_motion_from_bvh(path, policy, name, fallback, bind_frame)[0]


def rig_and_motion_from_bvh(path: str | Path, policy: JointPolicy, name: str | None = None,
                            fallback: JointPolicy | None = None, bind_frame: int | None = None,
                            what: str = "target"):
    """(the :class:`Rig` of :func:`target_from_bvh`, the file's motion on its kept joints, a
    :class:`pipeline.rig.skeleton.Motion`), the file read once. ``what`` starts each error message
    (``target PATH:LINE: ...``; ``palum-batch qa`` says ``source`` or ``output``)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise TargetError(f"{path}: cannot read: {error.strerror or error}") from None
    source = str(path.resolve())
    try:
        skeleton, motion = _scene_rest(path) if is_scene_file(path) else parse_bvh_bytes(data, str(path))
    except (BvhError, ValueError) as error:
        raise TargetError(f"{what} {_target_error(path, error)}") from None

    def rig_with(chosen: JointPolicy):
        kept, kept_motion, kept_index = apply_policy(skeleton, motion, chosen)
        body = without_floor_joints(skeleton, kept_index, kept)
        if len(body) < len(kept_index):  # the body's root is the pelvis, as ingest keeps it
            kept_index = body
            kept, kept_motion = reduce(skeleton, motion, kept_index)
        # the frames give a rig whose rest pose is no pose its bind pose (pipeline.rig.bind)
        rig = Rig.from_skeletons(name or path.stem, kept, kept_index, skeleton, body_part_groups(kept),
                                 source_path=source, source_sha256=sha256_bytes(data), origin=source,
                                 motion=kept_motion, bind_frame=bind_frame)
        return rig, kept_motion

    try:
        return rig_with(policy)
    except (PolicyError, GroupingError, ValueError) as first:
        if fallback is None:
            raise TargetError(f"{what} {_target_error(path, first)}") from None
        try:
            return rig_with(fallback)
        except (PolicyError, GroupingError, ValueError) as second:
            raise TargetError(f"{what} {_target_error(path, first)}; the automatic role policy cannot read it "
                              f"either: {_target_error(path, second)}") from None


def target_from_any_bvh(path: str | Path, policy: JointPolicy, bind_frame: int | None = None) -> Rig:
    """:func:`target_from_bvh` taking the body by roles (the automatic role policy, pipeline.rig.roles:
    any naming convention, and no accessory chain named like a body part, such as a ``HeadHair###``
    chain under the head that the ``mixamo`` policy's name match would keep), falling back to
    ``policy`` (the dataset's) for a rig whose roles cannot all be found. On the shared Mixamo and
    CMU files both give the same rig, joint for joint."""
    from pipeline.rig.policy import load_policy
    from pipeline.rig.roles import RolePolicy

    auto = load_policy("auto")
    return target_from_bvh(path, auto, fallback=None if isinstance(policy, RolePolicy) else policy,
                           bind_frame=bind_frame)


def _bvh_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MOTION_SUFFIXES)


def resolve_targets(specs: Iterable[str | Path], dataset: Dataset | str | Path | None = None,
                    policy: JointPolicy | None = None, bind_frame: int | None = None) -> list[Rig]:
    """Targets for ``specs`` (character names of ``dataset``, BVH files, folders of BVH files), in order.

    ``policy`` defaults to the dataset's; a BVH file it cannot read is read with the automatic role
    policy (:func:`target_from_any_bvh`). A name that is both a dataset character and an existing
    path means the character. Two targets with one name are an error. ``bind_frame``: every file
    target's bind pose from its own frame N (:func:`target_from_bvh`); dataset characters keep theirs.
    """
    if dataset is not None and not isinstance(dataset, Dataset):
        dataset = open_dataset(dataset)
    if policy is None:
        if dataset is None:
            raise TargetError("resolve_targets needs a dataset or a joint policy")
        policy = policy_from_manifest(dataset)
    characters = dataset.characters if dataset is not None else []
    out: list[Rig] = []
    for spec in specs:
        text = str(spec)
        if text in characters:
            out.append(dataset.character(text))
            continue
        path = Path(text).expanduser()
        if path.is_dir():
            files = _bvh_files(path)
            if not files:
                raise TargetError(f"target folder {path} holds no .bvh files (nor .fbx, .glb, .gltf)")
            out.extend(target_from_any_bvh(f, policy, bind_frame) for f in files)
        elif path.is_file():
            out.append(target_from_any_bvh(path, policy, bind_frame))
        else:
            where = f" of dataset {dataset.root}" if dataset is not None else ""
            raise TargetError(
                f"unknown target {text!r}: not a character{where} (available characters: "
                f"{', '.join(characters) or 'none'}) and not a BVH file or folder")
    seen: dict[str, str] = {}
    for target in out:
        if target.name in seen:
            raise TargetError(f"two targets are named {target.name!r} ({seen[target.name]} and {target.origin}); "
                              "rename one of the files")
        seen[target.name] = target.origin
    if not out:
        raise TargetError("no targets given (pass --to CHARACTER, --to FILE.bvh or --to FOLDER)")
    return out
