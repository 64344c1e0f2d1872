"""`palum-batch demo`: the main job, end to end, on the built-in example."""

from __future__ import annotations

import shutil
from pathlib import Path

import click

from cli.shared_options import counted

SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "palum-small" / "checkpoint.pt"


@click.command("demo")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Folder for everything the demo writes.")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help=f"Model to retarget with (default: the shipped {SHIPPED_CHECKPOINT.relative_to(SHIPPED_CHECKPOINT.parents[2])}).")
@click.option("--frames", type=click.IntRange(min=2), default=120, show_default=True,
              help="Frames per generated clip (60 fps, ingested at 30).")
@click.option("--fresh", is_flag=True, help="Delete OUT first.")
def demo_command(out, checkpoint, frames, fresh):
    """Run the whole main job on a built-in procedural example.

    \b
    1. write a BVH library of two generated characters (Robo, Stretch), 3 clips each
    2. ingest it (mixamo policy, SAN split, 30 fps)       -> OUT/dataset
    3. embed the joint names (built-in encoder)           -> OUT/dataset/name_embeddings.parquet
    4. retarget Robo's clips onto Stretch with the model  -> OUT/results (Parquet)
    5. export them as BVH on Stretch's full rig           -> OUT/bvh
    6. render source | retargeted | ground truth           -> OUT/retarget.gif
    """
    from palum.evaluate.render import render_addresses
    from palum.retarget.plan import RetargetError
    from palum.retarget.library import retarget_library
    from palum.model.checkpoint import CheckpointError, read_checkpoint_encoder
    from pipeline.store.export import export_results
    from pipeline.store.ingest import ingest
    from pipeline.names import embed_dataset_names
    from pipeline.rig.policy import load_policy
    from pipeline.rig.synthetic import write_example_library

    out = Path(out)
    checkpoint = Path(checkpoint) if checkpoint else SHIPPED_CHECKPOINT
    if not checkpoint.is_file():
        raise click.ClickException(f"{checkpoint}: no such checkpoint (pass --checkpoint, or train one with "
                                   "`palum-batch train`)")
    try:
        encoder_id, _ = read_checkpoint_encoder(checkpoint)
    except CheckpointError as error:
        raise click.ClickException(str(error)) from None
    if not encoder_id.startswith("builtin"):
        raise click.ClickException(f"{checkpoint}: the demo embeds names with the built-in encoder, this model "
                                   f"was trained with {encoder_id}")
    if fresh and out.exists():
        shutil.rmtree(out)

    library = write_example_library(out / "library", frames=frames)
    click.echo(f"1. wrote the example library: {library}")
    summary = ingest([library], out / "dataset", load_policy("mixamo"), split="san")
    click.echo(f"2. {ingested_line(summary)}, characters {', '.join(summary.characters)} -> {out / 'dataset'}")
    names = embed_dataset_names(out / "dataset", "builtin")
    click.echo(f"3. {embedded_line(names)}")
    try:
        result = retarget_library(out / "dataset", ["Stretch"], out / "results", checkpoint=checkpoint,
                                  characters=["Robo"])
    except RetargetError as error:
        raise click.ClickException(str(error)) from None
    click.echo(f"4. retargeted {result['ok']} clips of Robo onto Stretch ({result['errors']} errors) "
               f"-> {out / 'results'}; quality: {result['quality_summary']}")
    written = export_results(out / "results", out / "bvh")
    click.echo(f"5. exported {len(written)} BVH files -> {out / 'bvh'}")
    gif, panels = render_addresses(f"{out / 'results'}::Stretch::Robo::Walk", out=out / "retarget.gif",
                                   dataset=out / "dataset")
    click.echo(f"6. rendered {' | '.join(p.title for p in panels)} -> {gif}")


def ingested_line(summary) -> str:
    """What the demo's ingest did: new clips from new files, and the files a re-run found ingested."""
    new_files = summary.files_seen - summary.files_skipped
    already = f", {counted(summary.files_skipped, 'file')} already ingested" if summary.files_skipped else ""
    return (f"ingested {counted(summary.clips_written, 'new clip')} from {counted(new_files, 'file')}{already}, "
            f"{counted(summary.rejects_written, 'reject')}")


def embedded_line(names: dict) -> str:
    """What the demo's embed-names did: names computed now, or all of them found in the cache."""
    total, computed, encoder = names["names"], names["computed"], names["encoder_id"]
    if computed == 0:
        return f"all {counted(total, 'joint name')} already embedded with {encoder} (cached)"
    cached = f" ({names['cached']} already cached)" if names["cached"] else ""
    return f"embedded {counted(computed, 'joint name')} with {encoder}{cached}"
