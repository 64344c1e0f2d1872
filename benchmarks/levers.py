"""Training levers at one fixed budget: same seed, same steps, same data, one table.

Each lever is a set of PalumConfig fields on top of the small preset. Every run
trains ``--steps`` steps from the same seed on the manifest's training clips, then
reports the validation error (the manifest's validation pairs: held-out seen
motions among training characters, never a test cell) and the collapse check on
16 clips of one training character (palum/train/validation.py). Wall time is per run
on this machine; compare runs of one invocation only.

    python benchmarks/levers.py data/mixamo --splits data_manifests/mixamo-splits.json \\
        --steps 200 --threads 1 --out reports/levers
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER = dict(lambda_rec=1.0, lambda_cyc=20.0, lambda_root=7.0)
NO_PAPER = dict(lambda_rec=0.0, lambda_cyc=0.0, lambda_root=0.0)
PAIRED = dict(lambda_paired=1.0, lambda_paired_rot=1.0)
FAST = dict(lr=1e-3, lr_schedule="cosine")

LEVERS = {
    "paper objective, lr 1e-4 constant (the shipped recipe)": dict(**PAPER),
    "paper objective, lr 1e-3 cosine": dict(**PAPER, **FAST),
    "paper + stop-grad H_A in L_cyc + lambda_cyc warm-up, lr 1e-3 cosine":
        dict(**PAPER, **FAST, cyc_stop_gradient=True, cyc_warmup_steps=100),
    "paired (positions + rotations), lr 1e-4 constant": dict(**NO_PAPER, **PAIRED),
    "paired (positions + rotations), lr 1e-3 cosine": dict(**NO_PAPER, **PAIRED, **FAST),
    "paired + velocity (x10), lr 1e-3 cosine": dict(**NO_PAPER, **PAIRED, **FAST, lambda_paired_vel=10.0),
    "paired, rotations only, lr 1e-3 cosine": dict(**NO_PAPER, lambda_paired_rot=1.0, **FAST),
    "paired, no decoder noise, lr 1e-3 cosine": dict(**NO_PAPER, **PAIRED, **FAST, decoder_noise_scale=0.0),
    "paired, 8 queries per group, lr 1e-3 cosine": dict(**NO_PAPER, **PAIRED, **FAST, queries_per_group=8),
    "paired, lr 3e-4 cosine": dict(**NO_PAPER, **PAIRED, lr=3e-4, lr_schedule="cosine"),
    "paired, decoder also attends to the source joint tokens, lr 1e-3 cosine":
        dict(**NO_PAPER, **PAIRED, **FAST, decoder_joint_memory=True),
    "paired, root as a displacement from the source's root, lr 1e-3 cosine":
        dict(**NO_PAPER, **PAIRED, **FAST, root_residual=True),
    "paired + paper terms (stop-grad), lr 1e-3 cosine":
        dict(**PAPER, **PAIRED, **FAST, cyc_stop_gradient=True, cyc_warmup_steps=100),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset")
    parser.add_argument("--splits", required=True)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--validation-pairs", type=int, default=48)
    parser.add_argument("--collapse-character", default="Aj")
    parser.add_argument("--only", action="append", help="run only levers whose name contains this text")
    parser.add_argument("--out", default="reports/levers", help="where the table (README.md) and levers.json go")
    parser.add_argument("--runs", default="runs/levers", help="where the runs' checkpoints go (not committed)")
    args = parser.parse_args()

    import torch

    from palum.model.config import PalumConfig
    from palum.train.data import CharacterBank
    from palum.model.checkpoint import load_checkpoint, model_from_checkpoint
    from palum.train.loop import TrainOptions, train
    from palum.train.validation import collapse_check
    from pipeline.store.dataset import open_dataset

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "levers.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    for name, fields in LEVERS.items():
        if args.only and not any(o in name for o in args.only):
            continue
        if name in results and results[name].get("steps") == args.steps:
            continue
        run_dir = Path(args.runs) / f"lever{list(LEVERS).index(name)}"
        if run_dir.exists():
            import shutil
            shutil.rmtree(run_dir)
        config = PalumConfig.preset("small", batch_size=args.batch_size, warmup_steps=min(200, args.steps // 4),
                                    **fields)
        options = TrainOptions(dataset=args.dataset, splits=args.splits, out=str(run_dir), steps=args.steps,
                               seed=args.seed, threads=args.threads, progress=False,
                               checkpoint_every=args.steps, validate_every=args.steps,
                               validation_pairs=args.validation_pairs)
        start = time.perf_counter()
        summary = train(options, config)
        seconds = time.perf_counter() - start
        payload = load_checkpoint(run_dir / "checkpoint.pt")
        model = model_from_checkpoint(payload)
        bank = CharacterBank.from_dataset(open_dataset(args.dataset), payload["meta"]["name_encoder_id"],
                                          [args.collapse_character])
        collapse = collapse_check(model, args.dataset, bank, args.collapse_character)
        rows = (run_dir / "losses.csv").read_text().splitlines()
        last = dict(zip(rows[0].split(","), rows[-1].split(",")))
        results[name] = {"fields": fields, "steps": args.steps, "seconds": seconds,
                         "val_intra": float(last["val_intra"]), "val_cross": float(last["val_cross"]),
                         "val_mean": float(last["val_mean"]), "collapse": collapse,
                         "final_losses": summary["final_losses"]}
        results_path.write_text(json.dumps(results, indent=1) + "\n")
        print(f"{name}: val_mean {results[name]['val_mean']:.5f} in {seconds:.0f}s", flush=True)
        del model, payload
        torch.set_num_threads(args.threads)

    lines = [f"# Training levers at one budget ({args.steps} steps, batch {args.batch_size}, seed {args.seed}, "
             f"small preset, {args.threads} thread(s))", "",
             "Validation error = the evaluation's error on the split manifest's validation pairs (held-out seen "
             "motions, training characters; never a test cell), lower is better. Collapse check on "
             f"16 clips of {args.collapse_character}: H's std across clips vs across frames, and how much the "
             "decoded rotations change when H is shuffled between clips (0 = the decoder ignores the motion).", "",
             "| lever | val intra | val cross | val mean | H across clips | H across frames | output change when H "
             "shuffled | wall s |", "|---|---|---|---|---|---|---|---|"]
    for name, r in sorted(results.items(), key=lambda kv: kv[1]["val_mean"]):
        c = r["collapse"]
        lines.append(f"| {name} | {r['val_intra']:.5f} | {r['val_cross']:.5f} | {r['val_mean']:.5f} | "
                     f"{c['h_across_clips']:.3f} | {c['h_across_frames']:.3f} | "
                     f"{c['output_change_when_shuffled']:.4f} | {r['seconds']:.0f} |")
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
