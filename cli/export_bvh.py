"""`palum-batch export-bvh`: retargeting results -> BVH files on the targets' full rigs."""

from __future__ import annotations

import click


@click.command("export-bvh")
@click.argument("results", type=click.Path(file_okay=False))
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Folder for the BVH files.")
def export_bvh_command(results, out):
    """Write one BVH per retargeted clip, OUT/<target>/<source_character>__<clip>.bvh.

    Each file uses the target character's full original rig: joints the joint policy
    removed (fingers, accessories) are at their rest pose, every joint keeps its name,
    channel layout and Euler order, and the frame time is the clip's as ingested.
    Error rows of RESULTS are skipped and listed. File names are unique: where two rows
    would share one (`Walk` and `Walk `; `A` + `B__C` and `A__B` + `C`; letter case), the
    later rows get `~<8 hex digits>` before `.bvh`, so no file overwrites another.
    """
    from cli.export import echo_written
    from pipeline.store.export import ExportError, export_results

    skipped: list[dict] = []
    try:
        written = export_results(results, out, skipped=skipped)
    except (ExportError, OSError) as error:
        raise click.ClickException(str(error)) from None
    echo_written(out, written, results, "bvh", skipped)
