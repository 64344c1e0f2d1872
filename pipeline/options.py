"""What ``palum-batch --help`` shows of the pipeline, without importing it (pipeline.policy
imports numpy): the built-in joint policies. pipeline.policy re-exports these names."""

from __future__ import annotations

from pathlib import Path

BUILTIN_DIR = Path(__file__).parent / "builtin"


def builtin_policies() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))
