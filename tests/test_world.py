"""World conventions (pipeline/rig/world.py, issue 17): a rig rotated in its world is the same rig.

- the body frame is found from the anatomy: a Y-up rig facing +Z is canonical, the same rig turned
  by any of the 24 axis-aligned rotations is found turned by exactly that rotation, a rig turned by a
  random rotation (away from every axis) is found turned by it to float rounding;
- a rest pose that is no pose (bones in a line) takes its frame from the motion; one that never
  stands, or a rig without a left leg, is an error naming the reason;
- end to end, through retarget_library (what `palum-batch retarget` runs): rotating the source's
  world changes the output by nothing, rotating the target's world rotates the output with it,
  for copy (to 1e-6 of the height) and for palum (the shipped checkpoint);
- the root's rest height is read along the rig's own up axis;
- `palum-batch repose --world-rotate` writes such rigs and `palum-batch rig` reports their axes.
"""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.bvh.read import read_bvh
from pipeline.bvh.write import write_bvh
from pipeline.rig.features import root_rest_height
from pipeline.rig.repose import parse_world_rotation, rotate_world
from pipeline.rig.character import rest_root_height
from pipeline.rig.skeleton import Motion
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion
from pipeline.rig.world import (
    SNAP_DEGREES, BodyFrameError, _pose_directions, body_frame, body_landmarks, from_canonical_world,
    to_canonical_world,
)

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "models" / "palum-small" / "checkpoint.pt"


def axis_rotations() -> list[np.ndarray]:
    """The 24 rotations that map coordinate axes onto coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            for row, (col, sign) in enumerate(zip(perm, signs)):
                m[row, col] = sign
            if np.linalg.det(m) > 0:
                out.append(m)
    assert len(out) == 24
    return out


def random_rotations(count: int, seed: int = 0) -> list[np.ndarray]:
    """Uniformly random rotations whose image of +Y is more than SNAP_DEGREES from every axis: the
    rig they turn is in no axis convention (a rotation within that of an axis is taken as that axis
    convention with a leaning rest pose, which is what the snapping is for)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        q = rng.normal(size=4)
        w, x, y, z = q / np.linalg.norm(q)
        m = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        if np.abs(m[:, 1]).max() < np.cos(np.deg2rad(SNAP_DEGREES + 5)):
            out.append(m)
    return out


def upright(skeleton, motion=None):
    """The rig turned so that its body frame is exactly the canonical one (the procedural humanoid's
    spine top sits 1.7 degrees ahead of its feet), so that a random world rotation of it is exactly
    that rotation of a canonical rig."""
    up, left, _ = _pose_directions(skeleton.rest_positions(), body_landmarks(skeleton))
    left = left - (left @ up) * up
    left /= np.linalg.norm(left)
    return rotate_world(skeleton, motion, np.stack([left, up, np.cross(left, up)]))


def test_a_y_up_rig_facing_z_is_canonical():
    frame = body_frame(humanoid_skeleton())
    assert frame.is_canonical and frame.rest == "stance" and frame.origin == "rest pose"
    assert (frame.up_axis, frame.forward_axis) == ("+Y", "+Z")


@pytest.mark.parametrize("k", range(24))
def test_every_axis_convention_is_found_exactly(k):
    world = axis_rotations()[k]
    skeleton = humanoid_skeleton(limb_scale=1.2)
    turned, _ = rotate_world(skeleton, None, world)
    frame = body_frame(turned)
    np.testing.assert_array_equal(frame.world @ world, np.eye(3))
    assert rest_root_height(turned) == pytest.approx(root_rest_height(skeleton), rel=1e-12)


def test_random_worlds_are_found_to_float_rounding():
    skeleton, _ = upright(humanoid_skeleton())
    assert body_frame(skeleton).is_canonical
    for world in random_rotations(20):
        frame = body_frame(rotate_world(skeleton, None, world)[0])
        assert not frame.snapped
        np.testing.assert_allclose(frame.world @ world, np.eye(3), atol=1e-12)


def test_a_leaning_rest_pose_keeps_its_axis_world():
    """A rest pose leaning 12 degrees forward (within the snap) is still Y-up and faces +Z."""
    skeleton = humanoid_skeleton()
    lean = parse_world_rotation("X:12")
    frame = body_frame(rotate_world(skeleton, None, lean)[0])
    assert frame.is_canonical


def test_canonical_world_round_trip_is_exact_for_axis_worlds():
    skeleton = humanoid_skeleton()
    motion = procedural_motion(skeleton, frames=10)
    from pipeline.rig.rotations import matrix_to_rotation_6d
    root, rot = motion.root_position, matrix_to_rotation_6d(motion.rotations)
    world = parse_world_rotation("X:90")
    turned_skeleton, turned_motion = rotate_world(skeleton, motion, world)
    frame = body_frame(turned_skeleton)
    canon_root, canon_rot = to_canonical_world(frame, turned_motion.root_position,
                                               matrix_to_rotation_6d(turned_motion.rotations))
    np.testing.assert_allclose(canon_root, root, atol=1e-9)
    np.testing.assert_allclose(canon_rot, rot, atol=1e-12)
    back_root, back_rot = from_canonical_world(frame, canon_root, canon_rot)
    np.testing.assert_allclose(back_root, turned_motion.root_position, atol=1e-9)


def no_pose(skeleton, motion):
    """The rig re-expressed with every bone along its parent's +X axis at rest (the MotionBuilder
    layout's shape, without its channels): a rest pose that is no pose, the same global positions."""
    from pipeline.rig.repose import repose

    rest = skeleton.rest_positions()
    children = skeleton.children()
    # B[j]: the global rest rotation of joint j in the new rest pose, measured on the old one; it
    # takes the direction to the first child onto +X (so B[j]^-1 turns that bone onto +X).
    turn = np.broadcast_to(np.eye(3), (skeleton.num_joints, 3, 3)).copy()
    for j in range(skeleton.num_joints):
        if children[j]:
            d = rest[children[j][0]] - rest[j]
            d /= np.linalg.norm(d)
            a = np.cross(d, [1.0, 0.0, 0.0])
            s, c = np.linalg.norm(a), d[0]
            if s > 1e-12:
                k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]) / s
                turn[j] = np.eye(3) + s * k + (1 - c) * (k @ k)
    local = {j: (turn[skeleton.parents[j]].T if j else np.eye(3)) @ turn[j] for j in range(skeleton.num_joints)}
    return repose(skeleton, motion, local)


def test_a_rest_pose_that_is_no_pose_takes_its_frame_from_the_frames():
    skeleton = humanoid_skeleton()
    motion = procedural_motion(skeleton, frames=30)
    line, line_motion = no_pose(skeleton, motion)
    from pipeline.rig.repose import positions_with_end_sites
    np.testing.assert_allclose(positions_with_end_sites(line, line_motion), positions_with_end_sites(skeleton, motion), atol=1e-9)
    with pytest.raises(BodyFrameError, match="does not stand"):
        body_frame(line)
    frame = body_frame(line, line_motion.rotations, line_motion.translations)
    assert frame.rest == "no pose" and frame.origin.startswith("frames (30 of 30")
    assert frame.is_canonical
    turned, turned_motion = rotate_world(line, line_motion, parse_world_rotation("X:90"))
    frame = body_frame(turned, turned_motion.rotations, turned_motion.translations)
    assert (frame.up_axis, frame.forward_axis) == ("+Z", "-Y")
    with pytest.raises(ValueError, match="no pose"):
        rest_root_height(line)


def test_a_body_that_never_stands_is_an_error():
    skeleton = humanoid_skeleton()
    line, _ = no_pose(skeleton, procedural_motion(skeleton, frames=5))
    still = Motion(np.broadcast_to(np.eye(3), (5, line.num_joints, 3, 3)).copy(),
                   np.broadcast_to(line.offsets, (5, line.num_joints, 3)).copy(), 1 / 30)
    with pytest.raises(BodyFrameError, match="stands upright in none of its 5 frames"):
        body_frame(line, still.rotations, still.translations)


def test_a_rig_without_a_left_leg_names_it():
    skeleton = humanoid_skeleton()
    keep = [j for j, n in enumerate(skeleton.names) if not any(w in n for w in ("LeftUpLeg", "LeftLeg", "LeftFoot",
                                                                                 "LeftToe"))]
    with pytest.raises(BodyFrameError, match="left"):
        body_frame(skeleton.subset(keep))


# ---------------------------------------------------------------- end to end, through retarget_library

@pytest.fixture(scope="module")
def worlds(tmp_path_factory, single_thread):
    """A library of two upright procedural characters (Robo, Stretch: Mixamo names), Robo also in a
    Z-up world, a random world and a +X-facing one; the targets as BVH files in the same worlds."""
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy

    root = tmp_path_factory.mktemp("worlds")
    turns = {"zup": parse_world_rotation("X:90"), "px": parse_world_rotation("Y:90"),
             "random": random_rotations(1, seed=7)[0]}
    library, targets = root / "library", root / "targets"
    targets.mkdir()
    for name, params in {"Robo": dict(), "Stretch": dict(scale=1.15, limb_scale=1.25)}.items():
        skeleton = humanoid_skeleton(fingers=False, accessories=False, **params)
        for k, clip in enumerate(("Walk", "Turn Walk")):
            s, m = upright(skeleton, procedural_motion(skeleton, frames=48, seed=k, turn=20.0 * k))
            (library / name).mkdir(parents=True, exist_ok=True)
            write_bvh(library / name / f"{clip}.bvh", s, m)
            for turn, world in turns.items():
                if name == "Robo":
                    (library / f"Robo@{turn}").mkdir(parents=True, exist_ok=True)
                    write_bvh(library / f"Robo@{turn}" / f"{clip}.bvh", *rotate_world(s, m, world))
                elif k == 0:
                    write_bvh(targets / f"Stretch@{turn}.bvh", *rotate_world(s, m, world))
            if name == "Stretch" and k == 0:
                write_bvh(targets / "Stretch.bvh", s, m)
    dataset = root / "dataset"
    ingest([library], dataset, load_policy("mixamo"))
    embed_dataset_names(dataset, "builtin")
    return {"root": root, "dataset": dataset, "targets": targets, "turns": turns}


def test_rotated_sources_ingest_with_their_heights(worlds):
    from pipeline.store.dataset import open_dataset

    dataset = open_dataset(worlds["dataset"])
    plain = dataset.character("Robo")
    for turn in worlds["turns"]:
        rig = dataset.character(f"Robo@{turn}")
        assert rig.root_height == pytest.approx(plain.root_height, rel=1e-6), turn
        assert rig.height == pytest.approx(plain.height, rel=1e-6), turn


def _outputs(results) -> dict:
    from pipeline.store.results import read_results, result_arrays

    out = {}
    for row in read_results(results):
        assert row["status"] == "ok", row["error"]
        out[(row["source_character"], row["clip"], row["target"])] = result_arrays(row)[2].astype(np.float64)
    return out


@pytest.mark.parametrize("method", ["copy", "palum"])
def test_output_is_invariant_to_the_source_world_and_turns_with_the_target(worlds, method, tmp_path):
    from palum.retarget.library import retarget_library
    from pipeline.store.dataset import open_dataset

    if method == "palum" and not CHECKPOINT.exists():
        pytest.skip(f"{CHECKPOINT} is not there")
    options = dict(method=method, checkpoint=str(CHECKPOINT)) if method == "palum" else dict(method="copy")
    targets = [str(worlds["targets"] / "Stretch.bvh")] + [str(worlds["targets"] / f"Stretch@{t}.bvh")
                                                         for t in worlds["turns"]]
    retarget_library(worlds["dataset"], targets, tmp_path / "out", characters=["Robo"], **options)
    retarget_library(worlds["dataset"], [targets[0]], tmp_path / "src",
                     characters=[f"Robo@{t}" for t in worlds["turns"]], **options)
    out = {**_outputs(tmp_path / "out"), **_outputs(tmp_path / "src")}
    height = open_dataset(worlds["dataset"]).character("Stretch").height
    # copy is exact (float32 results, 6-decimal BVH text); palum sees inputs equal to float32 rounding
    tolerance = 1e-6 * height if method == "copy" else 2e-3 * height
    for clip in ("Walk", "Turn Walk"):
        plain = out[("Robo", clip, "Stretch")]
        for turn, world in worlds["turns"].items():
            turned_target = out[("Robo", clip, f"Stretch@{turn}")]
            np.testing.assert_allclose(turned_target, plain @ world.T, atol=tolerance,
                                       err_msg=f"{method}: target in world {turn}")
            turned_source = out[(f"Robo@{turn}", clip, "Stretch")]
            np.testing.assert_allclose(turned_source, plain, atol=tolerance,
                                       err_msg=f"{method}: source in world {turn}")


# ---------------------------------------------------------------- the commands

def test_repose_world_rotate_and_rig_report_the_axes(tmp_path):
    skeleton = humanoid_skeleton()
    motion = procedural_motion(skeleton, frames=20)
    source = tmp_path / "walk.bvh"
    write_bvh(source, skeleton, motion)
    runner = CliRunner()
    result = runner.invoke(cli, ["repose", str(source), str(tmp_path / "zup.bvh"), "--world-rotate", "X:90"])
    assert result.exit_code == 0, result.output
    assert "world turned by X:90" in result.output
    from pipeline.rig.repose import positions_with_end_sites
    turned_skeleton, turned_motion = read_bvh(tmp_path / "zup.bvh")
    np.testing.assert_allclose(positions_with_end_sites(turned_skeleton, turned_motion),
                               positions_with_end_sites(skeleton, motion) @ parse_world_rotation("X:90").T, atol=1e-4)
    result = runner.invoke(cli, ["rig", str(tmp_path / "zup.bvh")])
    assert result.exit_code == 0, result.output
    assert "world: up +Z, forward -Y (from the rest pose; rest pose: stance" in result.output
    result = runner.invoke(cli, ["repose", str(source), str(tmp_path / "bad.bvh"), "--world-rotate", "W:90"])
    assert result.exit_code != 0 and "the axis must be X, Y, Z" in result.output
    result = runner.invoke(cli, ["repose", str(source), str(tmp_path / "bad.bvh"), "--world-rotate", "X"])
    assert result.exit_code != 0 and "expected AXIS:DEGREES" in result.output


SHARED = Path(__import__("os").environ.get("PALUM_SHARED_DATA", ROOT.parent / "shared" / "data"))
BANDAI = SHARED / "motionbuilder" / "Bandai2-sample.tar.xz"


@pytest.mark.skipif(not BANDAI.exists(), reason=f"needs the shared MotionBuilder sample ({BANDAI})")
def test_real_motionbuilder_files_are_y_up_from_their_frames(tmp_path):
    import tarfile

    with tarfile.open(BANDAI) as archive:
        archive.extractall(tmp_path, filter="data")
    files = sorted(tmp_path.rglob("*.bvh"))
    assert len(files) == 6
    facing = {}
    for path in files:
        skeleton, motion = read_bvh(path)
        frame = body_frame(skeleton, motion.rotations, motion.translations)
        assert frame.rest == "no pose" and frame.up_axis == "+Y" and frame.snapped, (path.name, frame.describe())
        facing[path.name] = frame.forward_axis
    # no rest facing: a Y-up world faces +Z by convention, whichever way a clip starts (the turn starts towards +X)
    assert set(facing.values()) == {"+Z"}, facing
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_a_file_target_takes_its_body_by_roles(tmp_path):
    """A Mixamo-named target with a long accessory chain under the head named like a body part
    (HeadHair001 ...): the mixamo policy's name match keeps it, the target takes the body by roles."""
    from pipeline.rig.policy import load_policy, select_joints
    from pipeline.rig.skeleton import Skeleton
    from pipeline.store.targets import target_from_any_bvh

    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    names, parents, offsets = list(skeleton.names), list(skeleton.parents), list(skeleton.offsets)
    channels = list(skeleton.channels)
    parent = names.index("Head")
    for k in range(40):
        names.append(f"HeadHair{k:03d}")
        parents.append(parent)
        offsets.append(np.array([0.0, -0.5, -0.5]))
        channels.append(("Zrotation", "Xrotation", "Yrotation"))
        parent = len(names) - 1
    hairy = Skeleton(names, np.array(parents), np.array(offsets), channels)
    path = tmp_path / "hairy.bvh"
    motion = procedural_motion(hairy, frames=2)
    write_bvh(path, hairy, motion)
    assert len(select_joints(hairy, load_policy("mixamo"))) > skeleton.num_joints  # the name match keeps hair
    rig = target_from_any_bvh(path, load_policy("mixamo"))
    assert not any("Hair" in n for n in rig.skeleton.names)
    assert rig.skeleton.names == target_from_any_bvh(path, load_policy("auto")).skeleton.names
