"""``plantbake bench accuracy`` (see the package docstring)."""
from __future__ import annotations

import json
from pathlib import Path

import click

from pipeline.errors import SettingsError
from bench.accuracy.pathtraced import DEFAULT_SPP
from pipeline.limits import check_int
from bench.accuracy.reference import _plain
from bench.accuracy.report import table_lines
from bench.accuracy.runner import run_bench
from bench.accuracy.settings import KNOBS, REFERENCE, TEXELS_BASE, _parse_knobs, parse_base


@click.command("accuracy")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "report_dir", required=True, type=click.Path(file_okay=False),
              help="Report folder: report.md, report.json, plots, reference/ cache.")
@click.option("--quick", is_flag=True, help="Fewer values per knob (samples 64..1024), smaller reference, "
              "presets left out unless named in --knobs.")
@click.option("--knobs", default=None, help=f"Comma list of knobs to sweep (default all: {','.join(KNOBS)}).")
@click.option("--reference-samples", type=int, default=None,
              help=f"Rays per point of the converged reference (default {REFERENCE['full']}, quick {REFERENCE['quick']}).")
@click.option("--texels-base", type=int, default=None,
              help=f"Billboard texels of the baseline bake (default {TEXELS_BASE['full']}, quick {TEXELS_BASE['quick']}).")
@click.option("--base", "base", multiple=True, metavar="KNOB=VALUE",
              help="Override the baseline (repeatable), e.g. --base bounces=3 --base epsilon=0.01.")
@click.option("--size", type=int, default=256, show_default=True, help="Image side in pixels.")
@click.option("--views", type=int, default=4, show_default=True, help="Orbit views per lighting.")
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default="opencl", show_default=True)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Also write the JSON here.")
@click.option("--json", "as_json", is_flag=True, help="Print the JSON report instead of the table.")
@click.option("--pathtraced-spp", type=int, default=DEFAULT_SPP, show_default=True,
              help="Samples per pixel (per seed) of the path-traced reference every setting is also "
                   "measured against; 0 leaves it out.")
def cmd(input_path, report_dir, quick, knobs, reference_samples, texels_base, base, size, views, backend,
        no_plots, json_out, as_json, pathtraced_spp):
    """Sweep the accuracy knobs of a bake of INPUT: time, memory, size and error per setting."""
    knob_list = _parse_knobs(knobs)
    if reference_samples is not None and not 16 <= reference_samples <= 1 << 20:
        raise SettingsError(f"--reference-samples {reference_samples} must be in 16..1048576")
    if texels_base is not None and not 1024 <= texels_base <= 1 << 24:
        raise SettingsError(f"--texels-base {texels_base} must be in 1024..16777216")
    if not 32 <= size <= 2048:
        raise SettingsError(f"--size {size} must be in 32..2048")
    if pathtraced_spp:
        check_int("spp", pathtraced_spp, "--pathtraced-spp")
    if not 1 <= views <= 16:
        raise SettingsError(f"--views {views} must be in 1..16")
    report = run_bench(Path(input_path), Path(report_dir), quick, knob_list, reference_samples, size,
                       views, texels_base, backend, plots=not no_plots, base=parse_base(base),
                       pathtraced_spp=pathtraced_spp)
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(_plain(report), indent=1))
    if as_json:
        click.echo(json.dumps(_plain(report), indent=1))
    else:
        click.echo("\n".join(table_lines(report)))
        click.echo(f"report: {Path(report_dir) / 'report.md'}")
