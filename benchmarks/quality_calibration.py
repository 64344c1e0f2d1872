"""Calibrate the quality verdicts (issue 18) on real ground truth and on deliberately broken outputs.

Ground truth used as output: for every ordered pair of the six shared Mixamo characters (A, B)
and every clip both hold with the same frame count, B's own take of the clip is scored as if it
were A's clip retargeted onto B. At most 1% of these rows may leave ``ok``.

Broken outputs: each of those takes broken the six ways of pipeline.quality.broken (world turned
90 degrees, left and right swapped, root x3, the most moving limb frozen, frames shuffled, the
legs of another clip: the clip 7 places further in B's sorted clip list), scored against A's
clip. At least 99% must leave ``ok``. A breakage that barely changes the take (RMS joint
position change under ``--min-damage`` heights, default 0.05: e.g. freezing a limb of a still
pose, shuffling a held pose) is no error to find; those rows are counted apart and reported.

    python benchmarks/quality_calibration.py data/mixamo [--thresholds FILE] [--out work/calibration]

Writes OUT/signals.parquet (every scored row, its kind and damage) and prints the table that the
README quotes. Needs the dataset ingested as README, "Working with the real data", says.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from palum.evaluate.metrics import clip_positions  # noqa: E402
from pipeline.quality.broken import BREAKAGES, break_motion  # noqa: E402
from pipeline.quality.score import scoring_rig  # noqa: E402
from pipeline.quality.signals import clip_signals  # noqa: E402
from pipeline.quality.verdict import load_thresholds, verdict  # noqa: E402
from pipeline.store.dataset import open_dataset  # noqa: E402

CHARACTERS = ("Aj", "BigVegas", "SportyGranny", "Goblin_m", "Mousey_m", "Vampire_m")


def score_all(dataset_path: str) -> pd.DataFrame:
    ds = open_dataset(dataset_path)
    rigs = {c: ds.character(c) for c in CHARACTERS}
    scoring = {c: scoring_rig(rigs[c]) for c in CHARACTERS}
    clips = {c: {clip.clip: clip for clip in ds.iter_clips(characters=[c])} for c in CHARACTERS}
    rows = []
    for a in CHARACTERS:
        for b in CHARACTERS:
            if a == b:
                continue
            names_b = sorted(clips[b])
            left = rigs[b].body_frame().left
            for name in sorted(set(clips[a]) & set(clips[b]) - {"std_bvh"}):
                ca, cb = clips[a][name], clips[b][name]
                if ca.frames != cb.frames:
                    continue
                source = scoring[a].motion(ca.positions, ca.fps)
                rows.append({**clip_signals(source, scoring[b].motion(cb.positions, cb.fps)),
                             "kind": "truth", "source": a, "target": b, "clip": name, "damage": 0.0})
                other = clips[b][names_b[(names_b.index(name) + 7) % len(names_b)]]
                for kind in BREAKAGES:
                    root, rot = break_motion(kind, rigs[b].skeleton, rigs[b].groups, cb.root_position,
                                             cb.rotation_6d, other=other.rotation_6d,
                                             seed=sum(map(ord, name)), left=left)
                    positions = clip_positions(rigs[b].skeleton, root, rot)
                    damage = float(np.sqrt(np.mean(np.sum((positions - cb.positions) ** 2, -1)))) / rigs[b].height
                    rows.append({**clip_signals(source, scoring[b].motion(positions, cb.fps)),
                                 "kind": kind, "source": a, "target": b, "clip": name, "damage": damage})
    return pd.DataFrame(rows)


def table(frame: pd.DataFrame, thresholds, min_damage: float) -> str:
    records = frame.to_dict("records")
    judged = [verdict(r, thresholds) for r in records]
    frame = frame.assign(verdict=[v for v, _ in judged], flag_list=[f for _, f in judged])
    lines = ["| rows | n | left `ok` | `bad` | not counted (damage < %.2f heights) | flags most often raised |" % min_damage,
             "|---|---:|---:|---:|---:|---|"]
    for kind in ("truth", *BREAKAGES):
        group = frame[frame.kind == kind]
        counted = group if kind == "truth" else group[group.damage >= min_damage]
        flagged = (counted.verdict != "ok").mean() * 100
        bad = (counted.verdict == "bad").mean() * 100
        flags = collections.Counter(f for fl in counted.flag_list for f in fl).most_common(3)
        lines.append(f"| {'ground truth' if kind == 'truth' else kind} | {len(counted):,} | {flagged:.2f}% | "
                     f"{bad:.2f}% | {len(group) - len(counted):,} | {', '.join(f'{k} ({n})' for k, n in flags)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("--thresholds", default=None)
    parser.add_argument("--out", default="work/calibration")
    parser.add_argument("--min-damage", type=float, default=0.05)
    args = parser.parse_args()
    started = time.perf_counter()
    frame = score_all(args.dataset)
    seconds = time.perf_counter() - started
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_parquet(out / "signals.parquet")
    thresholds = load_thresholds(args.thresholds)
    print(f"{len(frame):,} rows scored in {seconds:.0f}s ({seconds / len(frame) * 1000:.1f} ms a row); "
          f"thresholds {thresholds.source} ({thresholds.digest})\n")
    print(table(frame, thresholds, args.min_damage))


if __name__ == "__main__":
    main()
