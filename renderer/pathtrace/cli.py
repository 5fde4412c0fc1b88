"""``plantbake reference PLANT -o REF.exr``: a path-traced image of the original plant."""
from __future__ import annotations

import json
from pathlib import Path

import click

from pipeline.cli.options import material_option, parse_material_specs
from renderer.camera import make_camera
from renderer.cli import _lighting_opts, _progress, _save_png, _size, lighting_options
from renderer.lights import resolve_lighting
from renderer.pathtrace.metrics import tonemap_rgba
from renderer.pathtrace.sky import sky_with_sun
from renderer.pathtrace.source import reference_plant
from renderer.sky_sh import write_exr

DEFAULT_SIZE = "384x384"
DEFAULT_SPP = 64


def spp_option(f):
    return click.option("--spp", type=int, default=DEFAULT_SPP, show_default=True,
                        help="Path-traced samples per pixel.")(f)


@click.command("reference")
@click.argument("plant", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="EXR to write: linear radiance premultiplied by coverage, alpha = coverage.")
@lighting_options
@spp_option
@click.option("--seed", type=int, default=0, show_default=True, help="Sampler seed.")
@click.option("--max-depth", type=int, default=None, help="Scattering events per path (default 12).")
@click.option("--png", type=click.Path(dir_okay=False), default=None,
              help="Also write the tone-mapped picture (the renderer's exposure and curve).")
@material_option
@click.option("--json", "as_json", is_flag=True, help="Print stats as JSON on stdout.")
@click.option("-q", "--quiet", is_flag=True)
def reference_cmd(plant, output, spp, seed, max_depth, png, material_specs, as_json, quiet, **kw):
    """Path-trace the ORIGINAL plant (a plant file or an asset's stored original) with Mitsuba 3
    under the same sky, sun and camera as `plantbake render` (optional extra: [reference])."""
    # the Mitsuba modules are heavy and optional: imported only when the command runs
    from renderer.pathtrace.render import render_reference

    w, h = _size(DEFAULT_SIZE if kw["size"] == "800x600" else kw["size"])
    pl, lights = reference_plant(plant, parse_material_specs(material_specs) or None)
    cam = make_camera(kw["camera"], pl.bounds(), w / h, kw["fov"],
                      plant if str(plant).lower().endswith((".usda", ".usd", ".usdc")) else None)
    lt = resolve_lighting(lights, _lighting_opts(kw))
    _progress(f"path tracing {w}x{h} at {spp} spp", quiet)
    img, stats = render_reference(pl, sky_with_sun(lt), cam, (w, h), spp, seed, max_depth)
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    write_exr(output, img)
    if png:
        _save_png(tonemap_rgba(img, kw["exposure"]), Path(png), alpha=True)
    info = {"output": str(output), "png": png, "camera": cam.spec, "stats": stats,
            "coverage": float(img[..., 3].mean()),
            "lighting": dict(lt.description), "triangles": pl.n_faces}
    if as_json:
        click.echo(json.dumps(info, default=str, indent=2))
    else:
        click.echo(f"wrote {output} ({stats['render_s']:.1f} s, {spp} spp)")
