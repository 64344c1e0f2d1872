"""`palum-batch render`: stick figures of clips and retargeting results, side by side."""

from __future__ import annotations

import click

from palum.evaluate.options import ADDRESS_NOTES, VIEWS


@click.command("render", help=f"""Render CLIP_OR_RESULT (and each --vs) as stick figures side by side.

\b
Addresses:
  DATASET::CHARACTER::CLIP                  a clip of an ingested dataset
  RESULTS::TARGET::SOURCE_CHARACTER::CLIP   a retargeting results row: panels source,
                                            result, ground truth (when the target has the clip)

{ADDRESS_NOTES}

A --vs results row adds only its result panel (e.g. the copy baseline next to the model).
Joints are coloured by body part; the camera follows the root over a floor grid.
Output: .gif (Pillow), or .mp4 when imageio-ffmpeg is installed.

\b
Example:
  palum-batch render "reports/small/results-palum::Twin_m::Robo::Walk" \\
      --vs "reports/small/results-copy::Twin_m::Robo::Walk" --out walk.gif
""")
@click.argument("address", metavar="CLIP_OR_RESULT")
@click.option("--vs", "others", multiple=True, metavar="OTHER", help="Another address to show beside it (repeatable).")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="Output file: .gif or .mp4.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Playback rate. Default: the clip's.")
@click.option("--max-frames", type=click.IntRange(min=1), default=None, help="Render at most N frames.")
@click.option("--dataset", type=click.Path(file_okay=False), default=None,
              help="Dataset for a results row's source and ground truth (default: the one the results record).")
@click.option("--view", type=click.Choice(sorted(VIEWS)), default="three-quarter", show_default=True,
              help="Camera: three-quarter (yaw 35, elevation 15 degrees), side (from the character's side, "
                   "level) or front (level).")
def render_command(address, others, out, fps, max_frames, dataset, view):
    from palum.evaluate.render import RenderError, render_addresses
    from pipeline.store.dataset import DatasetError

    try:
        path, panels = render_addresses(address, others, out, fps=fps, max_frames=max_frames, dataset=dataset,
                                        view=view)
    except (RenderError, DatasetError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}") from None
    click.echo(f"wrote {path} ({len(panels)} panel{'s' if len(panels) != 1 else ''}: "
               f"{', '.join(p.title for p in panels)})")
