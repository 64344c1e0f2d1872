"""A training run's loss log: OUT/losses.csv (one row per logged step: the loss terms, the lr,
samples/s and the validation scores) and its plot, OUT/losses.png. :mod:`palum.train.loop` writes
them; the names stay importable from there."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path

import numpy as np

LOSS_TERMS = ("total", "rec", "cyc", "root", "pos", "rot", "vel", "contact")
VALIDATION_COLUMNS = ("val_intra", "val_cross", "val_mean")
CSV_HEADER = "step," + ",".join(LOSS_TERMS) + ",lr,samples_per_s," + ",".join(VALIDATION_COLUMNS) + "\n"


def log_row(csv_path: Path, step: int, losses: Mapping[str, float], lr: float, rate: float | None,
            scores: Mapping[str, float]) -> None:
    """Appends one losses.csv row (CSV_HEADER's columns); missing terms and scores stay empty."""
    terms = ",".join(f"{losses[k]:.6g}" if k in losses else "" for k in LOSS_TERMS)
    validation = ",".join(f"{scores[k]:.6g}" if k in scores else "" for k in VALIDATION_COLUMNS)
    with open(csv_path, "a") as handle:
        handle.write(f"{step},{terms},{lr:.3g},{'' if rate is None else f'{rate:.1f}'},{validation}\n")


def truncate_losses(csv_path: Path, step: int) -> None:
    """Keep the header and the rows up to ``step``: rows a stopped run logged after its last
    checkpoint are logged again by the resumed run."""
    lines = csv_path.read_text().splitlines(keepends=True)
    def wanted(line: str) -> bool:
        first = line.split(",", 1)[0].strip()
        return first.isdigit() and int(first) <= step

    kept = lines[:1] + [line for line in lines[1:] if wanted(line)]
    if kept != lines:
        csv_path.write_text("".join(kept))


def best_validation(csv_path: Path) -> float:
    """The lowest val_mean a (resumed) run has logged so far, inf when none."""
    if not csv_path.exists():
        return float("inf")
    values = [float(r["val_mean"]) for r in csv.DictReader(open(csv_path)) if r.get("val_mean")]
    values = [v for v in values if np.isfinite(v)]
    return min(values) if values else float("inf")


def plot_losses(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return

    def series(key):
        points = [(int(r["step"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
        return [p for p in points if np.isfinite(p[1]) and p[1] > 0]

    has_validation = any(series(k) for k in VALIDATION_COLUMNS)
    fig, axes = plt.subplots(1, 2 if has_validation else 1, figsize=(12 if has_validation else 7, 4), squeeze=False)
    ax = axes[0][0]
    for key in LOSS_TERMS:
        points = series(key)
        if points:
            ax.plot(*zip(*points), label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title("PALUM training losses")
    ax.legend()
    if has_validation:
        ax = axes[0][1]
        for key in VALIDATION_COLUMNS:
            points = series(key)
            if points:
                ax.plot(*zip(*points), marker="o", markersize=3, label=key)
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_ylabel("evaluation error (SAN height units, squared)")
        ax.set_title("validation pairs (held-out seen motions, training characters)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
