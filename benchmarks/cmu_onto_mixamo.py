"""CMU clips (another naming convention, 120 fps) onto the Mixamo characters: no ground truth,
so the report is foot sliding, bone-length constancy and a GIF (issue: any rig, item 6).

Runs what a user runs, through the library functions behind the commands:

    palum-batch ingest ../shared/data/cmu --out WORK/cmu --policy auto    (120 fps -> 30)
    palum-batch embed-names WORK/cmu
    palum-batch retarget --motions WORK/cmu --to ../shared/data/mixamo/std_bvhs/<each>.bvh ...
        with --method palum (foot lock on, the default), palum --no-foot-lock, and copy
    palum-batch render "RESULTS::<target>::cmu::<clip>" --vs <copy row> --out clip.gif

Measures, per method (mean over clips x targets):
- foot sliding: horizontal speed of the target's foot joints on the frames where the SOURCE's
  matching foot is planted (the evaluation's contact rule, palum.retarget.foot_lock.source_contacts), in
  target heights per second; the source's own sliding on those frames, in source heights per
  second, is the reference (the mocap's own);
- bone-length constancy: the largest relative change of any bone's length over a clip, from
  the positions stored in the results (a retargeter that stretches limbs shows it here);
- the root's travel per target height, against the source's per source height (a sanity
  check on stride scaling).

    python benchmarks/cmu_onto_mixamo.py --checkpoint models/palum-small/checkpoint.pt \\
        --out reports/cmu
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"


def bone_length_change(positions: np.ndarray, parents: np.ndarray) -> float:
    """Largest relative change of a bone's length over the frames of ``positions`` (F, J, 3)."""
    child = np.arange(1, len(parents))
    lengths = np.linalg.norm(positions[:, child] - positions[:, parents[child]], axis=-1)  # (F, J-1)
    rest = np.median(lengths, axis=0)
    keep = rest > 1e-6
    return float(np.max(np.abs(lengths[:, keep] - rest[keep]) / rest[keep])) if keep.any() else 0.0


def sliding_on(positions: np.ndarray, contacts: dict[int, np.ndarray], fps: float, height: float) -> float:
    """Mean horizontal speed (heights/s) of each joint of ``contacts`` over its contact steps
    (a step t -> t+1 counts where both frames are planted); NaN without any."""
    speeds = []
    for joint, planted in contacts.items():
        step = np.diff(positions[:, joint][:, [0, 2]], axis=0)
        both = planted[:-1] & planted[1:]
        speeds.append(np.linalg.norm(step, axis=-1)[both] * fps / height)
    values = np.concatenate(speeds) if speeds else np.zeros(0)
    return float(values.mean()) if len(values) else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(ROOT / "models" / "palum-small" / "checkpoint.pt"))
    parser.add_argument("--cmu", default=str(SHARED / "cmu"), help="folder of CMU BVH clips")
    parser.add_argument("--targets", default=str(SHARED / "mixamo" / "std_bvhs"),
                        help="folder of target BVH files (one T-pose file per character)")
    parser.add_argument("--out", default=str(ROOT / "reports" / "cmu"), help="report folder (README.md, GIF)")
    parser.add_argument("--work", default=None, help="scratch folder (default: a temporary one, removed)")
    parser.add_argument("--gif-target", default="Goblin_m", help="the target character of the GIF")
    args = parser.parse_args()

    from palum.retarget.foot_lock import source_contacts
    from palum.evaluate.render import render_addresses
    from palum.retarget.library import retarget_library
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy
    from pipeline.store.results import read_results, read_targets, result_arrays
    from pipeline.rig.character import Rig

    cmu, targets = Path(args.cmu), Path(args.targets)
    if not cmu.is_dir() or not targets.is_dir():
        sys.exit(f"needs {cmu} and {targets} (the shared real data)")
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="cmu-onto-mixamo-"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dataset_dir = work / "cmu"
    if not (dataset_dir / "manifest.json").exists():
        ingest([cmu], dataset_dir, load_policy("auto"))
        embed_dataset_names(dataset_dir, "builtin")
    dataset = open_dataset(dataset_dir)
    target_files = sorted(str(p) for p in targets.glob("*.bvh"))
    runs = {"palum (foot lock)": dict(method="palum", checkpoint=args.checkpoint),
            "palum, --no-foot-lock": dict(method="palum", checkpoint=args.checkpoint, foot_lock=False),
            "copy": dict(method="copy")}
    folders = {}
    for label, options in runs.items():
        folders[label] = work / ("results-" + label.split()[0].strip(",") + ("-nolock" if "no-foot" in label else ""))
        retarget_library(dataset_dir, target_files, folders[label], **options)

    source_name = dataset.characters[0]
    source = dataset.character(source_name)
    clips = {c.clip: c for c in dataset.iter_clips([source_name], None, columns=["root_position", "rotation_6d",
                                                                                  "positions"])}
    rigs = {r["character"]: Rig.from_row(r) for r in read_targets(folders["copy"])}
    rows_out, source_rows = [], {}
    for label, folder in folders.items():
        for row in read_results(folder):
            if row["status"] != "ok":
                rows_out.append({"method": label, "clip": row["clip"], "target": row["target"], "error": row["error"]})
                continue
            rig = rigs[row["target"]]
            skeleton, groups = rig.skeleton, rig.groups
            clip = clips[row["clip"]]
            root, _, positions = result_arrays(row)
            contacts = source_contacts(source.skeleton, source.groups, clip.positions, source.height, clip.fps,
                                       skeleton, groups)
            if row["clip"] not in source_rows:
                own = source_contacts(source.skeleton, source.groups, clip.positions, source.height, clip.fps,
                                      source.skeleton, source.groups)
                travel = np.linalg.norm(np.diff(clip.root_position[:, [0, 2]], axis=0), axis=-1).sum()
                source_rows[row["clip"]] = {"sliding": sliding_on(clip.positions, own, clip.fps, source.height),
                                            "travel": float(travel / source.height),
                                            "bones": bone_length_change(clip.positions, source.skeleton.parents)}
            travel = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1).sum()
            rows_out.append({"method": label, "clip": row["clip"], "target": row["target"],
                             "sliding": sliding_on(positions, contacts, clip.fps, rig.height),
                             "travel": float(travel / rig.height),
                             "bones": bone_length_change(positions.astype(np.float64), skeleton.parents)})

    def mean(label, key):
        values = [r[key] for r in rows_out if r["method"] == label and key in r and np.isfinite(r[key])]
        return float(np.mean(values)) if values else float("nan")

    lines = ["| method | rows ok | foot sliding (target heights/s) | largest bone-length change | "
             "root travel (target heights) |", "|---|---:|---:|---:|---:|"]
    for label in folders:
        ok = sum(1 for r in rows_out if r["method"] == label and "error" not in r)
        lines.append(f"| {label} | {ok} | {mean(label, 'sliding'):.4f} | {mean(label, 'bones'):.1e} | "
                     f"{mean(label, 'travel'):.2f} |")
    src = list(source_rows.values())
    lines.append(f"| source (CMU 131, its own contacts) | {len(src)} clips | "
                 f"{np.nanmean([s['sliding'] for s in src]):.4f} | {np.mean([s['bones'] for s in src]):.1e} | "
                 f"{np.mean([s['travel'] for s in src]):.2f} |")
    table = "\n".join(lines)
    print(table)

    gif_target = args.gif_target if args.gif_target in rigs else sorted(rigs)[0]
    clip_name = sorted(clips)[0]
    gif = out / f"cmu-{clip_name}-onto-{gif_target}.gif"
    render_addresses(f"{folders['palum (foot lock)']}::{gif_target}::{source_name}::{clip_name}",
                     [f"{folders['copy']}::{gif_target}::{source_name}::{clip_name}"], gif, max_frames=100)
    (out / "metrics.json").write_text(json.dumps({"rows": rows_out, "source": source_rows}, indent=1) + "\n")
    print(f"wrote {gif} and {out / 'metrics.json'}")
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
