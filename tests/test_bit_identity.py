"""A fixed small retarget, byte for byte (issue 19: a restructure that moves code changes no number).

Two procedural characters (pipeline.rig.synthetic, 2 clips of 40 frames each, the SAN split), ingested
with the mixamo policy, retargeted with copy and with the shipped checkpoint (one torch thread) onto
both target characters: the sha256 of every result array (root path, local rotations, positions, as
float32, rows in (source, clip, target) order) is the one recorded here. The digests were recorded
with the tree before the stage folders (commit a2c385e) and are unchanged by them. A change that
moves a number on purpose records new digests and says why in its commit. Recorded since: copy's
root path scaled by the rigs' heights above their floor (issue 21 item 11), a new copy digest.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from palum.retarget.library import retarget_library
from pipeline.bvh.write import write_bvh
from pipeline.names import embed_dataset_names
from pipeline.rig.policy import load_policy
from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion
from pipeline.store.ingest import ingest
from pipeline.store.results import read_results

CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "palum-small" / "checkpoint.pt"
DIGESTS = {"copy": "adfd5b0c72c757a6263c1da2f1defd2fc7fa42a8ce7e5a83110a833e6d74faea",
           "palum": "cae5f6b6889fd2a641380a6f1c6d92c4183652e9477bc09c7681181eff461466"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, single_thread):
    root = tmp_path_factory.mktemp("bit-identity")
    for name, params in {"Robo": dict(), "Stretch": dict(scale=1.15, limb_scale=1.25)}.items():
        skeleton = humanoid_skeleton(**params)
        for k, clip in enumerate(("Walk", "Turn")):
            (root / "lib" / name).mkdir(parents=True, exist_ok=True)
            write_bvh(root / "lib" / name / f"{clip}.bvh", skeleton,
                      procedural_motion(skeleton, frames=40, seed=k, turn=20.0 * k))
    ingest([root / "lib"], root / "ds", load_policy("mixamo"), split="san")
    embed_dataset_names(root / "ds", "builtin")
    return root


@pytest.mark.parametrize("method", ["copy", "palum"])
def test_a_fixed_retarget_gives_the_recorded_bytes(dataset, method):
    if method == "palum" and not CHECKPOINT.exists():
        pytest.skip(f"{CHECKPOINT} is not there")
    options = dict(method=method, checkpoint=str(CHECKPOINT)) if method == "palum" else dict(method="copy")
    retarget_library(dataset / "ds", ["Stretch", "Stretch_m"], dataset / method, characters=["Robo", "Robo_m"],
                     **options)
    rows = sorted(read_results(dataset / method), key=lambda r: (r["source_character"], r["clip"], r["target"]))
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    digest = hashlib.sha256()
    for row in rows:
        for column in ("root_position", "rotation_6d", "positions"):
            digest.update(np.ascontiguousarray(np.asarray(row[column], dtype=np.float32)).tobytes())
    assert digest.hexdigest() == DIGESTS[method], digest.hexdigest()
