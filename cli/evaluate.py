"""`palum-batch evaluate`: Table 1 on the sc/uc x sm/um splits, model and copy baseline side by side."""

from __future__ import annotations

import click

from cli.palum_options import palum_output_options
from cli.shared_options import shared
from palum.evaluate.options import EvalOptions


def format_table(report) -> str:
    """The error table as aligned text (rows: method; columns: intra and cross scenarios + mean)."""
    from palum.evaluate.report import COLUMNS, format_value
    from pipeline.splits import KINDS

    table = report.table
    header = ["method"] + [f"{k} {c}" for k in KINDS for c in COLUMNS]
    rows = [header] + [[m] + [format_value(table.loc[m, (k, c)]) for k in KINDS for c in COLUMNS]
                       for m in table.index]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return "\n".join("  ".join(r[i].ljust(widths[i]) if i == 0 else r[i].rjust(widths[i])
                               for i in range(len(header))) for r in rows)


@click.command("evaluate")
@click.option("--checkpoint", type=click.Path(dir_okay=False),
              help="Model checkpoint (OUT/checkpoint.pt of `palum-batch train`); not needed for --method copy.")
@click.option("--splits", required=True, type=click.Path(dir_okay=False),
              help="Split manifest from `palum-batch splits`: its sc+sm, sc+um, uc+sm, uc+um pairs are evaluated.")
@click.option("--dataset", type=click.Path(file_okay=False),
              help="The ingested dataset (motions and ground truth). Default: the path the manifest records.")
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="Report directory, e.g. reports/small. A rerun with the same options resumes.")
@click.option("--method", type=click.Choice(["both", "palum", "copy"]), default="both", show_default=True,
              help="palum: the model; copy: the copy-rotation baseline; both: side by side.")
@shared("--workers", "Only the retargeting runs on them.")
@click.option("--limit-pairs", type=click.IntRange(min=1), default=None,
              help="Evaluate at most N pairs, stratified over the scenario x kind cells, characters and clips "
                   "(smoke runs; the report gives each cell's standard error).")
@click.option("--renders", type=click.IntRange(min=0), default=2, show_default=True,
              help="GIFs of the worst and best clips next to report.md (worst, best, 2nd worst, ...); 0 for none.")
@shared("--device")
@palum_output_options
@click.option("--contact-height", type=click.FloatRange(min=0), default=EvalOptions.contact_height,
              show_default=True, help="Foot contact: height above the foot's lowest point, in target heights.")
@click.option("--contact-speed", type=click.FloatRange(min=0), default=EvalOptions.contact_speed,
              show_default=True, help="Foot contact: ground-truth foot speed below this, in target heights/s.")
def evaluate_command(checkpoint, splits, dataset, out, method, workers, limit_pairs, renders, device,
                     foot_lock, t_pose, role_names, contact_height, contact_speed):
    """Retarget the split manifest's evaluation pairs and score them against the ground truth.

    Error (SAN-compatible, comparable with the paper's Table 1): global joint positions of
    the retargeted motion vs the target character's own export of the clip, each divided by
    the target's height; mean of the squared differences over frames, joints and xyz;
    averaged per clip, then per character pair (source, target), then over character pairs.
    Empty cells are shown as '–'.

    \b
    Writes into OUT:
      results-palum/, results-copy/   retargeting results (resumable)
      report.md, table.png            Table 1 layout + paper row, counts, end-effector error,
                                      foot sliding, worst clips, renders
      metrics.json                    the tables, machine-readable
      pairs.parquet                   one row per (method, pair): error, status, reason, and the quality signals, verdict and flags (no ground truth)
      character_pairs.parquet         one row per (method, scenario, kind, source, target)
    \b
    Example:
      palum-batch evaluate --checkpoint runs/small/checkpoint.pt --splits splits.json \\
          --dataset data/mixamo --out reports/small
    """
    from palum.evaluate.run import EvaluationError, evaluate
    from pipeline.store.dataset import DatasetError
    from pipeline.splits import SplitError

    options = EvalOptions(contact_height=contact_height, contact_speed=contact_speed)
    retarget_kwargs = {**({"device": device} if device != "cpu" else {}),
                       **({} if foot_lock else {"foot_lock": False}), **({} if t_pose else {"t_pose": False}),
                       **({} if role_names else {"role_names": False})}
    try:
        report = evaluate(splits, out, dataset=dataset, checkpoint=checkpoint, method=method, workers=workers,
                          limit=limit_pairs, renders=renders, options=options,
                          retarget_kwargs=retarget_kwargs or None,
                          progress=lambda msg: click.echo(msg, err=True))
    except (EvaluationError, DatasetError, SplitError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}") from None
    click.echo(format_table(report))
    from palum.evaluate.report import confidence_text

    click.echo("\n" + confidence_text(report.metrics))
    metrics = report.metrics
    for m in metrics["methods"]:
        click.echo(f"{m}: {metrics['evaluated_pairs'][m]} pairs scored, {metrics['failed_pairs'][m]} failed or missing")
    click.echo(f"excluded pairs (frame counts differ, or own split variant): {metrics['excluded_pairs']}")
    for note in report.warnings:
        click.echo(f"note: {note}", err=True)
    click.echo(f"wrote {report.files['report']}")
