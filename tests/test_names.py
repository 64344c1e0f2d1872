"""Joint-name normalisation, encoders (builtin and a tiny self-built T5), cache, CLI."""

from __future__ import annotations

import inspect
import io
import shutil
import socket

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.embed_names import embed_names_command
from pipeline.names import (
    BUILTIN_DIM,
    BUILTIN_ID,
    CACHE_FILENAME,
    BuiltinNameEncoder,
    EncoderMismatch,
    EncoderSpecError,
    EncoderUnavailable,
    MissingNameEmbeddings,
    NameEmbeddingCache,
    check_encoder_compatible,
    embed_dataset_names,
    encoder_meta,
    load_encoder,
    normalize_name,
    parse_joint_name,
    strip_namespace,
)

# --------------------------------------------------------------------------- normalisation

NORMALISED = [
    # Mixamo, namespaced
    ("mixamorig:LeftForeArm", "left fore arm"),
    ("mixamorig:Hips", "hips"),
    ("newVegas:RightUpLeg", "right up leg"),
    ("mixamorig1:LeftToeBase", "left toe base"),
    ("mixamorig:HeadTop_End", "head top end"),
    ("RightArmour3", "right armour 3"),
    ("Spine1_split", "spine 1 split"),
    # CMU (cgspeed and older exports)
    ("LeftHip", "left hip"),
    ("LeftCollar", "left collar"),
    ("LHipJoint", "left hip joint"),
    ("RHipJoint", "right hip joint"),
    ("LowerBack", "lower back"),
    ("LThumb", "left thumb"),
    # SMPL / SMPL-X
    ("left_shoulder", "left shoulder"),
    ("L_Clavicle", "left clavicle"),
    ("R_Wrist", "right wrist"),
    ("pelvis", "pelvis"),
    ("spine1", "spine 1"),
    # Blender / Rigify
    ("upper_arm.L", "left upper arm"),
    ("thigh.R", "right thigh"),
    ("DEF-forearm.L", "left fore arm"),
    ("shin.R.001", "right shin 1"),
    # snake, camel, glued, caps, suffixes, prefixes
    ("left_forearm", "left fore arm"),
    ("leftUpLeg", "left up leg"),
    ("lefttoebase", "left toe base"),
    ("LEFT_ARM", "left arm"),
    ("ShoulderL", "left shoulder"),
    ("Hand_R", "right hand"),
    ("lShldr", "left shldr"),
    ("rThigh", "right thigh"),
    ("Bip01 L Thigh", "left thigh"),
    ("Root_M", "root"),
    # digits
    ("Spine01", "spine 1"),
    ("Spine_2", "spine 2"),
    ("LeftHandIndex1", "left hand index 1"),
    ("Neck1", "neck 1"),
]


@pytest.mark.parametrize("raw, text", NORMALISED)
def test_normalize_name(raw, text):
    assert normalize_name(raw) == text
    assert normalize_name(text) == text  # idempotent


def test_strip_namespace_and_degenerate_names():
    assert strip_namespace("mixamorig:Hips") == "Hips"
    assert strip_namespace("|root|hips") == "hips"
    assert normalize_name("___") == "___"  # nothing to split: kept, not emptied
    assert normalize_name("L") == "l"  # a lone side letter is not a side


@pytest.mark.parametrize("raw, side, part, index, mods", [
    ("mixamorig:LeftShoulder", "left", "shoulder", 0, ()),
    ("LeftCollar", "left", "shoulder", 0, ()),
    ("left_hip", "left", "upleg", 0, ()),  # sided hip: the thigh joint
    ("Hips", "centre", "root", 0, ()),  # unsided: the root
    ("LHipJoint", "left", "hip_joint", 0, ()),  # CMU's pelvis-to-hip bone
    ("right_elbow", "right", "forearm", 0, ()),
    ("LeftHandIndex1", "left", "finger", 1, ()),
    ("HeadTop_End", "centre", "head", 0, ("end",)),
    ("LeftShoulder_split", "left", "shoulder", 0, ("split",)),
    ("LeftForeArmRoll", "left", "forearm", 0, ("twist",)),
    ("RightArmour3", "right", "other", 3, ("extra",)),
])
def test_parse_joint_name(raw, side, part, index, mods):
    j = parse_joint_name(raw)
    assert (j.side, j.part, j.index, j.modifiers) == (side, part, index, mods)


# --------------------------------------------------------------------------- builtin neighbourhoods

# (name, joint label). Labels mark names of the same joint *by name*; names
# whose meaning depends on the convention (CMU/SMPL `left_shoulder` is Mixamo's
# LeftArm, SMPL `left_foot` is a toe) are left out on purpose. Spine indices
# are compared by name too (SMPL `spine1` meets Mixamo `Spine1`).
POOL = [
    # Mixamo
    ("mixamorig:Hips", "hips"), ("mixamorig:Spine", "spine0"), ("mixamorig:Spine1", "spine1"),
    ("mixamorig:Spine2", "spine2"), ("mixamorig:Neck", "neck"), ("mixamorig:Head", "head"),
    ("mixamorig:HeadTop_End", "head_end"),
    ("mixamorig:LeftShoulder", "L_clav"), ("mixamorig:LeftArm", "L_arm"),
    ("mixamorig:LeftForeArm", "L_forearm"), ("mixamorig:LeftHand", "L_hand"),
    ("mixamorig:RightShoulder", "R_clav"), ("mixamorig:RightArm", "R_arm"),
    ("mixamorig:RightForeArm", "R_forearm"), ("mixamorig:RightHand", "R_hand"),
    ("mixamorig:LeftUpLeg", "L_upleg"), ("mixamorig:LeftLeg", "L_leg"),
    ("mixamorig:LeftFoot", "L_foot"), ("mixamorig:LeftToeBase", "L_toe"),
    ("mixamorig:RightUpLeg", "R_upleg"), ("mixamorig:RightLeg", "R_leg"),
    ("mixamorig:RightFoot", "R_foot"), ("mixamorig:RightToeBase", "R_toe"),
    ("LeftShoulder_split", "L_clav_split"), ("Spine1_split", "spine1_split"),
    ("RightArmour3", "R_armour"), ("LeftHandIndex1", "L_finger"),
    # CMU
    ("LHipJoint", "L_hipjoint"), ("RHipJoint", "R_hipjoint"), ("LowerBack", "spine0"),
    ("LeftCollar", "L_clav"), ("LeftElbow", "L_forearm"), ("LeftWrist", "L_hand"),
    ("LeftHip", "L_upleg"), ("LeftKnee", "L_leg"), ("LeftAnkle", "L_foot"),
    ("RightCollar", "R_clav"), ("RightElbow", "R_forearm"), ("RightWrist", "R_hand"),
    ("RightHip", "R_upleg"), ("RightKnee", "R_leg"), ("RightAnkle", "R_foot"),
    # SMPL / SMPL-X
    ("pelvis", "hips"), ("spine1", "spine1"), ("spine2", "spine2"), ("neck", "neck"),
    ("head", "head"), ("left_hip", "L_upleg"), ("right_hip", "R_upleg"),
    ("left_knee", "L_leg"), ("right_knee", "R_leg"), ("left_ankle", "L_foot"),
    ("right_ankle", "R_foot"), ("left_collar", "L_clav"), ("right_collar", "R_clav"),
    ("left_elbow", "L_forearm"), ("right_elbow", "R_forearm"), ("left_wrist", "L_hand"),
    ("right_wrist", "R_hand"), ("L_Clavicle", "L_clav"), ("R_Clavicle", "R_clav"),
    ("L_Thigh", "L_upleg"), ("R_Wrist", "R_hand"), ("left_forearm", "L_forearm"),
    # Blender
    ("upper_arm.L", "L_arm"), ("upper_arm.R", "R_arm"), ("forearm.L", "L_forearm"),
    ("hand.R", "R_hand"), ("thigh.R", "R_upleg"), ("shin.R", "R_leg"), ("foot.L", "L_foot"),
    ("shoulder.L", "L_clav"), ("toe.R", "R_toe"),
]

# The examples: the variant must be the nearest of all pool names.
NEAREST_PAIRS = [
    ("mixamorig:LeftForeArm", {"left_forearm", "LeftElbow", "left_elbow", "forearm.L"}),
    ("mixamorig:LeftUpLeg", {"L_Thigh", "left_hip", "LeftHip"}),
    ("mixamorig:RightHand", {"R_Wrist", "right_wrist", "RightWrist", "hand.R"}),
    ("mixamorig:Spine1", {"spine1"}),
    ("mixamorig:Head", {"head"}),
    ("mixamorig:LeftShoulder", {"LeftCollar", "left_collar", "L_Clavicle", "shoulder.L"}),
    ("mixamorig:LeftFoot", {"LeftAnkle", "left_ankle", "foot.L"}),
    ("mixamorig:Hips", {"pelvis"}),
]


@pytest.fixture(scope="module")
def pool_vectors():
    names = [n for n, _ in POOL]
    assert len(set(names)) == len(names)
    return names, BuiltinNameEncoder().encode(names)


def test_builtin_shape_norm_determinism(pool_vectors):
    names, vecs = pool_vectors
    assert vecs.shape == (len(names), BUILTIN_DIM) and vecs.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(BuiltinNameEncoder().encode(names[::-1])[::-1], vecs)
    # golden values: changing builtin:v1's vectors must come with a new id (builtin:v2)
    v = BuiltinNameEncoder().encode(["mixamorig:LeftForeArm"])[0]
    np.testing.assert_allclose(v[:3], [0.5625439, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(v[-4:], [0.0132166, -0.0416963, -0.0379445, -0.0198676], atol=1e-6)


@pytest.mark.parametrize("anchor, variants", NEAREST_PAIRS)
def test_builtin_nearest_is_a_variant(pool_vectors, anchor, variants):
    names, vecs = pool_vectors
    sims = vecs @ vecs[names.index(anchor)]
    sims[names.index(anchor)] = -np.inf
    assert names[int(np.argmax(sims))] in variants


def test_builtin_same_joint_always_closer_than_another_joint(pool_vectors):
    names, vecs = pool_vectors
    labels = np.array([lab for _, lab in POOL])
    sims = vecs @ vecs.T
    for i, name in enumerate(names):
        same = labels == labels[i]
        same[i] = False
        if not same.any():
            continue
        worst_same = sims[i][same].min()
        other = ~same
        other[i] = False
        best_other = int(np.flatnonzero(other)[np.argmax(sims[i][other])])
        assert worst_same > sims[i, best_other], (
            f"{name}: a variant at {worst_same:.3f} is not closer than "
            f"{names[best_other]} ({labels[best_other]}) at {sims[i, best_other]:.3f}")


def test_builtin_separates_left_right_and_neighbours():
    enc = BuiltinNameEncoder()

    def cos(a, b):
        return float(enc.encode([a])[0] @ enc.encode([b])[0])

    variant = cos("LeftArm", "upper_arm.L")
    for other in ["RightArm", "LeftForeArm", "LeftShoulder", "LeftUpLeg", "LeftArmour1",
                  "LeftShoulder_split"]:
        assert cos("LeftArm", other) < variant - 0.05, other
    assert cos("LeftHand", "LeftFoot") < 0.8
    assert cos("LeftUpLeg", "LeftLeg") < 0.8
    assert 0.9 < cos("Spine", "Chest") < 1.0  # same features, told apart by trigrams


# --------------------------------------------------------------------------- tiny T5


def _sentencepiece_model(texts: list[str], vocab_size: int = 120) -> bytes:
    import sentencepiece as spm

    buf = io.BytesIO()
    spm.SentencePieceTrainer.train(
        sentence_iterator=iter(texts), model_writer=buf, vocab_size=vocab_size,
        model_type="unigram", pad_id=0, eos_id=1, unk_id=2, bos_id=-1,
        hard_vocab_limit=False, minloglevel=2)
    return buf.getvalue()


def _t5_tokenizer(spiece_path):
    """T5Tokenizer over a sentencepiece file, for transformers 4.x (slow) and 5.x."""
    from transformers import T5Tokenizer

    if "vocab_file" in inspect.signature(T5Tokenizer.__init__).parameters:
        return T5Tokenizer(vocab_file=str(spiece_path), extra_ids=0, legacy=False)
    import sentencepiece as spm

    sp = spm.SentencePieceProcessor(model_file=str(spiece_path))
    return T5Tokenizer(vocab=[(sp.id_to_piece(i), sp.get_score(i))
                              for i in range(sp.get_piece_size())], extra_ids=0)


@pytest.fixture(scope="module")
def tiny_t5(tmp_path_factory):
    """Two save_pretrained dirs of one random tiny T5: with tokenizer.json, and
    with only spiece.model (the layout of older T5 exports)."""
    import torch
    from transformers import T5Config, T5EncoderModel

    root = tmp_path_factory.mktemp("t5")
    corpus = [normalize_name(n) for n, _ in POOL] * 20
    spiece = root / "spiece.model"
    spiece.write_bytes(_sentencepiece_model(corpus))
    tok = _t5_tokenizer(spiece)
    config = T5Config(d_model=32, d_kv=8, d_ff=64, num_layers=2, num_heads=4,
                      vocab_size=len(tok), decoder_start_token_id=0)
    torch.manual_seed(0)
    model = T5EncoderModel(config)
    full = root / "tiny-t5"
    model.save_pretrained(full)
    tok.save_pretrained(full)
    shutil.copy(spiece, full / "spiece.model")
    bare = root / "tiny-t5-spiece"
    model.save_pretrained(bare)
    shutil.copy(spiece, bare / "spiece.model")
    return full, bare


@pytest.fixture(scope="module")
def t5_encoder(tiny_t5):
    return load_encoder("t5:" + str(tiny_t5[0]))


def test_t5_encode_shape_dim_determinism(t5_encoder, tiny_t5):
    enc = t5_encoder
    assert enc.dim == 32
    assert enc.encoder_id.startswith("t5:tiny-t5@") and len(enc.encoder_id) == len("t5:tiny-t5@") + 12
    names = ["mixamorig:LeftForeArm", "left_forearm", "RightHand", "Spine1", "Head"]
    a = enc.encode(names)
    assert a.shape == (5, 32) and a.dtype == np.float32 and np.isfinite(a).all()
    np.testing.assert_array_equal(a[0], a[1])  # same normalised text
    assert not np.allclose(a[2], a[3])
    np.testing.assert_allclose(enc.encode(names), a, atol=1e-6)
    again = load_encoder("t5:" + str(tiny_t5[0]))
    assert again.encoder_id == enc.encoder_id  # stable id
    np.testing.assert_allclose(again.encode(names), a, atol=1e-6)


def test_t5_padding_invariance(t5_encoder, tiny_t5):
    enc = t5_encoder
    alone = enc.encode(["Head"])
    longer = ["mixamorig:LeftHandIndex1_split_end", "Head", "RightUpLegRoll", "LeftToe_End"]
    batched = enc.encode(longer)
    assert len(enc.tokenizer(normalize_name(longer[0]))["input_ids"]) > \
        len(enc.tokenizer("head")["input_ids"])
    np.testing.assert_allclose(batched[1], alone[0], atol=1e-5)
    enc_small = load_encoder("t5:" + str(tiny_t5[0]), batch_size=1)
    np.testing.assert_allclose(enc_small.encode(longer), batched, atol=1e-5)


def test_t5_spiece_only_directory_matches(tiny_t5, t5_encoder):
    bare = load_encoder("t5:" + str(tiny_t5[1]))
    assert bare.encoder_id.startswith("t5:tiny-t5-spiece@")
    names = ["LeftShoulder", "thigh.R", "Spine2"]
    np.testing.assert_allclose(bare.encode(names), t5_encoder.encode(names), atol=1e-6)


def test_t5_cache_records_encoder_id(tmp_path, tiny_t5, t5_encoder):
    _write_skeletons(tmp_path)
    summary = embed_dataset_names(tmp_path, encoder_spec="t5:" + str(tiny_t5[0]))
    assert summary["encoder_id"] == t5_encoder.encoder_id and summary["dim"] == 32
    table = pq.read_table(tmp_path / CACHE_FILENAME)
    assert set(table.column("encoder_id").to_pylist()) == {t5_encoder.encoder_id}
    cache = NameEmbeddingCache(tmp_path / CACHE_FILENAME)
    np.testing.assert_allclose(cache.get(t5_encoder.encoder_id, ["Head"]),
                               t5_encoder.encode(["Head"]), atol=1e-6)


@pytest.fixture
def no_network(monkeypatch):
    attempts = []

    def refuse(self, address, *a, **k):
        attempts.append(address)
        raise OSError(f"network disabled in tests: {address}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    return attempts


def test_t5_missing_hub_model_offline_error(no_network, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))  # an empty cache
    with pytest.raises(EncoderUnavailable) as err:
        load_encoder("t5:definitely-not-a-model")
    msg = str(err.value)
    assert "definitely-not-a-model" in msg
    assert "--encoder t5:/path/to/dir" in msg and "allow_download=False" in msg
    assert no_network == []  # nothing tried to connect


def test_t5_missing_local_dir_error(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(EncoderUnavailable, match="does not exist") as err:
        load_encoder(f"t5:{missing}")
    assert str(missing) in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(EncoderUnavailable, match="no config.json"):
        load_encoder(f"t5:{tmp_path / 'empty'}")


def test_unknown_encoder_spec():
    with pytest.raises(EncoderSpecError, match="builtin"):
        load_encoder("word2vec:foo")
    with pytest.raises(EncoderSpecError):
        load_encoder("t5:")
    assert load_encoder("builtin").encoder_id == BUILTIN_ID
    assert load_encoder(BUILTIN_ID).dim == BUILTIN_DIM


# --------------------------------------------------------------------------- cache


class CountingEncoder:
    """A tiny fake encoder that records what it was asked to encode."""

    def __init__(self, encoder_id="fake:v1", dim=3):
        self.encoder_id, self.dim, self.calls = encoder_id, dim, []

    def encode(self, names):
        self.calls.append(list(names))
        return np.array([[len(n), i, self.dim] for i, n in enumerate(names)], np.float32)[:, :self.dim]


def test_cache_fill_is_idempotent_and_incremental(tmp_path):
    path = tmp_path / CACHE_FILENAME
    names = ["mixamorig:Hips", "LeftArm", "left_forearm", "LeftArm"]
    cache = NameEmbeddingCache(path)
    enc = BuiltinNameEncoder()
    assert cache.fill(enc, names) == 3
    assert cache.fill(enc, names) == 0
    mtime = path.stat().st_mtime_ns
    assert NameEmbeddingCache(path).fill(enc, names) == 0  # a fresh reader too
    assert path.stat().st_mtime_ns == mtime  # nothing to do: not rewritten
    assert NameEmbeddingCache(path).fill(enc, names + ["thigh.R"]) == 1
    got = NameEmbeddingCache(path).get(BUILTIN_ID, ["thigh.R", "LeftArm", "LeftArm"])
    np.testing.assert_array_equal(got, enc.encode(["thigh.R", "LeftArm", "LeftArm"]))
    table = pq.read_table(path)
    assert table.schema.field("vector").type == pa.list_(pa.float32())
    assert table.schema.field("dim").type == pa.int32()
    assert table.num_rows == 4
    assert dict(zip(table.column("raw_name").to_pylist(), table.column("text").to_pylist()))[
        "left_forearm"] == "left fore arm"
    assert sorted(p.name for p in tmp_path.iterdir()) == [CACHE_FILENAME]  # no temp files left


def test_cache_encoders_do_not_collide(tmp_path):
    path = tmp_path / CACHE_FILENAME
    cache = NameEmbeddingCache(path)
    a, b = CountingEncoder("fake:a", 3), CountingEncoder("fake:b", 2)
    assert cache.fill(a, ["Hips", "Head"]) == 2
    assert cache.fill(b, ["Hips"]) == 1
    assert cache.fill(BuiltinNameEncoder(), ["Hips"]) == 1
    assert b.calls == [["Hips"]]
    fresh = NameEmbeddingCache(path)
    assert fresh.encoder_ids() == sorted(["fake:a", "fake:b", BUILTIN_ID])
    assert fresh.get("fake:a", ["Hips", "Head"]).shape == (2, 3)
    assert fresh.get("fake:b", ["Hips"]).shape == (1, 2)
    assert fresh.get(BUILTIN_ID, ["Hips"]).shape == (1, BUILTIN_DIM)
    with pytest.raises(MissingNameEmbeddings, match="'Head'") as err:
        fresh.get("fake:b", ["Hips", "Head"])
    assert str(path) in str(err.value) and "embed-names" in str(err.value)


def test_cache_rejects_a_corrupt_file(tmp_path):
    from pipeline.names import NameCacheError

    path = tmp_path / CACHE_FILENAME
    path.write_bytes(b"not parquet")
    with pytest.raises(NameCacheError, match=str(path)):
        NameEmbeddingCache(path)


def test_check_encoder_compatible():
    meta = encoder_meta(BUILTIN_ID, BUILTIN_DIM)
    check_encoder_compatible(meta, BUILTIN_ID, BUILTIN_DIM)
    check_encoder_compatible({"encoder_id": BUILTIN_ID, "dim": 64}, BUILTIN_ID, 64)
    with pytest.raises(EncoderMismatch, match=r"builtin:v1.*t5:t5-base"):
        check_encoder_compatible(meta, "t5:t5-base", 768)
    with pytest.raises(EncoderMismatch, match="dim"):
        check_encoder_compatible(meta, BUILTIN_ID, 32)
    with pytest.raises(EncoderMismatch, match="does not record"):
        check_encoder_compatible({}, BUILTIN_ID, BUILTIN_DIM)


# --------------------------------------------------------------------------- dataset + CLI

SKELETONS = {
    "character": ["Aj", "cmu_01", "smpl_like"],
    "joint_names": [
        ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:LeftArm", "mixamorig:Head"],
        ["Hips", "LHipJoint", "LeftUpLeg", "LeftArm", "Head"],
        ["pelvis", "left_hip", "spine1", "head"],
    ],
}


def _write_skeletons(dataset):
    table = pa.table({"character": pa.array(SKELETONS["character"], pa.string()),
                      "joint_names": pa.array(SKELETONS["joint_names"], pa.list_(pa.string()))})
    pq.write_table(table, dataset / "skeletons.parquet")


def test_embed_dataset_names(tmp_path):
    _write_skeletons(tmp_path)
    s = embed_dataset_names(tmp_path, extra_names=["thigh.R", "Head"])
    assert s["encoder_id"] == BUILTIN_ID and s["characters"] == 3
    assert s["names"] == 14 and s["computed"] == 14 and s["cached"] == 0
    s = embed_dataset_names(tmp_path)
    assert (s["names"], s["computed"], s["cached"], s["rows"]) == (13, 0, 13, 14)


def test_cli_embed_names(tmp_path):
    _write_skeletons(tmp_path)
    runner = CliRunner()
    res = runner.invoke(embed_names_command, [str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "embedded 13 joint names of 3 characters with builtin:v1 (dim 64)" in res.output
    assert "13 computed" in res.output and str(tmp_path / CACHE_FILENAME) in res.output
    res = runner.invoke(embed_names_command, [str(tmp_path), "--encoder", "builtin",
                                              "--extra-name", "thigh.R"])
    assert res.exit_code == 0 and "1 computed, 13 already cached" in res.output


def test_cli_errors_name_the_path(tmp_path):
    runner = CliRunner()
    missing = tmp_path / "no_such_dataset"
    res = runner.invoke(embed_names_command, [str(missing)])
    assert res.exit_code != 0 and str(missing) in res.output and "does not exist" in res.output
    res = runner.invoke(embed_names_command, [str(tmp_path)])  # no skeletons.parquet
    assert res.exit_code != 0 and str(tmp_path / "skeletons.parquet") in res.output
    _write_skeletons(tmp_path)
    res = runner.invoke(embed_names_command, [str(tmp_path), "--encoder", "t5:" + str(missing)])
    assert res.exit_code != 0 and str(missing) in res.output
    res = runner.invoke(embed_names_command, [str(tmp_path), "--encoder", "nope"])
    assert res.exit_code != 0 and "unknown name encoder 'nope'" in res.output


def test_cli_help():
    res = CliRunner().invoke(embed_names_command, ["--help"])
    assert res.exit_code == 0
    for text in ["DATASET", "--encoder", "t5:/path/to/dir", "--allow-download", "builtin"]:
        assert text in res.output


def test_cli_embed_names_counts_one_character_as_one(tmp_path):
    table = pa.table({"character": pa.array(["Aj"], pa.string()),
                      "joint_names": pa.array([["mixamorig:Hips", "mixamorig:Head"]], pa.list_(pa.string()))})
    pq.write_table(table, tmp_path / "skeletons.parquet")
    res = CliRunner().invoke(embed_names_command, [str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "embedded 2 joint names of 1 character with builtin:v1" in res.output
