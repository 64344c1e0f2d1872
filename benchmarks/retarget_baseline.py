"""Retarget rows/s of this tree against another git revision, in the same rounds.

Each round runs, in a fresh interpreter per code version (the order alternating between rounds),
``palum.retarget.library.retarget_library`` on the same clips and targets, one in-process worker, and
times the call alone (imports, the dataset's first open and the model's first load are warmed by
a one-clip run first). Reports rows/s per version and the ratio new / old per round, best and
median, for ``--method palum`` (every default) and ``--method copy``.

    python benchmarks/retarget_baseline.py --dataset data/mixamo --characters Aj --to BigVegas \\
        --clips 32 --baseline 7f31688 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, time, tempfile, shutil
sys.path.insert(0, sys.argv[1])
import torch
torch.set_num_threads(int(sys.argv[3]))
from palum.retarget.library import retarget_library
args = json.loads(sys.argv[2])
clips = args["clips"]
out = {}
for method in args["methods"]:
    options = dict(method=method, checkpoint=args["checkpoint"]) if method == "palum" else dict(method="copy")
    work = tempfile.mkdtemp()
    retarget_library(args["dataset"], args["targets"], work + "/warm", characters=args["characters"],
                     clips_glob=clips[0], **options)
    start = time.perf_counter()
    retarget_library(args["dataset"], args["targets"], work + "/run", characters=args["characters"],
                               pairs=[(c, clip, t) for c in args["characters"] for clip in clips
                                      for t in args["target_names"]], **options)
    out[method] = time.perf_counter() - start
    shutil.rmtree(work, ignore_errors=True)
print("RESULT " + json.dumps(out))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--characters", action="append", default=None)
    parser.add_argument("--to", action="append", default=None, help="target characters of the dataset")
    parser.add_argument("--clips", type=int, default=32)
    parser.add_argument("--checkpoint", default=str(ROOT / "models" / "palum-small" / "checkpoint.pt"))
    parser.add_argument("--baseline", required=True, help="git revision to compare with")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--method", action="append", default=None, choices=["palum", "copy"])
    args = parser.parse_args()

    sys.path.insert(0, str(ROOT))
    from pipeline.store.dataset import open_dataset

    dataset = open_dataset(args.dataset)
    characters = args.characters or [dataset.characters[0]]
    targets = args.to or [c for c in dataset.characters if c not in characters][:1]
    table = dataset.clip_table()
    clips = sorted(set(table[table["character"].isin(characters)]["clip"]) - {"std_bvh"})[: args.clips]
    rows = len(clips) * len(characters) * len(targets)
    methods = args.method or ["palum", "copy"]
    old = Path(tempfile.mkdtemp(prefix="retarget-baseline-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.baseline], check=True,
                   capture_output=True)
    try:
        payload = json.dumps({"dataset": str(Path(args.dataset).resolve()), "targets": targets,
                              "target_names": targets, "characters": characters, "clips": clips,
                              "checkpoint": str(Path(args.checkpoint).resolve()), "methods": methods})
        times: dict[str, dict[str, list[float]]] = {"new": {m: [] for m in methods}, "old": {m: [] for m in methods}}
        for round_ in range(args.repeats):
            order = [("new", ROOT), ("old", old)]
            for label, tree in (order if round_ % 2 == 0 else order[::-1]):
                done = subprocess.run([sys.executable, "-c", _CHILD, str(tree), payload, str(args.threads)],
                                      capture_output=True, text=True, cwd=str(tree))
                line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
                if done.returncode or not line:
                    sys.exit(f"{label} ({tree}) failed:\n{done.stderr[-3000:]}")
                for method, seconds in json.loads(line[0][7:]).items():
                    times[label][method].append(seconds)
            print(f"round {round_ + 1}: " + ", ".join(
                f"{m} new {rows / times['new'][m][-1]:.1f} / old {rows / times['old'][m][-1]:.1f} rows/s"
                for m in methods), flush=True)
        print(f"\n{rows} rows ({len(clips)} clips x {len(targets)} targets), {args.repeats} rounds, "
              f"torch at {args.threads} threads; this tree vs {args.baseline}")
        print("| method | new rows/s (best) | old rows/s (best) | new / old, best | new / old, median of rounds |")
        print("|---|---:|---:|---:|---:|")
        for m in methods:
            ratios = [o / n for n, o in zip(times["new"][m], times["old"][m])]
            print(f"| {m} | {rows / min(times['new'][m]):.1f} | {rows / min(times['old'][m]):.1f} | "
                  f"{min(times['old'][m]) / min(times['new'][m]):.3f}x | {statistics.median(ratios):.3f}x |")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], capture_output=True)
        shutil.rmtree(old, ignore_errors=True)


if __name__ == "__main__":
    main()
