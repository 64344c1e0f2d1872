"""`palum-batch`: the command-line entry point. Each verb lives in its own module
and only parses options, calls the library and maps its errors to messages."""

from __future__ import annotations

import click

from . import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="palum-batch")
def cli() -> None:
    """PALUM motion retargeting for whole mocap libraries.

    \b
    Typical flow:
      palum-batch demo --out demo-out                     # everything on a built-in example
      palum-batch ingest LIBRARY --out data/mixamo --split san
      palum-batch inspect data/mixamo
      palum-batch embed-names data/mixamo
      palum-batch splits data/mixamo --spec data_manifests/mixamo.toml --out splits.json
      palum-batch train data/mixamo --splits splits.json --preset small --out runs/small
    """


def _register() -> None:
    from .ingest import ingest_command, inspect_command
    from .embed_names import embed_names_command
    from .splits import splits_command
    from .train import train_command
    from .retarget import retarget_command
    from .export_bvh import export_bvh_command
    from .evaluate import evaluate_command
    from .render import render_command
    from .demo import demo_command
    from .diagnose import diagnose_command
    from .convert_checkpoint import convert_checkpoint_command

    for command in (ingest_command, inspect_command, embed_names_command, splits_command, train_command,
                    retarget_command, export_bvh_command, evaluate_command, render_command, demo_command,
                    diagnose_command, convert_checkpoint_command):
        cli.add_command(command)


_register()

if __name__ == "__main__":
    cli()
