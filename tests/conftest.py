"""Shared fixtures: where the real data lives (../shared/data or $PALUM_SHARED_DATA)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("PALUM_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = shared_data_dir()
    if not (root / "mixamo" / "std_bvhs").is_dir():
        pytest.skip(f"real data not found at {root} (set PALUM_SHARED_DATA to the folder holding mixamo/ and cmu/)")
    return root
