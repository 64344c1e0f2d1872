"""The fit behind ``root_scale_height_weight``: how Mixamo scales the root's stride between characters.

For every ordered pair (A, B) of the split manifest's TRAINING characters and every training
clip both hold with the same frame count, the least-squares ratio k of B's horizontal root
displacement to A's (x/z relative to the first frame; clips whose root travels less than half
of A's rest root height are left out) is regressed in log space on log(H_B / H_A) and
log(R_B / R_A), H the SAN height and R the rest root height (both from the dataset):
free exponents, then exponents constrained to sum to 1 (w, 1 - w: a scale-free rule). The
rest root height ratio alone (w = 0) is printed for comparison. No test character is read.

    python benchmarks/root_scale_fit.py --dataset data/mixamo --splits data_manifests/mixamo-splits.json
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", default="data/mixamo")
    parser.add_argument("--splits", default="data_manifests/mixamo-splits.json")
    args = parser.parse_args()

    from pipeline.store.dataset import open_dataset
    from pipeline.splits import read_manifest

    manifest = read_manifest(args.splits)
    dataset = open_dataset(args.dataset)
    train = manifest.characters_train
    info = {c: dataset.character(c) for c in train}
    training = set(manifest.training_clips)
    clips = sorted({k for _, k in training})
    roots = {}
    for clip in dataset.iter_clips(train, clips, columns=["root_position"]):
        if (clip.character, clip.clip) in training:
            roots[(clip.character, clip.clip)] = clip.root_position
    x, y = [], []
    for a, b in itertools.permutations(train, 2):
        for k in clips:
            if (a, k) not in roots or (b, k) not in roots or len(roots[(a, k)]) != len(roots[(b, k)]):
                continue
            da = (roots[(a, k)][:, [0, 2]] - roots[(a, k)][:1, [0, 2]]).ravel()
            db = (roots[(b, k)][:, [0, 2]] - roots[(b, k)][:1, [0, 2]]).ravel()
            if np.abs(da).max() < 0.5 * info[a].root_height:
                continue
            x.append([np.log(info[b].height / info[a].height), np.log(info[b].root_height / info[a].root_height)])
            y.append(np.log((da * db).sum() / (da * da).sum()))
    x, y = np.array(x), np.array(y)
    free, *_ = np.linalg.lstsq(x, y, rcond=None)
    d = x[:, 0] - x[:, 1]
    w = float((d * (y - x[:, 1])).sum() / (d * d).sum())
    rms = lambda residual: float(np.sqrt(np.mean(residual ** 2)))  # noqa: E731
    print(f"{len(y)} clip pairs among {len(train)} training characters")
    print(f"free exponents: SAN height {free[0]:.3f}, root height {free[1]:.3f}; rms {rms(x @ free - y):.4f}")
    print(f"constrained: w = {w:.3f} (SAN height^w x root height^(1-w)); rms {rms(w * d + x[:, 1] - y):.4f}")
    print(f"root height ratio alone (w = 0): rms {rms(x[:, 1] - y):.4f}")


if __name__ == "__main__":
    main()
