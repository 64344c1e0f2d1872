"""Dataset glue: read what a split needs from an ingested dataset, and split it."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pandas as pd

from pipeline.splits.base import SplitDatasetError
from pipeline.splits.build import build_split_manifest
from pipeline.splits.spec import load_split_spec


def read_split_inputs(dataset_dir: str | os.PathLike) -> tuple[pd.DataFrame, dict[str, str], str]:
    """Read what a split needs from an ingested dataset: ``(clips, topology, dataset_id)``.

    Only the columns ``character, clip, frames`` of ``DATASET/clips/*.parquet``
    and ``character, topology`` of ``DATASET/skeletons.parquet`` are read.
    ``dataset_id`` is the ``dataset_id`` field of ``DATASET/manifest.json``,
    or the sha256 of that file when it has none.
    """
    import pyarrow as pa

    from pipeline.store.shards import read_table

    root = Path(dataset_dir)
    shown = os.fspath(dataset_dir)
    if not root.is_dir():
        raise SplitDatasetError(f"{shown}: dataset directory not found")
    manifest_path = root / "manifest.json"
    try:
        raw = manifest_path.read_bytes()
    except FileNotFoundError:
        raise SplitDatasetError(f"{manifest_path}: not found (is {shown} an ingested dataset?)") from None
    try:
        info = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SplitDatasetError(f"{manifest_path}: invalid JSON: {exc}") from None
    dataset_id = info.get("dataset_id") if isinstance(info, dict) else None
    if not isinstance(dataset_id, str) or not dataset_id:
        dataset_id = hashlib.sha256(raw).hexdigest()

    clip_files = sorted((root / "clips").glob("*.parquet"))
    if not clip_files:
        raise SplitDatasetError(f"{root / 'clips'}: no *.parquet clip files")
    columns = ["character", "clip", "frames"]
    try:
        table = pa.concat_tables([read_table(f, columns=columns) for f in clip_files])
    except (pa.ArrowInvalid, KeyError, OSError) as exc:
        raise SplitDatasetError(f"{root / 'clips'}: cannot read columns {', '.join(columns)}: {exc}") from None
    clips = table.to_pandas()

    skeletons_path = root / "skeletons.parquet"
    if not skeletons_path.is_file():
        raise SplitDatasetError(f"{skeletons_path}: not found")
    try:
        skel = read_table(skeletons_path, columns=["character", "topology"]).to_pandas()
    except (pa.ArrowInvalid, KeyError, OSError) as exc:
        raise SplitDatasetError(f"{skeletons_path}: cannot read columns character, topology: {exc}") from None
    topology: dict[str, str] = {}
    for character, signature in zip(skel["character"], skel["topology"]):
        if character in topology and topology[character] != signature:
            raise SplitDatasetError(f"{skeletons_path}: character {character} has two topologies")
        topology[character] = signature
    return clips, topology, dataset_id


def split_dataset(dataset_dir: str | os.PathLike, spec_path: str | os.PathLike) -> dict:
    """Load the spec, read the dataset and build its split manifest."""
    spec = load_split_spec(spec_path)
    clips, topology, dataset_id = read_split_inputs(dataset_dir)
    try:
        manifest = build_split_manifest(clips, topology, spec, dataset_id)
    except SplitDatasetError as exc:
        raise SplitDatasetError(f"{os.fspath(dataset_dir)}: {exc}") from None
    # Where the dataset was, as given (so evaluate can find it); not part of any invariant.
    manifest["header"]["dataset_path"] = os.fspath(dataset_dir)
    return manifest
