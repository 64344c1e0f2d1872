"""Tests of pipeline/splits.py and the `splits` command, on synthetic clip tables."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.splits import splits_command
from pipeline.splits import (
    SCENARIOS,
    SplitDatasetError,
    SplitManifest,
    SplitManifestError,
    SplitSpecError,
    UnseenMotions,
    build_split_manifest,
    choose_unseen_motions,
    clip_hash_unit,
    load_split_spec,
    manifest_to_json,
    parse_split_spec,
    read_manifest,
    split_dataset,
    write_manifest,
)

REPO = Path(__file__).resolve().parents[1]
MIXAMO_SPEC = REPO / "data_manifests" / "mixamo.toml"

TOPOLOGY = {"A": "t22", "B": "t22", "C": "t22", "D_m": "t28", "E_m": "t28", "F_m": "t28"}
TRAIN = ["A", "B", "D_m", "E_m"]
TEST = ["C", "F_m"]
CLIPS = [f"clip {i:02d}" for i in range(30)]
MISMATCHED = "clip 07"  # A, C: 143 frames; B, D_m: 217; E_m, F_m: 313
MISMATCH_FRAMES = {"A": 143, "C": 143, "B": 217, "D_m": 217, "E_m": 313, "F_m": 313}
MISSING = ("E_m", "clip 11")  # E_m lacks this clip


def make_clips() -> pd.DataFrame:
    rows = []
    for c in TOPOLOGY:
        for i, clip in enumerate(CLIPS):
            if (c, clip) == MISSING:
                continue
            frames = MISMATCH_FRAMES[c] if clip == MISMATCHED else 100 + i
            rows.append({"character": c, "clip": clip, "frames": frames})
        rows.append({"character": c, "clip": "std_bvh", "frames": 1})
    return pd.DataFrame(rows)


def spec_dict(**overrides) -> dict:
    data = {
        "train_characters": list(TRAIN),
        "test_characters": list(TEST),
        "exclude_clips": ["std_bvh"],
        "unseen_motions": {"rule": "hash", "fraction": 0.2, "seed": 0, "clips": ["clip 03"]},
    }
    data.update(overrides)
    return data


def make_spec(**overrides):
    return parse_split_spec(spec_dict(**overrides), "synthetic.toml")


@pytest.fixture(scope="module")
def manifest() -> dict:
    return build_split_manifest(make_clips(), TOPOLOGY, make_spec(), dataset_id="ds-1")


def all_pairs(manifest):
    for s in SCENARIOS:
        for p in manifest["scenarios"][s]:
            yield s, p


# ---------------------------------------------------------------- invariants


def test_unseen_motions_never_in_training(manifest):
    unseen = set(manifest["motions"]["unseen"])
    assert "clip 03" in unseen  # the explicit one
    assert len(unseen) >= 2  # and some chosen by the hash rule
    assert unseen.isdisjoint(manifest["motions"]["seen"])
    assert all(r["clip"] not in unseen for r in manifest["training_clips"])
    assert "std_bvh" not in {r["clip"] for r in manifest["training_clips"]}
    assert manifest["motions"]["excluded"] == ["std_bvh"]


def test_unseen_characters_never_in_training(manifest):
    characters = {r["character"] for r in manifest["training_clips"]}
    assert characters == set(TRAIN)
    assert characters.isdisjoint(TEST)
    assert manifest["characters"] == {"train": sorted(TRAIN), "test": sorted(TEST),
                                      "absent_optional": [], "ignored": []}


def test_training_clips_are_train_characters_times_seen_motions(manifest):
    seen = manifest["motions"]["seen"]
    expected = sorted((c, m) for c in TRAIN for m in seen if (c, m) != MISSING)
    got = [(r["character"], r["clip"]) for r in manifest["training_clips"]]
    assert got == expected


def test_scenario_labels(manifest):
    unseen = set(manifest["motions"]["unseen"])
    counted = {s: 0 for s in SCENARIOS}
    for s, p in all_pairs(manifest):
        target_seen = p["target_character"] in TRAIN
        motion_seen = p["source_clip"] not in unseen
        assert s == ("sc" if target_seen else "uc") + "+" + ("sm" if motion_seen else "um")
        assert p["source_character"] != p["target_character"]
        counted[s] += 1
    assert all(counted[s] > 0 for s in SCENARIOS)
    # sources may be unseen characters too (any other character that has the clip)
    assert any(p["source_character"] in TEST for _, p in all_pairs(manifest))


def test_intra_cross_from_topology(manifest):
    kinds = set()
    for _, p in all_pairs(manifest):
        same = TOPOLOGY[p["source_character"]] == TOPOLOGY[p["target_character"]]
        assert p["kind"] == ("intra" if same else "cross")
        kinds.add(p["kind"])
    assert kinds == {"intra", "cross"}
    counts = manifest["header"]["counts"]["pairs"]
    for s in SCENARIOS:
        pairs = manifest["scenarios"][s]
        assert counts[s]["intra"] == sum(p["kind"] == "intra" for p in pairs)
        assert counts[s]["total"] == len(pairs)


def test_every_source_target_pair_present(manifest):
    """Each clip gives every ordered (source, target) pair that has it with equal frames."""
    pairs = {(p["source_character"], p["source_clip"], p["target_character"]) for _, p in all_pairs(manifest)}
    for clip in ("clip 00", "clip 03"):
        expected = {(s, clip, t) for s in TOPOLOGY for t in TOPOLOGY if s != t}
        assert {p for p in pairs if p[1] == clip} == expected
    with_missing = {p for p in pairs if p[1] == MISSING[1]}
    assert len(with_missing) == 5 * 4
    assert all(MISSING[0] not in (s, t) for s, _, t in with_missing)


def test_frame_mismatch_pairs_excluded_with_reason(manifest):
    evaluated = {(p["source_character"], p["target_character"])
                 for _, p in all_pairs(manifest) if p["source_clip"] == MISMATCHED}
    # Only the pairs with equal frame counts remain: A<->C, B<->D_m, E_m<->F_m.
    assert evaluated == {("A", "C"), ("C", "A"), ("B", "D_m"), ("D_m", "B"), ("E_m", "F_m"), ("F_m", "E_m")}
    excluded = manifest["excluded"]
    assert len(excluded) == 30 - 6
    for e in excluded:
        assert e["source_clip"] == MISMATCHED
        fs, ft = MISMATCH_FRAMES[e["source_character"]], MISMATCH_FRAMES[e["target_character"]]
        assert fs != ft
        assert (e["source_frames"], e["target_frames"]) == (fs, ft)
        assert str(fs) in e["reason"] and str(ft) in e["reason"]
        assert e["scenario"] in SCENARIOS
    assert sum(manifest["header"]["counts"]["excluded_pairs"].values()) == len(excluded)


def test_frame_mismatch_clip_policy_drops_whole_clip():
    m = build_split_manifest(make_clips(), TOPOLOGY, make_spec(frame_mismatch="clip"))
    assert all(p["source_clip"] != MISMATCHED for _, p in all_pairs(m))
    assert len(m["excluded"]) == 30
    # the clip stays a (single-character) training motion
    assert any(r["clip"] == MISMATCHED for r in m["training_clips"]) == (MISMATCHED in m["motions"]["seen"])


def test_missing_clips_listed(manifest):
    assert manifest["missing_clips"] == {"E_m": ["clip 11"]}


def test_header(manifest):
    header = manifest["header"]
    assert header["spec_path"] == "synthetic.toml"
    assert header["dataset_id"] == "ds-1"
    assert len(header["spec_sha256"]) == 64
    assert set(header["counts"]["pairs"]) == set(SCENARIOS)
    assert header["counts"]["training_clips"] == len(manifest["training_clips"])


# ---------------------------------------------------------------- determinism


def test_deterministic_bytes_and_row_order():
    clips = make_clips()
    first = manifest_to_json(build_split_manifest(clips, TOPOLOGY, make_spec(), "ds"))
    again = manifest_to_json(build_split_manifest(clips, TOPOLOGY, make_spec(), "ds"))
    shuffled = clips.sample(frac=1.0, random_state=3).reset_index(drop=True)
    reordered_topology = dict(reversed(list(TOPOLOGY.items())))
    other = manifest_to_json(build_split_manifest(shuffled, reordered_topology, make_spec(), "ds"))
    assert first == again == other
    assert first.endswith("}\n")
    assert first == json.dumps(json.loads(first), indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def test_write_read_roundtrip(tmp_path, manifest):
    out = tmp_path / "sub" / "splits.json"
    write_manifest(manifest, out)
    assert out.read_text(encoding="utf-8") == manifest_to_json(manifest)
    back = read_manifest(out)
    assert isinstance(back, SplitManifest) and back.raw == manifest
    assert [p.name for p in out.parent.iterdir()] == ["splits.json"]  # no temporary left behind
    again = tmp_path / "again.json"
    write_manifest(back, again)  # a SplitManifest writes its raw dict, byte for byte
    assert again.read_bytes() == out.read_bytes() and back.to_json() == manifest_to_json(manifest)


def test_typed_manifest_reads_what_the_dict_says(manifest):
    typed = SplitManifest.of(manifest)
    assert SplitManifest.of(typed) is typed
    assert typed.characters_train == manifest["characters"]["train"] == sorted(TRAIN)
    assert typed.characters_test == manifest["characters"]["test"] == sorted(TEST)
    assert typed.training_clips == [(r["character"], r["clip"]) for r in manifest["training_clips"]]
    assert typed.dataset_id == "ds-1" and typed.recorded_dataset is None
    assert typed.counts == manifest["header"]["counts"] and typed.missing_clips == manifest["missing_clips"]
    pairs = typed.pairs()
    assert [(p.scenario, p.kind, p.source_character, p.clip, p.target_character) for p in pairs] == [
        (s, q["kind"], q["source_character"], q["source_clip"], q["target_character"])
        for s in SCENARIOS for q in manifest["scenarios"][s]]
    assert [p.scenario for p in typed.pairs(["uc+um"])] == ["uc+um"] * len(manifest["scenarios"]["uc+um"])
    assert [(e.source_character, e.clip, e.target_character, e.reason) for e in typed.excluded()] == [
        (e["source_character"], e["source_clip"], e["target_character"], e["reason"]) for e in manifest["excluded"]]
    assert typed.validation_pairs == []  # this spec holds no validation motions


def test_typed_manifest_refuses_an_invalid_dict(manifest):
    bad = copy.deepcopy(manifest)
    bad["characters"]["train"] = "A"
    with pytest.raises(SplitManifestError, match="'characters.train' must be a list of strings"):
        SplitManifest.of(bad)


# ---------------------------------------------------------------- hash rule


def test_hash_rule_fraction_and_stability():
    names = [f"motion {i}" for i in range(4000)]
    rule = UnseenMotions(rule="hash", fraction=0.2, seed=0)
    chosen = choose_unseen_motions(names, rule)
    assert abs(len(chosen) / len(names) - 0.2) < 0.03
    # stable: the same clip is chosen whatever other clips exist, in any order
    subset = names[::7]
    assert choose_unseen_motions(list(reversed(subset)), rule) == chosen & set(subset)
    assert clip_hash_unit("Box Turn", 0) == clip_hash_unit("Box Turn", 0)
    assert 0.0 <= clip_hash_unit("Box Turn", 0) < 1.0
    other_seed = choose_unseen_motions(names, UnseenMotions(rule="hash", fraction=0.2, seed=1))
    assert other_seed != chosen
    assert choose_unseen_motions(names, UnseenMotions(rule="hash", fraction=0.0)) == set()
    assert choose_unseen_motions(names, UnseenMotions(rule="hash", fraction=1.0)) == set(names)


def test_hash_value_is_pinned():
    # sha256("0:Box Turn"), first 8 bytes big-endian / 2**64: must never change,
    # or every published split would move.
    import hashlib
    digest = hashlib.sha256(b"0:Box Turn").digest()
    assert clip_hash_unit("Box Turn", 0) == int.from_bytes(digest[:8], "big") / 2.0**64


def test_hash_rank_rule_exact_count():
    names = [f"motion {i}" for i in range(107)]
    chosen = choose_unseen_motions(names, UnseenMotions(rule="hash_rank", fraction=0.2, seed=0))
    assert len(chosen) == 21


# ---------------------------------------------------------------- manifest validation


def test_validate_catches_violations(manifest):
    from pipeline.splits import validate_manifest

    bad = copy.deepcopy(manifest)
    bad["training_clips"].append({"character": "A", "clip": manifest["motions"]["unseen"][0]})
    bad["training_clips"].sort(key=lambda r: (r["character"], r["clip"]))
    bad["header"]["counts"]["training_clips"] += 1
    with pytest.raises(SplitManifestError, match="unseen motion"):
        validate_manifest(bad)

    bad = copy.deepcopy(manifest)
    bad["training_clips"].insert(0, {"character": "C", "clip": "clip 00"})
    with pytest.raises(SplitManifestError, match="unseen \\(test\\) character C"):
        validate_manifest(bad)

    bad = copy.deepcopy(manifest)
    e = bad["excluded"][0]
    pair = {k: e[k] for k in ("source_character", "source_clip", "target_character", "kind")}
    bad["scenarios"][e["scenario"]].append(pair)
    with pytest.raises(SplitManifestError, match="frame counts differ"):
        validate_manifest(bad)

    bad = copy.deepcopy(manifest)
    p = bad["scenarios"]["sc+sm"][0]
    p["kind"] = "cross" if p["kind"] == "intra" else "intra"
    with pytest.raises(SplitManifestError, match="topology says"):
        validate_manifest(bad)

    bad = copy.deepcopy(manifest)
    bad["scenarios"]["uc+sm"].extend(bad["scenarios"].pop("sc+sm"))
    bad["scenarios"]["sc+sm"] = []
    with pytest.raises(SplitManifestError, match="belongs to scenario sc\\+sm"):
        validate_manifest(bad)


# ---------------------------------------------------------------- spec errors


def write_spec(tmp_path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_spec_missing_key_names_file_and_key(tmp_path):
    path = write_spec(tmp_path, 'test_characters = ["C"]\n[unseen_motions]\nclips = []\n')
    with pytest.raises(SplitSpecError) as err:
        load_split_spec(path)
    assert str(path) in str(err.value) and "train_characters" in str(err.value)

    path = write_spec(tmp_path, 'train_characters = ["A"]\ntest_characters = ["C"]\n'
                                '[unseen_motions]\nrule = "hash"\n')
    with pytest.raises(SplitSpecError, match=r"spec\.toml.*unseen_motions\.fraction"):
        load_split_spec(path)


@pytest.mark.parametrize("text, key", [
    ('train_characters = ["A"]\ntest_characters = ["C"]\ntrain = 1\n[unseen_motions]\nclips = []\n', "train"),
    ('train_characters = "A"\ntest_characters = ["C"]\n[unseen_motions]\nclips = []\n', "train_characters"),
    ('train_characters = ["A"]\ntest_characters = ["A"]\n[unseen_motions]\nclips = []\n', "test_characters"),
    ('train_characters = ["A"]\ntest_characters = ["C"]\n[unseen_motions]\nrule = "hash"\nfraction = 1.5\n',
     "unseen_motions.fraction"),
    ('train_characters = ["A"]\ntest_characters = ["C"]\n[unseen_motions]\nrule = "random"\nfraction = 0.2\n',
     "unseen_motions.rule"),
    ('train_characters = ["A"]\ntest_characters = ["C"]\noptional_characters = ["Z"]\n'
     '[unseen_motions]\nclips = []\n', "optional_characters"),
    ('train_characters = ["C_m"]\ntest_characters = ["C"]\nvariant_suffixes = ["_m"]\n'
     '[unseen_motions]\nclips = []\n', "train_characters"),
])
def test_spec_invalid_values_name_key(tmp_path, text, key):
    path = write_spec(tmp_path, text)
    with pytest.raises(SplitSpecError) as err:
        load_split_spec(path)
    assert str(path) in str(err.value)
    assert f"key '{key}'" in str(err.value)


def test_spec_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(SplitSpecError, match="invalid TOML"):
        load_split_spec(write_spec(tmp_path, "train_characters = [\n"))
    with pytest.raises(SplitSpecError, match="nope.toml: split spec not found"):
        load_split_spec(tmp_path / "nope.toml")


def test_unknown_character_names_file_and_key():
    spec = make_spec(test_characters=["C", "F_m", "Ghost"])
    with pytest.raises(SplitSpecError) as err:
        build_split_manifest(make_clips(), TOPOLOGY, spec)
    msg = str(err.value)
    assert "synthetic.toml" in msg and "key 'test_characters'" in msg and "Ghost" in msg


def test_optional_character_may_be_absent():
    spec = make_spec(test_characters=["C", "F_m", "Ghost"], optional_characters=["Ghost"])
    m = build_split_manifest(make_clips(), TOPOLOGY, spec)
    assert m["characters"]["absent_optional"] == ["Ghost"]
    assert "Ghost" not in m["characters"]["test"]


def test_unlisted_characters_policy():
    spec = make_spec(train_characters=["A", "B", "D_m"])  # E_m named nowhere
    m = build_split_manifest(make_clips(), TOPOLOGY, spec)
    assert m["characters"]["ignored"] == ["E_m"]
    assert all("E_m" not in (p["source_character"], p["target_character"]) for _, p in all_pairs(m))
    with pytest.raises(SplitSpecError, match="unlisted_characters.*E_m"):
        build_split_manifest(make_clips(), TOPOLOGY,
                             make_spec(train_characters=["A", "B", "D_m"], unlisted_characters="error"))


def test_bad_clip_table():
    clips = make_clips()
    with pytest.raises(SplitDatasetError, match="more than once"):
        build_split_manifest(pd.concat([clips, clips.iloc[:1]]), TOPOLOGY, make_spec())
    with pytest.raises(SplitDatasetError, match="frames"):
        build_split_manifest(clips.drop(columns=["frames"]), TOPOLOGY, make_spec())
    with pytest.raises(SplitDatasetError, match="topology.*F_m"):
        build_split_manifest(clips, {k: v for k, v in TOPOLOGY.items() if k != "F_m"}, make_spec())


def test_explicit_unseen_clip_must_exist():
    spec = make_spec(unseen_motions={"clips": ["no such clip"]})
    with pytest.raises(SplitSpecError, match="unseen_motions.clips.*no such clip"):
        build_split_manifest(make_clips(), TOPOLOGY, spec)


def test_shipped_mixamo_spec_loads():
    spec = load_split_spec(MIXAMO_SPEC)
    assert set(spec.train_characters) >= {"Aj", "SportyGranny", "Goblin_m", "Vampire_m"}
    assert {"BigVegas", "Mousey_m", "BigVegas_m"} <= set(spec.test_characters)
    assert "BigVegas_m" not in spec.train_characters
    assert spec.exclude_clips == ("std_bvh",)
    assert spec.unseen_motions.rule == "hash" and spec.unseen_motions.fraction == pytest.approx(0.2)


# ---------------------------------------------------------------- CLI


def write_dataset(root: Path, clips: pd.DataFrame, topology: dict, dataset_id: str | None = "tiny-1") -> Path:
    (root / "clips").mkdir(parents=True)
    half = len(clips) // 2
    table = pa.Table.from_pandas(clips.reset_index(drop=True), preserve_index=False)
    # extra payload column the split must not need
    table = table.append_column("root_position", pa.array([[0.0, 1.0]] * len(clips), pa.list_(pa.float32())))
    pq.write_table(table.slice(0, half), root / "clips" / "part-0.parquet")
    pq.write_table(table.slice(half), root / "clips" / "part-1.parquet")
    skel = pd.DataFrame({"character": list(topology), "topology": list(topology.values())})
    pq.write_table(pa.Table.from_pandas(skel, preserve_index=False), root / "skeletons.parquet")
    info = {"policy": "mixamo"} if dataset_id is None else {"dataset_id": dataset_id}
    (root / "manifest.json").write_text(json.dumps(info), encoding="utf-8")
    return root


def test_cli_writes_manifest_and_is_byte_identical(tmp_path):
    dataset = write_dataset(tmp_path / "ds", make_clips(), TOPOLOGY)
    spec = tmp_path / "spec.toml"
    spec.write_text(
        '# synthetic\ntrain_characters = ["A", "B", "D_m", "E_m"]\ntest_characters = ["C", "F_m"]\n'
        'exclude_clips = ["std_bvh"]\n[unseen_motions]\nrule = "hash"\nfraction = 0.2\nseed = 0\n',
        encoding="utf-8")
    out = tmp_path / "out" / "splits.json"
    runner = CliRunner()
    result = runner.invoke(splits_command, [str(dataset), "--spec", str(spec), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.is_file()
    for s in SCENARIOS:
        assert s in result.output
    assert "wrote" in result.output
    first = out.read_bytes()
    manifest = json.loads(first)
    assert manifest["header"]["dataset_id"] == "tiny-1"
    assert manifest["header"]["spec_path"] == str(spec)
    import hashlib
    assert manifest["header"]["spec_sha256"] == hashlib.sha256(spec.read_bytes()).hexdigest()

    result = runner.invoke(splits_command, [str(dataset), "--spec", str(spec), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes() == first


def test_dataset_id_falls_back_to_manifest_sha256(tmp_path):
    dataset = write_dataset(tmp_path / "ds", make_clips(), TOPOLOGY, dataset_id=None)
    spec = tmp_path / "spec.toml"
    spec.write_text('train_characters = ["A", "B", "D_m", "E_m"]\ntest_characters = ["C", "F_m"]\n'
                    '[unseen_motions]\nclips = ["clip 01"]\n', encoding="utf-8")
    import hashlib
    m = split_dataset(dataset, spec)
    assert m["header"]["dataset_id"] == hashlib.sha256((dataset / "manifest.json").read_bytes()).hexdigest()


def test_cli_missing_spec(tmp_path):
    dataset = write_dataset(tmp_path / "ds", make_clips(), TOPOLOGY)
    missing = tmp_path / "missing.toml"
    result = CliRunner().invoke(splits_command, [str(dataset), "--spec", str(missing),
                                                 "--out", str(tmp_path / "o.json")])
    assert result.exit_code != 0
    assert f"Error: {missing}: split spec not found" in result.output
    assert not (tmp_path / "o.json").exists()


def test_cli_not_a_dataset(tmp_path):
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(splits_command, [str(tmp_path / "empty"), "--spec", str(MIXAMO_SPEC),
                                                 "--out", str(tmp_path / "o.json")])
    assert result.exit_code != 0
    assert "manifest.json: not found" in result.output


def test_cli_help():
    result = CliRunner().invoke(splits_command, ["--help"])
    assert result.exit_code == 0
    assert "--spec" in result.output and "--out" in result.output and "sc+sm" in result.output


# ---------------------------------------------------------------- real data


@pytest.mark.realdata
def test_real_dataset_with_shipped_spec(tmp_path):
    dataset = os.environ.get("PALUM_REAL_DATASET")
    if not dataset:
        pytest.skip("PALUM_REAL_DATASET is not set (point it at a dataset ingested from ../shared/data/mixamo)")
    if not Path(dataset, "manifest.json").is_file():
        pytest.skip(f"PALUM_REAL_DATASET={dataset} is not an ingested dataset (no manifest.json)")
    m = split_dataset(dataset, MIXAMO_SPEC)
    seen, unseen = m["motions"]["seen"], m["motions"]["unseen"]
    fraction = len(unseen) / (len(seen) + len(unseen))
    assert 0.12 <= fraction <= 0.28, f"{len(unseen)} of {len(seen) + len(unseen)} clips unseen"
    assert "std_bvh" not in seen + unseen
    assert {"Aj", "SportyGranny", "Goblin_m", "Vampire_m"} <= set(m["characters"]["train"])
    assert {"BigVegas", "Mousey_m"} <= set(m["characters"]["test"])
    assert all(m["header"]["counts"]["pairs"][s]["total"] > 0 for s in SCENARIOS)
    catwalk = "Catwalk Walk Forward Arc 90L"
    if catwalk in m["frames"] and len(set(m["frames"][catwalk].values())) > 1:
        assert any(e["source_clip"] == catwalk for e in m["excluded"])
    out = tmp_path / "mixamo-splits.json"
    write_manifest(m, out)
    assert out.read_bytes() == manifest_to_json(split_dataset(dataset, MIXAMO_SPEC)).encode("utf-8")
