"""What ``palum-batch --help`` shows of the pipeline, without importing it (pipeline.rig.policy
imports numpy): the built-in joint policies (TOML files, and ``auto``, pipeline.rig.roles)."""

from __future__ import annotations

from pathlib import Path

BUILTIN_DIR = Path(__file__).parent / "builtin"


#: Built-in policies that are code, not TOML: ``auto`` keeps joints by role (pipeline.rig.roles).
CODE_POLICIES = ("auto",)


def builtin_policies() -> list[str]:
    return sorted([p.stem for p in BUILTIN_DIR.glob("*.toml")] + list(CODE_POLICIES))
