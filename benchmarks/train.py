"""Training throughput of the `small` preset on CPU: joint vs factorised attention.

Each measurement runs in its own subprocess (so peak RSS belongs to one mode),
alternating modes round by round so machine noise hits both alike:

    python benchmarks/train.py                                  # built-in example data
    python benchmarks/train.py --dataset /work/data/mixamo --splits data_manifests/mixamo-splits.json

Reports samples/s (after warm-up steps) and peak RSS per mode, and the
factorised / joint speed ratio measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def child(args) -> None:
    """One measurement: build batches, run warm-up + timed training steps, print JSON."""
    import torch

    from palum.model.config import PalumConfig
    from palum.train.data import CharacterBank, WindowStream, open_training_data, training_batches
    from palum.model.network import PalumModel
    from pipeline.splits import read_manifest

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    manifest = read_manifest(args.splits)
    clips = manifest.training_clips
    characters = sorted({c for c, _ in clips})
    dataset, encoder_id, dim = open_training_data(args.dataset)
    config = PalumConfig.preset("small", attention=args.mode, name_emb_dim=dim, batch_size=args.batch)
    bank = CharacterBank.from_dataset(dataset, encoder_id, characters)
    batches = training_batches(WindowStream(args.dataset, clips, window=config.window), bank, config.batch_size,
                               characters)
    prepared = [next(batches) for _ in range(args.warmup + args.steps)]  # data loading is not timed
    model = PalumModel(config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)

    def step(batch):
        losses = model.training_step(batch)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()

    for batch in prepared[: args.warmup]:
        step(batch)
    started = time.perf_counter()
    for batch in prepared[args.warmup:]:
        step(batch)
    seconds = time.perf_counter() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"mode": args.mode, "samples_per_s": args.steps * config.batch_size / seconds,
                      "seconds_per_step": seconds / args.steps, "peak_rss_mb": peak_mb,
                      "parameters": sum(p.numel() for p in model.parameters())}))


def example_data(folder: Path) -> tuple[str, str]:
    """The built-in example, ingested, with a split manifest (pipeline.rig.synthetic)."""
    from pipeline.rig.synthetic import build_example_dataset

    return build_example_dataset(folder)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset")
    parser.add_argument("--splits")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--modes", default="factorised,joint")
    parser.add_argument("--json-out")
    parser.add_argument("--child", dest="mode", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.mode:
        child(args)
        return
    with tempfile.TemporaryDirectory() as tmp:
        if not args.dataset:
            args.dataset, args.splits = example_data(Path(tmp))
        results: dict[str, list[dict]] = {}
        for _ in range(args.repeats):
            for mode in args.modes.split(","):
                command = [sys.executable, __file__, "--child", mode, "--dataset", args.dataset, "--splits",
                           args.splits, "--steps", str(args.steps), "--warmup", str(args.warmup),
                           "--batch", str(args.batch), "--threads", str(args.threads)]
                out = subprocess.run(command, capture_output=True, text=True, check=True)
                results.setdefault(mode, []).append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"small preset, batch {args.batch}, 64-frame windows, {args.threads} threads, "
          f"{args.steps} timed steps after {args.warmup} warm-up, {args.repeats} rounds")
    print(f"{'attention':<12}{'samples/s (median)':>20}{'s/step':>10}{'peak RSS MB':>13}{'params':>10}")
    medians = {}
    for mode, runs in results.items():
        medians[mode] = statistics.median(r["samples_per_s"] for r in runs)
        print(f"{mode:<12}{medians[mode]:>20.2f}{statistics.median(r['seconds_per_step'] for r in runs):>10.2f}"
              f"{max(r['peak_rss_mb'] for r in runs):>13.0f}{runs[0]['parameters']:>10,}")
    if "joint" in medians and "factorised" in medians:
        print(f"factorised / joint speed: {medians['factorised'] / medians['joint']:.2f}x")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
