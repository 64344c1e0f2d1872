"""`palum-batch review`: the static review page of a results folder (issue 18, item 4)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("review")
@click.argument("results", type=click.Path(file_okay=False))
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="Folder for the page: OUT/index.html, its script and style, and OUT/clips/<n>.js.")
@click.option("--title", default=None, help="The page's title. Default: palum-batch review: <RESULTS folder name>.")
def review_command(results, out, title):
    """Write a static review page of RESULTS to OUT: every row's verdict and signals in a table, and each row's source and output playing side by side.

    The page opens from disk (file://) in any browser, offline: no server, nothing fetched. The
    table sorts by any column (click its header; again for descending) and filters by verdict,
    target, source character and mark, a page of 100 rows at a time. Clicking a row plays its
    source and output as stick figures (coloured by body part, each scaled to its own height, the
    camera following the root). Mark rows accepted or rejected (kept in the browser's
    localStorage for this page) and export the marks as CSV or JSON. Motion is stored at 30
    frames a second at most, positions quantised to 16 bits of the clip's bounding box.

    \b
    Example:
      palum-batch review work/results --out work/review
      # then open work/review/index.html
    """
    from pipeline.quality.review import write_review
    from pipeline.quality.review_rows import review_rows

    counted = [0]

    def progress(done: int) -> None:
        counted[0] = done

    try:
        rows, signals = review_rows(results)
        index = write_review(rows, out, signals=signals, progress=progress,
                             title=title or f"palum-batch review: {Path(results).resolve().name}")
    except (ValueError, KeyError) as error:
        message = str(error.args[0] if isinstance(error, KeyError) and error.args else error)
        raise click.ClickException(message if str(results) in message else f"{results}: {message}") from None
    except OSError as error:
        raise click.ClickException(f"{error.filename or results}: {error.strerror or error}") from None
    folder = index.parent
    total = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    clips = sum(1 for _ in (folder / "clips").glob("*.js"))
    n = counted[0]
    click.echo(f"wrote {index} ({index.stat().st_size:,} bytes; {n:,} row{'' if n == 1 else 's'}, "
               f"{clips:,} with motion; {total:,} bytes in {folder})")
    click.echo(f"open {index.resolve().as_uri()}")
