"""Start-up time of the command line: `palum-batch --help` and friends against the interpreter floor.

    python benchmarks/startup.py                      # best of 5, plus the old code (70a52ea) for comparison
    python benchmarks/startup.py --repeats 9 --old none --markdown-out /tmp/startup.md

Each measure is a fresh process (wall time from spawn to exit, output discarded); the rounds
run every measure once in turn (benchmarks.common.run_rounds), so a burst of load from a
neighbour hits all rows alike. ``--old REV`` checks REV out into a temporary `git worktree`
and times the same commands against that code (same interpreter and packages), so the
table shows what the lazy command registration saves; the worktree is removed afterwards.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, cpu_model, git_state, machine_load, run_rounds  # noqa: E402

# What the `palum-batch` console script runs (pip's generated wrapper), for code outside the venv's install.
ENTRY = "import sys; from cli.main import cli; sys.exit(cli())"


@dataclass
class Measure:
    label: str
    argv: list[str]
    cwd: Path
    env: dict | None = None
    times: list[float] = field(default_factory=list)

    def fn(self):
        t0 = time.perf_counter()
        proc = subprocess.run(self.argv, cwd=self.cwd, env=self.env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
        took = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"{self.label}: exit {proc.returncode}\n{proc.stderr}")
        return took


def _example_bvh(folder: Path) -> str:
    """A 300-frame humanoid clip with fingers (the size of a Mixamo clip's MOTION block), written
    by the project's own code, for the row that reads one file."""
    sys.path.insert(0, str(REPO))
    from pipeline.bvh.write import write_bvh
    from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

    skeleton = humanoid_skeleton(fingers=True)
    path = folder / "Walk.bvh"
    write_bvh(path, skeleton, procedural_motion(skeleton, frames=300, fps=30.0))
    return str(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="rounds; the table shows the best and the median")
    parser.add_argument("--old", default="70a52ea", help="commit to compare with (eager imports), or 'none'")
    parser.add_argument("--markdown-out", type=Path, default=None, help="also write the report here")
    args = parser.parse_args()

    python = sys.executable
    script = Path(python).parent / "palum-batch"
    if not script.is_file():
        raise SystemExit(f"{script}: not found (pip install -e . in this interpreter's venv)")
    here = tempfile.mkdtemp(prefix="startup-bench-")  # run outside the repo: no accidental imports from cwd
    clip = _example_bvh(Path(here))
    measures = [
        Measure("python -c pass (interpreter floor)", [python, "-c", "pass"], here),
        Measure("palum-batch --help", [str(script), "--help"], here),
        Measure("palum-batch ingest --help", [str(script), "ingest", "--help"], here),
        Measure("palum-batch train --help", [str(script), "train", "--help"], here),
        Measure("palum-batch rig FILE.bvh (one 300-frame humanoid clip)", [str(script), "rig", clip], here),
        Measure('python -c "import cli.main"', [python, "-c", "import cli.main"], here),
        Measure('python -c "import torch" (reference)', [python, "-c", "import torch"], here),
    ]
    old_tree = None
    if args.old != "none":
        old_tree = Path(tempfile.mkdtemp(prefix="startup-old-")) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old_tree), args.old], cwd=REPO, check=True)
        env = {**os.environ, "PYTHONPATH": str(old_tree)}
        olds = [("--help", ["--help"]), ("ingest --help", ["ingest", "--help"]), ("train --help", ["train", "--help"])]
        if (old_tree / "cli" / "rig.py").is_file():  # the command came later than the default --old
            olds.append(("rig FILE.bvh", ["rig", clip]))
        for label, argv in olds:
            measures.append(Measure(f"old ({args.old}) palum-batch {label}", [python, "-c", ENTRY, *argv], here, env))
        measures.append(Measure(f'old ({args.old}) python -c "import cli.main"', [python, "-c", "import cli.main"],
                                here, env))
    load_before = machine_load()
    started = time.perf_counter()
    try:
        for m in measures:  # one untimed run each: page cache, .pyc files
            m.fn()
        run_rounds(measures, args.repeats)
    finally:
        if old_tree is not None:
            subprocess.run(["git", "worktree", "remove", "--force", str(old_tree)], cwd=REPO, check=False)
            shutil.rmtree(old_tree.parent, ignore_errors=True)
        shutil.rmtree(here, ignore_errors=True)
    wall = time.perf_counter() - started
    load_after = machine_load()

    import importlib.metadata

    floor = min(measures[0].times)
    lines = [
        f"palum-batch start-up benchmark, {datetime.now(timezone.utc).isoformat(timespec='seconds')}",
        f"best of {args.repeats} (each a fresh process); python {platform.python_version()}, "
        f"click {importlib.metadata.version('click')}, torch {importlib.metadata.version('torch')}; "
        f"{cpu_model()} ({platform.machine()}), {os.cpu_count()} CPUs; code {git_state()}",
        "",
        "| measure | best s | median s | best / floor |",
        "|---|---:|---:|---:|",
    ]
    for m in measures:
        best = min(m.times)
        lines.append(f"| {m.label} | {best:.3f} | {statistics.median(m.times):.3f} | {best / floor:.1f}x |")
    lines += ["", f"benchmark wall time {wall:.0f}s; machine load before: {load_before}; after: {load_after}"]
    text = "\n".join(lines)
    print(text)
    if args.markdown_out:
        args.markdown_out.write_text(text + "\n")


if __name__ == "__main__":
    main()
