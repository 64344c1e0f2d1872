"""`palum-batch embed-names`: cache joint-name embeddings for a dataset."""

from __future__ import annotations

from pathlib import Path

import click

from cli.shared_options import counted


@click.command("embed-names")
@click.argument("dataset", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--encoder",
    "encoder_spec",
    default="builtin",
    show_default=True,
    metavar="SPEC",
    help="Name encoder: 'builtin' (offline, no weights, 64-D), 't5:HUB_ID' "
    "(e.g. t5:t5-base, from the local Hugging Face cache unless --allow-download) "
    "or 't5:/path/to/dir' (a save_pretrained T5 directory).",
)
@click.option(
    "--allow-download",
    is_flag=True,
    help="Let a t5:HUB_ID encoder download its weights from the hub (off by default).",
)
@click.option(
    "--extra-name",
    "extra_names",
    multiple=True,
    metavar="NAME",
    help="Also embed this joint name (repeatable), e.g. for a target skeleton not in DATASET.",
)
def embed_names_command(dataset: Path, encoder_spec: str, allow_download: bool,
                        extra_names: tuple[str, ...]) -> None:
    """Embed every kept joint name of DATASET and cache the vectors.

    Reads DATASET/skeletons.parquet (written by `palum-batch ingest`) and
    fills DATASET/name_embeddings.parquet, keyed by (encoder id, raw name).
    Names already cached for the encoder are not computed again, so re-running
    is cheap. Names are normalised first (namespaces stripped, camelCase and
    digits split, side markers expanded: mixamorig:LeftForeArm -> "left fore arm").

    \b
    Examples:
      palum-batch embed-names data/mixamo
      palum-batch embed-names data/mixamo --encoder t5:/models/t5-base
      palum-batch embed-names data/mixamo --encoder t5:t5-base --allow-download
    """
    from pipeline.names import CACHE_FILENAME, NameEmbeddingError, embed_dataset_names

    try:
        summary = embed_dataset_names(dataset, encoder_spec=encoder_spec,
                                      allow_download=allow_download, extra_names=extra_names)
    except NameEmbeddingError as e:
        raise click.ClickException(str(e)) from e
    except OSError as e:  # e.g. a read-only dataset directory
        raise click.ClickException(f"{dataset / CACHE_FILENAME}: {e}") from e
    click.echo(
        f"embedded {counted(summary['names'], 'joint name')} of {counted(summary['characters'], 'character')} "
        f"with {summary['encoder_id']} (dim {summary['dim']}): {summary['computed']} computed, "
        f"{summary['cached']} already cached -> {summary['cache']}"
    )
