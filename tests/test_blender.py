"""FBX and glTF/GLB through Blender (the optional ``blender`` extra, ``bpy``).

The assets are made here, at test time, with bpy: the procedural humanoids of pipeline.rig.synthetic
(Mixamo names), a box mesh skinned to them (pipeline.scene.assets), saved as FBX and GLB.
Tests that need bpy skip where it is absent; the ones at the top check what happens without it.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import cli
from pipeline.scene.read import INSTALL_HINT
from pipeline.store.discover import discover
from pipeline.store.discover import IngestError
from pipeline.store.ingest import ingest
from pipeline.rig.policy import load_policy
from pipeline.rig.skeleton import motion_positions
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

HAS_BPY = importlib.util.find_spec("bpy") is not None
needs_bpy = pytest.mark.skipif(not HAS_BPY, reason='bpy is not installed (pip install -e ".[blender]")')
ROOT = Path(__file__).resolve().parents[1]
# Blender's FBX matrix maths is float32: positions keep about 1e-7 of the rig's size
Y_UP_CM_TO_Z_UP_M = np.array([[0.01, 0, 0, 0], [0, 0, -0.01, 0], [0, 0.01, 0, 0], [0, 0, 0, 1.0]])


def _height(skeleton) -> float:
    return float(np.ptp(skeleton.rest_positions(), axis=0).max())


# ---------------------------------------------------------------- without bpy

def test_scene_files_are_discovered_next_to_bvh(tmp_path):
    for name in ("a.bvh", "b.fbx", "c.GLB", "d.gltf", "e.obj"):
        (tmp_path / "Char").mkdir(exist_ok=True)
        (tmp_path / "Char" / name).write_text("x")
    tasks = discover([tmp_path])
    assert [t.clip for t in tasks] == ["a", "b", "c", "d"]


def test_without_bpy_ingest_says_how_to_install(tmp_path, monkeypatch):
    (tmp_path / "Char").mkdir()
    (tmp_path / "Char" / "Walk.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else real(name, *a))
    with pytest.raises(IngestError, match=r'pip install -e "\.\[test,blender\]"'):
        ingest([tmp_path], tmp_path / "ds", load_policy("mixamo"))
    assert not (tmp_path / "ds").exists()


def test_require_bpy_message(monkeypatch):
    from pipeline.scene import read as blender_io
    monkeypatch.setitem(sys.modules, "bpy", None)  # import bpy raises ImportError
    with pytest.raises(blender_io.BlenderMissing, match=r"\[test,blender\]"):
        blender_io.require_bpy()
    assert "bpy 5.0.1" in INSTALL_HINT


def test_help_does_not_import_bpy():
    code = "import sys; from cli.main import cli; cli(['--help'], standalone_mode=False); print('bpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip().endswith("False")


def test_gltf_frame_rate_from_key_times(tmp_path):
    from pipeline.scene.read import gltf_frame_rate

    doc = {"accessors": [{"count": 31, "min": [0.0], "max": [1.0]}, {"count": 2, "min": [0.0], "max": [1.0]}],
           "animations": [{"samplers": [{"input": 1}, {"input": 0}]}]}
    (tmp_path / "a.gltf").write_text(json.dumps(doc))
    assert gltf_frame_rate(tmp_path / "a.gltf") == pytest.approx(30.0)
    (tmp_path / "b.gltf").write_text(json.dumps({"accessors": []}))
    assert gltf_frame_rate(tmp_path / "b.gltf") is None


# ---------------------------------------------------------------- with bpy

def _clips(skeleton):
    return [("Walk", procedural_motion(skeleton, frames=24, fps=30.0)),
            ("Turn", procedural_motion(skeleton, frames=17, fps=30.0, speed=0.6, turn=30.0))]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Two Mixamo-named characters, two clips each, as FBX (skinned box mesh, Y-up centimetres on a
    Z-up metre object, as Blender imports Mixamo files) and as the BVH Blender's own exporter writes of
    each imported FBX."""
    if not HAS_BPY:
        pytest.skip('bpy is not installed (pip install -e ".[blender]")')
    from pipeline.scene.read import quiet, require_bpy
    from pipeline.scene.write import write_scene

    root = tmp_path_factory.mktemp("blender-lib")
    truth = {}
    for name, scale in (("Robo", 1.0), ("Tall", 1.2)):
        skeleton = humanoid_skeleton(scale=scale, namespace="mixamorig:", fingers=True, accessories=False)
        for clip, motion in _clips(skeleton):
            fbx = root / "fbx" / name / f"{clip}.fbx"
            fbx.parent.mkdir(parents=True, exist_ok=True)
            write_scene(fbx, skeleton, [("mixamo.com", motion)], object_matrix=Y_UP_CM_TO_Z_UP_M, skin=True)
            truth[(name, clip)] = (skeleton, motion)
    bpy = require_bpy()
    for fbx in sorted((root / "fbx").rglob("*.fbx")):
        bvh = root / "bvh" / fbx.parent.name / f"{fbx.stem}.bvh"
        bvh.parent.mkdir(parents=True, exist_ok=True)
        with quiet():
            bpy.ops.wm.read_factory_settings(use_empty=True)
            bpy.ops.import_scene.fbx(filepath=str(fbx))
            arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
            bpy.context.view_layer.objects.active = arm
            start, end = (int(round(v)) for v in arm.animation_data.action.frame_range)
            bpy.ops.export_anim.bvh(filepath=str(bvh), frame_start=start, frame_end=end)
    return root, truth


def _rows(dataset: Path) -> dict:
    tables = [pq.read_table(p) for p in sorted((dataset / "clips").glob("part-*.parquet"))]
    return {(r["character"], r["clip"]): r for r in pa.concat_tables(tables).to_pylist()}


@needs_bpy
def test_fbx_library_ingests_to_its_blender_bvh_dataset(library, tmp_path):
    root, _ = library
    # (no --split san: pipeline.rig.bone_split halves a split joint's offset, not the position channels that
    # Blender's BVH exporter writes on every unconnected bone, so the BVH's _m rows differ by that)
    a = ingest([root / "fbx"], tmp_path / "fbx", load_policy("mixamo"))
    b = ingest([root / "bvh"], tmp_path / "bvh", load_policy("mixamo"))
    assert (a.clips_written, a.rejects_written) == (b.clips_written, b.rejects_written) == (4, 0)
    rows_a, rows_b = _rows(tmp_path / "fbx"), _rows(tmp_path / "bvh")
    assert sorted(rows_a) == sorted(rows_b)
    for key, row in rows_a.items():
        other = rows_b[key]
        assert (row["frames"], row["joints"]) == (other["frames"], other["joints"])
        assert row["fps"] == pytest.approx(other["fps"], rel=1e-4)  # Blender writes "Frame Time: %.6f"
        # float32 (Blender's matrices, the Parquet arrays) and the BVH text's 6 decimals: 2e-6 of the height
        # in centimetres (measured: at most 1.2e-4 cm on these ~170-200 cm rigs), 1e-5 in the 6D rotations
        size = 200.0
        for column, tol in (("root_position", 2e-6 * size), ("positions", 2e-6 * size), ("features", 2e-6 * size),
                            ("rotation_6d", 1e-5)):
            assert np.abs(np.array(row[column]) - np.array(other[column])).max() < tol, (key, column)
    skel_a = {r["character"]: r for r in pq.read_table(tmp_path / "fbx" / "skeletons.parquet").to_pylist()}
    skel_b = {r["character"]: r for r in pq.read_table(tmp_path / "bvh" / "skeletons.parquet").to_pylist()}
    for name in skel_a:
        assert skel_a[name]["joint_names"] == skel_b[name]["joint_names"]
        assert np.allclose(skel_a[name]["offsets"], skel_b[name]["offsets"], atol=1e-4)
        assert abs(skel_a[name]["height"] - skel_b[name]["height"]) < 1e-3


@needs_bpy
def test_fbx_library_on_two_local_dask_workers_gives_the_serial_dataset(library, tmp_path):
    """--workers 2, local Dask processes that import Blender themselves: spawned from this process,
    which has loaded bpy (pipeline.store.distributed.worker_start_method; they start with its
    sys.path, Blender's scripts folders included: pipeline.scene.read.require_bpy), and forked from
    a `palum-batch ingest` that has not."""
    root, _ = library
    serial = ingest([root / "fbx"], tmp_path / "serial", load_policy("mixamo"))
    spawned = ingest([root / "fbx"], tmp_path / "spawned", load_policy("mixamo"), workers=2)
    assert (spawned.clips_written, spawned.rejects_written) == (serial.clips_written, serial.rejects_written) \
        == (4, 0)
    code = ("import sys; from cli.main import cli; from pipeline.store.distributed import worker_start_method; "
            "print(worker_start_method(), 'bpy' in sys.modules); cli(sys.argv[1:])")
    forked = subprocess.run([sys.executable, "-c", code, "ingest", str(root / "fbx"), "--out", str(tmp_path / "forked"),
                             "--policy", "mixamo", "--workers", "2", "--quiet"], cwd=ROOT, capture_output=True, text=True,
                            timeout=300)
    assert forked.returncode == 0, forked.stdout + forked.stderr
    assert forked.stdout.startswith("fork False")
    rows = _rows(tmp_path / "serial")
    skeletons = sorted(pq.read_table(tmp_path / "serial" / "skeletons.parquet").to_pylist(), key=lambda r: r["character"])
    for name in ("spawned", "forked"):
        assert _rows(tmp_path / name) == rows, name
        assert sorted(pq.read_table(tmp_path / name / "skeletons.parquet").to_pylist(),
                      key=lambda r: r["character"]) == skeletons, name
        assert not list((tmp_path / name).rglob(".*.tmp*")), name


@needs_bpy
def test_fbx_clip_equals_the_original_motion(library, tmp_path):
    """Rate, length, root motion and every global position of the kept joints, against the BVH-side truth."""
    root, truth = library
    ingest([root / "fbx"], tmp_path / "ds", load_policy("mixamo"), fps=0)
    rows = _rows(tmp_path / "ds")
    for (name, clip), (skeleton, motion) in truth.items():
        row = rows[(name, clip)]
        assert row["frames"] == motion.num_frames and row["fps"] == pytest.approx(30.0)
        names = {r["character"]: r["joint_names"] for r in
                 pq.read_table(tmp_path / "ds" / "skeletons.parquet").to_pylist()}[name]
        kept = [skeleton.names.index(n) for n in names]
        positions = np.array(row["positions"]).reshape(motion.num_frames, len(kept), 3)
        height = _height(skeleton)
        assert np.abs(positions - motion_positions(skeleton, motion)[:, kept]).max() < 1e-5 * height
        assert np.abs(np.array(row["root_position"]).reshape(-1, 3) - motion.root_position).max() < 1e-5 * height


@needs_bpy
@pytest.mark.parametrize("suffix", [".fbx", ".glb"])
def test_bvh_scene_bvh_round_trip(tmp_path, suffix):
    from pipeline.scene.read import read_scene
    from pipeline.scene.write import write_scene
    from pipeline.bvh.read import parse_bvh_text
    from pipeline.bvh.write import format_bvh

    skeleton = humanoid_skeleton(fingers=True, accessories=True)
    clips = _clips(skeleton)
    centimetres = np.eye(4)  # as `export` writes a cm rig: 0.01 x, Z up (pipeline.scene.export.object_matrix)
    centimetres[:3, :3] = 0.01 * np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    path = write_scene(tmp_path / f"rt{suffix}", skeleton, clips, object_matrix=centimetres)
    scene = read_scene(path)
    assert scene.skeleton.names == skeleton.names
    assert sorted(n for n, _ in scene.clips) == ["Turn", "Walk"]
    height = _height(skeleton)
    # End Sites (bone tails) come back in the rig's units, so its SAN height does too: a GLB read with
    # Blender's default bone heuristic had every End Site 100x (a 15x height, walkthrough of issue 21)
    from pipeline.rig.features import skeleton_height
    from pipeline.rig.groups import body_part_groups

    ends = [np.linalg.norm(v) for v in scene.skeleton.end_sites.values()]
    assert ends and max(ends) < height, ends
    read_height = skeleton_height(scene.skeleton, body_part_groups(scene.skeleton))
    assert read_height == pytest.approx(skeleton_height(skeleton, body_part_groups(skeleton)), rel=0.15)
    for name, motion in scene.clips:
        original = dict(clips)[name]
        assert motion.num_frames == original.num_frames
        assert motion.frame_time == pytest.approx(original.frame_time, rel=1e-9)
        # and back to BVH text
        back_skel, back = parse_bvh_text(format_bvh(scene.skeleton, motion))
        error = np.abs(motion_positions(back_skel, back) - motion_positions(skeleton, original)).max() / height
        assert error < 1e-5, error
        assert np.abs(back.root_position - original.root_position).max() < 1e-5 * height


@needs_bpy
def test_bad_scene_files_are_reject_rows(tmp_path, library):
    import bpy
    from pipeline.scene.read import quiet
    from pipeline.scene.write import write_scene

    root, truth = library
    lib = tmp_path / "lib" / "Char"
    lib.mkdir(parents=True)
    good = root / "fbx" / "Robo" / "Walk.fbx"
    (lib / "Truncated.fbx").write_bytes(good.read_bytes()[:2000])
    (lib / "Empty.glb").write_bytes(b"")
    with quiet():  # a mesh and no armature
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.mesh.primitive_cube_add()
        bpy.ops.export_scene.gltf(filepath=str(lib / "NoArmature.glb"), export_format="GLB")
    skeleton, motion = truth[("Robo", "Walk")]
    write_scene(lib / "Two.fbx", skeleton, [("a", motion)])
    with quiet():  # a second armature beside the first
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.import_scene.fbx(filepath=str(lib / "Two.fbx"))
        bpy.ops.object.armature_add()
        bpy.ops.export_scene.fbx(filepath=str(lib / "Two.fbx"))
    summary = ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("mixamo"))
    assert (summary.clips_written, summary.rejects_written) == (0, 4)
    reasons = {Path(r["path"]).name: r["reason"] for r in
               pa.concat_tables([pq.read_table(p) for p in (tmp_path / "ds" / "rejects").glob("*.parquet")]).to_pylist()}
    assert "Blender cannot import it" in reasons["Truncated.fbx"]
    assert reasons["Empty.glb"].endswith("Empty.glb: empty file")
    assert "no armature" in reasons["NoArmature.glb"]
    assert "2 armatures" in reasons["Two.fbx"] and "'Armature'" in reasons["Two.fbx"]


@needs_bpy
def test_rest_file_is_a_one_frame_clip_and_a_target(tmp_path):
    import bpy
    from pipeline.scene.read import quiet, read_scene
    from pipeline.scene.write import write_scene
    from pipeline.store.targets import resolve_targets

    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    path = write_scene(tmp_path / "lib" / "Hero" / "Hero.glb", skeleton, [("Walk", _clips(skeleton)[0][1])], skin=True)
    with quiet():  # the same character without its animation
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.import_scene.gltf(filepath=str(path))
        for action in list(bpy.data.actions):
            bpy.data.actions.remove(action)
        bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB")
    scene = read_scene(path)
    assert scene.is_rest_file
    summary = ingest([tmp_path / "lib"], tmp_path / "ds", load_policy("mixamo"))
    assert summary.clips_written == 1
    row = next(iter(_rows(tmp_path / "ds").values()))
    assert (row["clip"], row["frames"]) == ("Hero", 1)
    (target,) = resolve_targets([str(path)], policy=load_policy("mixamo"))
    assert target.name == "Hero" and target.source_path == str(path.resolve())
    assert np.allclose(target.original.offsets[1:], skeleton.offsets[1:], atol=1e-4)


@needs_bpy
@pytest.mark.parametrize("fmt", ["glb", "fbx"])
def test_retarget_onto_scene_character_exports_its_file(tmp_path, library, fmt):
    """Retarget (copy) onto a GLB / FBX character, export, re-import in Blender: its own bone heads equal
    the project's FK of the result, every frame; the mesh and its skin come along."""
    import bpy
    from pipeline.scene.read import quiet, read_scene_heads
    from pipeline.scene.write import write_scene
    from pipeline.store.export import result_to_bvh
    from pipeline.store.results import iter_results, read_targets
    from pipeline.rig.character import Rig

    root, _ = library
    hero = humanoid_skeleton(scale=0.9, limb_scale=1.2, fingers=True, accessories=False)
    character = write_scene(tmp_path / f"Hero.{fmt}", hero, [("idle", _clips(hero)[0][1])],
                            object_matrix=Y_UP_CM_TO_Z_UP_M, skin=True)
    runner = CliRunner()
    result = runner.invoke(cli, ["ingest", str(root / "fbx"), "--out", str(tmp_path / "ds"), "--policy", "mixamo"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(cli, ["retarget", "--method", "copy", "--motions", str(tmp_path / "ds"), "--characters",
                                 "Robo", "--to", str(character), "--out", str(tmp_path / "res"), "--quiet"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(cli, ["export", str(tmp_path / "res"), "--format", fmt, "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    files = sorted((tmp_path / "out" / "Hero").glob(f"*.{fmt}"))
    assert [f.name for f in files] == [f"Robo__Turn.{fmt}", f"Robo__Walk.{fmt}"]
    target = Rig.from_row(read_targets(tmp_path / "res")[0])
    height = _height(target.original)
    for row in iter_results(tmp_path / "res"):
        skeleton, motion = result_to_bvh(row, target)
        fk = motion_positions(skeleton, motion)
        names, heads = read_scene_heads(tmp_path / "out" / "Hero" / f"Robo__{row['clip']}.{fmt}")
        (action_heads,) = heads.values()
        order = [names.index(n) for n in skeleton.names]
        assert action_heads.shape[0] == motion.num_frames
        error = np.abs(action_heads[:, order] - fk).max() / height
        assert error < 1e-4, error
    with quiet():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if fmt == "fbx":
            bpy.ops.import_scene.fbx(filepath=str(files[0]))
        else:
            bpy.ops.import_scene.gltf(filepath=str(files[0]))
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.vertex_groups]
    assert meshes and any(m.type == "ARMATURE" for m in meshes[0].modifiers) and meshes[0].data.materials
    # all clips of the target in one file
    result = runner.invoke(cli, ["export", str(tmp_path / "res"), "--format", fmt, "--out", str(tmp_path / "one"),
                                 "--one-file"])
    assert result.exit_code == 0, result.output
    names, heads = read_scene_heads(tmp_path / "one" / f"Hero.{fmt}")
    assert sorted(k.split("|")[-1] for k in heads) == ["Robo__Turn", "Robo__Walk"]


@needs_bpy
def test_bvh_target_exports_a_built_armature(tmp_path):
    from pipeline.scene.read import read_scene
    from pipeline.bvh.write import write_bvh

    skeleton = humanoid_skeleton(fingers=False, accessories=False)
    lib = tmp_path / "lib" / "Robo"
    lib.mkdir(parents=True)
    for name, motion in _clips(skeleton):
        write_bvh(lib / f"{name}.bvh", skeleton, motion)
    runner = CliRunner()
    assert runner.invoke(cli, ["ingest", str(tmp_path / "lib"), "--out", str(tmp_path / "ds")]).exit_code == 0
    result = runner.invoke(cli, ["retarget", "--method", "copy", "--motions", str(tmp_path / "ds"), "--to", "Robo",
                                 "--out", str(tmp_path / "res"), "--quiet"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(cli, ["export", str(tmp_path / "res"), "--format", "glb", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    bvh = runner.invoke(cli, ["export", str(tmp_path / "res"), "--out", str(tmp_path / "bvh")])
    assert bvh.exit_code == 0 and len(list((tmp_path / "bvh").rglob("*.bvh"))) == 2
    scene = read_scene(tmp_path / "out" / "Robo" / "Robo__Walk.glb")
    assert scene.skeleton.names == skeleton.names
    assert scene.info["object_scale"] == pytest.approx([0.01] * 3, rel=1e-5)
