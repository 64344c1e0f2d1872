"""`palum-batch diagnose`: is a checkpoint's encoder collapsed? (docs/TRAINING.md)."""

from __future__ import annotations

import json

import click


@click.command("diagnose")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--checkpoint", required=True, type=click.Path(exists=True, dir_okay=False),
              help="The checkpoint to check.")
@click.option("--character", default=None,
              help="Whose clips to encode (default: the dataset's first character).")
@click.option("--clips", "count", type=click.IntRange(min=2), default=16, show_default=True,
              help="How many different clips (first window of each).")
@click.option("--json", "as_json", is_flag=True, help="Print the numbers as JSON.")
def diagnose_command(dataset, checkpoint, character, count, as_json):
    """The collapse check of CHECKPOINT on DATASET: encode the first window of COUNT different clips
    of one character and compare how H varies across clips (the motion) with how it varies across
    frames (the time encoding), and how much the decoded motion changes when H is shuffled between
    clips. A collapsed encoder (H says *when*, not *what*) has H across clips far below H across
    frames and an output that ignores the shuffle; a healthy one is comparable on both."""
    from palum.train.data import CharacterBank, ensure_name_embeddings
    from palum.model.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint
    from palum.train.validation import collapse_check
    from pipeline.store.dataset import DatasetError, open_dataset

    try:
        payload = load_checkpoint(checkpoint)
        model = model_from_checkpoint(payload)
        encoder_id = (payload.get("meta") or {}).get("name_encoder_id", "builtin")
        if str(encoder_id).startswith("builtin"):  # needs no weights: embed what is missing
            ensure_name_embeddings(dataset, "builtin")
        data = open_dataset(dataset)
        character = character or data.characters[0]
        if character not in data.characters:
            raise click.ClickException(f"{dataset}: no character {character!r} (has {', '.join(data.characters)})")
        bank = CharacterBank.from_dataset(data, encoder_id, [character])
        stats = collapse_check(model, dataset, bank, character, count=count)
    except (CheckpointError, DatasetError, ValueError, KeyError) as error:
        raise click.ClickException(str(error)) from None
    if as_json:
        click.echo(json.dumps(stats, indent=1, sort_keys=True))
        return
    ratio = stats["h_ratio"]
    click.echo(f"{checkpoint} on {stats['clips']} clips of {character}:")
    click.echo(f"  H std across clips   {stats['h_across_clips']:.4f}")
    click.echo(f"  H std across frames  {stats['h_across_frames']:.4f}   (ratio {ratio:.2f})")
    click.echo(f"  output / input rotation std across clips  {stats['output_std_across_clips']:.4f} / "
               f"{stats['input_std_across_clips']:.4f}")
    click.echo(f"  output change when H is shuffled between clips  {stats['output_change_when_shuffled']:.4f}")
    verdict = "collapsed: H carries the frame index, not the motion" if stats["collapsed"] else "not collapsed"
    click.echo(f"  -> {verdict}")
