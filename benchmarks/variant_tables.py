"""The per-variant tables of reports/variants/README.md, from `palum-batch evaluate` folders.

Each variant's evaluation (``--splits OUT/<variant>.json --dataset OUT/dataset`` of
`palum-batch variants`) is shown beside the evaluation of the same pairs on the unmodified
test characters (``OUT/unmodified.json``), with the ratio to it, for palum and copy; the
cells are the uc+sm and uc+um cells (the pairs onto test characters), the mean over those two.

    python benchmarks/variant_tables.py runs/variants-eval --variants apose ue5 ue5-apose rigify-apose
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

CELLS = [("intra", "uc+sm"), ("intra", "uc+um"), ("intra", "mean"), ("cross", "uc+sm"), ("cross", "uc+um"),
         ("cross", "mean")]


def _metrics(folder: Path) -> dict:
    path = folder / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"{path}: not found (run `palum-batch evaluate --out {folder}` first)")
    return json.loads(path.read_text(encoding="utf-8"))


def _row(label: str, values: list[float | None]) -> str:
    return "| " + label + " | " + " | ".join("–" if v is None else f"{v:.5f}" for v in values) + " |"


def variant_table(name: str, variant: dict, base: dict, metric: str = "table") -> str:
    """A markdown table: per method, the variant's row, the unmodified row and the ratio."""
    header = ("| method | " + " | ".join(f"{k} {c}{' (2/4)' if c == 'mean' else ''}" for k, c in CELLS) + " |\n"
              + "|---|" + "---:|" * len(CELLS))
    lines = [header]
    for method in variant["methods"]:
        got = [variant[metric][method][k][c] for k, c in CELLS]
        ref = [base[metric][method][k][c] for k, c in CELLS]
        lines.append(_row(f"{method}, {name}", got))
        lines.append(_row(f"{method}, unmodified", ref))
        lines.append("| " + f"{method}: ratio | " + " | ".join(
            "–" if g is None or r in (None, 0) else f"{g / r:.2f}x" for g, r in zip(got, ref)) + " |")
    return "\n".join(lines)


def by_target(folder: Path, names: list[str], metric: str = "error") -> str:
    """A markdown table: per method and test character, the mean over its character pairs (both
    uc cells, intra and cross) of ``metric``, unmodified and on each variant (targets
    ``<Character>@<variant>`` matched back to ``<Character>``)."""
    import pandas as pd

    frames = []
    for name in ["unmodified", *names]:
        table = pd.read_parquet(folder / name / "character_pairs.parquet")
        table["variant"] = name
        table["character"] = table["target_character"].str.replace(f"@{name}$", "", regex=True)
        frames.append(table)
    table = pd.concat(frames).groupby(["method", "character", "variant"])[metric].mean().unstack()
    columns = ["unmodified", *names]
    lines = ["| method | target | " + " | ".join(columns) + " |", "|---|---|" + "---:|" * len(columns)]
    for (method, character), row in table[columns].iterrows():
        lines.append(f"| {method} | {character} | " + " | ".join(f"{row[c]:.5f}" for c in columns) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="holds one evaluate --out folder per variant, and unmodified/")
    parser.add_argument("--variants", nargs="+", required=True)
    parser.add_argument("--metric", default="table", choices=["table", "end_effector_error", "foot_sliding"])
    args = parser.parse_args()
    base = _metrics(args.folder / "unmodified")
    for name in args.variants:
        variant = _metrics(args.folder / name)
        counts = ", ".join(f"{m} {variant['evaluated_pairs'][m]} scored, {variant['failed_pairs'][m]} failed or "
                           "missing" for m in variant["methods"])
        print(f"### {name}\n\npairs: {counts}\n")
        print(variant_table(name, variant, base, args.metric))
        print()
    if args.metric == "table":
        print("### Per test character (mean over its character pairs, both uc cells)\n")
        print(by_target(args.folder, args.variants))


if __name__ == "__main__":
    main()
