"""Model selection and training curves on the validation pairs (never a test cell).

Scores each --checkpoint on ALL of the split manifest's validation pairs (held-out seen
motions among training characters), beside the copy-rotation baseline on the same pairs,
and prints the validation rows of each --curve (a run's losses.csv) with the minutes of
training they took (summed from the logged samples/s, so validation time is left out).

    python benchmarks/validation_scores.py --dataset data/mixamo --splits data_manifests/mixamo-splits.json \\
        --checkpoint runs/a/best.pt --checkpoint runs/b/best.pt --json models/palum-small/selection.json \\
        --curve models/palum-small/losses.csv
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def curve_rows(losses_csv: str | Path) -> list[tuple[int, float, float, float, float]]:
    """(step, minutes of training, val_intra, val_cross, val_mean) of every validated row."""
    rows, minutes, previous, out = list(csv.DictReader(open(losses_csv))), 0.0, 0, []
    batch = None
    run_json = Path(losses_csv).with_name("run.json")
    if run_json.exists():
        batch = json.loads(run_json.read_text())["config"]["batch_size"]
    for row in rows:
        step = int(row["step"])
        rate = float(row["samples_per_s"] or 0)
        if rate > 0:
            minutes += (step - previous) * (batch or 16) / rate / 60
        previous = step
        if row.get("val_mean"):
            out.append((step, minutes, float(row["val_intra"]), float(row["val_cross"]), float(row["val_mean"])))
    return out


def variant_rigs(dataset, manifest, bank, name: str, use_role_names: bool = False) -> dict:
    """Validation target character -> (SkeletonInput, Skeleton) of its ``name`` variant: the rig
    re-posed and renamed as data_manifests/variants.toml says (pipeline.store.variants.apply_variant), its
    names embedded with the built-in encoder (each role joint under its Mixamo name with
    ``use_role_names``, as `retarget --role-names`), its rest root height scaled as its legs' drop."""
    from dataclasses import replace

    from palum.model.rest_pose import with_rest_offsets
    from pipeline.names import BUILTIN_ID, load_encoder
    from pipeline.rig.roles import role_names
    from pipeline.store.variants import apply_variant, load_variant_spec

    variants = {v.name: v for v in load_variant_spec(ROOT / "data_manifests" / "variants.toml")}
    if name not in variants:
        sys.exit(f"--variant {name}: not in data_manifests/variants.toml ({', '.join(variants)})")
    if bank.encoder_id != BUILTIN_ID:
        sys.exit(f"--variant needs the built-in name encoder; the checkpoint uses {bank.encoder_id}")
    encoder = load_encoder("builtin")
    out = {}
    for character in sorted({p.target_character for p in manifest.validation_pairs}):
        info = dataset.character(character)
        rig, _ = apply_variant(info.skeleton, None, variants[name])
        original = bank.inputs[character]
        names = role_names(rig) if use_role_names else rig.names
        out[character] = (with_rest_offsets(replace(original, name_emb=encoder.encode(names)), rig.offsets), rig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", default="data/mixamo")
    parser.add_argument("--splits", default="data_manifests/mixamo-splits.json")
    parser.add_argument("--checkpoint", action="append", default=[])
    parser.add_argument("--curve", action="append", default=[], help="a run's losses.csv")
    parser.add_argument("--json", help="write the checkpoint scores here")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="score with a config field changed that needs no retraining, e.g. "
                             "--set root_scale_height_weight=0.3 (a float)")
    parser.add_argument("--variant", default=None, metavar="NAME",
                        help="retarget onto the validation targets rewritten as this variant of "
                             "data_manifests/variants.toml (renamed and/or re-posed exactly: their clips stay the "
                             "ground truth); the validation counterpart of `palum-batch variants`")
    parser.add_argument("--role-names", action="store_true",
                        help="with --variant: embed each role joint under its Mixamo name, as `evaluate` does by default")
    parser.add_argument("--t-pose", action="store_true",
                        help="give the model every rig in a T-pose (palum.model.rest_pose), as `evaluate` does by default")
    parser.add_argument("--foot-lock", action="store_true",
                        help="score the model's output with palum.retarget.foot_lock applied, as `evaluate` does by default")
    parser.add_argument("--foot-lock-blend", type=int, default=None, metavar="FRAMES",
                        help="with --foot-lock: fade frames of the lock (palum.retarget.foot_lock.FootLockOptions.blend; "
                             "default: the shipped setting)")
    args = parser.parse_args()

    if args.checkpoint:
        from palum.model.checkpoint import load_checkpoint, model_from_checkpoint
        from palum.train.data import CharacterBank
        from palum.train.validation import Validator
        from pipeline.store.dataset import open_dataset
        from pipeline.splits import read_manifest

        manifest = read_manifest(args.splits)
        dataset = open_dataset(args.dataset)
        scores, validator = {}, None
        print("| checkpoint | step | val intra | val cross | val mean | foot sliding (heights/s) |\n"
              "|---|---:|---:|---:|---:|---:|")
        for path in args.checkpoint:
            payload = load_checkpoint(path)
            bank = CharacterBank.from_dataset(dataset, payload["meta"]["name_encoder_id"],
                                              manifest.characters_train)
            rigs = variant_rigs(dataset, manifest, bank, args.variant, args.role_names) if args.variant else None
            lock = args.foot_lock
            if lock and args.foot_lock_blend is not None:
                from palum.retarget.foot_lock import FootLockOptions

                lock = FootLockOptions(blend=args.foot_lock_blend)
            validator = Validator(args.dataset, manifest, bank, max_pairs=None, foot_lock=lock,
                                  target_rigs=rigs, t_pose=args.t_pose)
            if args.overrides:
                payload = {**payload, "config": {**payload["config"], **dict(
                    (key, float(value)) for key, value in (o.split("=", 1) for o in args.overrides))}}
            model = model_from_checkpoint(payload)
            scores[path] = {"step": payload["step"], **validator.score_with_sliding(model)}
            s = scores[path]
            print(f"| {path} | {s['step']} | {s['val_intra']:.5f} | {s['val_cross']:.5f} | {s['val_mean']:.5f} | "
                  f"{s['val_sliding']:.4f} |", flush=True)
        copy = validator.score_with_sliding(None)
        scores["copy"] = copy
        print(f"| copy-rotation baseline | – | {copy['val_intra']:.5f} | {copy['val_cross']:.5f} | "
              f"{copy['val_mean']:.5f} | {copy['val_sliding']:.4f} |")
        print(f"| ground truth | – | 0 | 0 | 0 | {copy['val_gt_sliding']:.4f} |")
        if args.json:
            Path(args.json).write_text(json.dumps(scores, indent=1) + "\n")
    for path in args.curve:
        print(f"\n{path}\n\n| step | minutes of training | val intra | val cross | val mean |\n|---:|---:|---:|---:|---:|")
        for step, minutes, intra, cross, mean in curve_rows(path):
            print(f"| {step} | {minutes:.0f} | {intra:.5f} | {cross:.5f} | {mean:.5f} |")


if __name__ == "__main__":
    main()
