"""Evaluation on the sc/uc x sm/um splits (SPEC.md, Evaluation; paper Table 1).

Flow (``palum-batch evaluate``)::

    manifest pairs --retarget_library--> OUT/results-<method>/ --score_results--> per-clip scores
        --aggregate--> per character pair --> per (scenario, kind) cell --> Table 1

**The error** (SAN-compatible, so numbers compare with the paper). For one
evaluation pair (source character S, clip c, target character T) with
predicted global joint positions ``P`` (F, J, 3) on T's kept skeleton and the
ground truth ``G`` = T's own export of clip c (dataset clip (T, c), same
joints), and ``h`` = T's SAN height::

    clip_error = mean_{f, j, xyz} ((P[f, j, x] - G[f, j, x]) / h) ** 2

then ``pair_error(S, T) = mean over the clips of (S, T)`` within one cell, and
``cell = mean over the character pairs of the cell`` (a cell is a scenario
x kind: intra/cross). The ``mean`` column is the mean of the four scenario
cells that are not empty (all four on a full split; the report marks a mean
over fewer). An empty cell is NaN, shown as "–", never 0.

What the error table hides, reported beside it with the same averaging order:

- **end-effector error**: the same formula restricted to the end effectors,
  the leaf joints (of the target's kept skeleton) of the left/right leg and
  arm groups and of the head group (toes/feet, hands, head end);
- **foot sliding**: for each foot joint (the leg-group joints named foot,
  ankle, toe or ball; the leaf and its parent when none is so named), a frame
  ``t`` is a *contact* frame when in the ground truth the joint's height is
  within ``contact_height * h`` of its lowest height in the clip AND its speed
  ``|G[t+1] - G[t]| * fps / h`` is below ``contact_speed`` (heights per
  second). Sliding = mean over the contact frames (and foot joints) of the
  *predicted* foot's horizontal speed ``|P[t+1] - P[t]|_xz * fps / h``, in
  target heights per second. The ground truth's own sliding on the same
  frames is reported as the floor a perfect prediction reaches.
- the **worst clips** (top 10 by error);
- each cell's **standard error** and number of pairs, and whether copy - palum is beyond the
  noise (:mod:`palum.evaluate.confidence`), so a small ``--limit-pairs`` run says what it can tell.
- the **quality signals** (pipeline.quality, no ground truth: each row against its source clip),
  verdict and flags per row in pairs.parquet, and how well they rank the rows by the true error
  (:mod:`palum.evaluate.quality`).

Pairs that cannot be scored (the retargeting failed, the row is missing, the
frame or joint counts differ from the ground truth, non-finite positions) are
listed in pairs.parquet with their reason and left out of every mean; the
report counts them next to the manifest's excluded pairs (frame mismatches).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from pipeline.store import results as results_folder
from pipeline.store.dataset import Dataset, DatasetError, open_dataset
from pipeline.splits.pair_sampling import SAMPLE_SEED, sampling_note, stratified_indices
from pipeline.store.results import (
    RESULT_SCHEMA, ResultsError, index_results, load_rows, recorded_method, write_result_rows,
)
from pipeline.rig.character import Rig
from pipeline.splits import KINDS, SCENARIOS, SplitError, SplitManifest, read_manifest

from palum.model.checkpoint import checkpoint_id
from palum.evaluate.confidence import confidence_metrics
from palum.evaluate.options import EvalOptions
from palum.evaluate.metrics import (
    clip_error, end_effector_joints, clip_positions, foot_contacts, foot_joints, foot_sliding,
)
from palum.evaluate.quality import QUALITY_COLUMNS, QUALITY_DTYPES, QualityScorer, quality_defaults, quality_markdown, quality_metrics
from palum.evaluate.report import (
    COLUMNS, PAPER_TABLE1, count_json, format_value, nan_to_none, plot_table, report_markdown, table_json,
    write_parquet, write_text,
)

__all__ = [
    "METHODS", "PAPER_TABLE1", "EvaluationError", "EvalOptions", "EvaluationReport",
    "clip_error", "end_effector_joints", "foot_joints", "foot_contacts", "foot_sliding",
    "clip_positions", "manifest_pairs", "manifest_excluded", "limit_pairs", "resolve_dataset",
    "read_result_rows", "score_results", "aggregate_character_pairs", "aggregate_cells", "error_table",
    "count_table", "worst_clips", "run_retarget", "evaluate", "checkpoint_id", "RESULT_SCHEMA",
    "write_result_rows", "COLUMNS", "format_value", "plot_table", "write_report",
]

METHODS = ("palum", "copy")
PAIR_KEY = ["source_character", "clip", "target_character"]
SCORE_COLUMNS = ["method", "scenario", "kind", "source_character", "clip", "target_character", "status", "reason",
                 "checkpoint_id", "frames", "fps", "error", "end_effector_error", "foot_sliding",
                 "gt_foot_sliding", "contact_frames", *QUALITY_COLUMNS]
VALUES = ("error", "end_effector_error", "foot_sliding", "gt_foot_sliding")


class EvaluationError(ValueError):
    """Bad input to an evaluation (missing file, mismatched dataset, unknown method)."""


# ----------------------------------------------------------------------------
# Manifest pairs


def manifest_pairs(manifest: SplitManifest | Mapping[str, Any]) -> pd.DataFrame:
    """Evaluation pairs: scenario, kind, source_character, clip, target_character (manifest order)."""
    rows = [p._asdict() for p in SplitManifest.of(manifest).pairs()]
    return pd.DataFrame(rows, columns=["scenario", "kind", *PAIR_KEY])


def manifest_excluded(manifest: SplitManifest | Mapping[str, Any]) -> pd.DataFrame:
    """Pairs the manifest leaves out (frame counts differ, a character and its own split
    variant), with scenario, kind and reason."""
    rows = [e._asdict() for e in SplitManifest.of(manifest).excluded()]
    return pd.DataFrame(rows, columns=["scenario", "kind", *PAIR_KEY, "reason"])


def limit_pairs(pairs: pd.DataFrame, limit: int | None, seed: int = SAMPLE_SEED) -> pd.DataFrame:
    """At most ``limit`` pairs, stratified over the (scenario, kind) cells and, within each, over the
    character pairs, characters and clips (:func:`pipeline.splits.pair_sampling.stratified_indices`, seeded,
    deterministic), in manifest order; every pair, unchanged, without a limit."""
    if limit is None or limit >= len(pairs):
        return pairs.reset_index(drop=True)
    chosen = stratified_indices(list(zip(pairs["scenario"], pairs["kind"])), list(pairs["source_character"]),
                                list(pairs["clip"]), list(pairs["target_character"]), limit, seed)
    return pairs.iloc[chosen].reset_index(drop=True)


def resolve_dataset(manifest: SplitManifest | Mapping[str, Any], dataset: str | os.PathLike | None,
                    manifest_path: str | os.PathLike | None = None) -> Path:
    """The dataset to score against: ``dataset`` if given, else the path the manifest records."""
    if dataset is not None:
        return Path(dataset)
    recorded = SplitManifest.of(manifest).recorded_dataset
    if recorded is not None:
        path = Path(recorded)
        if not path.is_absolute() and manifest_path is not None and not path.exists():
            path = Path(manifest_path).parent / path
        return path
    shown = os.fspath(manifest_path) if manifest_path is not None else "the split manifest"
    raise EvaluationError(f"{shown} does not record the dataset it was built from: pass --dataset DATASET")


# ----------------------------------------------------------------------------
# Results on disk (pipeline.store.results owns the folder)


def read_result_rows(results_dir: str | os.PathLike, keys: Iterable[tuple[str, str, str]] | None = None,
                     method: str | None = None, columns: Sequence[str] = ("positions",)) -> dict:
    """pipeline.store.results.read_result_rows, with an unreadable part as an :class:`EvaluationError`."""
    try:
        return results_folder.read_result_rows(results_dir, keys, method, columns)
    except ResultsError as exc:
        raise EvaluationError(str(exc)) from None


def _frames_of(row: dict, arr: np.ndarray, width: int) -> int:
    frames = row.get("frames")
    return int(frames) if frames is not None else arr.size // width


# ----------------------------------------------------------------------------
# Scoring


def score_results(results_dir: str | os.PathLike, dataset: Dataset | str | os.PathLike,
                  manifest: SplitManifest | Mapping[str, Any] | str | os.PathLike, *, pairs: pd.DataFrame | None = None,
                  method: str | None = None, checkpoint: str | None = None,
                  options: EvalOptions = EvalOptions(), quality: QualityScorer | None = None) -> pd.DataFrame:
    """Score a results directory against the dataset's ground truth on the manifest's pairs.

    One row per evaluation pair (``pairs`` or every manifest pair), columns :data:`SCORE_COLUMNS`:
    ``status`` is "ok", "error" (the retargeting failed, or the row cannot be scored: see
    ``reason``) or "missing" (no results row). ``method`` filters the rows (default: the method
    the results record); ``checkpoint`` (an id) ignores rows of another checkpoint. The quality
    columns (palum.evaluate.quality) score each row against its source clip; ``quality``: a scorer
    to share between calls (it caches the scoring rigs), else one of the default thresholds.
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise EvaluationError(f"{results_dir}: results directory not found")
    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    if isinstance(manifest, (SplitManifest, Mapping)):
        manifest = SplitManifest.of(manifest)
    else:
        manifest = read_manifest(manifest)
    if pairs is None:
        pairs = manifest_pairs(manifest)
    method = method or recorded_method(results_dir)
    keys = [tuple(k) for k in pairs[PAIR_KEY].itertuples(index=False, name=None)]
    try:
        chosen, _ = index_results(results_dir, set(keys), method, checkpoint)
    except ResultsError as exc:
        raise EvaluationError(str(exc)) from None
    if method is None:
        found = sorted({e[2] for e in chosen.values() if e[2]})
        method = found[0] if len(found) == 1 else ("+".join(found) or "unknown")

    ok = {k: e for k, e in chosen.items() if e[3] == "ok"}
    rows_data = load_rows(ok, ("positions", "root_position", "rotation_6d"))

    # Ground truth: the target's own clip, loaded once per (target, clip); the source's clip too (quality).
    needed = {(k[2], k[1]) for k in ok} | {(k[0], k[1]) for k in ok}
    gt: dict[tuple[str, str], Any] = {}
    if needed:
        for clip in ds.iter_clips(characters=sorted({t for t, _ in needed}), clips=sorted({c for _, c in needed}),
                                  columns=("positions",)):
            if (clip.character, clip.clip) in needed:
                gt[(clip.character, clip.clip)] = clip
    infos: dict[str, Rig | str] = {}
    quality = quality or QualityScorer(ds.character)

    def info_of(name: str):
        if name not in infos:
            try:
                infos[name] = ds.character(name)
            except DatasetError as exc:
                infos[name] = str(exc)
        return infos[name]

    out = []
    for (scenario, kind, src, clip, tgt) in pairs[["scenario", "kind", *PAIR_KEY]].itertuples(index=False, name=None):
        key = (src, clip, tgt)
        rec = {"method": method, "scenario": scenario, "kind": kind, "source_character": src, "clip": clip,
               "target_character": tgt, "status": "ok", "reason": "", "checkpoint_id": "", "frames": 0,
               "fps": float("nan"), "error": float("nan"), "end_effector_error": float("nan"),
               "foot_sliding": float("nan"), "gt_foot_sliding": float("nan"), "contact_frames": 0,
               **quality_defaults()}
        entry = chosen.get(key)
        if entry is None:
            rec.update(status="missing", reason=f"no results row for {src} -> {tgt} {clip!r} in {results_dir}")
            out.append(rec)
            continue
        rec["checkpoint_id"] = entry[5]
        if entry[2]:
            rec["method"] = entry[2]
        if entry[3] != "ok":
            rec.update(status="error", reason=f"retargeting failed: {entry[4] or entry[3]}")
            out.append(rec)
            continue
        try:
            values, pred = _score_row(rows_data[key], gt.get((tgt, clip)), info_of(tgt), options)
        except _Unscorable as exc:
            rec.update(status="error", reason=str(exc))
        else:
            source = gt.get((src, clip))
            rec.update(values, **quality.row(src, tgt, None if source is None else source.positions, pred,
                                             values["fps"]))
        out.append(rec)
    return pd.DataFrame(out, columns=SCORE_COLUMNS).astype(_INT_SIGNALS)


_INT_SIGNALS = {c: "int32" for c in QUALITY_COLUMNS if QUALITY_DTYPES[c] == "int32"}


class _Unscorable(Exception):
    pass


def _score_row(row: dict, truth, info, options: EvalOptions) -> tuple[dict, np.ndarray]:
    if isinstance(info, str):
        raise _Unscorable(f"target not in the dataset: {info}")
    if truth is None:
        raise _Unscorable(f"the dataset has no ground-truth clip {row['clip']!r} of {row['target']!r}")
    gt = truth.positions
    frames, joints = gt.shape[0], gt.shape[1]
    pred = row.get("positions")
    if pred is None or pred.size == 0:
        root, rot = row.get("root_position"), row.get("rotation_6d")
        if root is None or rot is None or root.size == 0 or rot.size == 0:
            raise _Unscorable("results row has neither positions nor root_position + rotation_6d")
        f = _frames_of(row, root, 3)
        try:
            pred = clip_positions(info.skeleton, root.reshape(f, 3), rot.reshape(f, -1, 6))
        except ValueError as exc:
            raise _Unscorable(f"cannot run FK on the results row: {exc}") from None
    else:
        f = _frames_of(row, pred, 3 * joints)
        j = int(row["joints"]) if row.get("joints") is not None else pred.size // (3 * max(f, 1))
        if f * j * 3 != pred.size:
            raise _Unscorable(f"positions hold {pred.size} values, not frames x joints x 3 = {f} x {j} x 3")
        pred = pred.reshape(f, j, 3)
    if pred.shape[0] != frames:
        raise _Unscorable(f"frame counts differ: result has {pred.shape[0]}, ground truth {frames}")
    if pred.shape[1] != joints:
        raise _Unscorable(f"joint counts differ: result has {pred.shape[1]}, ground truth {joints} "
                          f"(the target's kept skeleton)")
    if not np.all(np.isfinite(pred)):
        raise _Unscorable("non-finite positions in the result")
    height = float(info.height)
    fps = float(truth.fps)
    skel = info.skeleton
    ee = end_effector_joints(skel.parents, info.groups)
    feet = foot_joints(skel.names, skel.parents, info.groups)
    slide, gt_slide, contacts = foot_sliding(pred, gt, feet, fps, height, options)
    return {"frames": frames, "fps": fps, "error": clip_error(pred, gt, height),
            "end_effector_error": clip_error(pred, gt, height, ee),
            "foot_sliding": slide, "gt_foot_sliding": gt_slide, "contact_frames": contacts}, pred


# ----------------------------------------------------------------------------
# Averaging: per clip -> per character pair -> per cell


def aggregate_character_pairs(scores: pd.DataFrame) -> pd.DataFrame:
    """Mean of each value over the clips of a (method, scenario, kind, source, target) group (ok rows only;
    NaN values, e.g. sliding of clips without contact, are skipped)."""
    keys = ["method", "scenario", "kind", "source_character", "target_character"]
    values = [v for v in VALUES if v in scores.columns]
    ok = scores[scores["status"] == "ok"] if "status" in scores.columns else scores
    if ok.empty:
        return pd.DataFrame(columns=keys + ["clips"] + values)
    grouped = ok.groupby(keys, sort=True, dropna=False)
    out = grouped[values].mean()
    out.insert(0, "clips", grouped.size())
    return out.reset_index()


def aggregate_cells(character_pairs: pd.DataFrame) -> pd.DataFrame:
    """Mean over the character pairs of each (method, scenario, kind) cell, with how many
    character pairs and clips it averages."""
    keys = ["method", "scenario", "kind"]
    values = [v for v in VALUES if v in character_pairs.columns]
    if character_pairs.empty:
        return pd.DataFrame(columns=keys + ["character_pairs", "clips"] + values)
    grouped = character_pairs.groupby(keys, sort=True)
    out = grouped[values].mean()
    out.insert(0, "clips", grouped["clips"].sum())
    out.insert(0, "character_pairs", grouped.size())
    return out.reset_index()


def _methods_in(frame: pd.DataFrame, methods: Sequence[str] | None) -> list[str]:
    if methods is not None:
        return list(methods)
    found = list(dict.fromkeys(frame["method"])) if "method" in frame.columns else []
    return sorted(found, key=lambda m: (METHODS.index(m) if m in METHODS else len(METHODS), m))


def error_table(cells: pd.DataFrame, value: str = "error", methods: Sequence[str] | None = None) -> pd.DataFrame:
    """Table 1 layout: index = method, columns = (kind, scenario | "mean"), NaN for empty cells.

    ``mean`` is the mean of the non-empty scenario cells of the kind (NaN when all are empty)."""
    methods = _methods_in(cells, methods)
    columns = pd.MultiIndex.from_tuples([(k, c) for k in KINDS for c in COLUMNS], names=["kind", "scenario"])
    table = pd.DataFrame(np.nan, index=pd.Index(methods, name="method"), columns=columns, dtype=float)
    for rec in cells.itertuples(index=False):
        if rec.method in table.index and rec.kind in KINDS:
            table.loc[rec.method, (rec.kind, rec.scenario)] = getattr(rec, value, np.nan)
    for k in KINDS:
        values = table.loc[:, [(k, s) for s in SCENARIOS]]
        table[(k, "mean")] = values.mean(axis=1, skipna=True)
    return table


def count_table(cells: pd.DataFrame, what: str = "character_pairs",
                methods: Sequence[str] | None = None) -> pd.DataFrame:
    """How many character pairs (or clips) each cell of :func:`error_table` averages (0 = empty);
    the mean column counts the non-empty scenario cells."""
    methods = _methods_in(cells, methods)
    columns = pd.MultiIndex.from_tuples([(k, c) for k in KINDS for c in COLUMNS], names=["kind", "scenario"])
    table = pd.DataFrame(0, index=pd.Index(methods, name="method"), columns=columns, dtype=int)
    for rec in cells.itertuples(index=False):
        if rec.method in table.index and rec.kind in KINDS:
            table.loc[rec.method, (rec.kind, rec.scenario)] = int(getattr(rec, what))
    for k in KINDS:
        table[(k, "mean")] = (table.loc[:, [(k, s) for s in SCENARIOS]] > 0).sum(axis=1)
    return table


def worst_clips(scores: pd.DataFrame, n: int = 10, best: bool = False) -> pd.DataFrame:
    ok = scores[scores["status"] == "ok"]
    cols = ["method", "scenario", "kind", "source_character", "target_character", "clip", "error",
            "end_effector_error", "foot_sliding", *(["verdict"] if "verdict" in scores.columns else [])]
    ordered = ok.sort_values(["error", "method", "target_character", "clip", "source_character"],
                             ascending=[best, True, True, True, True], kind="stable")
    return ordered[cols].head(n).reset_index(drop=True)


# ----------------------------------------------------------------------------
# Running the retargeting


def run_retarget(method: str, dataset: Path, out: Path, pairs: pd.DataFrame, *, checkpoint: str | None,
                 workers: int = 1, **kwargs) -> Any:
    """Retarget ``pairs`` with ``palum.retarget.library.retarget_library`` into ``out`` (resumable)."""
    try:
        from palum.retarget.library import retarget_library
    except ImportError as exc:
        raise EvaluationError(
            f"cannot run the retargeting step: palum.retarget.library.retarget_library is not available ({exc}). "
            "Score an existing results directory with palum.evaluate.run.score_results instead.") from None
    try:
        from palum.retarget.plan import RetargetError
    except ImportError:  # pragma: no cover - older retarget modules
        RetargetError = RuntimeError  # noqa: N806
    pair_list = [tuple(p) for p in pairs[PAIR_KEY].itertuples(index=False, name=None)]
    targets = sorted({p[2] for p in pair_list})
    try:
        return retarget_library(os.fspath(dataset), targets, os.fspath(out), checkpoint=checkpoint, method=method,
                                pairs=pair_list, workers=workers, **kwargs)
    except RetargetError as exc:
        raise EvaluationError(
            f"retargeting with {method} into {out} failed: {exc} (an evaluate --out resumes only the same run: "
            "same checkpoint, splits, --limit-pairs and --foot-lock; use a new --out otherwise)") from None


# ----------------------------------------------------------------------------
# The whole evaluation


@dataclass
class EvaluationReport:
    out: Path
    scores: pd.DataFrame            # one row per (method, pair)
    character_pairs: pd.DataFrame
    cells: pd.DataFrame
    table: pd.DataFrame             # error_table(cells)
    metrics: dict
    files: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def evaluate(splits: str | os.PathLike, out: str | os.PathLike, *, dataset: str | os.PathLike | None = None,
             checkpoint: str | os.PathLike | None = None, method: str = "both", workers: int = 1,
             limit: int | None = None, seed: int = SAMPLE_SEED, renders: int = 2, render_frames: int | None = 120,
             options: EvalOptions = EvalOptions(), retarget: Callable[..., Any] | None = None,
             retarget_kwargs: Mapping[str, Any] | None = None,
             progress: Callable[[str], None] | None = None) -> EvaluationReport:
    """Retarget the manifest's pairs (model and/or copy baseline), score them and write the report.

    Writes OUT/results-<method>/ (resumable), OUT/pairs.parquet, OUT/character_pairs.parquet,
    OUT/metrics.json, OUT/report.md, OUT/table.png and ``renders`` GIFs (worst and best clips).
    ``limit`` pairs (:func:`limit_pairs`, ``seed``) make a smoke run; the report gives each cell's
    standard error (palum.evaluate.confidence). ``retarget`` replaces :func:`run_retarget` (same signature),
    e.g. in tests.
    """
    say = progress or (lambda _msg: None)
    methods = {"both": ["palum", "copy"], "palum": ["palum"], "copy": ["copy"]}.get(method)
    if methods is None:
        raise EvaluationError(f"--method must be palum, copy or both, got {method!r}")
    splits = Path(splits)
    if not splits.is_file():
        raise EvaluationError(f"{splits}: split manifest not found")
    try:
        manifest = read_manifest(splits)
    except SplitError as exc:
        raise EvaluationError(str(exc)) from None
    ckpt_id = None
    if "palum" in methods:
        if checkpoint is None:
            raise EvaluationError("--checkpoint is required for --method palum/both "
                                  "(use --method copy to evaluate only the copy-rotation baseline)")
        if not Path(checkpoint).is_file():
            raise EvaluationError(f"{checkpoint}: checkpoint not found")
        ckpt_id = checkpoint_id(checkpoint)
    dataset_path = resolve_dataset(manifest, dataset, splits)
    if not (dataset_path / "manifest.json").is_file():
        raise EvaluationError(f"{dataset_path}: dataset not found (no {dataset_path / 'manifest.json'}); "
                              "pass --dataset DATASET (a `palum-batch ingest` output)")
    ds = open_dataset(dataset_path)
    notes: list[str] = []
    recorded_id = manifest.dataset_id
    if recorded_id and ds.dataset_id and recorded_id != ds.dataset_id:
        notes.append(f"the split manifest was built from dataset id {recorded_id}, {dataset_path} has id "
                     f"{ds.dataset_id} (re-ingested?); pairs are scored by name")
    all_pairs = manifest_pairs(manifest)
    pairs = limit_pairs(all_pairs, limit, seed)
    sampled = sampling_note(limit, seed) if len(pairs) < len(all_pairs) else None
    if sampled:
        notes.append(f"--limit-pairs {limit}: {len(pairs)} of {len(all_pairs)} pairs evaluated ({sampled}); "
                     "see the confidence table for what so few pairs can tell")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    runner = retarget or run_retarget
    frames, quality = [], QualityScorer(ds.character)  # one scorer: scoring rigs cached across methods
    for m in methods:
        results_dir = out / f"results-{m}"
        if len(pairs):
            say(f"retargeting {len(pairs)} pairs with {m} into {results_dir}")
            runner(m, dataset_path, results_dir, pairs, checkpoint=os.fspath(checkpoint) if m == "palum" else None,
                   workers=workers, **dict(retarget_kwargs or {}))
        if not results_dir.is_dir():
            results_dir.mkdir(parents=True)
        say(f"scoring {m}")
        scored = score_results(results_dir, ds, manifest, pairs=pairs, method=m,
                               checkpoint=ckpt_id if m == "palum" else None, options=options, quality=quality)
        scored["method"] = m
        frames.append(scored)
    scores = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=SCORE_COLUMNS)
    palum_manifest = out / "results-palum" / "manifest.json"
    recorded = json.loads(palum_manifest.read_text()) if "palum" in methods and palum_manifest.is_file() else {}
    return write_report(out, scores, manifest, methods=methods, excluded=manifest_excluded(manifest),
                        dataset=ds, info={"splits": os.fspath(splits), "dataset": os.fspath(dataset_path),
                                          "checkpoint": os.fspath(checkpoint) if checkpoint else None,
                                          "checkpoint_id": ckpt_id, "limit_pairs": limit,
                                          **({"pair_sampling": sampled} if sampled else {}),
                                          "palum_foot_lock": recorded.get("foot_lock"),
                                          "palum_t_pose": recorded.get("t_pose"),
                                          "palum_role_names": recorded.get("role_names")},
                        options=options, renders=renders, render_frames=render_frames, notes=notes)


def write_report(out: str | os.PathLike, scores: pd.DataFrame,
                 manifest: SplitManifest | Mapping[str, Any] | None = None, *,
                 methods: Sequence[str] | None = None, excluded: pd.DataFrame | None = None,
                 dataset: Dataset | None = None, info: Mapping[str, Any] | None = None,
                 options: EvalOptions = EvalOptions(), renders: int = 0, render_frames: int | None = 120,
                 notes: Sequence[str] = ()) -> EvaluationReport:
    """Aggregate per-clip ``scores`` and write every output file into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scores = scores.copy()
    defaults = quality_defaults(reason="no signals in the scores given")
    for col in SCORE_COLUMNS:
        if col in defaults and col not in scores.columns:
            scores[col] = [list(defaults[col]) if col == "flags" else defaults[col] for _ in range(len(scores))]
        elif col not in scores.columns:
            scores[col] = {"status": "ok", "reason": "", "checkpoint_id": ""}.get(
                col, 0 if col in ("frames", "contact_frames") else float("nan"))
    scores = scores[SCORE_COLUMNS].astype(_INT_SIGNALS)
    methods = _methods_in(scores, methods)
    excluded = excluded if excluded is not None else (manifest_excluded(manifest) if manifest else
                                                      pd.DataFrame(columns=["scenario"]))
    notes = list(notes)
    char_pairs = aggregate_character_pairs(scores)
    cells = aggregate_cells(char_pairs)
    tables = {v: error_table(cells, v, methods) for v in VALUES}
    pair_counts = count_table(cells, "character_pairs", methods)
    clip_counts = count_table(cells, "clips", methods)
    failed = {m: int(((scores["method"] == m) & (scores["status"] != "ok")).sum()) for m in methods}
    evaluated = {m: int(((scores["method"] == m) & (scores["status"] == "ok")).sum()) for m in methods}
    worst = worst_clips(scores, 10)

    files: dict[str, Path] = {}
    files["pairs"] = out / "pairs.parquet"
    write_parquet(scores, files["pairs"], string_lists=("flags",))
    files["character_pairs"] = out / "character_pairs.parquet"
    write_parquet(char_pairs, files["character_pairs"])
    files["table_png"] = plot_table(tables["error"], out / "table.png")

    render_files: list[tuple[str, Path, dict]] = []
    if renders and dataset is not None and not scores.empty:
        try:
            from palum.evaluate.render import render_examples

            render_files = render_examples(out, scores, dataset, methods, renders, render_frames)
        except Exception as exc:  # a render must never lose the numbers
            notes.append(f"renders failed: {type(exc).__name__}: {exc}")
    for label, path, _ in render_files:
        files[label] = path

    metrics = {
        "format": "palum-batch/evaluation/1",
        "metric": ("mean over frames, joints and xyz of ((predicted - ground truth global position) / target "
                   "height)^2, averaged per clip, then per character pair, then over character pairs; mean column "
                   "= mean of the non-empty scenario cells"),
        "inputs": {k: nan_to_none(v) for k, v in (info or {}).items()},
        "methods": list(methods),
        "table": table_json(tables["error"]),
        "end_effector_error": table_json(tables["end_effector_error"]),
        "foot_sliding": table_json(tables["foot_sliding"]),
        "gt_foot_sliding": table_json(tables["gt_foot_sliding"]),
        "character_pairs": count_json(pair_counts),
        "clips": count_json(clip_counts),
        "paper_table1_palum": PAPER_TABLE1,
        "evaluated_pairs": evaluated,
        "failed_pairs": failed,
        "excluded_pairs": int(len(excluded)),
        "excluded_pairs_by_scenario": {s: int((excluded["scenario"] == s).sum()) for s in SCENARIOS}
        if len(excluded) else {s: 0 for s in SCENARIOS},
        "options": {"contact_height": options.contact_height, "contact_speed": options.contact_speed,
                    "up_axis": options.up_axis},
        "worst_clips": [{k: nan_to_none(v) for k, v in r.items()} for r in worst.to_dict("records")],
        "renders": [{"file": p.name, **meta} for _, p, meta in render_files],
        "notes": notes,
        **confidence_metrics(scores, methods),
        "quality": quality_metrics(scores, methods),
    }
    files["metrics"] = out / "metrics.json"
    write_text(files["metrics"], json.dumps(metrics, indent=1, sort_keys=False, allow_nan=False) + "\n")

    md = report_markdown(metrics, tables, pair_counts, clip_counts, worst, scores, excluded, render_files,
                         options, notes, sections=quality_markdown(metrics["quality"], scores))
    files["report"] = out / "report.md"
    write_text(files["report"], md)
    return EvaluationReport(out=out, scores=scores, character_pairs=char_pairs, cells=cells, table=tables["error"],
                            metrics=metrics, files=files, warnings=notes)
