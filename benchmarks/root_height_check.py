"""Which root height should the copy baseline scale the root path by (issue 21 item 11)?

On the split manifest's validation pairs (held-out seen motions of the training characters: never
a test cell), the copy baseline is run with the root translation scaled by each definition of
the rigs' root height, and scored with the evaluation's SAN error against the target's own take:

- ``lowest joint``: the rest height of the root above the rig's lowest joint or End Site
  (pipeline.rig.character.rest_root_height; what copy used);
- ``floor``: the rest height of the root above the rig's floor, the BVH origin plane (the root
  offset's up component), where the rest pose stands on that plane (its lowest joint between 0
  and 10% of the root height above it), else the lowest-joint height.

    python benchmarks/root_height_check.py data/mixamo data_manifests/mixamo-splits.json

Prints the mean error per definition (intra, cross, all; averaged per pair as evaluate's cells
are) and the share of pairs each wins.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from palum.evaluate.metrics import clip_error, clip_positions  # noqa: E402
from palum.retarget.baselines import copy_rotation_plan, copy_rotation_retarget  # noqa: E402
from pipeline.rig.character import floor_root_height  # noqa: E402
from pipeline.store.dataset import open_dataset  # noqa: E402


def main() -> None:
    dataset, splits = sys.argv[1], sys.argv[2]
    ds = open_dataset(dataset)
    pairs = json.loads(Path(splits).read_text())["validation"]
    rigs = {}

    def rig(name):
        if name not in rigs:
            rigs[name] = ds.character(name).canonical()[0]
        return rigs[name]

    errors = {"lowest joint": [], "floor": []}
    kinds = []
    for pair in pairs:
        a, b, clip = rig(pair["source_character"]), rig(pair["target_character"]), pair["source_clip"]
        source, truth = ds.load_clip(a.name, clip), ds.load_clip(b.name, clip)
        if source.frames != truth.frames:
            continue
        plan = copy_rotation_plan(a.skeleton, b.skeleton)
        for name, (ha, hb) in {"lowest joint": (a.root_height, b.root_height),
                               "floor": (floor_root_height(a.skeleton, a.root_height),
                                         floor_root_height(b.skeleton, b.root_height))}.items():
            root, rot = copy_rotation_retarget(a.skeleton, b.skeleton, source.root_position, source.rotation_6d,
                                               ha, hb, plan=plan)
            pred = clip_positions(b.skeleton, root, rot)
            errors[name].append(clip_error(pred, truth.positions, b.height))
        kinds.append(pair["kind"])
    kinds = np.array(kinds)
    print(f"{len(kinds)} validation pairs of {splits}")
    print("| root height | intra | cross | all | pairs it wins |")
    print("|---|---:|---:|---:|---:|")
    other = {"lowest joint": "floor", "floor": "lowest joint"}
    for name, values in errors.items():
        v = np.array(values)
        wins = float(np.mean(v < np.array(errors[other[name]])))
        print(f"| {name} | {v[kinds == 'intra'].mean():.6f} | {v[kinds == 'cross'].mean():.6f} | {v.mean():.6f} "
              f"| {wins:.0%} |")


if __name__ == "__main__":
    main()
