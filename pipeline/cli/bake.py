"""``plantbake bake INPUT -o OUTDIR``: every stage, one validated USD asset in OUTDIR/<name>/."""
from __future__ import annotations

import json
import time

import click

from pipeline.cli.options import (force_options, material_option, merge_material_overrides,
                                      parse_force, parse_material_specs)

EFFECTS = ("shadowing", "translucency", "interreflection")


class _StageProgress:
    """One line per stage on stderr ('[3/8] transfer ... 12.3 s, 410 MB'), plus throttled
    percentage lines for the long stages."""

    def __init__(self, quiet: bool = False):
        # imported when the command runs: keeps `plantbake --help` fast
        from pipeline.job import STAGES

        self.stages = STAGES
        self.quiet = quiet
        self._last = 0.0

    def __call__(self, stage: str, event: str, info: dict) -> None:
        if self.quiet:
            return
        n = self.stages.index(stage) + 1 if stage in self.stages else 0
        tag = f"[{n}/{len(self.stages)}] {stage}"
        if event == "start":
            click.echo(f"{tag} ...", err=True)
        elif event == "progress":
            now = time.monotonic()
            if now - self._last >= 2.0 or info.get("fraction", 0) >= 1.0:
                self._last = now
                click.echo(f"      {stage} {100 * info.get('fraction', 0):5.1f}%  {info.get('message', '')}",
                           err=True)
        elif event == "done":
            click.echo(f"{tag} done: {info['seconds']:.2f} s, peak {info['peak_rss_mb']:.0f} MB",
                       err=True)


def _parse_effects(value: str | None) -> dict:
    """'shadowing,translucency' -> those on, the other effects off; 'none' -> all off."""
    if value is None:
        return {}
    names = [v.strip() for v in value.split(",") if v.strip()]
    if names == ["none"]:
        names = []
    bad = [n for n in names if n not in EFFECTS]
    if bad:
        raise click.BadParameter(f"unknown effect(s) {', '.join(bad)} (use {', '.join(EFFECTS)} "
                                 f"or 'none')", param_hint="--effects")
    return {e: e in names for e in EFFECTS}


@click.command(name="bake")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder; the asset is published atomically as OUTDIR/<name>/.")
@click.option("--quality", type=click.Choice(["draft", "default", "high"]), default=None,
              help="Quality preset (default: 'default', or the settings file's).")
@click.option("--scene", type=click.Path(dir_okay=False), default=None,
              help="Scene profile (TOML) the asset will be lit and seen in.")
@click.option("--settings", "settings_file", type=click.Path(dir_okay=False), default=None,
              help="Job settings JSON (JobSettings.to_dict() format); flags override it.")
@click.option("--name", default=None, help="Asset name (default: the input's file stem).")
@click.option("--epsilon", type=float, default=None,
              help="Billboard-cloud error bound as a fraction of the plant's diameter "
                   "(Decoret's epsilon; default: the quality preset's, 0.04 draft, 0.015 default, 0.01 high).")
@click.option("--billboards", type=int, default=None,
              help="Billboard count instead of an error bound.")
@click.option("--bark", type=click.Choice(["auto", "billboard", "mesh"]), default=None,
              help="Bark on billboards or kept as a mesh (default: the quality preset's, mesh for "
                   "default and high, at up to 2,000 bark triangles an instance; auto for draft: "
                   "thin twigs on billboards). docs/accuracy/ground-truth.md.")
@click.option("--max-angle", type=float, default=None, metavar="DEGREES",
              help="Angle bound of the billboard cloud: a plane carries only faces within this angle "
                   "of its normal (default: the quality preset's, 30 default and high, 45 draft: "
                   "fewer billboards, leafy crowns too bright in the sun).")
@click.option("--texels", type=int, default=None, metavar="N",
              help="Billboard texels of the main cloud in all (default: 2**20, and with the "
                   "default and high presets at least 352 texels across the plant's "
                   "diameter, about one a pixel where the plant fills a 384 px frame; N "
                   "replaces both).")
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default=None,
              help="Transfer ray tracer: the OpenCL kernels (default) or Embree (embreex), e.g. "
                   "where the OpenCL driver cannot compile for the CPU.")
@click.option("--sun-table/--no-sun-table", "sun_table", default=None,
              help="Bake the billboards' own sun shadow per texel for a table of sun directions, "
                   "traced against the original plant (needs self-shadowing), or never. Default: "
                   "where the billboards are drawn flat (no relief) or their cards are crowded (8 "
                   "squared diameters of card area or more); sparse relief billboards take it "
                   "from the shadow map on the sun ray through the surface seen.")
@click.option("--sun-table-scale", "sun_table_scale", type=int, default=None, metavar="N",
              help="The sun table's texel in colour texels a side, a power of two from 2 to 32 "
                   "(default preset: 8). Finer follows the shadow between leaves closer, for more "
                   "storage (BakeSettings.sun_table_scale).")
@click.option("--relief", "relief", type=click.Choice(["auto", "always", "never"]), default=None,
              help="The billboards' relief (each texel's height above its plane, which the "
                   "renderer draws the leaves at; docs/renderer.md): auto (default) keeps it where "
                   "the billboards' slab is 8 texels thick or more, never bakes flat billboards.")
@click.option("--effects", default=None, metavar="LIST",
              help="Comma list of effects to simulate (shadowing, translucency, "
                   "interreflection) or 'none'; the others are forced off.")
@force_options
@material_option
@click.option("--contact-sheet", is_flag=True, help="Also render a contact sheet into the asset.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def bake_cmd(input_path, outdir, quality, scene, settings_file, name, epsilon, billboards, bark, max_angle,
             texels, backend, sun_table, sun_table_scale, relief, effects, material_specs, contact_sheet, as_json, quiet,
             **force_flags):
    """Bake INPUT (OBJ, glTF/GLB, USD, PLY plant) into a relightable billboard-cloud USD asset:
    load, clean up, plan, transfer, cluster, bake textures, export, validate."""
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.errors import SettingsError
    from pipeline.job import JobSettings, bake_asset

    if epsilon is not None and billboards is not None:
        raise click.UsageError("give --epsilon or --billboards, not both")
    settings = JobSettings.from_file(settings_file) if settings_file else JobSettings()
    d = settings.to_dict()
    if quality:
        d["quality"] = quality
    if scene:
        d["scene"] = scene
    if name:
        d["name"] = name
    if contact_sheet:
        d["contact_sheet"] = True
    force = dict(d.get("force") or {})
    force.update(_parse_effects(effects))
    force.update(parse_force(force_flags))
    d["force"] = force
    materials = parse_material_specs(material_specs)
    if materials:  # through JobSettings.load into LoadSettings.material_overrides (and the manifest)
        load = dict(d.get("load") or {})
        load["material_overrides"] = merge_material_overrides(load.get("material_overrides"), materials)
        d["load"] = load
    if epsilon is not None:
        if not (epsilon > 0):
            raise SettingsError(f"--epsilon must be a positive fraction of the diameter, got {epsilon}")
        d["cluster"] = {**d.get("cluster", {}), "epsilon": epsilon, "billboards": None}
    if billboards is not None:
        if billboards < 1:
            raise SettingsError(f"--billboards must be at least 1, got {billboards}")
        d["cluster"] = {**d.get("cluster", {}), "billboards": billboards}
    if bark is not None:
        d["cluster"] = {**d.get("cluster", {}), "bark": bark}
    if max_angle is not None:
        d["cluster"] = {**d.get("cluster", {}), "max_angle": max_angle}
    if sun_table is not None:
        d["bake"] = {**d.get("bake", {}), "sun_table": sun_table}
    if sun_table_scale is not None:
        d["bake"] = {**d.get("bake", {}), "sun_table_scale": sun_table_scale}  # validated by BakeSettings
    if relief is not None:
        d["bake"] = {**d.get("bake", {}), "relief": relief}
    if backend is not None:
        d["transfer"] = {**d.get("transfer", {}), "backend": backend}
    if texels is not None:  # BakeSettings.validate names the range
        d["bake"] = {**d.get("bake", {}), "target_texels": texels}
    result = bake_asset(input_path, outdir, JobSettings.from_dict(d),
                        progress=_StageProgress(quiet))
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
        return
    s = result.manifest.get("statistics", {})
    click.echo(f"{result.usda_path}")
    click.echo(f"  {s.get('triangles_in', 0)} triangles -> {s.get('billboards', 0)} billboards + "
               f"{s.get('bark_triangles', 0)} bark triangles; max error {s.get('max_error_m', 0):.4f} m; "
               f"textures {s.get('texture_bytes', 0) / 1e6:.1f} MB; {result.seconds:.1f} s")
    for w in result.warnings:
        click.echo(f"  warning: {w}", err=True)
