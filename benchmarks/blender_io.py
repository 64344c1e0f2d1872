"""FBX / GLB conversion speed and exactness (pipeline/scene/read.py, the ``blender`` extra).

Writes each BVH file of a library (default: the procedural example library; ``--library DIR`` for
e.g. unpacked Mixamo characters, ``<Character>/<Clip>.bvh``) as a skinned FBX and a GLB with
Blender (under a temporary folder, never kept), then ingests the BVH, FBX and GLB copies (one
worker, the same options) and reports files/s of each and the largest difference between the
datasets' arrays (global positions as a fraction of the character's height).

    python benchmarks/blender_io.py [--library DIR] [--limit N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_model, machine_load  # noqa: E402
from pipeline.scene.write import write_scene  # noqa: E402
from pipeline.bvh.read import read_bvh  # noqa: E402
from pipeline.store.ingest import ingest  # noqa: E402
from pipeline.rig.policy import load_policy  # noqa: E402
from pipeline.rig.synthetic import write_example_library  # noqa: E402

Y_UP_CM_TO_Z_UP_M = np.array([[0.01, 0, 0, 0], [0, 0, -0.01, 0], [0, 0.01, 0, 0], [0, 0, 0, 1.0]])


def _rows(dataset: Path) -> dict:
    tables = [pq.read_table(p) for p in sorted((dataset / "clips").glob("part-*.parquet"))]
    return {(r["character"], r["clip"]): r for r in pa.concat_tables(tables).to_pylist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", type=Path, default=None)
    parser.add_argument("--limit", type=int, default=0, help="at most N files per character (0: all)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="palum-blender-bench-") as tmp:
        tmp = Path(tmp)
        library = args.library or write_example_library(tmp / "example", frames=120)
        files = []
        for folder in sorted(p for p in Path(library).iterdir() if p.is_dir()):
            found = sorted(folder.glob("*.bvh"))
            files.extend(found[:args.limit] if args.limit else found)
        frames = 0
        started = time.perf_counter()
        for path in files:
            skeleton, motion = read_bvh(path)
            frames += motion.num_frames
            for suffix in (".fbx", ".glb"):
                out = tmp / suffix[1:] / path.parent.name / f"{path.stem}{suffix}"
                write_scene(out, skeleton, [(path.stem, motion)], object_matrix=Y_UP_CM_TO_Z_UP_M, skin=True)
            (tmp / "bvh" / path.parent.name).mkdir(parents=True, exist_ok=True)
            (tmp / "bvh" / path.parent.name / path.name).write_bytes(path.read_bytes())
        write_seconds = time.perf_counter() - started
        print(f"{len(files)} BVH files ({frames} frames) of {library}; CPU {cpu_model()}; {machine_load()}")
        print(f"writing FBX + GLB (skinned): {write_seconds:.1f}s ({2 * len(files) / write_seconds:.2f} files/s)")
        rows = {}
        for kind in ("bvh", "fbx", "glb"):
            t = time.perf_counter()
            summary = ingest([tmp / kind], tmp / f"ds-{kind}", load_policy("mixamo"), workers=1)
            seconds = time.perf_counter() - t
            rows[kind] = _rows(tmp / f"ds-{kind}")
            print(f"ingest {kind}: {summary.clips_written} clips, {summary.rejects_written} rejects, {seconds:.1f}s, "
                  f"{len(files) / seconds:.2f} files/s, {frames / seconds:.0f} frames/s")
        heights = {r["character"]: r["height"] for r in pq.read_table(tmp / "ds-bvh" / "skeletons.parquet").to_pylist()}
        for kind in ("fbx", "glb"):
            worst = {"positions": 0.0, "root_position": 0.0, "rotation_6d": 0.0}
            for key, row in rows["bvh"].items():
                other = rows[kind][key]
                for column in worst:
                    diff = np.abs(np.array(row[column]) - np.array(other[column])).max()
                    scale = 1.0 if column == "rotation_6d" else heights[key[0]]
                    worst[column] = max(worst[column], float(diff / scale))
            print(f"{kind} vs bvh dataset: largest |difference| positions {worst['positions']:.2e} of the height, "
                  f"root path {worst['root_position']:.2e} of the height, rotation 6D {worst['rotation_6d']:.2e}")


if __name__ == "__main__":
    main()
