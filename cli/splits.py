"""``palum-batch splits``: the sc/uc x sm/um evaluation-split manifest of a dataset."""

from __future__ import annotations

import click


def format_split_table(manifest) -> str:
    """A per-scenario table of pair counts (intra, cross, total, excluded) of a SplitManifest."""
    from pipeline.splits import KINDS, SCENARIOS

    counts = manifest.counts
    header = ("scenario",) + KINDS + ("total", "excluded")
    rows = [header]
    for s in SCENARIOS:
        pairs = counts["pairs"][s]
        rows.append((s,) + tuple(str(pairs[k]) for k in KINDS)
                    + (str(pairs["total"]), str(counts["excluded_pairs"][s])))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(r[0].ljust(widths[0]) if i == 0 else r[i].rjust(widths[i])
                       for i in range(len(header))) for r in rows]
    train, test, motions = manifest.characters_train, manifest.characters_test, counts["motions"]
    lines.append("")
    lines.append(f"training clips: {counts['training_clips']} "
                 f"({len(train)} training characters x {motions['seen']} seen motions, "
                 f"less missing clips)")
    lines.append(f"characters: train {', '.join(train) or '-'}; "
                 f"test {', '.join(test) or '-'}")
    if manifest.characters_absent_optional:
        lines.append(f"absent optional characters: {', '.join(manifest.characters_absent_optional)}")
    if manifest.characters_ignored:
        lines.append(f"ignored (not in the spec): {', '.join(manifest.characters_ignored)}")
    lines.append(f"motions: {motions['seen']} seen, {motions['unseen']} unseen, "
                 f"{motions.get('validation', 0)} validation, {motions['excluded']} excluded")
    if counts.get("validation_pairs"):
        lines.append(f"validation pairs (training characters, validation motions; model selection "
                     f"only): {counts['validation_pairs']}")
    missing = manifest.missing_clips
    if missing:
        lines.append("missing clips: " + "; ".join(f"{c} lacks {len(v)}" for c, v in sorted(missing.items())))
    return "\n".join(lines)


@click.command("splits")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--spec", "spec_path", required=True, type=click.Path(dir_okay=False),
              help="Split spec (TOML): training and test characters, unseen motions, e.g. "
                   "data_manifests/mixamo.toml.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Where to write the split manifest (JSON), e.g. data_manifests/mixamo-splits.json.")
def splits_command(dataset: str, spec_path: str, out_path: str) -> None:
    """Write the evaluation-split manifest of DATASET (an ingested dataset directory).

    The spec names the training (seen) characters, the test (unseen) characters
    and the unseen motions (by name or by a seeded hash rule). The manifest lists
    the training clips (training characters x seen motions) and, for each scenario
    sc+sm, sc+um, uc+sm, uc+um (target character seen/unseen x motion
    seen/unseen), every evaluation pair: a source character's clip retargeted to
    another character that has the same clip, labelled intra- or cross-structural
    by topology. Pairs whose frame counts differ are listed as excluded.

    Reads only DATASET/clips/*.parquet (character, clip, frames),
    DATASET/skeletons.parquet (character, topology) and DATASET/manifest.json.
    The output is byte-identical for the same dataset and spec.

    Example:

        palum-batch splits DATASET --spec data_manifests/mixamo.toml --out data_manifests/mixamo-splits.json
    """
    from pipeline.splits import SplitError, SplitManifest, split_dataset, write_manifest

    try:
        manifest = SplitManifest.of(split_dataset(dataset, spec_path))
        write_manifest(manifest, out_path)
    except SplitError as exc:
        raise click.ClickException(str(exc)) from exc
    except OSError as exc:
        where = exc.filename if exc.filename is not None else out_path
        raise click.ClickException(f"{where}: {exc.strerror or exc}") from exc
    click.echo(format_split_table(manifest))
    click.echo(f"wrote {out_path}")
