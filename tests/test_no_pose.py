"""Rigs whose rest pose is no pose: the MotionBuilder / Vicon layout (issue 17, items 2, 4, 6, 7).

- pipeline.rig.no_pose writes the layout exactly (floor root still or moving, 6 channels a joint,
  every bone along its parent's X axis, a random twist per joint): every global position kept;
- ingest drops the floor root (the body's root is the pelvis), keeps the whole path exactly and
  takes the root height from a bind pose read off the frames (pipeline.rig.bind), the same for every
  clip of the rig; a body that never stands is a reject row naming the file;
- retarget works from and onto such rigs (both methods), and export-bvh writes them back in their
  own layout: the exported file's FK is the result's positions, the path in the pelvis's channels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.bvh.read import read_bvh
from pipeline.bvh.write import write_bvh
from pipeline.rig.joint_words import joint_side
from pipeline.rig.no_pose import FLOOR_NAME, SIX_CHANNELS, no_pose_layout
from pipeline.rig.repose import positions_with_end_sites
from pipeline.rig.skeleton import Motion
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion
from pipeline.rig.world import body_frame

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "models" / "palum-small" / "checkpoint.pt"


def walk(frames: int = 48, seed: int = 0, **params):
    skeleton = humanoid_skeleton(fingers=False, accessories=False, **params)
    return skeleton, procedural_motion(skeleton, frames=frames, seed=seed, turn=15.0 * seed)


@pytest.mark.parametrize("floor", ["still", "moving"])
def test_the_layout_keeps_every_global_position(floor):
    skeleton, motion = walk()
    lined, lined_motion = no_pose_layout(skeleton, motion, floor=floor, twist_seed=3)
    assert lined.names[0] == FLOOR_NAME and lined.names[1:] == skeleton.names
    assert all(c == SIX_CHANNELS for c in lined.channels)
    np.testing.assert_allclose(positions_with_end_sites(lined, lined_motion)[:, 1:], positions_with_end_sites(skeleton, motion),
                               atol=1e-9)
    children = lined.children()
    for j in range(1, lined.num_joints):  # every bone along its parent's X axis, -X on the right
        if children[j]:
            offset = lined.offsets[children[j][0]]
            sign = -1.0 if joint_side(lined.names[j]) == "right" else 1.0
            np.testing.assert_allclose(offset[1:], 0.0, atol=1e-9)
            assert offset[0] * sign > 0
    floor_path = lined_motion.translations[:, 0]
    if floor == "still":
        assert np.abs(floor_path).max() == 0.0
    else:
        assert np.ptp(floor_path[:, 0]) + np.ptp(floor_path[:, 2]) > 1.0 and np.abs(floor_path[:, 1]).max() < 1e-9
    with pytest.raises(ValueError, match="does not stand"):
        body_frame(lined)


@pytest.fixture(scope="module")
def library(tmp_path_factory, single_thread):
    """Robo and Stretch as they are, Robo also in the layout with a still floor root and Stretch with
    a moving one (Z-up too); the targets as files; the library ingested with the auto policy."""
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy
    from pipeline.rig.repose import parse_world_rotation, rotate_world

    root = tmp_path_factory.mktemp("no-pose")
    lib, targets = root / "library", root / "targets"
    targets.mkdir()
    for name, params in {"Robo": dict(), "Stretch": dict(scale=1.15, limb_scale=1.25)}.items():
        for k, clip in enumerate(("Walk", "Turn Walk")):
            skeleton, motion = walk(seed=k, **params)
            for folder, rig in ((name, (skeleton, motion)),
                                (f"{name}@mb", no_pose_layout(skeleton, motion, "still", twist_seed=1)),
                                (f"{name}@mbz", rotate_world(*no_pose_layout(skeleton, motion, "moving", twist_seed=2),
                                                             parse_world_rotation("X:90")))):
                (lib / folder).mkdir(parents=True, exist_ok=True)
                write_bvh(lib / folder / f"{clip}.bvh", *rig)
                if name == "Stretch" and k == 0:
                    write_bvh(targets / f"{folder}.bvh", *rig)
    dataset = root / "dataset"
    summary = ingest([lib], dataset, load_policy("auto"))
    embed_dataset_names(dataset, "builtin")
    return {"root": root, "dataset": dataset, "targets": targets, "summary": summary}


def test_ingest_keeps_the_path_and_reads_the_heights_from_a_bind(library):
    from pipeline.store.dataset import open_dataset
    from pipeline.rig.repose import parse_world_rotation

    assert library["summary"].rejects_written == 0
    dataset = open_dataset(library["dataset"])
    turn = parse_world_rotation("X:90")
    for name in ("Robo", "Stretch"):
        plain = dataset.character(name)
        truth = {c.clip: c.positions for c in dataset.iter_clips([name], None, columns=["positions"])}
        for variant, world in ((f"{name}@mb", np.eye(3)), (f"{name}@mbz", turn)):
            rig = dataset.character(variant)
            assert rig.skeleton.names == plain.skeleton.names  # the floor root is gone: the root is the pelvis
            assert rig.bind is not None
            assert rig.height == pytest.approx(plain.height, rel=1e-6)
            # straight legs read off a walking frame: 1.5-2.5% above the T-pose's root height here
            # (the foot's angle is the frame's, not the T-pose's)
            assert rig.root_height == pytest.approx(plain.root_height, rel=0.04)
            for clip in dataset.iter_clips([variant], None, columns=["positions"]):
                np.testing.assert_allclose(clip.positions, truth[clip.clip].astype(np.float64) @ world.T,
                                           atol=1e-5 * plain.height, err_msg=f"{variant} {clip.clip}")
            canonical, canon = rig.canonical()
            assert canon.frame.rest == "stance" and canonical.skeleton.num_joints == rig.skeleton.num_joints


@pytest.mark.parametrize("method", ["copy", "palum"])
def test_retarget_from_and_onto_no_pose_rigs(library, method, tmp_path):
    from palum.evaluate.metrics import clip_error
    from palum.retarget.library import retarget_library
    from pipeline.store.dataset import open_dataset
    from pipeline.store.results import read_results, result_arrays

    if method == "palum" and not CHECKPOINT.exists():
        pytest.skip(f"{CHECKPOINT} is not there")
    options = dict(method=method, checkpoint=str(CHECKPOINT)) if method == "palum" else dict(method="copy")
    targets = [str(library["targets"] / f"Stretch{v}.bvh") for v in ("", "@mb")]
    retarget_library(library["dataset"], targets, tmp_path / "out", characters=["Robo", "Robo@mb"], **options)
    dataset = open_dataset(library["dataset"])
    truth = {c.clip: c.positions.astype(np.float64) for c in dataset.iter_clips(["Stretch"], None,
                                                                                  columns=["positions"])}
    height = dataset.character("Stretch").height
    errors = {}
    for row in read_results(tmp_path / "out"):
        assert row["status"] == "ok", row["error"]
        positions = result_arrays(row)[2].astype(np.float64)
        errors.setdefault((row["source_character"], row["target"]), []).append(
            clip_error(positions, truth[row["clip"]], height))
    base = np.mean(errors[("Robo", "Stretch")])
    for key, values in errors.items():
        # the bind is the motion's mean pose stood square, not the T-pose the ground truth was made
        # on: close to the unmodified pair, not equal (measured on real clips: benchmarks/world_conventions.py)
        assert np.mean(values) <= max(5 * base, 2e-4), (key, np.mean(values), base)
    # export writes the no-pose target back in its own layout: FK of the file = the result's positions
    from pipeline.store.export import export_results

    written = export_results(tmp_path / "out", tmp_path / "bvh")
    mb_files = [p for p in written if p.parent.name == "Stretch@mb"]
    assert mb_files
    rows = {(r["source_character"], r["clip"]): r for r in read_results(tmp_path / "out") if r["target"] == "Stretch@mb"}
    for path in mb_files:
        skeleton, motion = read_bvh(path)
        assert skeleton.names[0] == FLOOR_NAME and np.abs(motion.translations[:, 0]).max() == 0.0
        source, clip = path.stem.split("__")
        kept = result_arrays(rows[(source, clip)])[2].astype(np.float64)
        exported = positions_with_end_sites(skeleton, motion)[:, 1:kept.shape[1] + 1]
        np.testing.assert_allclose(exported, kept, atol=1e-3)


def lying_rig(path: Path):
    """Write ``path``: a no-pose rig whose every frame is its rest, a straight line (the body never
    stands). Returns (that rig, a walk of it, the lying motion)."""
    skeleton, motion = walk(frames=10)
    lined, lined_motion = no_pose_layout(skeleton, motion, "still", twist_seed=0)
    lying = Motion(np.broadcast_to(np.eye(3), lined_motion.rotations.shape).copy(),
                   np.broadcast_to(lined.offsets, lined_motion.translations.shape).copy(), motion.frame_time)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bvh(path, lined, lying)
    return lined, lined_motion, lying


def test_a_clip_that_never_stands_joins_a_character_another_clip_defined(tmp_path):
    """A sitting or lying clip of a no-pose rig gives no bind, but the character's first clip did:
    it is ingested; on its own (defining the character) it would be a reject."""
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy

    lined, lined_motion, lying = lying_rig(tmp_path / "lib" / "Flat" / "B Lying.bvh")
    write_bvh(tmp_path / "lib" / "Flat" / "A Walk.bvh", lined, lined_motion)
    summary = ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("auto"))
    assert (summary.clips_written, summary.rejects_written) == (2, 0)
    rig = open_dataset(tmp_path / "ds").character("Flat")
    assert rig.bind is not None and np.isfinite(rig.root_height) and rig.source_path.endswith("A Walk.bvh")


def test_a_body_that_never_stands_is_a_reject_naming_the_file(tmp_path):
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy

    lying_rig(tmp_path / "lib" / "Flat" / "Lying.bvh")
    summary = ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("auto"))
    assert summary.rejects_written == 1
    from pipeline.store.dataset import open_dataset

    reason = open_dataset(tmp_path / "ds").rejects()["reason"].iloc[0]
    assert "Lying.bvh" in reason and "stands upright in none of its 5 frames" in reason  # 10 at 60 fps -> 5 at 30
    assert "cannot define character 'Flat'" in reason


def test_repose_rest_none_command(tmp_path):
    skeleton, motion = walk(frames=12)
    write_bvh(tmp_path / "walk.bvh", skeleton, motion)
    result = CliRunner().invoke(cli, ["repose", str(tmp_path / "walk.bvh"), str(tmp_path / "mb.bvh"), "--rest", "none",
                                      "--floor-root", "moving"])
    assert result.exit_code == 0, result.output
    assert "rest pose: none (MotionBuilder layout: floor root moving" in result.output
    change = float(result.output.split("after reading")[1].split(":")[1].split()[0])
    assert change < 1e-3
    result = CliRunner().invoke(cli, ["rig", str(tmp_path / "mb.bvh")])
    assert result.exit_code == 0, result.output
    assert "joint_Root" in result.output and "a floor joint above the pelvis" in result.output
    assert "rest pose: no pose" in result.output


def test_a_calibration_frame_gives_the_exact_t_pose(tmp_path):
    """--bind-frame 0 on a library whose files start with the T-pose: the no-pose rig's bind is the
    original rest pose, so its root height is the original's and copy retargets it exactly as the
    original (to float32 rounding)."""
    from palum.retarget.library import retarget_library
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy
    from pipeline.store.results import read_results, result_arrays

    lib = tmp_path / "lib"
    for name, params in {"Robo": dict(), "Stretch": dict(scale=1.15, limb_scale=1.25)}.items():
        skeleton, motion = walk(**params)
        rest = Motion(np.broadcast_to(np.eye(3), (1,) + motion.rotations.shape[1:]).copy(),
                      np.broadcast_to(skeleton.offsets, (1,) + motion.translations.shape[1:]).copy(), motion.frame_time)
        rest.translations[0, 0] = motion.translations[0, 0]
        calibrated = Motion(np.concatenate([rest.rotations, motion.rotations]),
                            np.concatenate([rest.translations, motion.translations]), motion.frame_time)
        for folder, rig in ((name, (skeleton, calibrated)),
                            (f"{name}@mb", no_pose_layout(skeleton, calibrated, "moving", twist_seed=5))):
            (lib / folder).mkdir(parents=True)
            write_bvh(lib / folder / "Walk.bvh", *rig)
    ingest([lib], tmp_path / "ds", load_policy("auto"), fps=0, bind_frame=0)
    dataset = open_dataset(tmp_path / "ds")
    assert dataset.manifest["options"]["bind_frame"] == 0
    for name in ("Robo", "Stretch"):
        assert dataset.character(f"{name}@mb").root_height == pytest.approx(dataset.character(name).root_height,
                                                                            rel=1e-6)
    retarget_library(tmp_path / "ds", ["Stretch", "Stretch@mb"], tmp_path / "out", characters=["Robo", "Robo@mb"],
                     method="copy")
    out = {(r["source_character"], r["target"]): result_arrays(r)[2] for r in read_results(tmp_path / "out")}
    height = dataset.character("Stretch").height
    for key, positions in out.items():
        np.testing.assert_allclose(positions, out[("Robo", "Stretch")], atol=1e-5 * height, err_msg=str(key))
    # the same file as a --to FILE.bvh target, with retarget --bind-frame 0: the same exact T-pose
    target = lib / "Stretch@mb" / "Walk.bvh"
    result = CliRunner().invoke(cli, ["retarget", "--motions", str(tmp_path / "ds"), "--characters", "Robo",
                                      "--to", str(target), "--bind-frame", "0", "--method", "copy",
                                      "--out", str(tmp_path / "out-file"), "--quiet"])
    assert result.exit_code == 0, result.output
    (row,) = list(read_results(tmp_path / "out-file"))
    np.testing.assert_allclose(result_arrays(row)[2], out[("Robo", "Stretch")], atol=1e-5 * height)
    # without it, the file's mean pose is the bind: close, not exact
    result = CliRunner().invoke(cli, ["retarget", "--motions", str(tmp_path / "ds"), "--characters", "Robo",
                                      "--to", str(target), "--method", "copy", "--out", str(tmp_path / "out-mean"),
                                      "--quiet"])
    assert result.exit_code == 0, result.output
    (row,) = list(read_results(tmp_path / "out-mean"))
    assert np.abs(result_arrays(row)[2] - out[("Robo", "Stretch")]).max() > 1e-3 * height
    bad = CliRunner().invoke(cli, ["retarget", "--motions", str(tmp_path / "ds"), "--characters", "Robo",
                                   "--to", str(target), "--bind-frame", "100000", "--method", "copy",
                                   "--out", str(tmp_path / "out-bad"), "--quiet"])
    assert bad.exit_code == 1 and "bind frame 100000 is outside" in bad.output, bad.output


def test_a_no_pose_rig_splits_san_style_with_its_bind(tmp_path):
    """--split san on a no-pose Mixamo-named rig: the _m variant takes its bind pose from the frames
    too (review: it was built without them, and the whole file was rejected)."""
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy

    skeleton, motion = walk()
    (tmp_path / "lib" / "Robo").mkdir(parents=True)
    write_bvh(tmp_path / "lib" / "Robo" / "Walk.bvh", *no_pose_layout(skeleton, motion, "still", twist_seed=4))
    summary = ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("auto"), split="san")
    assert summary.rejects_written == 0 and summary.clips_written == 2
    dataset = open_dataset(tmp_path / "ds")
    base, split = dataset.character("Robo"), dataset.character("Robo_m")
    assert base.bind is not None and split.bind is not None
    assert np.isfinite(split.root_height) and split.root_height == pytest.approx(base.root_height, rel=1e-6)


def test_limbs_found_from_the_rest_geometry_are_not_cached_away():
    """A rig whose joint names carry no side (A/B for left/right): roles tell the sides from the
    rest geometry, so the limb chains depend on the offsets, not only the names (review)."""
    from pipeline.rig.repose import a_pose_rotations, limb_chains

    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    skeleton.names = [n.replace("Left", "A").replace("Right", "B") for n in skeleton.names]
    assert set(limb_chains(skeleton)) == {"left_arm", "right_arm", "left_leg", "right_leg"}
    assert len(a_pose_rotations(skeleton, 30.0)) == 2


def test_the_bind_of_a_rolling_pelvis_is_the_t_pose():
    """A walk whose pelvis rolls 15 degrees each way under a level trunk (the spine turns back by the
    same), in the layout with no rest pose: the bind is the motion's mean pose stood square, so every
    bone of it lies as the true T-pose's (within 4 degrees: this rig's T-pose spine leans 2.8 degrees,
    which no motion tells, and the bind's stands straight up) and the root height is the T-pose's
    within 1% (a single frame's bind, which kept that frame's roll: 4.4% high)."""
    from pipeline.rig.repose import axis_angle_matrix
    from pipeline.store.targets import target_from_any_bvh
    from pipeline.rig.policy import load_policy

    skeleton, motion = walk(frames=96)
    phase = np.linspace(0.0, 4 * np.pi, motion.num_frames, endpoint=False)
    roll = np.stack([axis_angle_matrix([0.0, 0.0, 1.0], 15.0 * np.sin(p)) for p in phase])  # (F, 3, 3)
    spine = skeleton.names.index("Spine")
    rotations = motion.rotations.copy()
    rotations[:, 0] = rotations[:, 0] @ roll
    rotations[:, spine] = np.swapaxes(roll, -1, -2) @ rotations[:, spine]
    rolled = Motion(rotations, motion.translations, motion.frame_time)
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        write_bvh(Path(folder) / "plain.bvh", skeleton, rolled)
        write_bvh(Path(folder) / "none.bvh", *no_pose_layout(skeleton, rolled, "still", twist_seed=5))
        plain = target_from_any_bvh(Path(folder) / "plain.bvh", load_policy("auto"))
        none = target_from_any_bvh(Path(folder) / "none.bvh", load_policy("auto"))
    assert none.bind is not None and none.skeleton.names == plain.skeleton.names
    assert none.root_height == pytest.approx(plain.root_height, rel=0.01)
    truth, bound = plain.canonical()[0].skeleton.rest_positions(), none.canonical()[0].skeleton.rest_positions()
    parents = plain.skeleton.parents
    for j in range(1, len(parents)):
        want, have = truth[j] - truth[parents[j]], bound[j] - bound[parents[j]]
        if np.linalg.norm(want) < 1e-9:
            continue
        angle = np.degrees(np.arccos(np.clip(want @ have / np.linalg.norm(want) / np.linalg.norm(have), -1, 1)))
        assert angle < 4.0, f"{plain.skeleton.names[j]}: {angle:.1f} degrees off the T-pose"


def test_a_removed_joint_turned_by_the_layout_keeps_its_children_exact(tmp_path):
    """A ``Pelvis`` between the hips and the thighs, which the policies remove: in the layout with no
    rest pose it carries a constant rest-frame rotation, so the thighs' offsets are that rotation
    applied to theirs. Ingest and file targets fold it in exactly (no FK error, the thighs where the
    original's are); before, the thighs sat up to a pelvis width off."""
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import apply_policy, load_policy, removal_fk_error
    from pipeline.store.targets import target_from_any_bvh

    skeleton = humanoid_skeleton(fingers=False, accessories=False, pelvis=True)
    motion = procedural_motion(skeleton, frames=48)
    lined, lined_motion = no_pose_layout(skeleton, motion, "still", twist_seed=4)
    kept, kept_motion, kept_index = apply_policy(lined, lined_motion, load_policy("auto"))
    assert "Pelvis" not in kept.names and "Pelvis" in lined.names
    assert removal_fk_error(lined, lined_motion, kept_index, kept, kept_motion) < 1e-6
    for folder, rig in (("Plain", (skeleton, motion)), ("Lined", (lined, lined_motion))):
        (tmp_path / "lib" / folder).mkdir(parents=True)
        write_bvh(tmp_path / "lib" / folder / "Walk.bvh", *rig)
    summary = ingest([tmp_path / "lib"], tmp_path / "dataset", load_policy("auto"))
    assert summary.rejects_written == 0
    dataset = open_dataset(tmp_path / "dataset")
    clips = {c.character: c for c in dataset.iter_clips(None, None, columns=["positions"])}
    table = dataset.clip_table().set_index("character")
    assert table.loc["Lined", "policy_fk_error"] < 1e-5
    np.testing.assert_allclose(clips["Lined"].positions, clips["Plain"].positions, atol=1e-4)
    plain, lined_rig = dataset.character("Plain"), dataset.character("Lined")
    assert lined_rig.height == pytest.approx(plain.height, rel=1e-6)
    target = target_from_any_bvh(tmp_path / "lib" / "Lined" / "Walk.bvh", load_policy("auto"))
    np.testing.assert_allclose(np.linalg.norm(target.skeleton.offsets, axis=1),
                               np.linalg.norm(plain.skeleton.offsets, axis=1), atol=1e-5)
    # retargeted onto that file and exported in its own layout (the Pelvis turned back): FK of the
    # file is the result's positions
    from palum.retarget.library import retarget_library
    from pipeline.store.export import export_results
    from pipeline.store.results import read_results, result_arrays

    retarget_library(tmp_path / "dataset", [str(tmp_path / "lib" / "Lined" / "Walk.bvh")], tmp_path / "out",
                     characters=["Plain"], method="copy")
    (row,) = list(read_results(tmp_path / "out"))
    assert row["status"] == "ok", row["error"]
    (path,) = export_results(tmp_path / "out", tmp_path / "bvh")
    exported_skeleton, exported_motion = read_bvh(path)
    assert exported_skeleton.names == lined.names
    exported = positions_with_end_sites(exported_skeleton, exported_motion)[:, target.kept_index]
    np.testing.assert_allclose(exported, result_arrays(row)[2].astype(np.float64), atol=1e-3)
