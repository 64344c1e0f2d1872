"""Are Mixamo rigs unchanged, bit for bit, against another revision? (issue 17, "Done when")

Runs the same steps with this tree and with ``--baseline`` (checked out in a temporary git
worktree), each in a fresh interpreter:

1. ingest LIBRARY (``--policy mixamo --split san``; ``--characters`` and ``--clips`` pick a part);
2. with ``--retarget``: retarget ``--sources`` onto ``--to`` (dataset characters or BVH files) with
   copy and with palum (the shipped checkpoint, every default).

and compares the dataset ids, every skeleton row, every clip's arrays (root_position, rotation_6d,
positions, features; by character and clip) and every result row's arrays. Prints one line per
comparison, and exits 1 when anything differs.

    python benchmarks/bit_identity.py --library ../mixamo-unpacked --baseline 7f31688
    python benchmarks/bit_identity.py --library ../mixamo-unpacked --baseline 7f31688 --characters Aj \\
        --characters BigVegas --clips 6 --retarget --sources Aj --sources Aj_m --to BigVegas \\
        --to ../shared/data/mixamo/std_bvhs/Mousey_m.bvh
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import hashlib, json, sys
sys.path.insert(0, sys.argv[1])
args = json.loads(sys.argv[2])
import numpy as np
try:  # the stage folders (issue 19)
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy
    from palum.retarget.library import retarget_library
    from pipeline.names import embed_dataset_names
    from pipeline.store.results import read_results
except ImportError:  # a revision before them
    from pipeline.dataset import open_dataset
    from pipeline.ingest import ingest
    from pipeline.policy import load_policy
    from palum.retarget import retarget_library
    from pipeline.names import embed_dataset_names
    from pipeline.results import read_results

def digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float32)).tobytes())
    return h.hexdigest()

ingest([args["library"]], args["out"] + "/ds", load_policy("mixamo"), split="san")
d = open_dataset(args["out"] + "/ds")
out = {"dataset_id": d.dataset_id,
       "skeletons": {k: json.dumps(v, sort_keys=True, default=str) for k, v in d.skeleton_rows().items()},
       "clips": {f"{c.character}/{c.clip}": digest(c.root_position, c.rotation_6d, c.positions, c.features)
                 for c in d.iter_clips()},
       "results": {}}
if args["retarget"]:
    embed_dataset_names(args["out"] + "/ds", "builtin")
    for method in ("copy", "palum"):
        options = dict(method=method, checkpoint=args["checkpoint"]) if method == "palum" else dict(method="copy")
        folder = args["out"] + "/res-" + method
        retarget_library(args["out"] + "/ds", args["targets"], folder, characters=args["sources"], **options)
        for r in read_results(folder):
            out["results"][f"{method}/{r['source_character']}/{r['clip']}/{r['target']}"] = digest(
                r["root_position"], r["rotation_6d"], r["positions"])
print("RESULT " + json.dumps(out))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--library", required=True, help="unpacked shared/data/mixamo archives (CHARACTER/CLIP.bvh)")
    parser.add_argument("--baseline", required=True, help="git revision to compare with")
    parser.add_argument("--characters", action="append", default=None, help="character folders (default: all)")
    parser.add_argument("--clips", type=int, default=0, help="the first N clips of each character (0: all)")
    parser.add_argument("--retarget", action="store_true", help="also compare copy and palum results")
    parser.add_argument("--sources", action="append", default=None, help="retarget sources (default: Aj)")
    parser.add_argument("--to", action="append", default=None, help="retarget targets (default: BigVegas)")
    parser.add_argument("--checkpoint", default=str(ROOT / "models" / "palum-small" / "checkpoint.pt"))
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="bit-identity-"))
    library = Path(args.library)
    if args.characters or args.clips:
        part = work / "library"
        for folder in sorted(p for p in library.iterdir() if p.is_dir()):
            if args.characters and folder.name not in args.characters:
                continue
            files = sorted(folder.glob("*.bvh"))
            (part / folder.name).mkdir(parents=True)
            for f in files[: args.clips or None]:
                shutil.copyfile(f, part / folder.name / f.name)
        library = part
    old = work / "baseline"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.baseline], check=True,
                   capture_output=True)
    try:
        found = {}
        for label, tree in (("this tree", ROOT), (args.baseline, old)):
            out = work / label.replace(" ", "-")
            out.mkdir()
            payload = json.dumps({"library": str(library.resolve()), "out": str(out), "retarget": args.retarget,
                                  "sources": args.sources or ["Aj"], "targets": args.to or ["BigVegas"],
                                  "checkpoint": str(Path(args.checkpoint).resolve())})
            done = subprocess.run([sys.executable, "-c", _CHILD, str(tree), payload], capture_output=True, text=True,
                                  cwd=str(tree))
            line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
            if done.returncode or not line:
                sys.exit(f"{label} failed:\n{done.stderr[-3000:]}")
            found[label] = json.loads(line[0][7:])
        new, base = found["this tree"], found[args.baseline]
        same = True
        print(f"dataset id: {new['dataset_id']} / {base['dataset_id']}"
              f" {'same' if new['dataset_id'] == base['dataset_id'] else 'DIFFERENT'}")
        for what in ("skeletons", "clips", "results"):
            keys = sorted(set(new[what]) | set(base[what]))
            differ = [k for k in keys if new[what].get(k) != base[what].get(k)]
            same &= not differ and new["dataset_id"] == base["dataset_id"]
            print(f"{what}: {len(keys)} compared, {len(differ)} differ" + (f" (first: {differ[0]})" if differ else ""))
        sys.exit(0 if same else 1)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
