"""What taking the bind pose from the frames costs ingest on a rig whose rest pose is no pose
(issue 17: under 10% of the clip's ingest time).

For each file: ``pipeline.store.ingest.process_file`` (read, policy, FK, features, the skeleton row with
its bind pose: what ingest does per file), best of ``--repeats``, against the same call with the
bind pose's part replaced by a fixed root height (``Rig.from_skeletons(root_height=...)``), in the
same rounds, twice: as the file that defines its character (the bind is taken from it: the
run's ``bound_rows`` empty) and as a later file of a character the run has a bind for already
(what every file but the first of a character costs). Default
files: the shared MotionBuilder sample (unpacked to a temporary folder).

    python benchmarks/bind_cost.py [--library DIR] [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--library", default=None, help="folder of BVH files (default: the shared Bandai2 sample)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    from pipeline.rig import character as rig_module
    from pipeline.store.discover import FileTask
    from pipeline.store.ingest import IngestOptions, process_file
    from pipeline.rig.policy import load_policy

    if args.library:
        files = sorted(Path(args.library).rglob("*.bvh"))
    else:
        archive = SHARED / "motionbuilder" / "Bandai2-sample.tar.xz"
        if not archive.exists():
            sys.exit(f"needs {archive} or --library DIR")
        folder = Path(tempfile.mkdtemp(prefix="bind-cost-"))
        with tarfile.open(archive) as tar:
            tar.extractall(folder, filter="data")
        files = sorted(folder.rglob("*.bvh"))
    options = IngestOptions(policy=load_policy("auto").to_dict())
    original = rig_module.Rig.from_skeletons.__func__

    def without_bind(cls, *a, motion=None, root_height=None, **k):
        return original(cls, *a, root_height=1.0 if motion is not None else root_height, **k)

    times = {(label, role): {} for label in ("with", "without") for role in ("defining", "joining")}
    joining: dict = {}
    for round_ in range(args.repeats):
        for label in (("with", "without") if round_ % 2 == 0 else ("without", "with")):
            rig_module.Rig.from_skeletons = classmethod(original if label == "with" else without_bind)
            for role in ("defining", "joining"):
                for path in files:
                    task = FileTask(str(path), path.parent.name, path.stem)
                    bound_rows = {} if role == "defining" else joining.setdefault((label, path.name), {})
                    if role == "joining" and not bound_rows:  # the run's first file of the character
                        process_file(task, options, bound_rows)
                    start = time.perf_counter()
                    result = process_file(task, options, bound_rows)
                    seconds = time.perf_counter() - start
                    assert result.reject is None, result.reject
                    best = times[(label, role)]
                    best[path.name] = min(best.get(path.name, float("inf")), seconds)
    rig_module.Rig.from_skeletons = classmethod(original)
    print(f"{len(files)} files, best of {args.repeats} rounds, process_file with and without the bind pose\n")
    print("| file | MB | frames | defining: with bind s | without s | bind share | later file: bind share |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for path in files:
        w, wo = times[("with", "defining")][path.name], times[("without", "defining")][path.name]
        jw, jwo = times[("with", "joining")][path.name], times[("without", "joining")][path.name]
        frames = sum(1 for line in path.read_text().splitlines() if line[:1].isdigit() or line[:1] == "-")
        print(f"| {path.name} | {path.stat().st_size / 1e6:.2f} | {frames} | {w:.4f} | {wo:.4f} | "
              f"{(w - wo) / w:.1%} | {(jw - jwo) / jw:.1%} |")
    total = {key: sum(v.values()) for key, v in times.items()}
    print(f"| all | | | {total[('with', 'defining')]:.4f} | {total[('without', 'defining')]:.4f} | "
          f"{(total[('with', 'defining')] - total[('without', 'defining')]) / total[('with', 'defining')]:.1%} | "
          f"{(total[('with', 'joining')] - total[('without', 'joining')]) / total[('with', 'joining')]:.1%} |")


if __name__ == "__main__":
    main()
