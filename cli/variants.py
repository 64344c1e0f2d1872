"""`palum-batch variants`: renamed and re-posed variants of the test characters, with exact ground truth."""

from __future__ import annotations

import click

from cli.shared_options import shared


@click.command("variants")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--spec", required=True, type=click.Path(dir_okay=False),
              help="Variant spec (TOML), e.g. data_manifests/variants.toml.")
@click.option("--splits", required=True, type=click.Path(dir_okay=False),
              help="The split manifest of DATASET: its pairs onto test characters are the variants' pairs.")
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="Output folder: library/, dataset/, unmodified.json, <variant>.json, variants.json.")
@click.option("--limit-pairs", type=click.IntRange(min=1), default=None,
              help="Keep at most N pairs, stratified over the cells, characters and clips (as evaluate "
                   "--limit-pairs).")
@shared("--workers", "They run the variants' ingest.")
def variants_command(dataset, spec, splits, out, limit_pairs, workers):
    """Build renamed and re-posed variants of the split manifest's test characters, with a split manifest per variant.

    Each test character's clips are rewritten onto every variant of --spec (arms lowered in
    the rest pose exactly, every global position unchanged; joints renamed), written as a
    BVH library together with the pairs' source characters and ingested into OUT/dataset
    with the auto policy. OUT/<variant>.json holds the manifest's pairs onto test
    characters with each target replaced by its variant, OUT/unmodified.json the same
    pairs onto the characters themselves: the target's own clip is the exact ground truth,
    so `palum-batch evaluate --splits OUT/<variant>.json --dataset OUT/dataset` scores them.
    The math: pipeline/store/variants.py, pipeline/rig/repose.py.

    \b
    Example:
      palum-batch variants data/mixamo --spec data_manifests/variants.toml \\
          --splits data_manifests/mixamo-splits.json --out runs/variants
    """
    from pipeline.store.discover import IngestError
    from pipeline.store.variants import VariantError, build_variants

    try:
        summary = build_variants(dataset, spec, splits, out, limit=limit_pairs, workers=workers,
                                 progress=lambda msg: click.echo(msg, err=True))
    except (VariantError, IngestError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}") from None
    worst = max(summary["max_position_error"].values())
    click.echo(f"{summary['dataset']}: {summary['clips_written']} clips, {summary['pairs']} pairs per manifest; "
               f"largest global-position change {worst:.2g} of the height")
    for name, path in summary["manifests"].items():
        click.echo(f"  {name}: {path}")
