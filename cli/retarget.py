"""`palum-batch retarget`: a whole dataset's clips onto target skeletons."""

from __future__ import annotations

import sys

import click

from cli.palum_options import palum_output_options
from cli.shared_options import counted, shared

EXIT_ERROR_ROWS = 3  # the run finished, some clips became error rows


def _split_names(values) -> list[str] | None:
    names = [n.strip() for v in values for n in v.split(",") if n.strip()]
    return names or None


@click.command("retarget")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="PALUM checkpoint (from `palum-batch train`); not needed with --method copy.")
@click.option("--motions", required=True, type=click.Path(file_okay=False),
              help="Ingested dataset whose clips are retargeted.")
@click.option("--characters", multiple=True, metavar="NAME[,NAME...]",
              help="Only clips of these source characters (repeatable or comma-separated).")
@click.option("--clips", "clips_glob", default=None, metavar="GLOB", help="Only clips whose name matches GLOB.")
@click.option("--exclude-clips", multiple=True, metavar="GLOB",
              help="Leave out clips whose name matches GLOB (repeatable), e.g. std_bvh: the Mixamo skeleton "
                   "file's clip that Aj, BigVegas and Mousey_m hold beside their clips.")
@click.option("--to", "targets", multiple=True, required=True, metavar="TARGET",
              help="Target: a character of --motions, a BVH file (its hierarchy; one T-pose frame is enough), an "
                   ".fbx, .glb or .gltf file (with the blender extra: its rest / bind pose) or a folder of such files "
                   "(one target per file). Repeatable.")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Results directory.")
@click.option("--method", type=click.Choice(["palum", "copy"]), default="palum", show_default=True,
              help="'copy' runs the copy-rotation baseline through the same machinery.")
@palum_output_options
@shared("--workers")
@shared("--scheduler")
@click.option("--batch-clips", type=click.IntRange(min=1), default=16, show_default=True,
              help="Clips per task (a task = these clips x all targets; one result part; the unit of resume).")
@shared("--device")
@click.option("--encoder", default=None, metavar="SPEC",
              help="Name encoder spec, only needed when the checkpoint's encoder was a local T5 directory "
                   "(t5:/path/to/dir) and target joint names are not in the dataset's name cache.")
@click.option("--bind-frame", type=click.IntRange(min=0), default=None, metavar="N",
              help="Take each --to FILE.bvh target's bind pose from the file's own frame N (0 is the first), "
                   "for files that start with a T-pose calibration frame. Default: a rig whose rest pose is "
                   "a stance uses it; one whose rest pose is no pose (MotionBuilder layout) takes its "
                   "motion's mean pose, stood square (README, World conventions).")
@click.option("--quality/--no-quality", default=True, show_default=True,
              help="Score every row without ground truth (signals, a verdict ok/review/bad and its flags in the "
                   "row; README, Quality without ground truth).")
@click.option("--thresholds", type=click.Path(dir_okay=False, exists=True), default=None, metavar="FILE",
              help="Quality thresholds (TOML). Default: data_manifests/quality.toml.")
@click.option("--fail-on", type=click.Choice(["never", "bad", "review"]), default="never", show_default=True,
              help="Also exit 3 when a row is bad (or, with review, when a row is review or bad): for pipelines "
                   "that must stop on doubtful output.")
@shared("--quiet")
def retarget_command(checkpoint, motions, characters, clips_glob, exclude_clips, targets, out, method, foot_lock,
                     t_pose, role_names, workers, scheduler, batch_clips, device, encoder, bind_frame, quality,
                     thresholds, fail_on, quiet):
    """Retarget every selected clip of --motions onto every --to target; write RESULTS (--out).

    Results are Parquet parts (one per task, written atomically) plus targets.parquet and
    manifest.json (docs/CONVENTIONS.md). Re-running the same command completes a killed
    run; parts already written are skipped; a second run into the same --out is refused
    while the first runs. With the built-in name encoder, joint names of --motions not
    embedded yet are embedded on the way (and said so). A clip that cannot be retargeted
    becomes an error row with the reason; `palum-batch export-bvh RESULTS --out DIR`
    writes BVH files.

    \b
    Every row is scored without ground truth (--no-quality: not): quality signals, a verdict
    (ok, review, bad) and the flags that caused it; the run ends with the counts and the
    worst row, and `palum-batch inspect RESULTS` and `palum-batch review RESULTS --out DIR`
    show them.

    \b
    Exit status: 0 every row ok; 3 some rows are errors (listed), or with --fail-on bad
    (review) some rows are bad (review or bad); 1 the run could not start or stopped
    (missing checkpoint, unknown target, results folder of another run or being written
    by another process, a full disk, a bad --thresholds file).
    """
    from palum.retarget.plan import RetargetError
    from palum.retarget.library import retarget_library
    from pipeline.scene.read import BlenderMissing
    from pipeline.store.dataset import DatasetError
    from pipeline.names import NameEmbeddingError
    from pipeline.store.progress import progress_bar
    from pipeline.quality.verdict import QualityError

    bar = None

    def progress(report, state):
        nonlocal bar
        if quiet:
            return
        by_frames = state.work_total > 0  # the bar moves with the work (tasks of long clips go first on workers)
        if bar is None:
            bar = progress_bar(state.work_total if by_frames else state.clips_total,
                               "frame" if by_frames else "clip", "retarget")
        if report is not None:
            bar.update(state.work_done - bar.n if by_frames else report.clips)
            bar.set_postfix(clips=f"{state.clips_done}/{state.clips_total}", errors=state.errors)

    try:
        summary = retarget_library(motions, list(targets), out, checkpoint=checkpoint, method=method,
                                   characters=_split_names(characters), clips_glob=clips_glob, workers=workers,
                                   scheduler=scheduler, batch_clips=batch_clips, device=device,
                                   progress=progress, encoder=encoder, foot_lock=foot_lock,
                                   t_pose=t_pose, role_names=role_names, exclude_clips=exclude_clips,
                                   bind_frame=bind_frame, quality=quality, thresholds=thresholds)
    except (RetargetError, DatasetError, NameEmbeddingError, BlenderMissing, QualityError) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:  # a full disk, a read-only folder: the parts written so far are whole and kept
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}; the parts written so far "
                                   "are kept, and re-running the same command completes the results") from None
    finally:
        if bar is not None:
            bar.close()

    if summary.get("names_embedded"):
        click.echo(f"embedded {summary['names_embedded']} joint names of {motions} that were not embedded yet, "
                   "with the checkpoint's name encoder, into its name cache (as `palum-batch embed-names` would)",
                   err=True)
    click.echo(f"{summary['results']}: {counted(summary['rows'], 'row')} ({summary['ok']} retargeted, "
               f"{counted(summary['errors'], 'error')}) for {counted(summary['clips'], 'clip')} x "
               f"{counted(len(summary['targets']), 'target')}, method {summary['method']}; "
               f"{summary['parts_written']} parts written, {summary['parts_skipped']} already there "
               f"({summary['seconds']:.1f}s, {summary['clips_per_s']:.2f} clips/s)")
    if summary.get("quality_summary"):
        click.echo(summary["quality_summary"])
    verdicts = summary.get("verdicts") or {}
    failed = ((fail_on == "bad" and verdicts.get("bad")) or
              (fail_on == "review" and (verdicts.get("bad") or verdicts.get("review"))))
    if summary["errors"]:
        shown = summary["error_rows"][:20]
        for row in shown:
            click.echo(f"  error: {row['source_character']}/{row['clip']} -> {row['target']}: {row['error']}", err=True)
        if len(summary["error_rows"]) > len(shown):
            click.echo(f"  ... and {len(summary['error_rows']) - len(shown)} more", err=True)
        sys.exit(EXIT_ERROR_ROWS)
    if failed:
        click.echo(f"--fail-on {fail_on}: {verdicts.get('bad', 0)} bad and {verdicts.get('review', 0)} review rows "
                   f"(exit status {EXIT_ERROR_ROWS})", err=True)
        sys.exit(EXIT_ERROR_ROWS)
