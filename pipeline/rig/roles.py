"""Joint roles found automatically (issue 9, item 1), and the ``auto`` joint policy built on them.

A *role* names what a joint is in the body, whatever the rig's naming convention:

* centre: ``hips`` (where the legs and the spine meet), ``spine_1`` .. ``spine_N`` (bottom up,
  every joint strictly between the hips and the neck on the way to the head), ``neck``, ``head``;
  ``root`` when the file's root joint is not the hips (a UE ``root`` on the ground);
* per side (``left_`` / ``right_``): ``clavicle``, ``upper_arm``, ``forearm``, ``hand``,
  ``thigh``, ``shin``, ``foot``, ``toe``;
* optional end joints: ``head_end``, ``left_toe_end``, ``right_toe_end`` (a childless joint
  right below the head or a toe named like an end: Mixamo ``HeadTop_End``, Biped ``Toe0Nub``).

Mixamo ``LeftArm``, UE ``upperarm_l``, Rigify ``DEF-upper_arm.L``, CMU ``LeftShoulder``, Biped
``Bip01 L UpperArm``, Daz ``lShldrBend`` and SMPL ``left_shoulder`` are all ``left_upper_arm``.

How roles are found (names, hierarchy and rest geometry together):

1. *Names* find the chain ends only: per side, the shallowest joint named like a hand or wrist
   and the shallowest named like a foot or ankle; the head is the shallowest centre joint named
   ``head``. Names never decide between "shoulder" meanings: they differ between conventions.
2. *Hierarchy* finds the rest. The spine top is the lowest common ancestor of the two hands
   (where the arms branch off the upper spine); the hips are the lowest common ancestor of the
   two feet and the spine top (the two legs go down from there, the spine goes up). Walking up
   from a hand, skipping twist / roll / numbered segment bones (``DEF-forearm.L.001``), the
   first joint is the forearm, the next the upper arm, and the topmost joint below the spine
   top is the clavicle; joints between the clavicle and the upper arm stay (SAN's
   ``LeftShoulder_split``). Walking up from a foot: shin, then thigh; joints between the hips
   and a thigh (Mixamo ``Pelvis``, CMU ``LHipJoint``, Daz ``pelvis``) are dropped. The toe is
   the shallowest joint below the foot named like a toe (``toe``, ``toebase``, ``ball``), else
   the foot's only child (SMPL ``left_foot``). The neck is the first joint named ``neck`` on the
   way from the hips to the head, else the spine top's child on that way.
3. *Rest geometry* decides what names do not say: a hand or foot whose name has no side is
   left when it sits at larger x than the hips (the Y-up, +Z-facing convention of Mixamo and
   the CMU release: left is +X); a rig with no joint named ``head`` (Rigify's ``DEF-spine.006``)
   has its neck at the spine top's centred child that continues the spine's name stem
   (``DEF-spine.004`` above the arms' ``DEF-spine.003``) or else reaches highest, and its head
   at the end of that stem's run (or the neck's highest centred child).

Fingers, twist / roll / helper / IK bones and accessories have no role; the ``auto`` policy
(:class:`RolePolicy`) keeps the role joints and the joints between them and drops the rest,
which :func:`pipeline.rig.policy.apply_policy` composes into their kept children as for any policy.
Positions are in BVH units, Y up.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field

import numpy as np

from pipeline.rig.joint_words import GROUP_NAMES, joint_side, name_tokens
from pipeline.rig.skeleton import Skeleton, strip_namespace

SIDES = ("left", "right")
ARM_ROLES = ("clavicle", "upper_arm", "forearm", "hand")
LEG_ROLES = ("thigh", "shin", "foot", "toe")
#: Roles every rig must have (the spine needs at least ``spine_1`` too).
REQUIRED_ROLES = ("hips", "spine_1", "neck", "head") + tuple(
    f"{side}_{role}" for side in SIDES for role in ARM_ROLES + LEG_ROLES)
OPTIONAL_ROLES = ("root", "head_end", "left_toe_end", "right_toe_end")

_FINGER_WORDS = {"finger", "fingers", "thumb", "index", "middle", "ring", "pinky", "pinkie", "little", "carpal",
                 "metacarpal", "palm"}
_HELPER_WORDS = {"twist", "roll", "helper", "ik", "fk", "pole", "target", "ctrl", "ctl", "mch", "org",
                 "corrective", "socket", "attach", "weapon", "prop", "jiggle", "dyn", "ref"}
_END_WORDS = {"end", "nub", "top", "tip", "site"}
_HAND_WORDS = {"hand", "wrist"}
_FOOT_WORDS = {"foot", "ankle"}
_TOE_WORDS = {"toe", "toebase", "toes", "ball"}
_SEGMENT = re.compile(r"[._]\d+$")  # Rigify's DEF-forearm.L.001: a segment of the bone above


class RoleError(ValueError):
    """A rig whose body roles cannot all be found."""


@dataclass(frozen=True)
class RoleMap:
    """The roles of one skeleton (indices into that skeleton).

    roles:   role name -> joint index (:data:`REQUIRED_ROLES`, every ``spine_k``, and the optional
             ones found)
    kept:    sorted indices the ``auto`` policy keeps: role joints and the joints between them
    dropped: joint index -> why the ``auto`` policy drops it
    """

    roles: dict[str, int]
    kept: tuple[int, ...]
    dropped: dict[int, str] = field(default_factory=dict)

    def role_of(self) -> dict[int, str]:
        """joint index -> role name (joints without a role are absent)."""
        return {j: role for role, j in self.roles.items()}

    @property
    def spine(self) -> list[int]:
        """The spine joints, bottom up."""
        k, out = 1, []
        while f"spine_{k}" in self.roles:
            out.append(self.roles[f"spine_{k}"])
            k += 1
        return out

    def groups(self, skeleton: Skeleton) -> list[list[int]]:
        """The six body-part groups (:data:`pipeline.rig.groups.GROUP_NAMES` order) of the kept joints,
        from the roles: the legs share the hips with the torso, the arms and the head share the spine
        top (the clavicles' common parent) with the torso. Indices into ``skeleton`` (this map's)."""
        kept = set(self.kept)
        roles = self.roles
        top = int(skeleton.parents[roles["left_clavicle"]])
        children = skeleton.children()

        def below(start: int) -> set[int]:
            out, todo = set(), [start]
            while todo:
                j = todo.pop()
                out.add(j)
                todo.extend(children[j])
            return out & kept

        groups = {"torso": set(_path(skeleton, top)) & kept}
        arms = set()
        for side in SIDES:
            groups[f"{side}_leg"] = {roles["hips"]} | below(roles[f"{side}_thigh"])
            groups[f"{side}_arm"] = {top} | below(roles[f"{side}_clavicle"])
            arms |= groups[f"{side}_arm"]
        groups["head"] = {top} | (below(top) - arms)
        return [sorted(groups[g]) for g in GROUP_NAMES]


def _path(skeleton: Skeleton, j: int) -> list[int]:
    """Root to j, inclusive."""
    out = []
    while j >= 0:
        out.append(int(j))
        j = int(skeleton.parents[j])
    return out[::-1]


def _lca(skeleton: Skeleton, joints: list[int]) -> int:
    paths = [_path(skeleton, j) for j in joints]
    n = 0
    while all(len(p) > n for p in paths) and len({p[n] for p in paths}) == 1:
        n += 1
    return paths[0][n - 1]


def _stem(tokens: list[str]) -> tuple[str, ...]:
    """Name tokens without numbers and side words: DEF-spine.004 -> ("def", "spine")."""
    return tuple(t for t in tokens if not t.isdigit() and t not in ("l", "r", "left", "right"))


def find_roles(skeleton: Skeleton) -> RoleMap:
    """The :class:`RoleMap` of ``skeleton`` (module docstring: how). Raises :class:`RoleError`
    naming every missing role and how to override. (Cached on names, parents and offsets.)"""
    return _find_roles(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents),
                       np.ascontiguousarray(skeleton.offsets, dtype=np.float64).tobytes())


@functools.lru_cache(maxsize=256)
def _find_roles(names: tuple[str, ...], parents: tuple[int, ...], offsets: bytes) -> RoleMap:
    skeleton = Skeleton(list(names), np.array(parents), np.frombuffer(offsets).reshape(-1, 3),
                        [()] * len(names))
    return _Finder(skeleton).run()


class _Finder:
    def __init__(self, skeleton: Skeleton):
        self.s = skeleton
        self.n = skeleton.num_joints
        self.children = skeleton.children()
        self.tokens = [name_tokens(name) for name in skeleton.names]
        self.rest = skeleton.rest_positions()
        extent = np.ptp(self.rest, axis=0) if self.n > 1 else np.zeros(3)
        self.scale = float(max(extent.max(), 1e-9))
        self.depth = [0] * self.n
        for j in range(1, self.n):
            self.depth[j] = self.depth[int(skeleton.parents[j])] + 1
        self.finger = [bool(set(t) & _FINGER_WORDS) for t in self.tokens]
        self.helper = [bool(set(t) & _HELPER_WORDS) for t in self.tokens]
        self.end = [bool(set(t) & _END_WORDS) and not self.children[j] for j, t in enumerate(self.tokens)]
        self.roles: dict[str, int] = {}
        self.missing: list[str] = []
        self.notes: list[str] = []

    def _usable(self, j: int) -> bool:
        return not (self.finger[j] or self.helper[j] or self.end[j])

    def _limb_helper(self, j: int) -> bool:
        return self.helper[j] or bool(_SEGMENT.search(strip_namespace(self.s.names[j])))

    def _side(self, j: int, origin_x: float) -> str | None:
        side = joint_side(self.s.names[j])
        if side != "centre":
            return side
        dx = self.rest[j, 0] - origin_x
        if abs(dx) < 1e-3 * self.scale:
            return None
        return "left" if dx > 0 else "right"

    def _ends(self, words: set[str]) -> dict[str, int]:
        """side -> the shallowest usable joint named with one of ``words``."""
        found: dict[str, int] = {}
        for j in range(1, self.n):
            if not self._usable(j) or not set(self.tokens[j]) & words:
                continue
            side = self._side(j, self.rest[0, 0])
            if side is None:
                continue
            if side not in found or self.depth[j] < self.depth[found[side]]:
                found[side] = j
        return found

    def run(self) -> RoleMap:
        s = self.s
        hands = self._ends(_HAND_WORDS)
        feet = self._ends(_FOOT_WORDS)
        for side in SIDES:
            if side not in hands:
                self.missing += [f"{side}_{r}" for r in ARM_ROLES]
            if side not in feet:
                self.missing += [f"{side}_{r}" for r in LEG_ROLES]
        if len(hands) < 2:
            self._fail("no joint named like a hand or wrist ("
                       + " / ".join(["LeftHand", "hand_l", "DEF-hand.L", "LeftWrist", "left_wrist"])
                       + f") on the {' and '.join(sorted(set(SIDES) - set(hands)))} side")
        spine_top = _lca(s, list(hands.values()))
        for side in SIDES:
            self._arm(side, hands[side], spine_top)
        if len(feet) < 2:
            self._fail("no joint named like a foot or ankle (LeftFoot / foot_l / DEF-foot.L / LeftAnkle / "
                       f"left_ankle) on the {' and '.join(sorted(set(SIDES) - set(feet)))} side")
        hips = _lca(s, list(feet.values()) + [spine_top])
        self.roles["hips"] = hips
        if hips != 0:
            self.roles["root"] = 0
        for side in SIDES:
            self._leg(side, feet[side], hips)
        if spine_top == hips or hips not in _path(s, spine_top):
            self.missing += ["spine_1"]
            self._fail("the arms branch off the hips: no spine joint between them")
        self._axial(hips, spine_top)
        if self.missing:
            self._fail("")
        return self._map(hips, spine_top)

    def _limb_chain(self, base: int, end: int) -> list[int] | None:
        """The joints strictly between ``base`` and its descendant ``end``, helpers left out; None
        when ``end`` is not below ``base``."""
        path = _path(self.s, end)
        if base not in path:
            return None
        return [j for j in path[path.index(base) + 1:-1] if not self._limb_helper(j)]

    def _arm(self, side: str, hand: int, top: int) -> None:
        chain = self._limb_chain(top, hand)
        if chain is None:
            self.missing += [f"{side}_{r}" for r in ARM_ROLES[:3]]
            return
        self.roles[f"{side}_hand"] = hand
        if len(chain) < 3:
            self.missing += [f"{side}_{r}" for r in ARM_ROLES[:3 - len(chain)]]
            self.notes.append(f"only {len(chain)} joint(s) between the spine top {self.s.names[top]!r} and "
                              f"{self.s.names[hand]!r} (clavicle, upper arm and forearm expected)")
            for role, j in zip(ARM_ROLES[3 - len(chain):3], chain):
                self.roles[f"{side}_{role}"] = j
            return
        self.roles[f"{side}_clavicle"] = chain[0]
        self.roles[f"{side}_upper_arm"] = chain[-2]
        self.roles[f"{side}_forearm"] = chain[-1]

    def _leg(self, side: str, foot: int, hips: int) -> None:
        chain = self._limb_chain(hips, foot)
        self.roles[f"{side}_foot"] = foot
        if len(chain) < 2:
            self.missing += [f"{side}_{r}" for r in LEG_ROLES[:2 - len(chain)]]
            self.notes.append(f"fewer than two joints between the hips {self.s.names[hips]!r} and "
                              f"{self.s.names[foot]!r} (thigh and shin expected)")
        else:
            self.roles[f"{side}_thigh"] = chain[-2]
            self.roles[f"{side}_shin"] = chain[-1]
        toe = self._toe(foot)
        if toe is None:
            self.missing.append(f"{side}_toe")
            self.notes.append(f"no toe below {self.s.names[foot]!r} (a joint named like toe / toebase / ball, "
                              "or the foot's only child)")
            return
        self.roles[f"{side}_toe"] = toe
        end = self._end_child(toe)
        if end is not None:
            self.roles[f"{side}_toe_end"] = end

    def _subtree(self, j: int) -> list[int]:
        out, todo = [], [j]
        while todo:
            k = todo.pop()
            out.append(k)
            todo.extend(self.children[k])
        return out

    def _toe(self, foot: int) -> int | None:
        below = [j for j in self._subtree(foot)[1:] if self._usable(j)]
        named = [j for j in below if set(self.tokens[j]) & _TOE_WORDS]
        if named:
            return min(named, key=lambda j: (self.depth[j], j))
        kids = [j for j in self.children[foot] if self._usable(j)]
        return kids[0] if len(kids) == 1 else None

    def _end_child(self, j: int) -> int | None:
        ends = [k for k in self.children[j] if self.end[k] and not self.finger[k]]
        return ends[0] if len(ends) == 1 else None

    def _centred(self, j: int, x: float) -> bool:
        return abs(self.rest[j, 0] - x) <= 0.05 * self.scale

    def _axial(self, hips: int, top: int) -> None:
        s = self.s
        arms = set()
        for side in SIDES:
            if f"{side}_hand" in self.roles:
                arms.update(_path(s, self.roles[f"{side}_hand"]))
        x = self.rest[hips, 0]
        above_top = [j for j in self._subtree(top)[1:] if j not in arms]
        heads = [j for j in above_top if self._usable(j) and "head" in self.tokens[j]
                 and joint_side(s.names[j]) == "centre"]
        head = min(heads, key=lambda j: (self.depth[j], j)) if heads else None
        path_up = _path(s, head) if head is not None else None
        neck = None
        if path_up is not None:
            necks = [j for j in path_up[path_up.index(hips) + 1:-1]
                     if any("neck" in t for t in self.tokens[j]) and self._usable(j)]
            if necks:
                neck = necks[0]
            elif path_up.index(top) + 1 < len(path_up) - 1:
                neck = path_up[path_up.index(top) + 1]
        else:
            # No joint named head: where it sits. The spine top's centred child going up that
            # continues the spine's name stem (DEF-spine.004 above DEF-spine.003), else the
            # highest-reaching one; the head ends that stem's run.
            kids = [j for j in self.children[top] if j not in arms and self._usable(j) and self._centred(j, x)
                    and self.rest[j, 1] >= self.rest[top, 1] - 1e-9]
            if kids:
                stem = _stem(self.tokens[top])
                same = [j for j in kids if _stem(self.tokens[j]) == stem]
                neck = same[0] if same else max(kids, key=lambda j: max(self.rest[k, 1] for k in self._subtree(j)))
                head = neck
                while True:
                    up = [j for j in self.children[head] if self._usable(j) and self._centred(j, x)
                          and _stem(self.tokens[j]) == _stem(self.tokens[neck])]
                    if not up:
                        break
                    head = up[0]
                if head == neck:
                    up = [j for j in self.children[neck] if self._usable(j) and self._centred(j, x)
                          and self.rest[j, 1] > self.rest[neck, 1]]
                    head = max(up, key=lambda j: self.rest[j, 1]) if up else None
                if head is not None:
                    self.notes.append(f"head {s.names[head]!r} and neck {s.names[neck]!r} found from where they sit "
                                      "(no joint named head)")
        if head is None:
            self.missing.append("head")
            self.notes.append(f"no centre joint named head above the spine top {s.names[top]!r}")
        if neck is None:
            self.missing.append("neck")
            if head is not None:
                self.notes.append(f"no joint between the spine top {s.names[top]!r} and the head {s.names[head]!r}")
            return
        self.roles["neck"] = neck
        if head is not None:
            self.roles["head"] = head
            end = self._end_child(head)
            if end is not None:
                self.roles["head_end"] = end
        path = _path(s, neck)
        spine = [j for j in path[path.index(hips) + 1:-1] if not self.helper[j]]
        if not spine and "spine_1" not in self.missing:
            self.missing.append("spine_1")
            self.notes.append(f"no joint between the hips {s.names[hips]!r} and the neck {s.names[neck]!r}")
        for k, j in enumerate(spine, 1):
            self.roles[f"spine_{k}"] = j

    def _fail(self, reason: str) -> None:
        missing = [r for r in dict.fromkeys(self.missing)]
        why = "; ".join([r for r in [reason] + self.notes if r])
        raise RoleError(
            f"cannot find the body roles {', '.join(missing)} of the skeleton with root {self.s.names[0]!r} "
            f"({self.n} joints){': ' + why if why else ''}. To use this rig anyway, give a joint policy file "
            "(--policy FILE.toml, keep_substrings naming its body joints; see pipeline/rig/builtin/mixamo.toml)")

    def _map(self, hips: int, top: int) -> RoleMap:
        s, roles = self.s, self.roles
        kept = set(_path(s, hips))
        head = roles["head"]
        path = _path(s, head)
        kept.update(j for j in path[path.index(hips):] if not self.helper[j])
        for side in SIDES:
            for first, last in ((f"{side}_clavicle", f"{side}_hand"), (f"{side}_thigh", f"{side}_toe")):
                path = _path(s, roles[last])
                kept.update(j for j in path[path.index(roles[first]):] if not self._limb_helper(j))
        for end in ("head_end", "left_toe_end", "right_toe_end"):
            if end in roles:
                kept.add(roles[end])
        dropped: dict[int, str] = {}
        between_legs = {j: side for side in SIDES for j in _path(s, roles[f"{side}_thigh"])[len(_path(s, hips)):-1]}
        hands = {roles[f"{side}_hand"]: side for side in SIDES}
        for j in range(self.n):
            if j in kept:
                continue
            ancestors = _path(s, j)[:-1]
            if self.finger[j] or any(self.finger[a] for a in ancestors if a not in kept):
                dropped[j] = "finger"
            elif self.helper[j] or (self._limb_helper(j) and any(k in kept for k in self._subtree(j))):
                dropped[j] = "twist, roll or helper bone (composed into its children)"
            elif j in between_legs:
                dropped[j] = f"between the hips and the {between_legs[j]} thigh (composed into it)"
            elif any(a in hands for a in ancestors):
                side = hands[next(a for a in ancestors if a in hands)]
                dropped[j] = f"below the {side} hand (hand bone)"
            else:
                dropped[j] = f"accessory: on no body chain (below {s.names[max(a for a in ancestors if a in kept)]!r})"
        return RoleMap(roles=dict(roles), kept=tuple(sorted(kept)), dropped=dropped)


# ---------------------------------------------------------------------------------------------
# The auto policy


@dataclass(frozen=True)
class RolePolicy:
    """The ``auto`` joint policy: keeps what :func:`find_roles` keeps (role joints and the joints
    between them; the root always). Usable wherever a :class:`pipeline.rig.policy.JointPolicy` is:
    :func:`pipeline.rig.policy.select_joints` calls :meth:`select`."""

    name: str = "auto"
    description: str = ("Body joints found by role (any of Mixamo, UE, Rigify, CMU, Biped, Daz, SMPL "
                        "naming): hips, spine, neck, head, clavicles to hands, thighs to toes")

    def select(self, skeleton: Skeleton) -> np.ndarray:
        """Sorted indices of the kept joints; raises :class:`RoleError`."""
        return np.array(find_roles(skeleton).kept, dtype=np.int64)

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": "roles", "description": self.description}


# ---------------------------------------------------------------------------------------------
# Role names: one spelling per body role, for what reads names (a name encoder)

#: The Mixamo name of each role whose joint is unambiguous in every convention. Spine joints are
#: numbered from the hips (Spine, Spine1, ...) by :func:`role_names`, leaving out SAN's split
#: joints (``Spine1_split``), which keep their names.
MIXAMO_ROLE_NAMES: dict[str, str] = {
    "hips": "Hips", "neck": "Neck", "head": "Head",
    **{f"{side}_{role}": f"{side.capitalize()}{name}" for side in ("left", "right")
       for role, name in (("clavicle", "Shoulder"), ("upper_arm", "Arm"), ("forearm", "ForeArm"),
                          ("hand", "Hand"), ("thigh", "UpLeg"), ("shin", "Leg"), ("foot", "Foot"),
                          ("toe", "ToeBase"))},
}


def role_names(skeleton: Skeleton) -> list[str]:
    """``skeleton``'s joint names with each role joint of :data:`MIXAMO_ROLE_NAMES` spelled the
    Mixamo way (UE5 ``thigh_l``, Rigify ``DEF-thigh.L``, CMU ``LeftHip`` -> ``LeftUpLeg``); a
    joint whose namespace-stripped name is that already keeps its raw name (so a Mixamo rig's
    names come back unchanged, namespaces and all), and so does every other joint. A rig whose
    roles cannot be found keeps all its names."""
    names = list(skeleton.names)
    try:
        roles = find_roles(skeleton).roles
    except RoleError:
        return names
    stripped = skeleton.stripped_names
    wanted = dict(MIXAMO_ROLE_NAMES)
    spine = [role for _, role in sorted((int(r.split("_")[1]), r) for r in roles if r.startswith("spine_"))
             if not stripped[roles[role]].endswith("_split")]  # a SAN split joint keeps its name
    wanted.update({role: "Spine" if k == 0 else f"Spine{k}" for k, role in enumerate(spine)})
    renamed = {joint: wanted[role] for role, joint in roles.items()
               if role in wanted and stripped[joint] != wanted[role]}
    staying = {stripped[j] for j in range(len(names)) if j not in renamed}
    for joint, wanted in renamed.items():
        if wanted not in staying:  # never two joints of one name
            names[joint] = wanted
    return names
