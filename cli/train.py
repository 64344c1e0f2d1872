"""`palum-batch train`."""

from __future__ import annotations

import json

import click

from cli.shared_options import shared


def _parse_override(text: str):
    key, sep, value = text.partition("=")
    if not sep:
        raise click.BadParameter(f"{text!r}: expected KEY=VALUE (e.g. d_model=64)")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return key.strip(), parsed


@click.command("train")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--splits", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Split manifest from `palum-batch splits`; training uses its training clips only.")
@click.option("--preset", type=click.Choice(["tiny", "small", "paper"]), default="small", show_default=True,
              help="Model/optimiser preset: small trains on 2 CPU cores, paper is for GPUs.")
@click.option("--objective", type=click.Choice(["paired", "paper"]), default="paired", show_default=True,
              help="paired: the shipped model's recipe (paired supervision against each training character's own "
                   "take of the clip, root residual, decoder joint memory; docs/TRAINING.md), the one that trains "
                   "on CPU. paper: the paper's unpaired L_rec + 20 L_cyc + 7 L_root, which collapses in CPU-length "
                   "runs. --config and --set apply on top of either.")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False),
              help="A TOML or JSON file of PalumConfig fields applied on top of the preset.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override one config field, e.g. --set weight_decay=0.01 --set attention=joint.")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Run directory.")
@click.option("--steps", type=click.IntRange(min=1), default=3000, show_default=True, help="Total optimiser steps.")
@click.option("--encoder", default="builtin", show_default=True,
              help="Joint-name encoder: builtin, t5:HUB_ID or t5:/path/to/local/model.")
@click.option("--allow-download", is_flag=True, help="Let a t5:HUB_ID encoder download its weights.")
@shared("--device", "Under torchrun, cuda is each process's own GPU (cuda:LOCAL_RANK).")
@click.option("--resume", is_flag=True, help="Continue OUT/checkpoint.pt exactly where it stopped.")
@click.option("--init-from", type=click.Path(dir_okay=False, exists=True), default=None,
              help="Fine-tune: start from this checkpoint's weights (same model shape and name encoder) "
                   "with a new optimiser, schedule and step count.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the weights' initialisation, the batches and the noise (same seed, same run on one "
                   "device).")
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=250, show_default=True,
              help="Write OUT/checkpoint.pt every N steps (and at the last step); --resume continues from it.")
@click.option("--log-every", type=click.IntRange(min=1), default=10, show_default=True,
              help="Write a row of losses and lr to OUT/losses.csv every N steps (and at each validation and the "
                   "last step).")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="CPU threads for torch.")
@click.option("--validate-every", type=click.IntRange(min=0), default=250, show_default=True,
              help="Score the manifest's validation pairs every N steps (0: never); the best weights "
                   "are kept in OUT/best.pt.")
@click.option("--validation-pairs", type=click.IntRange(min=1), default=48, show_default=True,
              help="How many validation pairs to score (an evenly spread, fixed subset).")
@shared("--quiet")
def train_command(dataset, splits, preset, objective, config_file, overrides, out, steps, encoder, allow_download, device,
                  resume, init_from, seed, checkpoint_every, log_every, threads, validate_every, validation_pairs, quiet):
    """Train PALUM on DATASET's training clips with the shipped model's recipe (--objective paired, the default) or the paper's L_rec + 20 L_cyc + 7 L_root (--objective paper).

    \b
    The shipped model's base run is the default (docs/TRAINING.md, models/palum-small/README.md):
      palum-batch train DATA --splits S.json --out runs/cpu --threads 1
    The paper's unpaired objective, one option away:
      palum-batch train DATA --splits S.json --objective paper --out runs/paper-objective

    Writes OUT/checkpoint.pt (config, encoder id, dataset and split hashes, step,
    optimiser state), OUT/best.pt (the weights that scored best on the manifest's
    validation pairs), OUT/losses.csv (losses, lr and the validation error),
    OUT/losses.png and OUT/run.json.
    For several GPUs (or CPU processes) launch it with torchrun:

    \b
      torchrun --nproc-per-node 8 -m cli.main train DATA --splits S.json --preset paper --out runs/paper
    """
    from palum.model.config import PalumConfig, read_config_file
    from palum.train.loop import TrainingError, TrainOptions, train
    from pipeline.store.dataset import DatasetError
    from pipeline.names import NameEmbeddingError
    from pipeline.splits import SplitError

    try:
        values = read_config_file(config_file) if config_file else {}
    except ValueError as error:
        raise click.ClickException(str(error)) from None
    values.update(dict(_parse_override(o) for o in overrides))
    try:
        config = PalumConfig.recipe(preset, objective, **values)
    except (TypeError, ValueError) as error:
        raise click.ClickException(f"config: {error}") from None
    options = TrainOptions(dataset=dataset, splits=splits, out=out, steps=steps, encoder=encoder,
                           allow_download=allow_download, device=device, seed=seed,
                           checkpoint_every=checkpoint_every, log_every=log_every, resume=resume,
                           init_from=init_from,
                           threads=threads, progress=not quiet, validate_every=validate_every,
                           validation_pairs=validation_pairs)
    try:
        summary = train(options, config)
    except (TrainingError, DatasetError, SplitError, NameEmbeddingError, ValueError) as error:
        raise click.ClickException(str(error)) from None
    final = summary["final_losses"]
    click.echo(f"{out}: trained to step {summary['steps']} ({summary['parameters']:,} parameters); "
               + ", ".join(f"{k} {v:.4g}" for k, v in final.items()))
