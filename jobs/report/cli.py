"""``plantbake report OUTDIR -o REPORT_DIR``: the static HTML report of a batch output folder."""
from __future__ import annotations

import json
import sys

import click

from jobs.report.build import build_report
from jobs.report.thumbnails import MAX_SIZE, MIN_SIZE, ThumbnailSettings


def progress_printer(quiet: bool):
    """``build_report``'s progress callback for a command line (batch reuses it): one line per
    asset on a pipe or log, one updating line on a terminal; None when quiet."""
    if quiet:
        return None
    tty = sys.stderr.isatty()

    def show(done: int, total: int, name: str, how: str) -> None:
        line = f"thumbnails {done}/{total}: {name} ({how})"
        if tty:
            click.echo(f"\r\033[K{line}", err=True, nl=done == total)
        else:
            click.echo(line, err=True)

    return show


@click.command("report")
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("-o", "--output", "report_dir", type=click.Path(file_okay=False), default=None,
              help="report folder (default: OUTDIR/report); open its index.html")
@click.option("--size", type=click.IntRange(MIN_SIZE, MAX_SIZE), default=ThumbnailSettings.size,
              show_default=True, help="thumbnail side in pixels")
@click.option("--no-render", is_flag=True,
              help="never render: use cached thumbnails only (assets without show none)")
@click.option("--queue", "queue_url", default=None,
              help="the batch's queue URL when it is not the embedded one in OUTDIR (Redis)")
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON on stdout")
@click.option("-q", "--quiet", is_flag=True, help="no progress lines")
def report_cmd(outdir, report_dir, size, no_render, queue_url, as_json, quiet):
    """Write a static HTML report of the converted library in OUTDIR: one card per asset
    (billboards beside the original at two distances and two times of day, image error,
    triangles, billboards, texture MB, bake seconds per stage, peak memory, the effect plan's
    reasons, warnings), the failed inputs with their reason, a sortable table and totals.

    Thumbnails are cached beside each asset (OUTDIR/<asset>/.report/): a re-run renders only
    assets that changed.
    """
    summary = build_report(outdir, report_dir, size=size, render=not no_render,
                           queue_url=queue_url, progress=progress_printer(quiet or as_json))
    if as_json:
        click.echo(json.dumps(summary, indent=1))
    else:
        t = summary["thumbnails"]
        click.echo(f"wrote {summary['report']}: {summary['assets']} asset(s), "
                   f"{summary['failed']} failed; thumbnails {t['rendered']} rendered, "
                   f"{t['cached']} cached ({summary['seconds']:.1f} s)")
