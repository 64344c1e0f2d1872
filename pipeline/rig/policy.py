"""Joint policies: which joints of a rig the model sees.

A policy is data (SPEC.md, "Joint policy"): a TOML file with

    name = "mixamo"
    drop_substrings = ["finger", "thumb", ...]   # drop the joint and its subtree
    keep_substrings = ["Hips", "Spine", ...]     # keep only joints whose name contains one

Matching is on namespace-stripped names and case-insensitive. Built-in
policies live in ``pipeline/rig/builtin/<name>.toml`` (``mixamo``, ``cmu``);
``auto`` (:class:`pipeline.rig.roles.RolePolicy`) is code: it keeps joints by
their body role, whatever the naming convention. ``load_policy`` takes a
built-in name or a path; :func:`policy_from_dict` rebuilds any of them from
``to_dict()`` (a dataset manifest's ``options.policy``).

Removing a joint keeps the motion of its kept descendants: the removed
joint's local rotation is composed into its kept children
(``L'_child = L_removed @ L_child``) and its rest offset is added to theirs.
That is exact when the removed joint does not rotate; otherwise
:func:`removal_fk_error` measures the error it introduces.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.rig.policy_names import BUILTIN_DIR, builtin_policies
from pipeline.rig.skeleton import Motion, Skeleton, fk_positions, strip_namespace


class PolicyError(ValueError):
    """A policy file that cannot be used, or a skeleton a policy cannot apply to."""


@dataclass(frozen=True)
class JointPolicy:
    name: str
    drop_substrings: tuple[str, ...]
    keep_substrings: tuple[str, ...]
    description: str = ""

    def is_dropped(self, name: str) -> bool:
        low = strip_namespace(name).lower()
        return any(s.lower() in low for s in self.drop_substrings)

    def is_kept(self, name: str) -> bool:
        low = strip_namespace(name).lower()
        return any(s.lower() in low for s in self.keep_substrings)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "drop_substrings": list(self.drop_substrings),
            "keep_substrings": list(self.keep_substrings),
        }


def load_policy(name_or_path: str | Path) -> JointPolicy:
    """A built-in policy by name (``mixamo``, ``cmu``, ``auto``) or a TOML policy file."""
    if str(name_or_path) == "auto":
        from pipeline.rig.roles import RolePolicy

        return RolePolicy()
    path = Path(name_or_path)
    if not path.suffix and str(name_or_path) in builtin_policies():
        path = BUILTIN_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise PolicyError(
            f"{name_or_path}: no such policy file (built-in policies: {', '.join(builtin_policies())})"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise PolicyError(f"{path}: not a valid TOML policy: {error}") from None
    for key in ("keep_substrings",):
        if key not in data:
            raise PolicyError(f"{path}: missing key {key!r}")
    for key in ("drop_substrings", "keep_substrings"):
        value = data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise PolicyError(f"{path}: {key!r} must be a list of non-empty strings")
    return JointPolicy(
        name=str(data.get("name", path.stem)),
        drop_substrings=tuple(data.get("drop_substrings", [])),
        keep_substrings=tuple(data["keep_substrings"]),
        description=str(data.get("description", "")),
    )


def policy_from_dict(data: dict) -> JointPolicy:
    """The policy whose ``to_dict()`` is ``data`` (lists or tuples)."""
    if data.get("kind") == "roles":
        from pipeline.rig.roles import RolePolicy

        return RolePolicy(**{k: v for k, v in data.items() if k != "kind"})
    return JointPolicy(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def select_joints(skeleton: Skeleton, policy: JointPolicy) -> np.ndarray:
    """Indices (sorted) of the joints the policy keeps. The root must be kept.
    (Cached on the policy and the skeleton's names and parents: a library's clips share rigs.)
    A policy with a ``select(skeleton)`` method (``auto``) chooses for itself; its errors
    (:class:`pipeline.rig.roles.RoleError`) become :class:`PolicyError`."""
    if hasattr(policy, "select"):
        from pipeline.rig.roles import RoleError

        try:
            return policy.select(skeleton)
        except RoleError as error:
            raise PolicyError(f"policy {policy.name!r}: {error}") from None
    key = (tuple(skeleton.names), tuple(int(p) for p in skeleton.parents))
    try:
        hash(policy)
    except TypeError:  # a policy built with lists: not cacheable
        return np.array(_kept_joints.__wrapped__(policy, *key), dtype=np.int64)
    return np.array(_kept_joints(policy, *key), dtype=np.int64)


@functools.lru_cache(maxsize=256)
def _kept_joints(policy: JointPolicy, names: tuple[str, ...], parents: tuple[int, ...]) -> tuple[int, ...]:
    dropped = [False] * len(names)
    for j, name in enumerate(names):
        parent = parents[j]
        dropped[j] = policy.is_dropped(name) or (parent >= 0 and dropped[parent])
    kept = [j for j, name in enumerate(names) if not dropped[j] and policy.is_kept(name)]
    if not kept or kept[0] != 0:
        raise PolicyError(
            f"policy {policy.name!r} removes the root joint {names[0]!r}; "
            "the root must match one of keep_substrings"
        )
    return tuple(kept)


def reduce_skeleton(skeleton: Skeleton, kept: np.ndarray) -> Skeleton:
    """The skeleton with only ``kept`` joints; each keeps its nearest kept ancestor
    as parent, with the removed joints' rest offsets added to its offset. End Sites
    of kept joints stay; those of removed joints go."""
    new_index = {int(j): k for k, j in enumerate(kept)}
    parents, offsets = [], []
    for j in kept:
        offset = skeleton.offsets[j].copy()
        a = skeleton.parents[j]
        while a >= 0 and int(a) not in new_index:
            offset += skeleton.offsets[a]
            a = skeleton.parents[a]
        parents.append(new_index[int(a)] if a >= 0 else -1)
        offsets.append(offset)
    return Skeleton(
        names=[skeleton.names[j] for j in kept],
        parents=np.array(parents),
        offsets=np.array(offsets),
        channels=[skeleton.channels[j] for j in kept],
        end_sites={new_index[j]: off.copy() for j, off in skeleton.end_sites.items() if j in new_index},
    )


#: A removed joint whose local rotation is further than this from the identity (largest matrix entry)
#: in some frame turns its kept children; one that differs between frames by no more than this
#: stands still (an exporter's constant rest-frame rotation, as a MotionBuilder layout's ``Pelvis``).
TURNED = 1e-6


def still_turned_offset(own: np.ndarray, removed) -> np.ndarray | None:
    """(3,) the exact offset of a kept joint below removed joints that all stand still and one of
    which is turned (:data:`TURNED`): ``own`` (F, 3) the kept joint's translation, ``removed`` its
    removed ancestors nearest first as ((F, 3, 3) local rotations, (F, 3) translations). FK through
    them puts the joint at ``t_n + R_n (... (t_1 + R_1 own))`` from its kept parent, which is then one
    constant; None where nothing is turned or something moves (the removal is then the usual sum of
    offsets, exact only for unturned joints; ``policy_fk_error`` reports the rest)."""
    if not any(np.abs(rotation - np.eye(3)).max() > TURNED for rotation, _ in removed):
        return None
    if any(np.ptp(rotation, axis=0).max() > TURNED for rotation, _ in removed):
        return None
    placed = np.asarray(own, dtype=np.float64)
    for rotation, translation in removed:
        placed = np.einsum("fab,fb->fa", rotation, placed) + translation
    scale = max(1.0, float(np.abs(placed).max()))
    if np.ptp(placed, axis=0).max() > TURNED * scale:
        return None
    return placed[0].copy()


def still_turns(skeleton: Skeleton, motion: Motion, kept: np.ndarray) -> dict[int, np.ndarray]:
    """Kept position -> its exact offset (:func:`still_turned_offset`), for each kept joint below
    still, turned removed joints; empty for every rig whose removed joints rest at the identity (as
    Mixamo's and CMU's do)."""
    kept_set = set(int(j) for j in kept)
    out = {}
    for k, j in enumerate(int(j) for j in kept):
        if k == 0:
            continue  # a new root below removed joints: reduce_motion places it exactly
        chain, a = [], int(skeleton.parents[j])
        while a >= 0 and a not in kept_set:
            chain.append(a)
            a = int(skeleton.parents[a])
        if not chain:
            continue
        offset = still_turned_offset(motion.translations[:, j],
                                     [(motion.rotations[:, r], motion.translations[:, r]) for r in chain])
        if offset is not None:
            out[k] = offset
    return out


def reduce(skeleton: Skeleton, motion: Motion | None, kept: np.ndarray) -> tuple[Skeleton, Motion | None]:
    """The skeleton and motion of the ``kept`` joints: :func:`reduce_skeleton`, its offsets below
    still, turned removed joints made exact (:func:`still_turns`, when a motion is given), and
    :func:`reduce_motion`."""
    reduced = reduce_skeleton(skeleton, kept)
    if motion is None:
        return reduced, None
    turns = still_turns(skeleton, motion, kept)
    if turns:
        reduced = reduced.copy()
        for k, offset in turns.items():
            reduced.offsets[k] = offset
    return reduced, reduce_motion(skeleton, motion, kept, reduced, turns)


def reduce_motion(skeleton: Skeleton, motion: Motion, kept: np.ndarray, reduced: Skeleton,
                  turns: dict[int, np.ndarray] | None = None) -> Motion:
    """The motion on ``reduced``: removed ancestors' rotations composed into each kept joint;
    ``turns`` (:func:`still_turns`): kept positions whose translation is that exact offset."""
    kept_set = set(int(j) for j in kept)
    rot = motion.rotations[:, np.asarray(kept, dtype=np.int64)]  # an index array: a copy
    trans = np.broadcast_to(reduced.offsets, (motion.num_frames, len(kept), 3)).copy()
    for k, j in enumerate(kept):
        if skeleton.has_position_channels(int(j)):
            # The channel replaces the joint's own offset; removed ancestors' rest offsets still add.
            trans[:, k] = motion.translations[:, j] + (reduced.offsets[k] - skeleton.offsets[j])
        a = skeleton.parents[j]
        chain = []
        while a >= 0 and int(a) not in kept_set:
            chain.append(int(a))
            a = skeleton.parents[a]
        for removed in chain:  # nearest first: L' = L_far @ ... @ L_near @ L_j
            rot[:, k] = motion.rotations[:, removed] @ rot[:, k]
        if k == 0 and chain:  # a new root below removed joints (a floor root): P = P_a + R_a @ (... t), exactly
            placed = motion.translations[:, j].copy()
            for removed in chain:
                placed = np.einsum("fab,fb->fa", motion.rotations[:, removed], placed) + motion.translations[:, removed]
            trans[:, 0] = placed
    for k, offset in (turns or {}).items():
        trans[:, k] = offset
    return Motion(rot, trans, motion.frame_time)


def with_ancestors(skeleton: Skeleton, joints: np.ndarray) -> np.ndarray:
    """Sorted indices of ``joints`` and all their ancestors (what FK of them needs)."""
    needed = set()
    for j in joints:
        j = int(j)
        while j >= 0 and j not in needed:
            needed.add(j)
            j = int(skeleton.parents[j])
    return np.array(sorted(needed), dtype=np.int64)


def below_removed(skeleton: Skeleton, kept_set: set[int]) -> list[bool]:
    """For each joint: does it have an ancestor outside ``kept_set``? (One pass, parents first.)"""
    parents = [int(p) for p in skeleton.parents]
    under = [False] * len(parents)
    for j in range(1, len(parents)):
        p = parents[j]
        under[j] = p not in kept_set or under[p]
    return under


def removal_fk_error(skeleton: Skeleton, motion: Motion, kept: np.ndarray, reduced: Skeleton,
                     reduced_motion: Motion, after: np.ndarray | None = None) -> float:
    """Largest distance (BVH units) between a kept joint's FK position before and
    after the removal, over all frames (FK runs over the kept joints and their
    ancestors only). ``after``: the FK positions of ``reduced_motion``, when the caller
    has them. When no ancestor of a kept joint was removed, the kept joints' rotations and
    translations are the original ones, so the error is exactly 0 (no FK of the original).
    Likewise for every kept joint below no removed joint: its FK before and after is the same
    product of the same values, so (when ``after`` is finite) the FK before runs only over the
    removed joints' kept descendants and their ancestors; the largest error is the same number."""
    needed = with_ancestors(skeleton, kept)
    if after is None:
        after = fk_positions(reduced.parents, reduced_motion.rotations, reduced_motion.translations)
    finite = bool(np.isfinite(after).all())
    if len(needed) == len(kept) and finite:
        return 0.0
    compared = kept
    if finite:  # only the kept joints with a removed ancestor can differ
        under = below_removed(skeleton, set(int(j) for j in kept))
        below = [j for j in (int(k) for k in kept) if under[j]]
        compared = np.array(below, dtype=np.int64)
        needed = with_ancestors(skeleton, compared)
    position = {int(j): k for k, j in enumerate(needed)}
    sub_parents = np.array([position[int(skeleton.parents[j])] if skeleton.parents[j] >= 0 else -1 for j in needed])
    before = fk_positions(sub_parents, motion.rotations[:, needed], motion.translations[:, needed])
    before = before[:, [position[int(j)] for j in compared]]
    if compared is not kept:
        row = {int(j): k for k, j in enumerate(kept)}
        after = after[:, [row[int(j)] for j in compared]]
    return float(np.abs(before - after).max()) if before.size else 0.0


def apply_policy(skeleton: Skeleton, motion: Motion | None, policy: JointPolicy):
    """Apply ``policy``. Returns (reduced skeleton, reduced motion or None, kept indices)."""
    kept = select_joints(skeleton, policy)
    reduced, reduced_motion = reduce(skeleton, motion, kept)
    return reduced, reduced_motion, kept
