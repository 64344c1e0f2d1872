"""`palum-batch convert-checkpoint`: a format-1 checkpoint -> the current (plain-data) format."""

from __future__ import annotations

import click


@click.command("convert-checkpoint")
@click.argument("old", type=click.Path(dir_okay=False))
@click.argument("new", type=click.Path(dir_okay=False))
def convert_checkpoint_command(old, new):
    """Rewrite the format-1 checkpoint OLD as a current one at NEW (NEW may be OLD: replaced in place).

    \b
    Format-1 checkpoints (older palum-batch) stored config and meta as pickled dicts
    and numpy's RNG state as a pickled array; current ones hold only tensors and JSON,
    and are loaded with torch.load(weights_only=True), so nothing in a file runs.
    OLD is read the same way, with only numpy's array reconstructors allowed: a file
    that would run code is refused, not converted. Weights, optimiser and RNG states,
    step, config and meta are kept; the file's checkpoint id (its sha256) changes.
    """
    from palum.model.checkpoint import CheckpointError, convert_legacy_checkpoint

    try:
        summary = convert_legacy_checkpoint(old, new)
    except (CheckpointError, OSError) as error:
        raise click.ClickException(str(error)) from None
    click.echo(f"{summary['dst']}: format {summary['format']} checkpoint (step {summary['step']}, "
               f"{summary['dst_bytes']} bytes) from the format-{summary['format_from']} {summary['src']}")
