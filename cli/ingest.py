"""`palum-batch ingest` and `palum-batch inspect`."""

from __future__ import annotations

import json
import sys
import time

import click

from cli.shared_options import counted, shared
from pipeline.rig.policy_names import builtin_policies

EXIT_OK = 0
EXIT_REJECTS = 3  # the run finished, some files were rejected (see `inspect`)
EXIT_STRICT_STOP = 4  # --strict stopped at the first rejected file


def _default_policy(out: str):
    """The policy OUT was ingested with (so re-running extends it), else the automatic role policy."""
    from pathlib import Path

    from pipeline.store.dataset import open_dataset
    from pipeline.rig.policy import load_policy
    from pipeline.store.targets import policy_from_manifest

    if (Path(out) / "manifest.json").is_file():
        return policy_from_manifest(open_dataset(out))
    return load_policy("auto")


@click.command("ingest")
@click.argument("libraries", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False),
              help="Dataset directory to create or extend.")
@click.option("--policy", default=None,
              help=f"Joint policy: a built-in name ({', '.join(builtin_policies())}) or a TOML policy file. "
                   "Default: the policy --out was ingested with when it exists, else 'auto' (every joint's role "
                   "from its name, the hierarchy and the rest pose: Mixamo, UE4/UE5, Rigify, CMU, 3ds Max Biped, "
                   "Daz, SMPL; for Mixamo it keeps exactly what 'mixamo' keeps).")
@click.option("--split", type=click.Choice(["none", "san"]), default="none", show_default=True,
              help="'san' also adds each standard character's SAN-split `<name>_m` variant, its clips split too.")
@click.option("--fps", type=click.FloatRange(min=0), default=30.0, show_default=True,
              help="Resample to this rate (60 -> 30 keeps every second frame); 0 keeps the native rate.")
@click.option("--character-from", type=click.Choice(["folder", "file"]), default="folder", show_default=True,
              help="Take the character name from the clip's folder, or from the file name (one file per character).")
@shared("--workers", "From the command line the cluster costs about 0.5 s (importing Dask 0.24 s, start "
                     "0.1 s, close 0.04 s, the workers' first files): on 2 cores, 2 workers ingest 2 Mixamo "
                     "characters (216 files) 1.2x faster than 1, 6 characters 1.4x, and the work itself "
                     "1.5-1.6x (what a large library approaches).")
@shared("--scheduler")
@click.option("--strict", is_flag=True, help="Stop at the first rejected file.")
@click.option("--shard-size", type=click.IntRange(min=1), default=64, show_default=True,
              help="Clips per Parquet shard.")
@shared("--quiet")
@click.option("--bind-frame", type=click.IntRange(min=0), default=None, metavar="N",
              help="Take every rig's bind pose from ingested frame N of the clip that defines its character "
                   "(0 for libraries whose files start with a calibration T-pose). Default: only rigs whose rest "
                   "pose is no pose (MotionBuilder layout) get one, from their straightest standing frame.")
def ingest_command(libraries, out, policy, split, fps, character_from, workers, scheduler, strict, shard_size, quiet,
                   bind_frame):
    """Ingest Mixamo-style BVH LIBRARIES (folders of <Character>/<Clip>.bvh, or files) into a
    Parquet dataset.

    Every input file becomes exactly one clip row or one reject row with a reason.
    Folders are searched recursively, following symbolic links; a file name that is
    not UTF-8 is recorded with \\xNN escapes. Re-running adds only files not yet in
    the dataset; a killed run is completed by the next one. One ingest at a time per
    dataset: a second one is refused while the first runs.

    \b
    Exit status: 0 every input file is a clip of the dataset; 3 some input
    files are reject rows (listed by `palum-batch inspect`), whether this run
    or an earlier one rejected them, so re-running the same command exits as
    the first run did; 4 --strict stopped at a rejected file; 1 the run could
    not start or stopped (bad option, unreadable policy, dataset of other
    options, no BVH file found, another process writing the dataset, a full
    disk). Archives (.tar.xz, .zip, ...) are skipped with a note: unpack them.
    """
    from pipeline.store.dataset import DatasetError
    from pipeline.scene.read import BlenderMissing
    from pipeline.store.discover import IngestError
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import PolicyError, load_policy
    from pipeline.store.progress import progress_bar

    try:
        joint_policy = load_policy(policy) if policy is not None else _default_policy(out)
    except (PolicyError, DatasetError) as error:
        raise click.ClickException(str(error)) from None

    bar = None
    started = time.perf_counter()

    def progress(result, summary):
        nonlocal bar
        if quiet:
            return
        if bar is None:
            bar = progress_bar(summary.files_seen - summary.files_skipped, "file", "ingest")
        bar.update(1)
        elapsed = max(time.perf_counter() - started, 1e-9)
        bar.set_postfix(clips_per_s=f"{summary.clips_written / elapsed:.1f}", rejects=summary.rejects_written)

    try:
        summary = ingest(libraries, out, joint_policy, fps=fps, split=split, character_from=character_from,
                         workers=workers, scheduler=scheduler, strict=strict, shard_size=shard_size,
                         progress=progress, bind_frame=bind_frame)
    except (IngestError, DatasetError, BlenderMissing) as error:
        raise click.ClickException(str(error)) from None
    except OSError as error:  # a full disk, a read-only folder: what was written stays consistent
        raise click.ClickException(f"{error.filename or out}: {error.strerror or error}; the files written so far "
                                   "are kept, and re-running ingest completes the dataset") from None
    finally:
        if bar is not None:
            bar.close()

    earlier = f" ({summary.rejects_earlier} of them rejects)" if summary.rejects_earlier else ""
    click.echo(f"{summary.dataset}: {counted(summary.clips_written, 'clip')} written, {summary.rejects_written} "
               f"rejected, {summary.files_skipped} already ingested{earlier}, of {counted(summary.files_seen, 'file')} "
               f"({counted(len(summary.characters), 'character')}, {summary.seconds:.1f}s)")
    for note in summary.notes:
        click.echo(f"note: {note}", err=True)
    if summary.escaped_names:
        click.echo(f"note: {summary.escaped_names} file name(s) are not UTF-8; recorded with \\xNN escapes for "
                   "the undecodable bytes (clip and character names too)", err=True)
    if summary.stopped_early:
        click.echo("stopped at the first rejected file (--strict); `palum-batch inspect` lists it", err=True)
        sys.exit(EXIT_STRICT_STOP)
    if summary.rejected_inputs:
        click.echo(f"{rejected_line(summary)}; `palum-batch inspect {out}` lists the reasons (exit status "
                   f"{EXIT_REJECTS})", err=True)
        sys.exit(EXIT_REJECTS)


def rejected_line(summary) -> str:
    """How many of the run's input files are reject rows, and which run rejected them."""
    files = counted(summary.rejected_inputs, "input file")
    if not summary.rejects_earlier:
        return f"{files} rejected"
    if not summary.rejects_written:
        return f"{files} rejected, by an earlier run (this run rejected none)"
    return f"{files} rejected: {summary.rejects_written} by this run, {summary.rejects_earlier} by an earlier run"


def _inspect_results(path, as_json: bool) -> None:
    """`inspect RESULTS`: verdict counts per target and per flag, and the worst rows."""
    from pipeline.quality.summary import results_quality

    summary = results_quality(path)
    if as_json:
        click.echo(json.dumps(summary, indent=1, sort_keys=True))
        return
    click.echo(f"{path}: {summary['summary']}")
    for title, table in (("target", summary["by_target"]), ("flag", summary["by_flag"])):
        if not table:
            continue
        click.echo("")
        click.echo(f"{title:<28} {'ok':>7} {'review':>7} {'bad':>7} {'error':>7}")
        for name, counts in table.items():
            click.echo(f"{name[:28]:<28} " + " ".join(f"{counts[v]:>7,}" for v in ("ok", "review", "bad", "error")))
    if summary["worst"]:
        click.echo("\nworst rows:")
        for row in summary["worst"]:
            click.echo(f"  {row['verdict']:<6} {row['source_character']}/{row['clip']} -> {row['target']}: "
                       f"{', '.join(row['flags'])}")


@click.command("inspect")
@click.argument("dataset", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary instead of the human one.")
def inspect_command(dataset, as_json):
    """Summarise an ingested DATASET: clips and joints per character, heights, groups,
    rejects with reasons, and the manifest.

    Given a RESULTS folder (`retarget`'s or `qa`'s) instead: its rows' quality verdicts (ok,
    review, bad, error) per target and per flag, and the worst rows."""
    from pipeline.store.dataset import DatasetError
    from pipeline.store.results import is_results_folder

    if is_results_folder(dataset):
        _inspect_results(dataset, as_json)
        return
    try:
        from pipeline.store.dataset import dataset_summary

        summary = dataset_summary(dataset)
    except DatasetError as error:
        raise click.ClickException(str(error)) from None
    if as_json:
        click.echo(json.dumps(summary, indent=1, sort_keys=True))
        return
    manifest = summary["manifest"]
    options = manifest.get("options", {})
    click.echo(f"{summary['dataset']}: {summary['clips']} clips, {len(summary['characters'])} characters, "
               f"{counted(len(summary['rejects']), 'reject')}")
    click.echo(f"policy {options.get('policy', {}).get('name')}, fps {options.get('fps')}, "
               f"split {options.get('split')}, dataset id {manifest.get('dataset_id')}"
               + ("" if manifest.get("complete", True) else "  (INCOMPLETE: re-run ingest to finish)"))
    click.echo("")
    click.echo(f"{'character':<20} {'clips':>6} {'joints':>7} {'of':>4} {'height':>8}  groups (joints each)")
    for name, info in summary["characters"].items():
        groups = " ".join(f"{g}:{len(j)}" for g, j in info["groups"].items())
        click.echo(f"{name:<20} {info['clips']:>6} {info['joint_count']:>7} {info['original_joint_count']:>4} "
                   f"{info['height']:>8.2f}  {groups}")
    for name, info in summary["characters"].items():
        click.echo(f"\n{name} joints: {', '.join(info['joints'])}")
    if summary["rejects"]:
        click.echo("\nrejects:")
        for reject in summary["rejects"]:
            click.echo(f"  {reject['reason']}")
