"""`palum-batch qa`: score retargeted BVH files made by any tool against their sources, with no
ground truth (pipeline.quality.qa)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from cli.shared_options import counted, shared

EXIT_FAILED = 3  # the run finished; some rows are errors, or worse than --fail-on allows
_SHOWN = 20


@click.command("qa")
@click.argument("sources", type=click.Path(exists=True))
@click.argument("outputs", type=click.Path(exists=True))
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="QA folder to write (new, empty, or an earlier qa run's, which is replaced).")
@click.option("--thresholds", type=click.Path(dir_okay=False, exists=True), default=None,
              help="Quality thresholds file (TOML). Default: data_manifests/quality.toml.")
@click.option("--fail-on", type=click.Choice(["bad", "review", "never"]), default="never", show_default=True,
              help="Also exit 3 when a row is bad (bad), or review or bad (review).")
@shared("--quiet")
def qa_command(sources, outputs, out, thresholds, fail_on, quiet):
    """Score retargeted BVH files of any tool (OUTPUTS) against their sources (SOURCES), with no ground truth.

    SOURCES is a folder of source BVH files (searched recursively) or one file; OUTPUTS a
    folder of retargeted BVH files (recursively). Each output is paired with a source:

    \b
      OUTPUTS/<target>/<SOURCE>__<CLIP>.bvh   (as export-bvh writes) pairs with the source
                                              CLIP.bvh, the one in a folder named SOURCE
                                              where several are named CLIP.bvh
      OUTPUTS/<target>/<CLIP>.bvh             pairs with the source CLIP.bvh; its source
                                              character is that file's folder name

    The target is the output's folder name (the file's own name where it lies directly in
    OUTPUTS). For example, with SOURCES mocap/Aj/Walk.bvh and OUTPUTS blender/Knight/Aj__Walk.bvh
    (or blender/Knight/Walk.bvh), the row is Aj/Walk -> Knight.

    Both files are read by the automatic role policy (any naming convention, any world: Z-up
    rigs score as Y-up ones), the faster of two frame rates is resampled to the slower, and
    every quality signal and verdict (ok, review, bad) of data_manifests/quality.toml is
    computed. An output with no source, or a file that cannot be read or scored, becomes an
    error row naming the file (and line); sources with no output are listed. QA holds
    parts/*.parquet (results rows of the outputs, plus the signals, verdict and flags),
    targets.parquet, sources.parquet and manifest.json: a results folder, which
    pipeline.store.results reads as it reads retarget's.

    \b
    Exit status: 0 done (with --fail-on never, whatever the verdicts); 3 some rows are errors,
    or (--fail-on bad) some row is bad, or (--fail-on review) some row is review or bad;
    1 the run could not start (no BVH files in OUTPUTS, a bad thresholds file, an --out
    folder holding something else).
    """
    from pipeline.quality.qa import QaError, bvh_files, run_qa
    from pipeline.quality.verdict import QualityError
    from pipeline.store.progress import progress_bar

    bar = None

    def progress(state):
        nonlocal bar
        if quiet:
            return
        if bar is None:
            bar = progress_bar(state["total"], "file", "qa")
        bar.update(state["done"] - bar.n)
        bar.set_postfix(bad=state["bad"], review=state["review"], errors=state["errors"])

    try:
        result = run_qa(sources, outputs, out, thresholds=thresholds, progress=progress)
    except (QaError, QualityError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:  # a full disk, a read-only folder
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}") from None
    finally:
        if bar is not None:
            bar.close()

    rows = result["rows"]
    click.echo(result["summary"])
    click.echo(f"QA folder: {result['qa']} ({counted(len(rows), 'row')} in parts/, "
               f"{result['seconds']:.1f}s)")
    unpaired = result["unpaired_sources"]
    if unpaired:
        total = len(bvh_files(sources))
        click.echo(f"{counted(len(unpaired), 'source')} of {total} with no output:", err=True)
        for path in unpaired[:_SHOWN]:
            click.echo(f"  {path}", err=True)
        if len(unpaired) > _SHOWN:
            click.echo(f"  ... and {len(unpaired) - _SHOWN} more ({Path(out) / 'manifest.json'} lists them all)", err=True)
    errors = [r for r in rows if r["status"] == "error"]
    for row in errors[:_SHOWN]:
        click.echo(f"  error: {row['error']}", err=True)
    if len(errors) > _SHOWN:
        click.echo(f"  ... and {len(errors) - _SHOWN} more", err=True)
    failing = {"bad": {"bad"}, "review": {"bad", "review"}, "never": set()}[fail_on]
    if errors or any(r["verdict"] in failing for r in rows):
        sys.exit(EXIT_FAILED)
