"""Skeletons and motions: the data model every stage passes around.

A :class:`Skeleton` is a topologically ordered ``parents`` array (parents
before children, ``parents[0] == -1``) with rest offsets; a :class:`Motion`
holds per-frame local rotation matrices and per-frame joint translations.
Forward kinematics is a pure function of (rotations, translations, parents).

Conventions: docs/CONVENTIONS.md (column vectors, ``G[j] = G[p] @ L[j]``,
``P[j] = P[p] + G[p] @ t[j]``). Positions are in BVH units.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

import numpy as np

from pipeline.rig import rotations


def strip_namespace(name: str) -> str:
    """``mixamorig:LeftArm`` -> ``LeftArm``; also Maya paths (``|root|hips`` -> ``hips``); the
    rest of the name, stripped of surrounding whitespace. Names without a namespace pass through.
    The one namespace rule (also ``pipeline.names.strip_namespace``)."""
    return re.split(r"[:|]", name.strip())[-1]


@dataclass
class Skeleton:
    """A joint hierarchy as written in a BVH HIERARCHY block.

    names:     raw joint names (namespace kept, for BVH output), length J
    parents:   (J,) int64, parent index, -1 for the root; parents[j] < j
    offsets:   (J, 3) float64 rest offsets from the parent (BVH OFFSET)
    channels:  per joint, the channel names in file order, e.g.
               ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    end_sites: joint index -> (3,) End Site offset, for joints that have one
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.channels = [tuple(c) for c in self.channels]
        n = len(self.names)
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == n):
            raise ValueError(
                f"skeleton arrays disagree: {n} names, {len(self.parents)} parents, "
                f"{len(self.offsets)} offsets, {len(self.channels)} channel lists"
            )
        if n == 0:
            raise ValueError("skeleton has no joints")
        if self.parents[0] != -1 or np.any(self.parents[1:] < 0) or np.any(
            self.parents[1:] >= np.arange(1, n)
        ):
            raise ValueError("skeleton joints must be ordered parents before children, root first")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def stripped_names(self) -> list[str]:
        return [strip_namespace(n) for n in self.names]

    def index(self, stripped_name: str) -> int:
        """Index of the joint whose namespace-stripped name is ``stripped_name``."""
        try:
            return self.stripped_names.index(stripped_name)
        except ValueError:
            raise KeyError(f"no joint named {stripped_name!r}") from None

    def children(self) -> list[list[int]]:
        kids: list[list[int]] = [[] for _ in range(self.num_joints)]
        for j in range(1, self.num_joints):
            kids[self.parents[j]].append(j)
        return kids

    def rotation_order(self, j: int) -> str:
        """Euler order of joint j's rotation channels, e.g. ``"ZXY"`` ('' when it has none)."""
        return "".join(c[0].upper() for c in self.channels[j] if c.lower().endswith("rotation"))

    def has_position_channels(self, j: int) -> bool:
        return any(c.lower().endswith("position") for c in self.channels[j])

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions of the rest pose (identity rotations), root at the origin."""
        positions = np.zeros((self.num_joints, 3))
        for j in range(1, self.num_joints):
            positions[j] = positions[self.parents[j]] + self.offsets[j]
        return positions

    def topology_signature(self) -> str:
        """A string equal for two skeletons iff they have the same joints (stripped
        names) with the same parents, whatever their joint order."""
        stripped = self.stripped_names
        edges = sorted(
            f"{stripped[self.parents[j]] if self.parents[j] >= 0 else ''}>{stripped[j]}"
            for j in range(self.num_joints)
        )
        return "|".join(edges)

    def subset(self, joints) -> "Skeleton":
        """The skeleton of ``joints`` only (sorted indices that include every ancestor of each),
        renumbered in that order, with their offsets, channels and End Sites."""
        joints = [int(j) for j in joints]
        index = {j: k for k, j in enumerate(joints)}
        parents = [index[int(self.parents[j])] if self.parents[j] >= 0 else -1 for j in joints]
        return Skeleton([self.names[j] for j in joints], np.array(parents), self.offsets[joints].copy(),
                        [self.channels[j] for j in joints],
                        {index[j]: off.copy() for j, off in self.end_sites.items() if j in index})

    def copy(self) -> "Skeleton":
        return dataclasses.replace(
            self,
            names=list(self.names),
            parents=self.parents.copy(),
            offsets=self.offsets.copy(),
            channels=list(self.channels),
            end_sites={k: v.copy() for k, v in self.end_sites.items()},
        )

    def unchecked_copy(self) -> "Skeleton":
        """:meth:`copy` without ``__post_init__``'s checks and conversions, for a skeleton known to
        be unchanged since it passed them (the BVH reader's cache of parsed hierarchies)."""
        new = object.__new__(type(self))
        new.names = list(self.names)
        new.parents = self.parents.copy()
        new.offsets = self.offsets.copy()
        new.channels = list(self.channels)
        new.end_sites = {k: v.copy() for k, v in self.end_sites.items()}
        return new


@dataclass
class Motion:
    """Per-frame local joint transforms.

    rotations:    (F, J, 3, 3) local rotation matrices
    translations: (F, J, 3) local translations: the BVH position channels for
                  joints that have them (the root's global position), the rest
                  offset for every other joint
    frame_time:   seconds per frame
    """

    rotations: np.ndarray
    translations: np.ndarray
    frame_time: float

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def root_position(self) -> np.ndarray:
        """(F, 3) global root position."""
        return self.translations[:, 0]

    def copy(self) -> "Motion":
        return Motion(self.rotations.copy(), self.translations.copy(), self.frame_time)


def rest_motion(skeleton: Skeleton, num_frames: int = 1, frame_time: float = 1 / 30) -> Motion:
    """A motion that holds the rest pose (identity rotations, rest offsets)."""
    rot = rotations.identity((num_frames, skeleton.num_joints))
    trans = np.broadcast_to(skeleton.offsets, (num_frames, skeleton.num_joints, 3)).copy()
    return Motion(rot, trans, frame_time)


def forward_kinematics(parents: np.ndarray, rotations_local: np.ndarray, translations: np.ndarray):
    """Global positions and rotations.

    parents: (J,), rotations_local: (F, J, 3, 3), translations: (F, J, 3).
    Returns (positions (F, J, 3), rotations_global (F, J, 3, 3)).
    """
    global_rot = np.empty_like(rotations_local)
    positions = np.empty(translations.shape, dtype=np.float64)
    global_rot[:, 0] = rotations_local[:, 0]
    positions[:, 0] = translations[:, 0]
    # Products written straight into the outputs (out=): no temporaries, half the time per joint.
    columns = positions[..., None]  # (F, J, 3, 1) view: G @ t as a matrix product
    translation_columns = translations[..., None]
    for j in range(1, len(parents)):
        p = parents[j]
        parent_rot = global_rot[:, p]
        np.matmul(parent_rot, rotations_local[:, j], out=global_rot[:, j])
        np.matmul(parent_rot, translation_columns[:, j], out=columns[:, j])
        np.add(positions[:, j], positions[:, p], out=positions[:, j])
    return positions, global_rot


def fk_positions(parents: np.ndarray, rotations_local: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """The positions (F, J, 3) of :func:`forward_kinematics`, bit for bit, with less work: no global
    rotations of leaf joints (no child needs them), and a joint whose translation is the same in
    every frame (a rest offset) gets ``G_parent @ t`` of all frames from one (3F, 3) @ (3,)
    product, the same BLAS dot products as F (3, 3) @ (3, 1) ones. parents: (J,),
    rotations_local: (F, J, 3, 3), translations: (F, J, 3)."""
    parents = [int(p) for p in parents]
    has_child = [False] * len(parents)
    for p in parents[1:]:
        has_child[p] = True
    num_frames = rotations_local.shape[0]
    bits = translations.view(np.int64) if translations.dtype == np.float64 else None
    constant = (bits == bits[:1]).all(axis=(0, 2)) if bits is not None and num_frames else None
    # Joint-major global rotations: each joint's (F, 3, 3) is contiguous (the products do not depend on it).
    global_rot = np.empty((len(parents),) + rotations_local.shape[:1] + (3, 3), dtype=rotations_local.dtype)
    positions = np.empty(translations.shape, dtype=np.float64)
    global_rot[0] = rotations_local[:, 0]
    positions[:, 0] = translations[:, 0]
    columns = positions[..., None]
    translation_columns = translations[..., None]
    for j in range(1, len(parents)):
        p = parents[j]
        parent_rot = global_rot[p]
        if has_child[j]:
            np.matmul(parent_rot, rotations_local[:, j], out=global_rot[j])
        if constant is not None and constant[j]:
            moved = np.dot(parent_rot.reshape(-1, 3), translations[0, j]).reshape(num_frames, 3)
            np.add(moved, positions[:, p], out=positions[:, j])
            continue
        np.matmul(parent_rot, translation_columns[:, j], out=columns[:, j])
        np.add(positions[:, j], positions[:, p], out=positions[:, j])
    return positions


def motion_positions(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """(F, J, 3) global joint positions of ``motion`` on ``skeleton``."""
    return forward_kinematics(skeleton.parents, motion.rotations, motion.translations)[0]


def end_site_positions(skeleton: Skeleton, motion: Motion) -> dict[int, np.ndarray]:
    """Global End Site positions, joint index -> (F, 3)."""
    positions, global_rot = forward_kinematics(skeleton.parents, motion.rotations, motion.translations)
    out = {}
    for j, off in skeleton.end_sites.items():
        g = global_rot[:, j]
        out[j] = positions[:, j] + g @ off
    return out
