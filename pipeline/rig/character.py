"""A rig: one character's or target's skeleton, as ingest, retargeting, evaluation and export use it.

    rig = dataset.character("Aj")              # a character of an ingested dataset
    rig = Rig.from_row(row)                    # a skeletons.parquet / RESULTS/targets.parquet row
    rig = Rig.from_skeletons(name, kept, kept_index, original, groups, source_path=path, source_sha256=sha)
    row = rig.row()                            # the row again (SKELETON_SCHEMA)

A :class:`Rig` is what a row of :data:`pipeline.store.shards.SKELETON_SCHEMA` describes, plus where it
was read from (``origin``); ``Rig.from_row(row).row() == row``. Arrays are in BVH units; the
kept skeleton's joints are J, the original's J_original.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.rig.features import root_rest_height, skeleton_height
from pipeline.rig.skeleton import Skeleton
from pipeline.rig.world import (
    BodyFrame, BodyFrameError, NoPoseError, body_frame, body_landmarks, rest_stands, rotated_skeleton, world_frame,
)


def stands_at_rest(skeleton: Skeleton) -> bool:
    """True unless ``skeleton``'s rest pose is found to be no pose (a rig whose limbs cannot be found
    counts as standing: nothing about it can be told from them)."""
    try:
        return rest_stands(skeleton)
    except BodyFrameError:
        return True


def rest_root_height(skeleton: Skeleton) -> float:
    """The root's rest height (:func:`pipeline.rig.features.root_rest_height`) along the rig's own up
    axis (:func:`pipeline.rig.world.body_frame`): +Y for a Y-up rig (computed exactly as before), +Z for a
    Z-up one. A rig whose rest pose does not stand is an error that says so; a rig whose limbs
    cannot be found keeps the Y-up reading (its groups are checked, with their own message, first),
    and so does one whose offsets overflow float32 (ingest rejects it for that, naming the joint)."""
    with np.errstate(over="ignore"):
        if not np.isfinite(skeleton.offsets.astype(np.float32)).all():
            return root_rest_height(skeleton)
    try:
        frame = body_frame(skeleton)
    except BodyFrameError as error:
        try:
            marks = body_landmarks(skeleton)
        except BodyFrameError:
            return root_rest_height(skeleton)
        if not rest_stands(skeleton, marks):
            raise NoPoseError("the rest pose is no pose (its legs do not point away from the spine, as in "
                              "MotionBuilder exports whose bones lie along their parents' X axes), and no frames "
                              "were given to take a bind pose from") from None
        raise ValueError(str(error)) from None
    return root_rest_height(skeleton, None if np.array_equal(frame.up, [0.0, 1.0, 0.0]) else frame.up)


def floor_root_height(skeleton: Skeleton, root_height: float, up_axis: int = 1) -> float:
    """The rest height of the root above the rig's floor, the BVH origin plane: the root offset's
    ``up_axis`` component, where the rest pose stands on that plane (its lowest joint at most 10%
    of ``root_height`` above it, and not below it); else ``root_height`` (the height above the
    lowest joint: a rig whose root sits at the origin, or floats). Mixamo's Goblin_m: 100.48
    against 99.02 cm. ``skeleton`` in a world with ``up_axis`` up (the canonical one: Y)."""
    above_floor = float(skeleton.offsets[0][up_axis])
    lowest = above_floor - float(root_height)  # the lowest rest joint's height above the origin plane
    if root_height > 0 and -1e-6 * root_height <= lowest <= 0.1 * root_height:
        return above_floor
    return float(root_height)


def _skeleton_from_row(row: dict, prefix: str = "") -> Skeleton:
    """The kept (``prefix=""``) or original (``prefix="original_"``) Skeleton of a skeleton row."""
    names = row[f"{prefix}names" if prefix else "joint_names"]
    end_j = row[f"{prefix}end_site_joints"]
    end_off = np.array(row[f"{prefix}end_site_offsets"], dtype=np.float64).reshape(-1, 3)
    return Skeleton(
        names=list(names),
        parents=np.array(row[f"{prefix}parents"]),
        offsets=np.array(row[f"{prefix}offsets"], dtype=np.float64).reshape(-1, 3),
        channels=[tuple(c.split()) for c in row[f"{prefix}channels"]],
        end_sites={int(j): end_off[k] for k, j in enumerate(end_j)},
    )


def _skeleton_columns(skeleton: Skeleton, prefix: str = "") -> dict:
    """The columns of a skeleton row that describe ``skeleton`` (the kept one, or ``original_``)."""
    end_j = sorted(skeleton.end_sites)
    return {
        f"{prefix}names" if prefix else "joint_names": list(skeleton.names),
        f"{prefix}parents": skeleton.parents.astype(np.int32).tolist(),
        f"{prefix}offsets": skeleton.offsets.reshape(-1).tolist(),
        f"{prefix}channels": [" ".join(c) for c in skeleton.channels],
        f"{prefix}end_site_joints": end_j,
        f"{prefix}end_site_offsets": [float(v) for j in end_j for v in skeleton.end_sites[j]],
    }


@dataclass
class Rig:
    """One rig: a character of an ingested dataset, or a retargeting target read from a BVH file.

    name:            the character (or target) name
    skeleton:        the kept joints (after the joint policy / SAN split), J joints
    original:        the full rig of the source file (every joint), for BVH export
    kept_index:      (J,) int64, kept joint -> index in ``original``
    groups:          six lists of kept joint indices (pipeline.rig.groups.GROUP_NAMES order)
    tpose:           (J, 3) float64 rest positions of the kept joints relative to the root
    height:          SAN height (pipeline.rig.features.skeleton_height), BVH units
    root_height:     rest height of the root above the lowest joint or End Site, BVH units
    topology:        the kept skeleton's topology signature (Skeleton.topology_signature)
    variant:         "" for a file's own rig, "san_split" for a derived ``_m`` rig
    base_character:  the character a variant was derived from ("" otherwise)
    source_path:     the file whose hierarchy defined the rig
    source_sha256:   that file's content hash
    origin:          where this rig was read from: "dataset" (a dataset row) or the BVH file's path
    bind:            (J, 3, 3) for a rig whose rest pose is no pose: the global rotations of the frame
                     its bind pose was taken from (pipeline.rig.bind); None for a rig whose rest stands.
                     Not a column: recomputed from the defining clip (pipeline.store.dataset) or file.
    """

    name: str
    skeleton: Skeleton
    original: Skeleton
    kept_index: np.ndarray
    groups: list[list[int]]
    tpose: np.ndarray
    height: float
    root_height: float
    topology: str
    variant: str = ""
    base_character: str = ""
    source_path: str = ""
    source_sha256: str = ""
    origin: str = "dataset"
    bind: np.ndarray | None = None

    @property
    def joint_names(self) -> list[str]:
        return self.skeleton.names

    def body_frame(self) -> BodyFrame:
        """The kept skeleton's body frame in its own world (:func:`pipeline.rig.world.world_frame`,
        from the rest pose). Raises :class:`pipeline.rig.world.BodyFrameError`."""
        return world_frame(self.skeleton, what=self.name)

    def canonical(self):
        """(this rig in the canonical bind and world, its :class:`pipeline.rig.bind.Canonical`): the bind
        pose applied (a rig whose rest is no pose), then the world turned onto Y up, +Z forward
        (:mod:`pipeline.rig.world`). A rig canonical already comes back itself. Raises
        :class:`pipeline.rig.world.BodyFrameError` (e.g. a no-pose rig without a bind)."""
        from pipeline.rig.bind import Canonical, bound_skeleton

        rig = self
        if self.bind is not None:
            skeleton = bound_skeleton(self.skeleton, self.bind)
            rig = replace(self, skeleton=skeleton, tpose=skeleton.rest_positions(), bind=None)
        frame = world_frame(rig.skeleton, what=self.name)
        return rig.in_canonical_world(frame), Canonical(self.skeleton.parents, frame, self.bind)

    def in_canonical_world(self, frame: BodyFrame | None = None) -> "Rig":
        """This rig with its world turned onto the canonical one (Y up, +Z forward; ``frame``
        defaults to :meth:`body_frame`): the kept and original skeletons rotated, the T-pose too;
        heights unchanged. A rig in the canonical world already is returned itself."""
        frame = frame or self.body_frame()
        if frame.is_canonical:
            return self
        world = frame.world
        return replace(self, skeleton=rotated_skeleton(self.skeleton, world),
                       original=rotated_skeleton(self.original, world),
                       tpose=np.asarray(self.tpose, dtype=np.float64) @ world.T)

    @classmethod
    def from_skeletons(cls, name: str, skeleton: Skeleton, kept_index, original: Skeleton, groups, *,
                       variant: str = "", base_character: str = "", source_path: str = "", source_sha256: str = "",
                       origin: str = "dataset", motion=None, bind_frame: int | None = None,
                       root_height: float | None = None, positions: np.ndarray | None = None) -> "Rig":
        """A rig from its kept and original skeletons and groups; the T-pose, heights and topology
        are computed here (as ingest records them). ``motion`` (a :class:`pipeline.rig.skeleton.Motion`
        of the kept joints): where the rest pose is no pose, the bind pose is taken from it
        (:mod:`pipeline.rig.bind`; ``bind_frame``, else the first standing frame) and the root height
        read there; without it such a rig raises :class:`pipeline.rig.world.NoPoseError`. ``root_height``
        given is taken as it is (ingest's NaN for a no-pose file in which the body never stands);
        ``positions`` (F, J, 3): the motion's FK, when the caller has it."""
        bind = None
        if root_height is None and motion is not None and (bind_frame is not None or not stands_at_rest(skeleton)):
            from pipeline.rig.bind import bind_rotations, bound_skeleton

            bind = bind_rotations(skeleton, motion.rotations, motion.translations, bind_frame, what=name,
                                  positions=positions)
            root_height = rest_root_height(bound_skeleton(skeleton, bind))
        elif root_height is None:
            root_height = rest_root_height(skeleton)
        return cls(name=name, skeleton=skeleton, original=original, bind=bind,
                   kept_index=np.array([int(j) for j in kept_index], dtype=np.int64),
                   groups=[[int(j) for j in g] for g in groups], tpose=skeleton.rest_positions(),
                   height=skeleton_height(skeleton, groups), root_height=root_height,
                   topology=skeleton.topology_signature(), variant=variant, base_character=base_character,
                   source_path=source_path, source_sha256=source_sha256, origin=origin)

    @classmethod
    def from_row(cls, row: dict, origin: str = "dataset") -> "Rig":
        """The rig of a skeleton row (DATASET/skeletons.parquet or RESULTS/targets.parquet)."""
        return cls(name=row["character"], skeleton=_skeleton_from_row(row),
                   original=_skeleton_from_row(row, "original_"),
                   kept_index=np.array(row["kept_index"], dtype=np.int64), groups=[list(g) for g in row["groups"]],
                   tpose=np.array(row["tpose"], dtype=np.float64).reshape(-1, 3),
                   height=float(row["height"]), root_height=float(row["root_height"]), topology=row["topology"],
                   variant=row["variant"], base_character=row["base_character"], source_path=row["source_path"],
                   source_sha256=row["source_sha256"], origin=origin)

    def row(self) -> dict:
        """The rig as one skeleton row (:data:`pipeline.store.shards.SKELETON_SCHEMA`), e.g. for
        skeletons.parquet or RESULTS/targets.parquet (``origin`` is not a column)."""
        return {
            "character": self.name, "variant": self.variant, "base_character": self.base_character,
            "source_path": self.source_path, "source_sha256": self.source_sha256,
            **_skeleton_columns(self.skeleton),
            "tpose": np.asarray(self.tpose, dtype=np.float64).reshape(-1).tolist(),
            "height": self.height, "root_height": self.root_height,
            "groups": [list(g) for g in self.groups], "topology": self.topology,
            "kept_index": [int(j) for j in self.kept_index],
            **_skeleton_columns(self.original, "original_"),
        }
