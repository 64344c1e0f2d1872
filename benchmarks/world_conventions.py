"""Rigs in other world conventions, with exact ground truth (issue 17): the table of the issue,
measured on real Mixamo clips.

The source and the target character are ingested (``--policy mixamo``), then rebuilt from the
stored kept rigs and motions as BVH (as ``palum-batch variants`` does) and rewritten as
``palum-batch repose --world-rotate`` (pipeline.rig.repose.rotate_world: the rest pose, every offset
and the motion turned, every global position rotated) and ``--rest none`` (pipeline.rig.no_pose: the
MotionBuilder layout, a rest pose that is no pose) would; every original clip stays exact ground
truth. Then, through the library functions behind the commands:

    palum-batch ingest LIB --out WORK/dataset --policy auto        (source + its variants + target)
    palum-batch embed-names WORK/dataset
    palum-batch retarget --motions WORK/dataset --characters SOURCE --to TARGET.bvh --to TARGET@v.bvh ...
    palum-batch retarget --motions WORK/dataset --characters SOURCE@v --to TARGET.bvh ...

for ``--method palum`` (every default) and ``--method copy``. Each row's error is the evaluation's
(palum.evaluate.metrics.clip_error: mean squared global-position error over frames, joints and xyz, in
target heights) against the target's own take of the clip, rotated into the variant's world for a
rotated target. A variant's ratio is its error over the unmodified pair's, on the same clips.

    python benchmarks/world_conventions.py --library ../mixamo-unpacked --clips 8

``--from-raw`` rewrites the variants from the library's own files instead (every joint, as
``palum-batch repose`` on a user's file would: fingers, accessories, BigVegas's ``Pelvis``).

``--root-height-check`` then retargets with copy onto each rest-none target a second time, its
root height replaced by the unmodified target's, and prints both root heights and that ratio: how
much of the rest-none gap is the root height read off the bind pose.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: name -> (world rotations applied in order (pipeline.rig.repose.parse_world_rotation specs), rest layout:
#: None keeps the rest pose, "still" / "moving" the MotionBuilder layout with that floor root).
VARIANTS = {
    "zup": (["X:90"], None),
    "facing+x": (["Y:90"], None),
    "zup+facing+x": (["Y:90", "X:90"], None),
    "upside-down-z": (["X:-90"], None),
    "tilted-37": (["1,2,3:37"], None),
    "rest-none": ([], "still"),
    "rest-none-moving-zup": (["X:90"], "moving"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--library", required=True, help="unpacked shared/data/mixamo archives (CHARACTER/CLIP.bvh)")
    parser.add_argument("--source", default="Aj")
    parser.add_argument("--target", default="BigVegas")
    parser.add_argument("--clips", type=int, default=8, help="clips (sorted by name, std_bvh skipped)")
    parser.add_argument("--checkpoint", default=str(ROOT / "models" / "palum-small" / "checkpoint.pt"))
    parser.add_argument("--variant", action="append", default=None, choices=sorted(VARIANTS),
                        help="variants to measure (default: all)")
    parser.add_argument("--work", default=None, help="scratch folder (default: a temporary one, removed)")
    parser.add_argument("--from-raw", action="store_true",
                        help="rewrite the variants from the library's own files (every joint: fingers, accessories, "
                             "a Pelvis between hips and thighs) instead of the ingested kept rigs")
    parser.add_argument("--root-height-check", action="store_true",
                        help="also rerun copy onto each rest-none target with the unmodified target's root height")
    args = parser.parse_args()

    from palum.evaluate.metrics import clip_error
    from palum.retarget.library import retarget_library
    from pipeline.bvh.write import write_bvh
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy
    from pipeline.rig.no_pose import no_pose_layout
    from pipeline.rig.repose import parse_world_rotation, rotate_world
    from pipeline.store.results import read_results, result_arrays
    from pipeline.store.variants import stored_motion

    library = Path(args.library)
    variants = {name: VARIANTS[name] for name in (args.variant or VARIANTS)}
    clips = sorted(p.stem for p in (library / args.source).glob("*.bvh") if p.stem != "std_bvh"
                   and (library / args.target / p.name).exists())[: args.clips]
    if not clips:
        sys.exit(f"no clips shared by {library / args.source} and {library / args.target}")
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="world-conventions-"))
    lib, targets = work / "library", work / "targets"
    worlds = {}
    for name, (specs, _) in variants.items():
        world = np.eye(3)
        for spec in specs:
            world = parse_world_rotation(spec) @ world
        worlds[name] = world

    def variant(skeleton, motion, name):
        specs, rest = variants[name]
        if rest is not None:
            skeleton, motion = no_pose_layout(skeleton, motion, floor=rest, twist_seed=7)
        return rotate_world(skeleton, motion, worlds[name])

    raw = work / "raw"
    for character in (args.source, args.target):
        (raw / character).mkdir(parents=True, exist_ok=True)
        for clip in clips:
            shutil.copyfile(library / character / f"{clip}.bvh", raw / character / f"{clip}.bvh")
    if not (work / "raw-dataset" / "manifest.json").exists():
        ingest([raw], work / "raw-dataset", load_policy("mixamo"), workers=1)
    stored = open_dataset(work / "raw-dataset")
    targets.mkdir(parents=True, exist_ok=True)
    for character in (args.source, args.target):
        rig = stored.character(character)
        for clip in stored.iter_clips([character], None, columns=["root_position", "rotation_6d"]):
            motion = stored_motion(rig.skeleton, clip)
            (lib / character).mkdir(parents=True, exist_ok=True)
            write_bvh(lib / character / f"{clip.clip}.bvh", rig.skeleton, motion)
            if character == args.target and clip.clip == clips[0]:
                write_bvh(targets / f"{args.target}.bvh", rig.skeleton, motion)
            if args.from_raw:
                from pipeline.bvh.read import read_bvh

                raw_rig = read_bvh(library / character / f"{clip.clip}.bvh")
            else:
                raw_rig = (rig.skeleton, motion)
            for name in variants:
                if character == args.source:
                    (lib / f"{args.source}@{name}").mkdir(exist_ok=True)
                    write_bvh(lib / f"{args.source}@{name}" / f"{clip.clip}.bvh", *variant(*raw_rig, name))
                elif clip.clip == clips[0]:
                    write_bvh(targets / f"{args.target}@{name}.bvh", *variant(*raw_rig, name))
    dataset_dir = work / "dataset"
    if not (dataset_dir / "manifest.json").exists():
        ingest([lib], dataset_dir, load_policy("auto"), workers=1)
        embed_dataset_names(dataset_dir, "builtin")
    dataset = open_dataset(dataset_dir)
    truth = {c.clip: c.positions.astype(np.float64)
             for c in dataset.iter_clips([args.target], None, columns=["positions"])}
    height = dataset.character(args.target).height

    def errors(folder: Path, world: np.ndarray | None = None) -> dict:
        out = {}
        for row in read_results(folder):
            if row["status"] != "ok":
                out[(row["target"], row["clip"])] = float("nan")
                print(f"  error row {row['target']} {row['clip']}: {row['error']}")
                continue
            positions = result_arrays(row)[2].astype(np.float64)
            w = worlds[row["target"].split("@")[1]] if "@" in row["target"] else np.eye(3)
            out[(row["target"], row["clip"])] = clip_error(positions, truth[row["clip"]] @ w.T, height)
        return out

    table = {}
    for method in ("palum", "copy"):
        options = dict(method=method, checkpoint=args.checkpoint) if method == "palum" else dict(method="copy")
        folder = work / f"results-{method}-targets"
        target_files = [str(targets / f"{args.target}.bvh")] + [str(targets / f"{args.target}@{n}.bvh")
                                                                 for n in variants]
        retarget_library(dataset_dir, target_files, folder, characters=[args.source], **options)
        by_target = errors(folder)
        base = np.nanmean([v for (t, _), v in by_target.items() if t == args.target])
        table[(method, "unmodified")] = (base, 1.0)
        for name in variants:
            value = np.nanmean([v for (t, _), v in by_target.items() if t == f"{args.target}@{name}"])
            table[(method, f"target {name}")] = (value, value / base)
        for name in variants:
            folder = work / f"results-{method}-source-{name}"
            retarget_library(dataset_dir, [str(targets / f"{args.target}.bvh")], folder,
                             characters=[f"{args.source}@{name}"], **options)
            value = np.nanmean(list(errors(folder).values()))
            table[(method, f"source {name}")] = (value, value / base)

    print(f"\n{args.source} -> {args.target}, {len(clips)} clips; error (target heights^2) and x unmodified\n")
    rows = sorted({key[1] for key in table}, key=lambda r: (r != "unmodified", r))
    print("| rig | palum | palum / unmodified | copy | copy / unmodified |")
    print("|---|---:|---:|---:|---:|")
    for row in rows:
        p, c = table[("palum", row)], table[("copy", row)]
        specs, rest = variants.get(row.split()[-1], ([], None))
        how = " then ".join(specs + ([f"rest none, floor {rest}"] if rest else []))
        print(f"| {row} ({how}) | {p[0]:.6f} | {p[1]:.3f}x | "
              f"{c[0]:.6f} | {c[1]:.3f}x |")
    if args.root_height_check:
        import dataclasses

        import pipeline.store.targets as targets_module

        truth_height = targets_module.target_from_any_bvh(targets / f"{args.target}.bvh",
                                                          load_policy("auto")).root_height
        read_target = targets_module.target_from_any_bvh
        print(f"\nroot heights of {args.target}: unmodified {truth_height:.2f}")
        for name in (n for n in variants if variants[n][1] is not None):
            rig = read_target(targets / f"{args.target}@{name}.bvh", load_policy("auto"))
            targets_module.target_from_any_bvh = (
                lambda path, policy: dataclasses.replace(read_target(path, policy), root_height=truth_height))
            try:
                folder = work / f"results-copy-true-height-{name}"
                retarget_library(dataset_dir, [str(targets / f"{args.target}@{name}.bvh")], folder,
                                 characters=[args.source], method="copy")
            finally:
                targets_module.target_from_any_bvh = read_target
            value = np.nanmean(list(errors(folder).values()))
            base = table[("copy", "unmodified")][0]
            print(f"target {name}: root height read off its bind {rig.root_height:.2f}; copy "
                  f"{table[('copy', f'target {name}')][1]:.2f}x as read, {value / base:.2f}x with the unmodified one")
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
