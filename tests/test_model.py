"""The PALUM model on procedurally built humanoids (tiny config, fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from palum.model.config import PalumConfig
from palum.model.kinematics import (
    FEATURE_DIM,
    IDENTITY_6D,
    forward_kinematics,
    matrix_to_rotation_6d,
    motion_features,
    rotation_6d_to_matrix,
)
from palum.model.network import PalumModel
from palum.model.skeleton_batch import NUM_GROUPS, SkeletonBatch, SkeletonInput, TrainingBatch

pytestmark = pytest.mark.usefixtures("single_thread")

TORSO, LEFT_LEG, RIGHT_LEG, LEFT_ARM, RIGHT_ARM, HEAD = range(NUM_GROUPS)
NAME_EMB_DIM = PalumConfig.preset("tiny").name_emb_dim
FRAMES = 8


def humanoid(seed: int, spine: int = 3, arm: int = 4, leg: int = 4) -> SkeletonInput:
    """Root, a spine chain, two legs, two arms and neck + head, with random offsets and names.

    Legs share the root with the torso; arms and head share the spine top with it.
    """
    rng = np.random.default_rng(seed)
    parents, groups = [-1], [[0], [0], [0], [], [], []]

    def chain(parent: int, length: int, group: int) -> int:
        for _ in range(length):
            parents.append(parent)
            parent = len(parents) - 1
            groups[group].append(parent)
        return parent

    spine_top = chain(0, spine, TORSO)
    chain(0, leg, LEFT_LEG)
    chain(0, leg, RIGHT_LEG)
    for group, length in ((LEFT_ARM, arm), (RIGHT_ARM, arm), (HEAD, 2)):
        groups[group].append(spine_top)
        chain(spine_top, length, group)
    num_joints = len(parents)
    offsets = rng.normal(scale=10.0, size=(num_joints, 3))
    name_emb = rng.normal(size=(num_joints, NAME_EMB_DIM))
    return SkeletonInput(np.array(parents), offsets, name_emb, groups, root_height=float(rng.uniform(80, 110)))


def rotation_vectors_to_6d(w: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors (..., 3) -> 6D rotations (..., 6), via the matrix exponential of [w]x."""
    zero = torch.zeros_like(w[..., 0])
    skew = torch.stack((zero, -w[..., 2], w[..., 1], w[..., 2], zero, -w[..., 0], -w[..., 1], w[..., 0], zero),
                       dim=-1).unflatten(-1, (3, 3))
    return matrix_to_rotation_6d(torch.linalg.matrix_exp(skew))


def periodic_motion(skeletons: SkeletonBatch, seed: int, frames: int = FRAMES) -> tuple[torch.Tensor, torch.Tensor]:
    """One motion cycle per window: root positions (b, t, 3), BVH units, and 6D rotations (b, t, j, 6).

    Each joint swings about its own random axis and amplitude, in phase with the rest of its
    body, like a gait cycle; the root wanders. Padded joints keep the identity.
    """
    generator = torch.Generator().manual_seed(seed)
    b, j = skeletons.joint_mask.shape
    amplitude = torch.randn(b, 1, j, 3, generator=generator) * 0.5  # radians, per axis
    phase = torch.rand(b, 1, 1, 1, generator=generator) * 2 * torch.pi
    cycle = torch.sin(2 * torch.pi * torch.arange(frames)[None, :, None, None] / frames + phase)
    rot6d = rotation_vectors_to_6d(amplitude * cycle)
    identity = torch.tensor(IDENTITY_6D).expand_as(rot6d)
    rot6d = torch.where(skeletons.joint_mask[:, None, :, None], rot6d, identity)
    root_pos = torch.cumsum(torch.randn(b, frames, 3, generator=generator), dim=1) * 5.0
    return root_pos, rot6d


@pytest.fixture
def skeletons() -> SkeletonBatch:
    return SkeletonBatch.from_skeletons([humanoid(0), humanoid(1, spine=5, arm=5, leg=5), humanoid(2, spine=4)])


def tiny_model(seed: int = 0, **overrides) -> PalumModel:
    torch.manual_seed(seed)
    return PalumModel(PalumConfig.preset("tiny", **overrides))


# --- kinematics -------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_6d_round_trip(dtype):
    generator = torch.Generator().manual_seed(0)
    rot6d = rotation_vectors_to_6d(torch.randn(4, 5, 3, generator=generator, dtype=dtype) * 2.0)
    matrix = rotation_6d_to_matrix(rot6d)
    assert matrix.dtype == dtype and matrix.shape == (4, 5, 3, 3)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(matrix @ matrix.transpose(-1, -2), torch.eye(3, dtype=dtype).expand_as(matrix),
                               atol=tol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(matrix), torch.ones(4, 5, dtype=dtype), atol=tol, rtol=0)
    torch.testing.assert_close(matrix_to_rotation_6d(matrix), rot6d, atol=tol, rtol=0)
    # layout: the first two columns, [R00, R10, R20, R01, R11, R21]
    torch.testing.assert_close(rot6d[..., :3], matrix[..., :, 0])
    torch.testing.assert_close(rot6d[..., 3:], matrix[..., :, 1])


def test_gram_schmidt_normalises_any_6d():
    raw = torch.tensor([2.0, 0.0, 0.0, 1.0, 3.0, 0.0])
    torch.testing.assert_close(rotation_6d_to_matrix(raw), torch.eye(3))


def test_forward_kinematics_of_identity_is_cumulative_offsets(skeletons):
    b, j = skeletons.joint_mask.shape
    identity = torch.eye(3).expand(b, 2, j, 3, 3)
    root_pos = torch.randn(b, 2, 3)
    positions, rotations = forward_kinematics(identity, root_pos, skeletons.offsets, skeletons.parents)
    torch.testing.assert_close(positions - root_pos[:, :, None], skeletons.tpose[:, None].expand(b, 2, j, 3))
    torch.testing.assert_close(rotations, identity)


def test_forward_kinematics_matches_the_project_numpy_fk(skeletons):
    """The model's torch FK and the pipeline's numpy FK (pipeline.rig.skeleton.forward_kinematics:
    the same column-vector convention, G[j] = G[p] @ L[j], p[j] = p[p] + G[p] @ o[j]) agree."""
    from pipeline.rig.skeleton import forward_kinematics as numpy_forward_kinematics

    root_pos, rot6d = periodic_motion(skeletons, seed=3, frames=3)
    local_rot = rotation_6d_to_matrix(rot6d).double()
    positions, rotations = forward_kinematics(local_rot, root_pos.double(), skeletons.offsets.double(),
                                              skeletons.parents)
    for b in range(skeletons.batch_size):
        n = int(skeletons.joint_mask[b].sum())
        translations = np.broadcast_to(skeletons.offsets[b, :n].double().numpy(), (3, n, 3)).copy()
        translations[:, 0] = root_pos[b].double().numpy()
        ref_pos, ref_rot = numpy_forward_kinematics(skeletons.parents[b, :n].numpy(), local_rot[b, :, :n].numpy(),
                                                    translations)
        np.testing.assert_allclose(positions[b, :, :n].numpy(), ref_pos, atol=1e-10)
        np.testing.assert_allclose(rotations[b, :, :n].numpy(), ref_rot, atol=1e-10)


# --- skeleton batches and features -------------------------------------------------------------


def test_skeleton_batch_padding_and_units(skeletons):
    sizes = [humanoid(0).num_joints, humanoid(1, spine=5, arm=5, leg=5).num_joints, humanoid(2, spine=4).num_joints]
    assert skeletons.joint_mask.sum(1).tolist() == sizes
    j = max(sizes)
    assert skeletons.parents.shape == (3, j) and skeletons.name_emb.shape == (3, j, NAME_EMB_DIM)
    assert skeletons.group_index.shape[:2] == (3, NUM_GROUPS)
    assert skeletons.group_mask.shape == skeletons.group_index.shape
    short = humanoid(0)
    assert (skeletons.parents[0, short.num_joints:] == 0).all()
    assert (skeletons.offsets[0, short.num_joints:] == 0).all()
    np.testing.assert_allclose(skeletons.offsets[0, 1:short.num_joints].numpy(),
                               short.offsets[1:] / short.root_height, rtol=1e-6)
    np.testing.assert_allclose(skeletons.tpose[0, :short.num_joints].numpy(),
                               short.rest_positions() / short.root_height, rtol=1e-5, atol=1e-6)
    picked = skeletons.index_select([2, 0])
    assert torch.equal(picked.parents, skeletons.parents[[2, 0]]) and picked.root_height[1] == skeletons.root_height[0]


def test_skeleton_input_rejects_bad_groups():
    good = humanoid(0)
    with pytest.raises(ValueError, match="belong to no group"):
        SkeletonInput(good.parents, good.offsets, good.name_emb, [g[:-1] for g in good.groups], 90.0)
    with pytest.raises(ValueError, match="expected 6 groups"):
        SkeletonInput(good.parents, good.offsets, good.name_emb, good.groups[:5], 90.0)


def test_disjoint_groups_keep_shared_joints_in_the_torso(skeletons):
    index, mask = skeletons.group_slots(shared_joints=False)
    for b in range(skeletons.batch_size):
        counts = torch.bincount(index[b][mask[b]], minlength=skeletons.max_joints)
        assert (counts[skeletons.joint_mask[b]] == 1).all()
    torso = set(index[0, TORSO][mask[0, TORSO]].tolist())
    assert 0 in torso and not (index[0, LEFT_LEG][mask[0, LEFT_LEG]] == 0).any()


def test_motion_features_layout(skeletons):
    root_pos, rot6d = periodic_motion(skeletons, seed=1)
    features = motion_features(root_pos, rot6d, skeletons)
    assert features.shape == (3, FRAMES, skeletons.max_joints, FEATURE_DIM)
    root_height = skeletons.root_height[:, None, None]
    torch.testing.assert_close(features[:, :, 0, :3], root_pos / root_height)
    torch.testing.assert_close(features[:, :, 0, 3:9], rot6d[:, :, 0])
    velocity = (root_pos[:, 1:] - root_pos[:, :-1]) / root_height
    torch.testing.assert_close(features[:, 1:, 0, 9:], velocity)
    torch.testing.assert_close(features[:, 0, 0, 9:], velocity[:, 0])
    assert (features[:, :, 1:, 9:] == 0).all()
    assert (features[~skeletons.joint_mask[:, None, :].expand(-1, FRAMES, -1)] == 0).all()


# --- config and model -------------------------------------------------------------------------


def test_config_presets_and_round_trip():
    for name in ("tiny", "small", "paper"):
        config = PalumConfig.preset(name)
        assert PalumConfig.from_dict(config.to_dict()) == config
    assert PalumConfig.preset("paper").attention == "joint"
    assert PalumConfig.preset("tiny", d_model=16).d_model == 16
    with pytest.raises(ValueError, match="unknown preset"):
        PalumConfig.preset("huge")
    with pytest.raises(ValueError, match="unknown PalumConfig fields"):
        PalumConfig.from_dict({"d_model": 32, "depth": 3})
    with pytest.raises(ValueError, match="attention must be one of"):
        PalumConfig(attention="sparse")


@pytest.mark.parametrize("attention", ["joint", "factorised"])
def test_forward_shapes(skeletons, attention):
    model = tiny_model(attention=attention)
    root_pos, rot6d = periodic_motion(skeletons, seed=0)
    targets = skeletons.index_select([1, 2, 0])
    out = model(root_pos, rot6d, skeletons, targets)
    b, j, config = 3, targets.max_joints, model.config
    assert out["H_A"].shape == (b, FRAMES, config.part_tokens, config.d_model)
    assert out["root_pos"].shape == (b, FRAMES, 3)
    assert out["rot6d"].shape == (b, FRAMES, j, 6)
    assert out["global_pos"].shape == (b, FRAMES, j, 3)
    torch.testing.assert_close(out["global_pos"][:, :, 0], out["root_pos"])
    padding = ~targets.joint_mask[:, None].expand(-1, FRAMES, -1)
    assert (out["rot6d"][padding] == torch.tensor(IDENTITY_6D)).all()


def test_retarget_is_deterministic_and_keeps_mode(skeletons):
    model = tiny_model()
    root_pos, rot6d = periodic_motion(skeletons, seed=0)
    first = model.retarget(root_pos, rot6d, skeletons, skeletons, seed=7)
    second = model.retarget(root_pos, rot6d, skeletons, skeletons, seed=7)
    assert model.training
    for key in first:
        assert torch.equal(first[key], second[key])


@pytest.mark.parametrize("attention,extra", [("joint", {}), ("factorised", {}),
                                            ("factorised", dict(decoder_joint_memory=True, root_residual=True,
                                                                decoder_noise_scale=0.5))])
def test_padding_never_changes_results(attention, extra):
    """One sample alone vs padded by a larger skeleton, eval mode, same noise.

    Run in float64, where padding must change nothing beyond rounding (float32 differs by
    ~3e-5 because attention over more slots sums in another order).
    """
    model = tiny_model(attention=attention, **extra).eval().double()
    alone = SkeletonBatch.from_skeletons([humanoid(0)]).to(dtype=torch.float64)
    padded = SkeletonBatch.from_skeletons([humanoid(0), humanoid(1, spine=6, arm=6, leg=5)]).to(dtype=torch.float64)
    root_pos, rot6d = (x.double() for x in periodic_motion(padded, seed=5))
    n = alone.max_joints
    noise = torch.rand(2, FRAMES, padded.max_joints, FEATURE_DIM, generator=torch.Generator().manual_seed(1),
                       dtype=torch.float64)
    with torch.no_grad():
        out_alone = model(root_pos[:1], rot6d[:1, :, :n], alone, alone, noise=noise[:1, :, :n])
        out_padded = model(root_pos, rot6d, padded, padded, noise=noise)
    torch.testing.assert_close(out_padded["H_A"][:1], out_alone["H_A"], atol=1e-10, rtol=0)
    for key in ("root_pos", "rot6d", "global_pos"):
        torch.testing.assert_close(out_padded[key][:1, :, :n], out_alone[key], atol=1e-10, rtol=0)


def make_training_batch(skeletons: SkeletonBatch, seed: int = 0) -> TrainingBatch:
    root_pos, rot6d = periodic_motion(skeletons, seed=seed)
    return TrainingBatch(root_pos, rot6d, skeletons, skeletons.index_select([2, 0, 1]))


def test_every_parameter_gets_a_gradient(skeletons):
    model = tiny_model()
    losses = model.training_step(make_training_batch(skeletons))
    assert set(losses) == {"total", "rec", "cyc", "root"}
    config = model.config
    torch.testing.assert_close(losses["total"], losses["rec"] + config.lambda_cyc * losses["cyc"]
                               + config.lambda_root * losses["root"])
    losses["total"].backward()
    without = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert without == []


#: Switches that act only while training (the model's eval output is the default's).
TRAINING_ONLY = {"joint_mask_prob"}


@pytest.mark.parametrize("overrides", [dict(shared_joints=False), dict(use_position_features=False),
                                       dict(joint_mask_prob=0.3), dict(attention="joint"),
                                       dict(decoder_joint_memory=True), dict(root_residual=True),
                                       dict(decoder_noise_scale=0.0)])
def test_each_ablation_switch_trains_and_changes_what_it_names(skeletons, overrides):
    """The switched model trains (finite losses, gradients), and the switch is wired in: given the
    default model's weights wherever the shapes agree, its output (rotations and root path) differs
    from the default's (the tiny preset attends factorised, so ``attention="joint"`` is a switch; the
    decoder's input noise acts at inference too, seeded; for a training-only switch: its eval output
    is the same and its training loss, under one seed, is not)."""
    base = tiny_model()
    switched = tiny_model(**overrides)
    own = switched.state_dict()
    switched.load_state_dict({k: v for k, v in base.state_dict().items() if k in own and own[k].shape == v.shape},
                             strict=False)
    batch = make_training_batch(skeletons)
    losses = switched.training_step(batch)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["total"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in switched.parameters())
    switched.zero_grad()
    outputs = []
    for model in (base, switched):
        model.eval()
        with torch.no_grad():
            out = model.retarget(batch.root_pos, batch.rot6d, skeletons, batch.target)
            outputs.append(torch.cat([out["rot6d"].flatten(), out["root_pos"].flatten()]))
            assert out["rot6d"].shape == (3, FRAMES, batch.target.max_joints, 6)
    if set(overrides) <= TRAINING_ONLY:
        torch.testing.assert_close(outputs[0], outputs[1])
        trained = []
        for model in (base, switched):
            model.train()
            torch.manual_seed(7)
            with torch.no_grad():
                trained.append(float(model.training_step(batch)["total"]))
        assert trained[0] != trained[1], overrides
    else:
        assert not torch.allclose(outputs[0], outputs[1]), overrides


def test_without_position_features_the_encoder_ignores_joint_positions(skeletons):
    model = tiny_model(use_position_features=False).eval()
    batch = make_training_batch(skeletons)
    features = motion_features(batch.root_pos, batch.rot6d, skeletons)
    moved = features.clone()
    moved[:, :, 1:, :3] += 1.0
    torch.testing.assert_close(model.encoder(moved, skeletons), model.encoder(features, skeletons))


def test_joint_masking_only_acts_in_training(skeletons):
    model = tiny_model(joint_mask_prob=0.5)
    batch = make_training_batch(skeletons)
    features = motion_features(batch.root_pos, batch.rot6d, skeletons)
    model.eval()
    torch.testing.assert_close(model.encoder(features, skeletons), model.encoder(features, skeletons))
    model.train()
    assert not torch.allclose(model.encoder(features, skeletons), model.encoder(features, skeletons))


def test_overfits_one_batch():
    """A few hundred Adam steps on one sample (retargeted to another skeleton) cut L_rec tenfold."""
    source = SkeletonBatch.from_skeletons([humanoid(0)])
    target = SkeletonBatch.from_skeletons([humanoid(1, spine=5, arm=5, leg=5)])
    root_pos, rot6d = periodic_motion(source, seed=0)
    batch = TrainingBatch(root_pos, rot6d, source, target)
    model = tiny_model(seed=0)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for _ in range(450):
        losses = model.training_step(batch)
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        history.append(losses["rec"].item())
    assert history[-1] < history[0] / 10


def test_root_residual_starts_on_the_source_path_scaled_to_the_target(skeletons):
    """With root_residual, an untrained model (root head at zero) puts the target's root on the
    source's path in root-height units: the source's root scaled by the ratio of rest root heights."""
    model = tiny_model(root_residual=True).eval()
    root_pos, rot6d = periodic_motion(skeletons, seed=2)
    target = skeletons.index_select([1, 2, 0])
    out = model.retarget(root_pos, rot6d, skeletons, target)
    expected = root_pos / skeletons.root_height[:, None, None] * target.root_height[:, None, None]
    torch.testing.assert_close(out["root_pos"], expected, atol=1e-5, rtol=1e-5)


def test_joint_memory_lets_the_output_depend_on_the_source_joints(skeletons):
    """The decoder with joint memory reads the source's joint tokens: changing one source joint's
    rotation changes the output even when H is held fixed."""
    model = tiny_model(decoder_joint_memory=True).eval()
    root_pos, rot6d = periodic_motion(skeletons, seed=3)
    from palum.model.kinematics import motion_features
    with torch.no_grad():
        H, context = model.encoder.encode(motion_features(root_pos, rot6d, skeletons), skeletons)
        changed = rot6d.clone()
        changed[:, :, 3] = changed[:, :, 3].flip(-1)
        _, context2 = model.encoder.encode(motion_features(root_pos, changed, skeletons), skeletons)
        noise = torch.zeros(3, FRAMES, skeletons.max_joints, FEATURE_DIM)
        _, a = model.decoder(H, skeletons, noise=noise, source=context)
        _, b = model.decoder(H, skeletons, noise=noise, source=context2)
    assert not torch.allclose(a, b)


def test_horizontal_root_scale_defaults_to_the_root_height_ratio_and_weights_in_the_san_height():
    from palum.model.network import horizontal_root_scale

    assert horizontal_root_scale(0.0, 80.0, 160.0, 40.0, 150.0) == pytest.approx(0.5)
    # w = 1: the SAN height ratio alone; w = 0.3: the geometric blend of both
    assert horizontal_root_scale(1.0, 80.0, 160.0, 40.0, 150.0) == pytest.approx(150.0 / 160.0)
    assert horizontal_root_scale(0.3, 80.0, 160.0, 40.0, 150.0) == pytest.approx(
        (150.0 / 160.0) ** 0.3 * 0.5 ** 0.7)


def test_body_height_is_the_given_san_height_or_the_head_and_leg_chains():
    skeleton = humanoid(0)
    depth = {0: 0}
    for j in range(1, skeleton.num_joints):
        depth[j] = depth[int(skeleton.parents[j])] + 1
    lengths = np.linalg.norm(skeleton.offsets, axis=1)

    def chain(tip):
        total = 0.0
        while skeleton.parents[tip] >= 0:
            total, tip = total + lengths[tip], int(skeleton.parents[tip])
        return total

    tips = [max(skeleton.groups[g], key=lambda j: (depth[j], -j)) for g in (HEAD, LEFT_LEG)]
    assert skeleton.body_height() == pytest.approx(sum(chain(t) for t in tips))
    given = SkeletonInput(skeleton.parents, skeleton.offsets, skeleton.name_emb, skeleton.groups,
                          skeleton.root_height, height=123.0)
    assert given.body_height() == 123.0
    assert SkeletonBatch.from_skeletons([skeleton, given]).body_height.tolist() == pytest.approx(
        [skeleton.body_height(), 123.0])


def test_root_residual_base_path_uses_the_stride_scale_on_x_and_z_only(skeletons):
    """root_scale_height_weight w: an untrained root-residual model puts the target's root on the
    source's path with x/z scaled by horizontal_root_scale and the height by the root heights."""
    from palum.model.network import horizontal_root_scale

    model = tiny_model(root_residual=True, root_scale_height_weight=0.3).eval()
    root_pos, rot6d = periodic_motion(skeletons, seed=2)
    target = skeletons.index_select([1, 2, 0])
    out = model.retarget(root_pos, rot6d, skeletons, target)
    scale = horizontal_root_scale(0.3, skeletons.root_height, skeletons.body_height, target.root_height,
                                  target.body_height)
    expected = root_pos / skeletons.root_height[:, None, None] * target.root_height[:, None, None]
    expected[..., 0] = root_pos[..., 0] * scale[:, None]
    expected[..., 2] = root_pos[..., 2] * scale[:, None]
    torch.testing.assert_close(out["root_pos"], expected, atol=1e-4, rtol=1e-5)
    assert not torch.allclose(scale, target.root_height / skeletons.root_height)  # the weight matters here


def test_production_inference_is_figure_2c_forward():
    """palum.retarget.infer.retarget_clips runs PalumModel.forward: on a clip one window long whose root
    starts at x = z = 0, its output equals forward() with the noise inference draws (seed 0)."""
    from palum.retarget.infer import NOISE_JOINTS, RetargetJob, retarget_clips

    model = tiny_model(root_residual=True, decoder_joint_memory=True, root_scale_height_weight=0.3).eval()
    window = model.config.window
    source, target = humanoid(0), humanoid(1, spine=5, arm=5, leg=5)
    batch_src, batch_tgt = SkeletonBatch.from_skeletons([source]), SkeletonBatch.from_skeletons([target])
    root_pos, rot6d = periodic_motion(batch_src, seed=4, frames=window)
    root_pos[:, :, [0, 2]] -= root_pos[:, :1, [0, 2]]
    [result] = retarget_clips(model, [RetargetJob(source, target, root_pos[0].numpy(), rot6d[0].numpy())])
    generator = torch.Generator().manual_seed(0)
    noise = torch.rand(1, window, max(NOISE_JOINTS, target.num_joints), FEATURE_DIM,
                       generator=generator)[:, :, : target.num_joints]
    with torch.no_grad():
        out = model(root_pos, rot6d, batch_src, batch_tgt, noise=noise)
    np.testing.assert_allclose(result.root_position, out["root_pos"][0].numpy(), atol=1e-4)
    # float32 through two batchings of the same arithmetic: 1.05e-5 apart with numpy 2.4 / torch 2.13
    np.testing.assert_allclose(result.rotation_6d, out["rot6d"][0].numpy(), atol=5e-5)
