"""`palum-batch export`: retargeting results -> BVH, FBX or glTF/GLB files."""

from __future__ import annotations

import click

from cli.shared_options import counted


@click.command("export")
@click.argument("results", type=click.Path(file_okay=False))
@click.option("--format", "fmt", type=click.Choice(["bvh", "fbx", "glb", "gltf"]), default="bvh", show_default=True,
              help="File format. fbx, glb and gltf need the blender extra (pip install -e \".[blender]\").")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Folder for the files.")
@click.option("--one-file", is_flag=True,
              help="One file per target (OUT/<target>.<ext>) with every clip as an action (fbx, glb, gltf).")
def export_command(results, fmt, out, one_file):
    """Write each retargeted clip of RESULTS as OUT/<target>/<source_character>__<clip>.<ext>.

    BVH (the default) is `export-bvh`'s output. For FBX and glTF, a target read from an FBX or
    glTF file gets that file back, mesh, skin and materials included, with the clip as its action;
    any other target gets an armature built from its full rig (no mesh). Error rows are skipped and
    listed.
    """
    from pipeline.scene.read import BlenderMissing, SceneError
    from pipeline.store.export import ExportError, export_results

    skipped: list[dict] = []
    try:
        if fmt == "bvh":
            if one_file:
                raise ExportError("a BVH file holds one clip: --one-file needs --format fbx, glb or gltf")
            written = export_results(results, out, skipped=skipped)
        else:
            from pipeline.scene.export import export_scenes

            written = export_scenes(results, out, fmt, one_file=one_file, skipped=skipped)
    except (ExportError, SceneError, BlenderMissing, OSError) as error:
        raise click.ClickException(str(error)) from None
    echo_written(out, written, results, fmt, skipped)


def echo_written(out, written: list, results, fmt: str, skipped: list[dict]) -> None:
    """The lines an export ends with: how many files, then the error rows it skipped (20 at most)."""
    click.echo(f"{out}: {counted(len(written), fmt.upper() + ' file')} written from {results}"
               + (f", {len(skipped)} error rows skipped" if skipped else ""))
    for row in skipped[:20]:
        click.echo(f"  skipped: {row['source_character']}/{row['clip']} -> {row['target']}: {row['reason']}", err=True)
    if len(skipped) > 20:
        click.echo(f"  ... and {len(skipped) - 20} more", err=True)
