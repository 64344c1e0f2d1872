"""Retargeting targets: which skeletons a library is retargeted onto.

A target spec (``palum-batch retarget --to SPEC``) is one of

* the name of a character of the ingested ``--motions`` dataset;
* a BVH file whose hierarchy defines the skeleton (a one-frame T-pose file
  is enough; the motion is ignored), named by the file stem;
* a folder of such BVH files, one target per file (sorted by name).

A BVH target goes through exactly what ingest does to a clip's rig: the
dataset's joint policy (``manifest.json`` options.policy) via
:func:`pipeline.policy.apply_policy`, or, for a rig that policy cannot read (a
UE5 or Rigify rig onto a Mixamo library), the automatic role policy
(:func:`target_from_any_bvh`); then body-part groups, SAN height and rest
root height, and becomes a skeleton row of ``skeletons.parquet``'s schema
(:func:`pipeline.ingest.skeleton_row`), so results and exports treat both
kinds alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from .bvh import BvhError, parse_bvh_bytes
from .dataset import Dataset, DatasetError, open_dataset, skeleton_from_row
from .groups import GroupingError, body_part_groups
from .ingest import skeleton_row
from .policy import JointPolicy, PolicyError, apply_policy, policy_from_dict
from .shards import sha256_bytes
from .skeleton import Skeleton


class TargetError(ValueError):
    """A target spec that names no character and no readable BVH file or folder."""


@dataclass
class TargetRig:
    """One target skeleton, as the model and the BVH export need it.

    skeleton:     the kept joints (after the joint policy)
    original:     the full rig (every joint of the file), for BVH export
    kept_index:   (J,) kept joint -> index in ``original``
    groups:       six lists of kept joint indices (pipeline.groups.GROUP_NAMES order)
    height:       SAN height; root_height: rest root height (both BVH units)
    row:          the skeleton row (SKELETON_SCHEMA) for RESULTS/targets.parquet
    origin:       "dataset" or the BVH file's path
    """

    name: str
    skeleton: Skeleton
    original: Skeleton
    kept_index: np.ndarray
    groups: list[list[int]]
    height: float
    root_height: float
    row: dict
    origin: str

    @property
    def joint_names(self) -> list[str]:
        return self.skeleton.names


def policy_from_manifest(dataset: Dataset) -> JointPolicy:
    """The joint policy a dataset was ingested with (manifest options.policy)."""
    policy = dataset.manifest.get("options", {}).get("policy")
    if not isinstance(policy, dict):
        raise DatasetError(f"{dataset.root}/manifest.json: records no joint policy (options.policy)")
    # As pipeline.ingest.process_file rebuilds it.
    return policy_from_dict(policy)


def target_from_row(row: dict, origin: str = "dataset") -> TargetRig:
    """A TargetRig from a skeleton row (DATASET/skeletons.parquet or RESULTS/targets.parquet)."""
    return TargetRig(
        name=row["character"], skeleton=skeleton_from_row(row), original=skeleton_from_row(row, "original_"),
        kept_index=np.array(row["kept_index"], dtype=np.int64), groups=[list(g) for g in row["groups"]],
        height=float(row["height"]), root_height=float(row["root_height"]), row=row, origin=origin,
    )


def _target_error(path: Path, error: Exception) -> str:
    message = str(error)
    return message if message.startswith(str(path)) else f"{path}: {message}"


def target_from_bvh(path: str | Path, policy: JointPolicy, name: str | None = None,
                    fallback: JointPolicy | None = None) -> TargetRig:
    """A target from a BVH file's hierarchy (the motion is read and ignored), read once. A rig
    ``policy`` cannot read is read with ``fallback`` when given; only when both fail is it an error,
    with both reasons."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise TargetError(f"{path}: cannot read: {error.strerror or error}") from None
    source = str(path.resolve())
    try:
        skeleton, _ = parse_bvh_bytes(data, str(path))
    except (BvhError, ValueError) as error:
        raise TargetError(f"target {_target_error(path, error)}") from None

    def row_with(chosen: JointPolicy) -> dict:
        kept, _, kept_index = apply_policy(skeleton, None, chosen)
        return skeleton_row(name or path.stem, "", "", source, sha256_bytes(data), kept, kept_index, skeleton,
                            body_part_groups(kept))

    try:
        row = row_with(policy)
    except (PolicyError, GroupingError, ValueError) as first:
        if fallback is None:
            raise TargetError(f"target {_target_error(path, first)}") from None
        try:
            row = row_with(fallback)
        except (PolicyError, GroupingError, ValueError) as second:
            raise TargetError(f"target {_target_error(path, first)}; the automatic role policy cannot read it "
                              f"either: {_target_error(path, second)}") from None
    return target_from_row(row, origin=source)


def target_from_any_bvh(path: str | Path, policy: JointPolicy) -> TargetRig:
    """:func:`target_from_bvh` with ``policy`` (the dataset's), falling back to the automatic role
    policy (pipeline.roles) for a rig that policy cannot read (another naming convention: UE5,
    Rigify, CMU, SMPL ... onto a Mixamo library, or the other way round), as ingest does with no
    policy given."""
    from .policy import load_policy
    from .roles import RolePolicy

    return target_from_bvh(path, policy, fallback=None if isinstance(policy, RolePolicy) else load_policy("auto"))


def _bvh_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".bvh")


def resolve_targets(specs: Iterable[str | Path], dataset: Dataset | str | Path | None = None,
                    policy: JointPolicy | None = None) -> list[TargetRig]:
    """Targets for ``specs`` (character names of ``dataset``, BVH files, folders of BVH files), in order.

    ``policy`` defaults to the dataset's; a BVH file it cannot read is read with the automatic role
    policy (:func:`target_from_any_bvh`). A name that is both a dataset character and an existing
    path means the character. Two targets with one name are an error.
    """
    if dataset is not None and not isinstance(dataset, Dataset):
        dataset = open_dataset(dataset)
    if policy is None:
        if dataset is None:
            raise TargetError("resolve_targets needs a dataset or a joint policy")
        policy = policy_from_manifest(dataset)
    characters = dataset.characters if dataset is not None else []
    rows = dataset.skeleton_rows() if dataset is not None else {}
    out: list[TargetRig] = []
    for spec in specs:
        text = str(spec)
        if text in rows:
            out.append(target_from_row(dict(rows[text])))
            continue
        path = Path(text).expanduser()
        if path.is_dir():
            files = _bvh_files(path)
            if not files:
                raise TargetError(f"target folder {path} holds no .bvh files")
            out.extend(target_from_any_bvh(f, policy) for f in files)
        elif path.is_file():
            out.append(target_from_any_bvh(path, policy))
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
