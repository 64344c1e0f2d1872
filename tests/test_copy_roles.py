"""The copy baseline as an analytic retargeter (palum/retarget/baselines.py, issue 9 item 4): joints matched
by role, rotations transferred relative to each rig's rest frames, root scaled as before.

Rigs are the procedural humanoid (pipeline/rig/synthetic.py) after the auto policy, its re-posed
(A-pose) and renamed (UE5, Rigify) variants from pipeline/rig/repose.py; real Mixamo skeleton files
(../shared/data/mixamo/std_bvhs) are checked where present."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

from palum.retarget.baselines import (
    RoleFallbackWarning,
    copy_rotation_mapping,
    copy_rotation_plan,
    copy_rotation_retarget,
    estimate_rest_frames,
    leg_rest_frames,
)
from pipeline.store.results import read_results, result_arrays
from palum.retarget.library import retarget_library
from pipeline.bvh.read import read_bvh
from pipeline.bvh.write import write_bvh
from pipeline.store.ingest import ingest
from pipeline.rig.policy import apply_policy, load_policy
from pipeline.rig.rename import RIGIFY_NAMES, UE5_NAMES, rename_joints
from pipeline.rig.repose import (
    a_pose_rotations, axis_angle_matrix, global_rest_rotations, random_rest_rotations, repose,
)
from pipeline.rig.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from pipeline.rig.skeleton import Skeleton, forward_kinematics, rest_motion, strip_namespace
from pipeline.rig.synthetic import BUILTIN_CLIPS, humanoid_skeleton, procedural_motion, write_example_library

AUTO = load_policy("auto")


def kept(skeleton: Skeleton, motion=None):
    skeleton, motion = apply_policy(skeleton, motion, AUTO)[:2]
    return skeleton, motion


def source_clip(frames: int = 20):
    """Source rig (auto policy) and its walk as (root (F, 3), local rot6d (F, J, 6)), float32."""
    full = humanoid_skeleton()
    skeleton, motion = kept(full, procedural_motion(full, frames=frames, wave=1.0, seed=1))
    rot6d = matrix_to_rotation_6d(motion.rotations).astype(np.float32)
    return skeleton, motion.translations[:, 0].astype(np.float32), rot6d


def target_rig() -> Skeleton:
    return kept(humanoid_skeleton(scale=0.8, limb_scale=1.1))[0]


def positions(skeleton: Skeleton, root: np.ndarray, rot6d: np.ndarray) -> np.ndarray:
    frames = root.shape[0]
    translations = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
    translations[:, 0] = root
    return forward_kinematics(skeleton.parents, rotation_6d_to_matrix(rot6d), translations)[0]


def height(skeleton: Skeleton) -> float:
    rest = skeleton.rest_positions()
    return float(rest[:, 1].max() - rest[:, 1].min())


def root_height(skeleton: Skeleton) -> float:
    rest = skeleton.rest_positions()
    return float(rest[0, 1] - rest[:, 1].min())


def copy(source: Skeleton, target: Skeleton, root, rot6d, **kwargs):
    return copy_rotation_retarget(source, target, root, rot6d, root_height(source), root_height(target), **kwargs)


def old_copy(source: Skeleton, target: Skeleton, root, rot6d):
    """The baseline before roles: local rotations copied by stripped name."""
    index = {strip_namespace(n): k for k, n in enumerate(source.names)}
    mapping = np.array([index.get(strip_namespace(n), -1) for n in target.names])
    out = np.broadcast_to(np.array([1, 0, 0, 0, 1, 0], np.float32), (root.shape[0], target.num_joints, 6)).copy()
    out[:, mapping >= 0] = rot6d[:, mapping[mapping >= 0]]
    return (root * np.float32(root_height(target) / root_height(source))).astype(np.float32), out


RENAMES = {"mixamo": None, "ue5": UE5_NAMES, "rigify": RIGIFY_NAMES}


def variant(skeleton: Skeleton, a_pose: float | None, names: str) -> Skeleton:
    if a_pose is not None:
        skeleton = repose(skeleton, None, a_pose_rotations(skeleton, a_pose))[0]
    if RENAMES[names] is not None:
        skeleton = rename_joints(skeleton, RENAMES[names], strict=False)
    return skeleton


def test_mixamo_named_rigs_copy_bit_for_bit_as_before():
    source, root, rot6d = source_clip()
    for target in (target_rig(), kept(humanoid_skeleton(namespace="mixamorig:"))[0], source):
        plan = copy_rotation_plan(source, target)
        assert plan.by_role and plan.source_rest is None and plan.target_rest is None
        new_root, new_rot = copy(source, target, root, rot6d)
        old_root, old_rot = old_copy(source, target, root, rot6d)
        assert new_rot.dtype == np.float32 and np.array_equal(new_rot, old_rot) and np.array_equal(new_root, old_root)


@pytest.mark.parametrize("names", ["mixamo", "ue5", "rigify"])
@pytest.mark.parametrize("a_pose", [None, 45.0, 30.0])
def test_copy_onto_reposed_and_renamed_target_equals_copy_onto_the_original(a_pose, names):
    source, root, rot6d = source_clip()
    target = target_rig()
    other = variant(target, a_pose, names)
    expected = positions(target, *copy(source, target, root, rot6d))
    got = positions(other, *copy(source, other, root, rot6d))
    assert np.abs(got - expected).max() <= 1e-5 * height(target)
    if a_pose is not None:  # the rest frames matter: the plain local copy puts the arms elsewhere
        plain = positions(other, *copy(source, other, root, rot6d, target_rest=np.broadcast_to(
            np.eye(3), (other.num_joints, 3, 3))))
        assert np.abs(plain - expected).max() > 0.05 * height(target)


@pytest.mark.parametrize("names", ["ue5", "rigify"])
def test_copy_from_a_reposed_and_renamed_source(names):
    source, root, rot6d = source_clip()
    target = target_rig()
    reposed_source, reposed_motion = repose(source, _motion(source, root, rot6d), a_pose_rotations(source, 45.0))
    other_source = rename_joints(reposed_source, RENAMES[names], strict=False)
    other_rot = matrix_to_rotation_6d(reposed_motion.rotations).astype(np.float32)
    expected = positions(target, *copy(source, target, root, rot6d))
    got = positions(target, *copy(other_source, target, root, other_rot))
    assert np.abs(got - expected).max() <= 1e-5 * height(target)


def _motion(skeleton, root, rot6d):
    motion = rest_motion(skeleton, root.shape[0])
    motion.rotations[:] = rotation_6d_to_matrix(rot6d)
    motion.translations[:, 0] = root
    return motion


def test_explicit_rest_frames_make_any_repose_exact():
    """Random rest rotations of all four limbs (legs too, which are not estimated) are exact when the
    rest frames are given (pipeline.rig.repose.global_rest_rotations)."""
    source, root, rot6d = source_clip()
    target = target_rig()
    rotations = random_rest_rotations(target, np.random.default_rng(4), max_degrees=40.0)
    other = rename_joints(repose(target, None, rotations)[0], UE5_NAMES, strict=False)
    expected = positions(target, *copy(source, target, root, rot6d))
    # re-posed legs change the rest root height, hence copy's root scale: give it the original's
    got = positions(other, *copy_rotation_retarget(source, other, root, rot6d, root_height(source), root_height(target),
                                                   target_rest=global_rest_rotations(target, rotations)))
    assert np.abs(got - expected).max() <= 1e-5 * height(target)


@pytest.mark.parametrize("arms", [0.0, 10.0, 45.0])
def test_copy_onto_a_rig_whose_legs_rest_apart_keeps_the_legs_apart(arms):
    """CMU's legs rest about 20 degrees apart: with the arms-only estimate the copy turned each leg
    in by that much, so the legs crossed. Such legs take the frames of their T-pose re-pose
    (palum.retarget.baselines.leg_rest_frames, the re-pose palum shows the model); the arms, lowered or
    not, keep the estimate."""
    source, root, rot6d = source_clip()
    target = target_rig()
    rest = {"LeftUpLeg": axis_angle_matrix([0, 0, 1], 20.0), "RightUpLeg": axis_angle_matrix([0, 0, 1], -20.0)}
    if arms:
        rest.update(a_pose_rotations(target, arms))
    other = repose(target, None, rest)[0]
    expected = positions(target, *copy(source, target, root, rot6d))
    # the splayed legs lower the rest root height, hence copy's root scale: give it the original's
    got = positions(other, *copy_rotation_retarget(source, other, root, rot6d, root_height(source),
                                                   root_height(target)))
    arms_only = positions(other, *copy_rotation_retarget(
        source, other, root, rot6d, root_height(source), root_height(target),
        target_rest=estimate_rest_frames(other)))
    feet = [other.names.index(n) for n in ("LeftFoot", "RightFoot")]
    hands = [other.names.index(n) for n in ("LeftHand", "RightHand")]
    # the target's own legs rest 1.4 degrees apart (the re-pose straightens them too): not exact
    assert np.abs(got - expected)[:, feet].max() < 0.02 * height(target)
    assert np.abs(got - expected)[:, hands].max() <= 1e-5 * height(target)
    assert np.abs(arms_only - expected)[:, feet].max() > 0.05 * height(target)
    assert leg_rest_frames(target) is None  # legs near straight down: the plain copy, bit for bit


def test_estimated_rest_frames_of_an_a_pose_are_the_repose_rotations():
    target = target_rig()
    rotations = a_pose_rotations(target, 45.0)
    other = repose(target, None, rotations)[0]
    np.testing.assert_allclose(estimate_rest_frames(other), global_rest_rotations(target, rotations), atol=1e-9)
    assert np.array_equal(estimate_rest_frames(target), np.broadcast_to(np.eye(3), (target.num_joints, 3, 3)))


def test_roles_match_across_conventions_and_spine_lengths():
    source = target_rig()
    ue5 = rename_joints(source, UE5_NAMES, strict=False)
    assert list(copy_rotation_mapping(source, ue5)) == list(range(source.num_joints))
    long_spine = kept(humanoid_skeleton(spine_joints=5))[0]
    mapping = copy_rotation_mapping(source, long_spine)
    pairs = {long_spine.names[j]: source.names[k] for j, k in enumerate(mapping) if k >= 0}
    # the tops (where the arms branch) match, the rest bottom up; the extra joint has no partner
    assert pairs["Spine4"] == "Spine2" and pairs["Spine"] == "Spine" and pairs["Spine1"] == "Spine1"
    assert "Spine2" not in pairs and "Spine3" not in pairs  # Spine2 of the source is Spine4's already


def test_rig_without_roles_falls_back_to_names_with_a_warning():
    source, root, rot6d = source_clip()
    arm = source.index("LeftArm")
    keep = [j for j in range(source.num_joints) if j not in _subtree(source, arm)]
    from pipeline.rig.policy import reduce_skeleton

    one_armed = reduce_skeleton(source, np.array(keep))
    with pytest.warns(RoleFallbackWarning, match=r"target rig .*left_upper_arm.*matching joints by name"):
        plan = copy_rotation_plan(source, one_armed)
    assert not plan.by_role and plan.target_rest is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RoleFallbackWarning)
        got = copy(source, one_armed, root, rot6d)
    want = old_copy(source, one_armed, root, rot6d)
    assert np.array_equal(got[1], want[1]) and np.array_equal(got[0], want[0])


def _subtree(skeleton: Skeleton, j: int) -> set[int]:
    out = {j}
    for k in range(j + 1, skeleton.num_joints):
        if int(skeleton.parents[k]) in out:
            out.add(k)
    return out


def test_bad_arguments_are_clear_errors():
    source, root, rot6d = source_clip()
    with pytest.raises(TypeError, match="as a pipeline.rig.skeleton.Skeleton"):
        copy_rotation_retarget(source.names, source.names, root, rot6d, 1.0, 1.0)
    with pytest.raises(ValueError, match=r"target rest frames: expected shape"):
        copy(source, source, root, rot6d, target_rest=np.eye(3)[None])
    with pytest.raises(ValueError, match=r"source rotations: expected shape"):
        copy(source, source, root, rot6d[:, :-1])


def test_real_mixamo_skeletons_copy_exactly_as_before(shared_data):
    files = sorted((shared_data / "mixamo" / "std_bvhs").glob("*.bvh"))
    if not files:
        pytest.skip(f"no Mixamo skeleton files under {shared_data / 'mixamo' / 'std_bvhs'}")
    for policy in ("mixamo", "auto"):
        rigs = [apply_policy(read_bvh(f)[0], None, load_policy(policy))[0] for f in files]
        for a, b in itertools.product(rigs, repeat=2):
            plan = copy_rotation_plan(a, b)
            index = {strip_namespace(n): k for k, n in enumerate(a.names)}
            by_name = [index.get(strip_namespace(n), -1) for n in b.names]
            assert plan.by_role and plan.source_rest is None and plan.target_rest is None
            assert list(plan.mapping) == by_name, (a.names[0], b.names[0])


def test_one_retarget_run_mixing_conventions(tmp_path):
    """Targets as BVH files named like Mixamo, UE5 (A-pose) and Rigify (A-pose) in one copy run on a
    dataset ingested with the auto policy: every target gets the same global positions."""
    library = tmp_path / "library"
    write_example_library(library, frames=40, clips={"Wave Walk": BUILTIN_CLIPS["Wave Walk"]})
    dataset = tmp_path / "dataset"
    assert ingest([library], dataset, AUTO).rejects_written == 0
    rigs = tmp_path / "rigs"
    rigs.mkdir()
    full = humanoid_skeleton(scale=0.8, limb_scale=1.1, fingers=True, accessories=True)
    ue5 = rename_joints(repose(full, None, a_pose_rotations(full, 45.0))[0], UE5_NAMES, strict=False)
    rigify = rename_joints(repose(full, None, a_pose_rotations(full, 30.0))[0], RIGIFY_NAMES, strict=False)
    for name, rig in (("Mini", full), ("MiniUE5", ue5), ("MiniRigify", rigify)):
        write_bvh(rigs / f"{name}.bvh", rig, rest_motion(rig, 1))
    out = tmp_path / "results"
    summary = retarget_library(dataset, [rigs / "Mini.bvh", rigs / "MiniUE5.bvh", rigs / "MiniRigify.bvh"], out,
                               method="copy")
    assert summary["errors"] == 0
    rows = read_results(out)
    by_target: dict[tuple, np.ndarray] = {}
    for row in rows:
        by_target[(row["source_character"], row["clip"], row["target"])] = result_arrays(row)[2]
    pairs = {(s, c) for s, c, _ in by_target}
    assert pairs and len(rows) == 3 * len(pairs)
    scale = height(kept(full)[0])
    for s, c in pairs:
        base = by_target[(s, c, "Mini")]
        for other in ("MiniUE5", "MiniRigify"):
            assert np.abs(by_target[(s, c, other)] - base).max() <= 1e-4 * scale, (s, c, other)


def test_copy_scales_the_root_by_the_height_above_the_floor():
    """Issue 21 item 11: the root height copy scales the root path by is the rest root's height
    above the BVH origin plane where the rest stands on it, else the height above the lowest joint."""
    from pipeline.rig.character import floor_root_height, rest_root_height
    from pipeline.rig.skeleton import Skeleton

    standing = humanoid_skeleton(fingers=False, accessories=False)
    lowest = rest_root_height(standing)
    lifted = Skeleton(standing.names, standing.parents, standing.offsets.copy(), standing.channels,
                      end_sites=standing.end_sites)
    lifted.offsets[0, 1] = lowest + 1.5  # the feet 1.5 units above the floor (Goblin_m: 100.48 vs 99.02)
    assert floor_root_height(lifted, lowest) == pytest.approx(lowest + 1.5)
    at_origin = Skeleton(standing.names, standing.parents, standing.offsets.copy(), standing.channels,
                         end_sites=standing.end_sites)
    at_origin.offsets[0] = 0.0  # the root at the origin: the floor is not the origin plane
    assert floor_root_height(at_origin, lowest) == lowest
    floating = Skeleton(standing.names, standing.parents, standing.offsets.copy(), standing.channels,
                        end_sites=standing.end_sites)
    floating.offsets[0, 1] = 2.0 * lowest  # feet far above the plane: not standing on it
    assert floor_root_height(floating, lowest) == lowest
