"""Where the retargeting error comes from, on the validation pairs (never a test cell).

For each validation pair, the evaluation's error (palum/evaluate/metrics.py ``clip_error``) of the
model's output and of the copy-rotation baseline, and of hybrids with one half replaced
by the target's own take of the clip: the true root path with the predicted rotations,
and the true rotations on the predicted root path. Also the model's rotations on copy's
root path and copy's rotations on the model's root path.

    python benchmarks/error_sources.py --checkpoint models/palum-small/checkpoint.pt
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--dataset", default="data/mixamo")
    parser.add_argument("--splits", default="data_manifests/mixamo-splits.json")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()

    import torch

    from palum.retarget.baselines import copy_rotation_retarget
    from palum.model.checkpoint import load_checkpoint, model_from_checkpoint
    from palum.train.data import CharacterBank
    from palum.retarget.infer import RetargetJob, retarget_clips
    from palum.evaluate.metrics import clip_error, clip_positions
    from pipeline.store.dataset import open_dataset
    from pipeline.splits import read_manifest

    torch.set_num_threads(args.threads)
    manifest = read_manifest(args.splits)
    dataset = open_dataset(args.dataset)
    payload = load_checkpoint(args.checkpoint)
    model = model_from_checkpoint(payload).eval()
    pairs = [(p.source_character, p.target_character, p.clip) for p in manifest.validation_pairs]
    characters = sorted({c for s, t, _ in pairs for c in (s, t)})
    bank = CharacterBank.from_dataset(dataset, payload["meta"]["name_encoder_id"], characters)
    info = {c: dataset.character(c) for c in characters}
    needed = {(s, k) for s, _, k in pairs} | {(t, k) for _, t, k in pairs}
    clips = {}
    for clip in dataset.iter_clips(characters, sorted({k for _, k in needed}),
                                   columns=["root_position", "rotation_6d", "positions"]):
        if (clip.character, clip.clip) in needed:
            clips[(clip.character, clip.clip)] = clip
    jobs = [RetargetJob(bank.inputs[s], bank.inputs[t], clips[(s, k)].root_position, clips[(s, k)].rotation_6d)
            for s, t, k in pairs]
    results = retarget_clips(model, jobs, batch_size=64)
    errors = defaultdict(list)
    for (s, t, k), result in zip(pairs, results):
        target, truth, source = info[t], clips[(t, k)], clips[(s, k)]

        def error(root, rot):
            return clip_error(clip_positions(target.skeleton, root, rot), truth.positions, target.height)

        copy_root, copy_rot = copy_rotation_retarget(info[s].skeleton, target.skeleton,
                                                     source.root_position, source.rotation_6d,
                                                     info[s].root_height, target.root_height)
        model_root, model_rot = result.root_position, result.rotation_6d
        errors["model"].append(error(model_root, model_rot))
        errors["model rotations, true root"].append(error(truth.root_position, model_rot))
        errors["true rotations, model root"].append(error(model_root, truth.rotation_6d))
        errors["copy"].append(error(copy_root, copy_rot))
        errors["copy rotations, true root"].append(error(truth.root_position, copy_rot))
        errors["true rotations, copy root"].append(error(copy_root, truth.rotation_6d))
        errors["model rotations, copy root"].append(error(copy_root, model_rot))
        errors["copy rotations, model root"].append(error(model_root, copy_rot))
    print(f"{args.checkpoint}: {len(pairs)} validation pairs, mean error per clip\n")
    print("| output | error |\n|---|---:|")
    for name, values in errors.items():
        print(f"| {name} | {np.mean(values):.6f} |")


if __name__ == "__main__":
    main()
