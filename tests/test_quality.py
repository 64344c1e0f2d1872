"""Quality signals and verdicts (issue 18): a clip against itself is ok, a rig turned in its world
scores the same, every deliberate breakage is flagged, and a bad thresholds file is named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.quality.broken import BREAKAGES, break_motion
from pipeline.quality.score import scoring_rig
from pipeline.quality.signals import SIGNALS, clip_signals
from pipeline.quality.verdict import QualityError, load_thresholds, verdict
from pipeline.rig.character import Rig
from pipeline.rig.groups import body_part_groups
from pipeline.rig.repose import rotate_world
from pipeline.rig.rotations import matrix_to_rotation_6d
from pipeline.rig.skeleton import forward_kinematics
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion


def _rig(name="Robo", scale=1.0, limb_scale=1.0, world=None, frames=180):
    skeleton = humanoid_skeleton(scale=scale, limb_scale=limb_scale, fingers=False, accessories=False)
    motion = procedural_motion(skeleton, frames=frames, fps=30.0)
    if world is not None:
        skeleton, motion = rotate_world(skeleton, motion, world)
    groups = body_part_groups(skeleton)
    rig = Rig.from_skeletons(name, skeleton, range(skeleton.num_joints), skeleton, groups)
    root = motion.translations[:, 0]
    rot6d = matrix_to_rotation_6d(motion.rotations)
    return rig, root, rot6d, motion.fps


def _positions(rig, root, rot6d):
    from pipeline.rig.rotations import rotation_6d_to_matrix

    frames = root.shape[0]
    trans = np.broadcast_to(rig.skeleton.offsets, (frames, rig.skeleton.num_joints, 3)).copy()
    trans[:, 0] = root
    return forward_kinematics(rig.skeleton.parents, rotation_6d_to_matrix(rot6d), trans)[0]


def _score(source, output, thresholds=None):
    (s_rig, s_root, s_rot, fps), (o_rig, o_root, o_rot, _) = source, output
    signals = clip_signals(scoring_rig(s_rig).motion(_positions(s_rig, s_root, s_rot), fps),
                           scoring_rig(o_rig).motion(_positions(o_rig, o_root, o_rot), fps))
    return signals, verdict(signals, thresholds or load_thresholds())


def test_every_signal_is_documented_with_a_unit():
    for name, (dtype, text) in SIGNALS.items():
        assert dtype in ("float64", "int32") and len(text) > 30, name


def test_a_clip_against_itself_is_ok_and_in_step():
    clip = _rig()
    signals, (v, flags) = _score(clip, clip)
    assert (v, flags) == ("ok", [])
    assert signals["pose_deviation"] == pytest.approx(0, abs=1e-6)
    assert signals["upright_deviation"] == pytest.approx(0, abs=1e-6)
    assert signals["limb_sync"] == pytest.approx(1, abs=1e-9)
    assert signals["jitter_ratio"] == pytest.approx(1, abs=1e-9)
    assert signals["stride_ratio"] == pytest.approx(1, abs=1e-9)
    assert signals["root_path_corr"] == pytest.approx(1, abs=1e-9)
    assert signals["foot_slide"] == pytest.approx(signals["source_foot_slide"], abs=1e-12)
    assert signals["non_finite"] == 0


def test_another_proportion_is_ok():
    signals, (v, flags) = _score(_rig(), _rig("Stretch", scale=1.15, limb_scale=1.25))
    assert v == "ok", (flags, signals)


@pytest.mark.parametrize("world", [
    np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),   # Z up
    np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),   # facing +X
    np.array([[-1.0, 0, 0], [0, 0, 1], [0, 1, 0]]),   # Z up, facing -Y
])
def test_a_rig_turned_in_its_world_scores_the_same(world):
    """Equivariance: the output rig (and its motion) in another world gives the same signals."""
    source, output = _rig(), _rig("Stretch", scale=1.15, limb_scale=1.25)
    turned = _rig("Stretch", scale=1.15, limb_scale=1.25, world=world)
    plain, _ = _score(source, output)
    other, _ = _score(source, turned)
    for name in SIGNALS:
        a, b = plain[name], other[name]
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-6), name


@pytest.mark.parametrize("kind", BREAKAGES)
def test_every_breakage_is_flagged(kind):
    source = _rig()
    rig, root, rot, fps = _rig("Stretch", scale=1.15, limb_scale=1.25)
    other = _rig("Stretch", scale=1.15, limb_scale=1.25, frames=97)  # another clip: other phase
    other_rot = np.roll(other[2], 40, axis=0)
    broken = break_motion(kind, rig.skeleton, rig.groups, root, rot, other=other_rot, seed=3,
                          left=rig.body_frame().left)
    signals, (v, flags) = _score(source, (rig, *broken, fps))
    assert v != "ok", (kind, signals)
    assert flags


def test_non_finite_output_is_bad():
    source = _rig()
    rig, root, rot, fps = _rig("Stretch", scale=1.15)
    root = root.copy()
    root[5, 1] = np.nan
    signals, (v, flags) = _score(source, (rig, root, rot, fps))
    assert signals["non_finite"] > 0 and v == "bad" and flags == ["non_finite"]


def test_the_default_thresholds_name_known_signals():
    thresholds = load_thresholds()
    assert {r.signal for r in thresholds.rules} <= set(SIGNALS)
    assert len(thresholds.rules) >= 10 and len(thresholds.digest) == 16


@pytest.mark.parametrize("text, words", [
    ("[rules.x]\nsignal = 'nope'\nabove = [1, 2]\n", "unknown signal 'nope'"),
    ("[rules.x]\nsignal = 'jitter_ratio'\n", "exactly one of above, below, outside"),
    ("[rules.x]\nsignal = 'jitter_ratio'\nabove = [1]\n", "above must be [review, bad]"),
    ("[rules.x]\nsignal = 'stride_ratio'\noutside = [[2, 1], [0, 3]]\n", "[low, high]"),
    ("rules = 3\n", "no [rules.NAME] tables"),
    ("[rules.x\n", "not a valid TOML file"),
])
def test_a_bad_thresholds_file_is_named(tmp_path, text, words):
    path = tmp_path / "q.toml"
    path.write_text(text)
    with pytest.raises(QualityError) as caught:
        load_thresholds(path)
    assert str(path) in str(caught.value) and words in str(caught.value)


def test_missing_thresholds_file_is_named(tmp_path):
    with pytest.raises(QualityError, match="cannot read"):
        load_thresholds(tmp_path / "absent.toml")
