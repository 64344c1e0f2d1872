"""The evaluation report's files: Table 1 layout, Markdown (report.md), the bar chart (table.png),
the JSON value conversions of metrics.json, and atomic writes of them.

palum.evaluate.run aggregates the scores and calls these; nothing here imports palum.evaluate.run.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.splits import KINDS, SCENARIOS
from pipeline.store.atomic import atomic_path, atomic_write_text

from palum.evaluate.confidence import AHEAD, BEHIND

__all__ = ["COLUMNS", "PAPER_TABLE1", "nan_to_none", "table_json", "count_json", "format_value", "plot_table",
           "write_parquet", "write_text", "report_markdown", "confidence_rows", "confidence_text",
           "confidence_summary"]

COLUMNS = tuple(SCENARIOS) + ("mean",)

# Paper Table 1, PALUM row (for reference in the report).
PAPER_TABLE1 = {
    "intra": {"sc+sm": 0.00214, "sc+um": 0.00343, "uc+sm": 0.00341, "uc+um": 0.00188, "mean": 0.00272},
    "cross": {"sc+sm": 0.00225, "sc+um": 0.00755, "uc+sm": 0.00492, "uc+um": 0.00795, "mean": 0.00567},
}


def nan_to_none(value):
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, (np.floating,)):
        return None if np.isnan(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def table_json(table: pd.DataFrame) -> dict:
    return {m: {k: {c: nan_to_none(float(table.loc[m, (k, c)])) for c in COLUMNS} for k in KINDS}
            for m in table.index}


def count_json(table: pd.DataFrame) -> dict:
    return {m: {k: {c: int(table.loc[m, (k, c)]) for c in COLUMNS} for k in KINDS} for m in table.index}


def format_value(value, digits: int = 5) -> str:
    """'–' for NaN/None; fixed ``digits`` decimals like the paper; scientific for tiny non-zero values."""
    if value is None or (isinstance(value, (float, np.floating)) and np.isnan(value)):
        return "–"
    value = float(value)
    if value != 0 and abs(value) < 0.5 * 10 ** -digits:
        return f"{value:.2e}"
    return f"{value:.{digits}f}"


def _markdown_table(table: pd.DataFrame, counts: pd.DataFrame | None, paper: bool, digits: int = 5,
                    extra_rows: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None) -> str:
    head = "| method | " + " | ".join(f"{k} {c}" for k in KINDS for c in COLUMNS) + " |"
    sep = "|---|" + "---:|" * (len(KINDS) * len(COLUMNS))
    lines = [head, sep]
    for m in table.index:
        cells = []
        for k in KINDS:
            for c in COLUMNS:
                text = format_value(table.loc[m, (k, c)], digits)
                if counts is not None and c == "mean":
                    n = int(counts.loc[m, (k, c)])
                    if 0 < n < len(SCENARIOS):
                        text += f" ({n}/{len(SCENARIOS)})"
                cells.append(text)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    for name, values in (extra_rows or {}).items():
        lines.append(f"| {name} | " + " | ".join(format_value(values[k][c], digits) for k in KINDS for c in COLUMNS)
                     + " |")
    if paper:
        lines.append("| PALUM (paper, Table 1) | "
                     + " | ".join(f"{PAPER_TABLE1[k][c]:.5f}" for k in KINDS for c in COLUMNS) + " |")
    return "\n".join(lines)


def _count_markdown(pairs: pd.DataFrame, clips: pd.DataFrame) -> str:
    head = "| method | " + " | ".join(f"{k} {s}" for k in KINDS for s in SCENARIOS) + " |"
    sep = "|---|" + "---:|" * (len(KINDS) * len(SCENARIOS))
    lines = [head, sep]
    for m in pairs.index:
        lines.append(f"| {m} | " + " | ".join(f"{int(pairs.loc[m, (k, s)])} / {int(clips.loc[m, (k, s)])}"
                                              for k in KINDS for s in SCENARIOS) + " |")
    return "\n".join(lines)


def _with_error(value, se, pairs) -> str:
    if not pairs:
        return "–"
    text = format_value(value)
    if se is not None:
        text += f" ± {format_value(se)}"
    return f"{text} (n={pairs})"


def confidence_rows(metrics: Mapping) -> list[list[str]]:
    """Header and one row per table column (kind, scenario | mean): each method's value ± its
    standard error (n = pairs), and copy - palum ± its standard error with the verdict, from the
    metrics.json dict (palum.evaluate.confidence). Empty without the standard errors."""
    if "standard_error" not in metrics:
        return []
    methods = list(metrics["methods"])
    diff = metrics.get("difference")
    rows = [["cell", *methods] + (["copy − palum", "verdict"] if diff else [])]
    for k in KINDS:
        for c in COLUMNS:
            row = [f"{k} {c}"] + [_with_error(metrics["table"][m][k][c], metrics["standard_error"][m][k][c],
                                              metrics["scored_pairs"][m][k][c]) for m in methods]
            if diff:
                row += [_with_error(diff["value"][k][c], diff["standard_error"][k][c], diff["pairs"][k][c]),
                        diff["verdict"][k][c] or "–"]
            rows.append(row)
    return rows


def confidence_text(metrics: Mapping) -> str:
    """:func:`confidence_rows` as aligned text, then :func:`confidence_summary` (the CLI's second table)."""
    rows = confidence_rows(metrics)
    if not rows:
        return ""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    left = {0, len(widths) - 1} if rows[0][-1] == "verdict" else {0}
    lines = ["  ".join(r[i].ljust(widths[i]) if i in left else r[i].rjust(widths[i]) for i in range(len(r))).rstrip()
             for r in rows]
    summary = confidence_summary(metrics)
    return "\n".join(lines + ([summary] if summary else []))


def confidence_summary(metrics: Mapping) -> str | None:
    """One sentence: in how many non-empty cells palum is ahead of copy, behind, or within the noise."""
    diff = metrics.get("difference")
    if not diff:
        return None
    verdicts = [diff["verdict"][k][c] for k in KINDS for c in COLUMNS if diff["verdict"][k][c]]
    counts = {v: verdicts.count(v) for v in dict.fromkeys(verdicts)}
    z = metrics.get("confidence", {}).get("noise_z", 2)
    text = (f"copy − palum over {len(verdicts)} cells: "
            + ", ".join(f"{v} in {n}" for v, n in counts.items())
            + f" (within the noise: |copy − palum| < {z:g} standard errors)")
    unsure = len(verdicts) - counts.get(AHEAD, 0) - counts.get(BEHIND, 0)
    if unsure and metrics.get("inputs", {}).get("limit_pairs") is not None:
        text += (f"; {unsure} cells cannot tell palum from copy at --limit-pairs "
                 f"{metrics['inputs']['limit_pairs']}: their order is noise (a larger --limit-pairs or the full "
                 "run settles it)")
    return text + "."


def plot_table(table: pd.DataFrame, path: str | os.PathLike, title: str = "Retargeting error (Table 1 layout)",
               paper: bool = True) -> Path:
    """Grouped bar chart of an :func:`error_table` (plus the paper's PALUM row); empty cells get no bar
    and a '–' mark."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    labels = [f"{k}\n{c}" for k in KINDS for c in COLUMNS]
    rows = [(m, [table.loc[m, (k, c)] for k in KINDS for c in COLUMNS]) for m in table.index]
    if paper:
        rows.append(("PALUM (paper)", [PAPER_TABLE1[k][c] for k in KINDS for c in COLUMNS]))
    x = np.arange(len(labels))
    width = 0.8 / max(len(rows), 1)
    fig, ax = plt.subplots(figsize=(11, 4.2), dpi=100)
    fixed = {"palum": "#1f77b4", "copy": "#ff7f0e", "PALUM (paper)": "#b0b0b0"}
    spare = iter(["#2ca02c", "#d62728", "#9467bd", "#8c564b"] * 4)
    colours = [fixed.get(name) or next(spare) for name, _ in rows]
    for i, (name, values) in enumerate(rows):
        vals = np.array(values, dtype=float)
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos[~np.isnan(vals)], vals[~np.isnan(vals)], width, label=name, color=colours[i],
               hatch="//" if name.endswith("(paper)") else None, edgecolor="white", linewidth=0.5)
        for p in pos[np.isnan(vals)]:
            ax.text(p, 0, "–", ha="center", va="bottom", fontsize=9, color=colours[i])
    ax.axvline(len(COLUMNS) - 0.5, color="#bbbbbb", linewidth=1)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel("mean squared error / height²")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_parquet(frame: pd.DataFrame, path: Path, string_lists: tuple[str, ...] = ()) -> None:
    """``frame`` (index dropped) as Parquet at ``path``, atomically; the columns ``string_lists``
    (lists of strings) typed list<string> even where every list is empty."""
    table = pa.Table.from_pandas(frame.reset_index(drop=True), preserve_index=False)
    for name in string_lists:
        if name in table.column_names:
            i = table.column_names.index(name)
            table = table.set_column(i, pa.field(name, pa.list_(pa.string())),
                                     table.column(i).cast(pa.list_(pa.string())))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def write_text(path: Path, text: str) -> None:
    """UTF-8 ``text`` at ``path``, atomically."""
    atomic_write_text(path, text)


def report_markdown(metrics, tables, pair_counts, clip_counts, worst, scores, excluded, render_files, options,
                    notes, sections=()) -> str:
    """report.md from the metrics.json dict, the value tables (error_table per value), the count
    tables, the worst clips, the per-pair scores, the excluded pairs and the render files;
    ``sections``: further lines after the worst clips (the quality signals' section)."""
    inputs = metrics["inputs"]
    lines = ["# Retargeting evaluation", ""]
    for key in ("dataset", "splits", "checkpoint", "checkpoint_id", "limit_pairs", "pair_sampling", "palum_foot_lock",
                "palum_t_pose",
                "palum_role_names"):
        if inputs.get(key) is not None:
            lines.append(f"- {key.replace('_', ' ')}: `{inputs[key]}`")
    lines.append(f"- methods: {', '.join(metrics['methods'])} (copy = copy-rotation baseline)")
    lines += ["", "## Error (Table 1 layout)", "",
              "Mean over frames, joints and xyz of the squared difference between retargeted and "
              "ground-truth global joint positions, each divided by the target's height; averaged per clip, "
              "then per character pair (source, target), then over the character pairs of the cell. "
              "`mean` = mean of the scenario cells (a suffix (n/4) marks a mean over fewer non-empty cells). "
              "– = no pairs.", "",
              _markdown_table(tables["error"], pair_counts, paper=True), "",
              "Character pairs / clips each cell averages:", "",
              _count_markdown(pair_counts, clip_counts), ""]
    confidence = confidence_rows(metrics)
    if confidence:
        lines += ["### Confidence", "",
                  "Each cell's value ± its standard error (n = pairs scored), the pairs taken as independent "
                  "draws (pairs sharing a clip or a character are not, so read it as the size of the noise). "
                  "copy − palum is paired: the same pairs, both methods.", "",
                  "| " + " | ".join(confidence[0]) + " |",
                  "|---|" + "---:|" * (len(confidence[0]) - 1 - (confidence[0][-1] == "verdict"))
                  + ("---|" if confidence[0][-1] == "verdict" else "")]
        lines += ["| " + " | ".join(r) + " |" for r in confidence[1:]]
        summary = confidence_summary(metrics)
        lines += ["", summary, ""] if summary else [""]
    exc_by = metrics["excluded_pairs_by_scenario"]
    lines.append(f"Excluded pairs (from the split manifest: frame counts differ, or a character and its own "
                 f"split variant): {metrics['excluded_pairs']} ({', '.join(f'{s}: {n}' for s, n in exc_by.items())}).")
    for m in metrics["methods"]:
        lines.append(f"- {m}: {metrics['evaluated_pairs'][m]} pairs scored, {metrics['failed_pairs'][m]} failed "
                     "or missing (left out of the means; reasons in pairs.parquet)")
    failed = scores[scores["status"] != "ok"]
    if len(failed):
        lines += ["", "First failures:", ""]
        for r in failed.head(5).itertuples(index=False):
            lines.append(f"- {r.method}: {r.source_character} -> {r.target_character} `{r.clip}`: {r.reason}")
    lines += ["", "![error table](table.png)", "",
              "## What the error hides", "",
              "### End-effector error", "",
              "Same formula on the end effectors only (leaf joints of the leg, arm and head groups: "
              "toes/feet, hands, head end).", "",
              _markdown_table(tables["end_effector_error"], pair_counts, paper=False), "",
              "### Foot sliding (target heights per second)", "",
              f"Contact: in the ground truth the foot joint is within {options.contact_height:g} x height of its "
              f"lowest height in the clip and moves slower than {options.contact_speed:g} heights/s. Sliding: mean "
              "horizontal speed of the predicted foot on those frames. The `ground truth` row is the ground truth's "
              "own sliding on the same frames (what a perfect prediction scores).", "",
              _markdown_table(tables["foot_sliding"], pair_counts, paper=False, digits=4,
                              extra_rows={"ground truth": table_json(tables["gt_foot_sliding"])[m]
                                          for m in tables["gt_foot_sliding"].index[:1]}), "",
              "### Worst clips (top 10 by error)", ""]
    if len(worst):
        verdicts = "verdict" in worst.columns
        lines += ["| # | method | scenario | kind | source | target | clip | error | end-effector | foot sliding |"
                  + (" verdict |" if verdicts else ""),
                  "|---:|---|---|---|---|---|---|---:|---:|---:|" + ("---|" if verdicts else "")]
        for i, r in enumerate(worst.itertuples(index=False), 1):
            lines.append(f"| {i} | {r.method} | {r.scenario} | {r.kind} | {r.source_character} | "
                         f"{r.target_character} | {r.clip} | {format_value(r.error)} | "
                         f"{format_value(r.end_effector_error)} | {format_value(r.foot_sliding, 4)} |"
                         + (f" {r.verdict} |" if verdicts else ""))
    else:
        lines.append("No scored clips.")
    lines += ["", *sections] if sections else []
    if render_files:
        lines += ["", "## Renders", ""]
        for _, path, meta in render_files:
            lines.append(f"- {meta['label']}: {meta['source_character']} -> {meta['target_character']} "
                         f"`{meta['clip']}` (error {format_value(meta['error'])}): [{path.name}]({path.name})")
            lines.append(f"  ![{meta['label']}]({path.name})")
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"
