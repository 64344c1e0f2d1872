"""FBX and glTF/GLB export of retargeting results (``palum-batch export RESULTS --format fbx|glb``).

Each ok row becomes the motion :func:`pipeline.store.export.result_to_bvh` gives on the target's full
original rig, written through Blender (:func:`pipeline.scene.write.write_scene`):

* a target read from an FBX or glTF file (its ``source_path``) gets that file back, its mesh, skin
  and materials included, with the retargeted clip as its action;
* any other target (a BVH file, a dataset character from BVH) gets an armature built from its rig,
  no mesh, its object turned so the rig's up is Blender's +Z and it faces -Y (the rig's own
  convention, pipeline/rig/world.py) and scaled 0.01 when the rig is over 10 units tall (centimetres,
  as BVH files usually are), else 1 (metres): the bones keep the rig's own numbers.

One file per row (``DIR/<target>/<source_character>__<clip>.<ext>``, unique as for BVH), or with
``one_file`` one file per target (``DIR/<target>.<ext>``) holding every clip as an action named
``<source_character>__<clip>``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pipeline.scene.read import is_scene_file
from pipeline.scene.write import write_scene
from pipeline.store.export import ExportError, export_file_name, result_to_bvh, safe_file_name
from pipeline.store.results import iter_results, read_targets
from pipeline.rig.character import Rig

_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Y up, +Z forward -> Z up, facing -Y


def object_matrix(target: Rig) -> np.ndarray:
    """4x4 armature space -> Blender world for a target built from its rig (module docstring)."""
    from pipeline.rig.world import world_frame  # noqa: PLC0415

    try:
        turn = world_frame(target.original).world
    except ValueError:
        turn = np.eye(3)
    scale = 0.01 if float(target.height) > 10 else 1.0
    out = np.eye(4)
    out[:3, :3] = scale * (_TO_BLENDER @ turn)
    return out


def target_file(target: Rig) -> str | None:
    """The FBX/glTF file a target was read from, when it still exists."""
    path = target.source_path
    return path if path and is_scene_file(path) and os.path.isfile(path) else None


def export_scenes(results_dir: str | Path, out_dir: str | Path, fmt: str, one_file: bool = False,
                  skipped: list | None = None) -> list[Path]:
    """Write the ok rows of ``results_dir`` as ``fmt`` ("fbx", "glb", "gltf") files (see the module);
    returns the paths written. Skipped rows are appended to ``skipped`` as by
    :func:`pipeline.store.export.export_results`."""
    if fmt not in ("fbx", "glb", "gltf"):
        raise ExportError(f"unknown export format {fmt!r} (fbx, glb, gltf; BVH: pipeline.store.export)")
    target_rows = read_targets(Path(results_dir))
    if target_rows is None:
        raise ExportError(f"{results_dir}: not a retargeting results folder (no targets.parquet); "
                          "run `palum-batch retarget` first")
    targets = {row["character"]: Rig.from_row(row) for row in target_rows}
    ext = "." + fmt
    out = Path(out_dir)
    written: list[Path] = []
    taken: set[str] = set()
    grouped: dict[str, list] = {}
    for row in iter_results(results_dir):
        key = {k: row[k] for k in ("source_character", "clip", "target")}
        target = targets.get(row["target"])
        if row["status"] != "ok" or target is None:
            if skipped is not None:
                skipped.append({**key, "reason": row["error"] if row["status"] != "ok"
                                else f"target {row['target']!r} is not in the results' targets.parquet"})
            continue
        skeleton, motion = result_to_bvh(row, target)
        if one_file:
            grouped.setdefault(row["target"], []).append((f"{row['source_character']}__{row['clip']}", motion))
            continue
        path = out / export_file_name(row["target"], row["source_character"], row["clip"], taken).with_suffix(ext)
        written.append(_write(path, skeleton, [(f"{row['source_character']}__{row['clip']}", motion)], target))
    for name, clips in grouped.items():
        rates = sorted({round(1 / m.frame_time, 6) for _, m in clips})
        if len(rates) > 1:
            raise ExportError(f"target {name!r}: clips at {', '.join(map(str, rates))} fps cannot share one file; "
                              "export without --one-file")
        written.append(_write(out / f"{safe_file_name(name)}{ext}", targets[name].original, clips, targets[name]))
    return written


def _write(path: Path, skeleton, clips, target: Rig) -> Path:
    source = target_file(target)
    return write_scene(path, skeleton, clips, target=source, object_matrix=None if source else object_matrix(target))
