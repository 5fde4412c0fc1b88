"""``plantbake render``, ``plantbake compare`` and ``plantbake view``."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click
import numpy as np

from pipeline.cli.options import material_option, parse_material_specs
from pipeline.errors import SettingsError, output_error
from pipeline.limits import check_int
from pipeline.export.usd_read import read_asset
from renderer.camera import parse_orbit
from renderer.lod_overlay import lod_overlay as lod_overlay_image
from renderer.options import (flat_shadows_option, lighting_options, lighting_opts, msaa_option, parse_size,
                              relief_shadow_steps_option,
                              relief_option, supersample_option,
                              render_settings, save_png)
from renderer.pathtrace.sky import sky_with_sun


# the shared option helpers live one level down (renderer/options.py, also the viewer's);
# the private names stay for the modules that import them from here
_size, _lighting_opts, _settings, _save_png = parse_size, lighting_opts, render_settings, save_png


class _Outputs:
    """The files one command writes: each is written to a hidden name beside its target
    (folders made, so a bad output path fails before any rendering), and all are renamed into
    place together at the end. On any error none is left: no ``ok.png`` beside a failed
    ``--linear badpath/x.exr``."""

    def __init__(self) -> None:
        self.staged: list[tuple[Path, Path]] = []

    def stage(self, path) -> Path:
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise output_error(exc, path) from None
        tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
        self.staged.append((tmp, path))
        return tmp

    def __enter__(self) -> "_Outputs":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            for tmp, final in self.staged:
                os.replace(tmp, final)
        else:
            for tmp, _ in self.staged:
                tmp.unlink(missing_ok=True)
            if isinstance(exc, OSError):  # a full disk while writing: one line, not a traceback
                raise output_error(exc, self.staged[0][1] if self.staged else ".") from None


def _progress(msg: str, quiet: bool):
    if not quiet:
        click.echo(msg, err=True)


@click.command("render")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="PNG to write.")
@click.option("--lod", type=click.Choice(["billboards", "original", "auto"]), default="billboards", show_default=True,
              help="Level of detail: force one, or auto per instance from its projected size.")
@click.option("--lod-pixels", type=float, default=None,
              help="auto: projected diameter in pixels below which billboards replace the original "
                   "(coarser clouds take over further down; docs/renderer.md). Default 150.")
@click.option("--lod-band", type=float, default=None,
              help="auto: cross-fade band, a factor (1 + band) either side of each switch (0: hard).")
@click.option("--lod-overlay", type=click.Path(dir_okay=False), default=None,
              help="Also write a PNG of the frame with plants tinted by level of detail (original "
                   "green, billboards blue, coarse orange, far red).")
@lighting_options
@msaa_option
@supersample_option
@relief_option
@flat_shadows_option
@relief_shadow_steps_option
@click.option("--linear", type=click.Path(dir_okay=False), default=None,
              help="Also write linear radiance as EXR (no tone mapping, alpha = coverage).")
@click.option("--no-background", is_flag=True, help="Transparent background (PNG alpha = coverage).")
@click.option("--times", default=None, help="Time-lapse: 06:00..20:00 (with --frames) or a comma list.")
@click.option("--frames", type=int, default=8, show_default=True, help="Frames of a --times range.")
@click.option("--save-environment", type=click.Path(dir_okay=False), default=None,
              help="Write the lat-long sky used (with the sun disk) as a float EXR.")
@material_option
@click.option("--json", "as_json", is_flag=True, help="Print stats as JSON on stdout.")
@click.option("-q", "--quiet", is_flag=True)
def render_cmd(scene, output, lod, lod_pixels, lod_band, lod_overlay, linear, no_background, times, frames, save_environment, material_specs,
               as_json, quiet, **kw):
    """Render an asset or forest SCENE (.usda) under daylight or an HDR environment."""
    lod_extra = {k: v for k, v in (("lod_pixels", lod_pixels), ("lod_band", lod_band)) if v is not None}
    st = render_settings(kw, lod, not no_background, **lod_extra)
    materials = parse_material_specs(material_specs)
    if times:
        info = _render_timelapse(scene, output, times, frames, materials, st, quiet, kw)
    else:
        with _Outputs() as outputs:
            staged = {"png": outputs.stage(output),
                      "linear": outputs.stage(linear) if linear else None,
                      "environment": outputs.stage(save_environment) if save_environment else None,
                      "lod_overlay": outputs.stage(lod_overlay) if lod_overlay else None}
            info = _render_still(scene, lod, no_background, staged, materials, st, quiet, kw)
        info.update({"output": str(output), "linear": linear})
    if as_json:
        click.echo(json.dumps(info, default=str, indent=2))
    else:
        click.echo(f"wrote {info.get('animation', info.get('output'))}")


def _load(scene, materials, st, quiet, kw):
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.camera import make_camera
    from renderer.scene import load_scene

    _progress(f"loading {scene}", quiet)
    sc = load_scene(scene, materials or None)
    for p in sc.prototypes:
        for w in p.info.get("warnings", []):
            _progress(f"warning: {p.name}: {w}", quiet)
    cam = make_camera(kw["camera"], sc.plant_bounds(), st.width / st.height, kw["fov"], scene, sc.bounds())
    return sc, cam


def _render_timelapse(scene, output, times, frames, materials, st, quiet, kw) -> dict:
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.lights import resolve_lighting
    from renderer.render import Renderer
    from renderer.timelapse import parse_times, write_timelapse

    sc, cam = _load(scene, materials, st, quiet, kw)
    r = Renderer()
    tl = parse_times(times, frames)
    imgs = []
    for i, t in enumerate(tl):
        _progress(f"frame {i + 1}/{len(tl)} {t}", quiet)
        res = r.render(sc, resolve_lighting(sc.lights, _lighting_opts(kw, time=t)), cam, st)
        imgs.append(res.image)
    info = write_timelapse(imgs, Path(output), tl)
    info.update({"times": tl, "camera": cam.spec})
    return info


def _render_still(scene, lod, no_background, staged, materials, st, quiet, kw) -> dict:
    """One frame into the staged files (``_Outputs``): PNG, optional linear EXR and sky EXR."""
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.lights import resolve_lighting
    from renderer.render import Renderer
    from renderer.sky_sh import write_exr

    sc, cam = _load(scene, materials, st, quiet, kw)
    lt = resolve_lighting(sc.lights, _lighting_opts(kw))
    _progress(f"rendering {st.width}x{st.height} {lod}", quiet)
    r = Renderer()
    res = r.render(sc, lt, cam, st)
    if staged.get("lod_overlay"):
        levels = max([2 + len(p.coarse) for p in sc.prototypes] or [2])
        _save_png(lod_overlay_image(r, sc, lt, cam, st, levels), staged["lod_overlay"], alpha=False)
    if not np.all(np.isfinite(res.linear)):
        raise SettingsError("render produced non-finite pixels")
    _save_png(res.image, staged["png"], alpha=no_background)
    if staged["linear"]:
        write_exr(staged["linear"], res.linear)
    if staged["environment"]:
        write_exr(staged["environment"], sky_with_sun(lt, lt.background.shape[1]))
    return {"camera": cam.spec, "stats": res.stats, "lighting": dict(lt.description)}


@click.command("compare")
@click.argument("asset", type=click.Path(dir_okay=False))
@click.option("--views", type=int, default=8, show_default=True, help="Orbit views around the plant.")
@click.option("--times", default="07:00,12:00,18:30", show_default=True, help="Comma list of times.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="Side-by-side picture (original | billboards | FLIP error), default ASSET_compare.png.")
@click.option("--json", "as_json", is_flag=True)
@click.option("--reference", "reference", type=click.Choice(["self", "pathtraced"]), default="self",
              show_default=True, help="self: billboards against the renderer's own original LoD; "
              "pathtraced: both LoDs against a path-traced render of the original plant.")
@click.option("--spp", type=int, default=64, show_default=True, help="Samples per pixel of each pathtraced reference.")
@click.option("--elevations", default=None, help="Comma list of orbit elevations (pathtraced; default the camera's, 20).")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              help="Folder caching pathtraced references (per plant, sky, view, spp, seed).")
@lighting_options
@msaa_option
@supersample_option
@relief_option
@flat_shadows_option
@relief_shadow_steps_option
@material_option
@click.option("-q", "--quiet", is_flag=True)
def compare_cmd(asset, views, times, output, as_json, reference, spp, elevations, cache_dir,
                material_specs, quiet, **kw):
    """Billboards against the original mesh of ASSET (or both LoDs against a path-traced
    reference): FLIP per view and overall, over the plant's pixels."""
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.compare import compare_lods
    from renderer.lights import resolve_lighting
    from renderer.scene import load_scene
    from renderer.timelapse import parse_times

    if not 1 <= views <= 64:
        raise SettingsError(f"--views {views} must be 1..64")
    if kw["size"] == "800x600":
        kw["size"] = "256x256"
    st = _settings(kw)
    sc = load_scene(asset, parse_material_specs(material_specs) or None)
    tl = parse_times(times, 2)
    if reference == "pathtraced":
        if material_specs:
            raise SettingsError("--material with --reference pathtraced: re-bake with --material instead")
        if kw["environment"]:
            tl = ["environment"]
        lights = {t: resolve_lighting(sc.lights, _lighting_opts(kw, time=None if t == "environment" else t))
                  for t in tl}
        _compare_pathtraced(asset, sc, lights, views, elevations, spp, cache_dir, output, as_json, quiet, st, kw)
        return
    lights = {t: resolve_lighting(sc.lights, _lighting_opts(kw, time=t)) for t in tl}
    _progress(f"comparing {len(tl)} times x {views} views", quiet)
    res = compare_lods(sc, lights, views, kw["camera"], kw["fov"], (st.width, st.height),
                       settings=st, stage_path=asset)
    out = Path(output) if output else Path(asset).with_name(Path(asset).stem + "_compare.png")
    if res.picture is not None:
        with _Outputs() as outputs:
            _save_png(res.picture, outputs.stage(out), alpha=False)
    d = res.to_dict()
    d["picture"] = str(out)
    if as_json:
        click.echo(json.dumps(d, indent=2))
    else:
        click.echo(f"{'time':>6} {'view':>4} {'FLIP':>7} {'FLIP(plant)':>11} {'PSNR dB':>8}")
        for v in res.views:
            click.echo(f"{v['time']:>6} {v['view']:>4} {v['flip_mean']:7.4f} {v['flip_mean_plant']:11.4f} {v['psnr_db']:8.2f}")
        o = res.overall
        click.echo(f"overall FLIP over the plant's pixels {o['flip_mean_plant']:.4f} (whole image "
                   f"{o['flip_mean']:.4f}), PSNR {o['psnr_db']:.2f} dB; picture {out}")


def _compare_pathtraced(asset, sc, lights, views, elevations, spp, cache_dir, output, as_json, quiet, st, kw):
    # the path tracer (Mitsuba) is a heavy optional extra: imported only in this mode
    from renderer.pathtrace.compare import SCALES, compare_reference, orbit_views

    check_int("spp", spp, "--spp")
    cam = kw["camera"]
    if cam and cam.startswith("/"):
        raise SettingsError("--reference pathtraced takes orbit cameras only")
    az0, el, dist = parse_orbit(cam) if cam else (0.0, 20.0, 1.05)
    try:
        els = [float(v) for v in elevations.split(",")] if elevations else [el]
    except ValueError:
        raise SettingsError(f"--elevations {elevations!r} is not a comma list of degrees") from None
    cams = orbit_views(sc, views, els, az0, dist, kw["fov"], st.width / st.height)
    _progress(f"path-traced comparison: {len(lights)} lighting(s) x {len(cams)} views, {spp} spp x 2 seeds", quiet)
    plant = read_asset(asset).plant
    res = compare_reference(sc, plant, lights, cams, (st.width, st.height), spp, settings=st,
                            cache_dir=cache_dir)
    out = Path(output) if output else Path(asset).with_name(Path(asset).stem + "_reference.png")
    if res["picture"] is not None:
        _save_png(res["picture"], out, alpha=False)
    d = {k: v for k, v in res.items() if k != "picture"}
    d["picture"] = str(out)
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(f"{'time':>11} {'view':>4} {'x':>2} {'lod':>10} {'FLIP':>14} {'coverage':>14} {'IoU':>14} {'luminance':>14}")
    for v in res["views"]:
        for f in SCALES:
            e = v["scales"][str(f)]
            for lod in ("original", "billboards"):
                m = e[lod]
                cells = [f"{m[k]:6.3f}{'' if m[k + '_resolved'] else '?'} ({m[k + '_floor']:.3f})"
                         for k in ("flip", "coverage_ratio", "iou", "luminance_ratio")]
                click.echo(f"{v['time']:>11} {v['view']:>4} {f:>2} {lod:>10} " + " ".join(f"{c:>14}" for c in cells))
    click.echo("figures: value (noise floor between two reference seeds); '?' = not resolved "
               f"(closer than 2x its floor); picture {out} (reference | original | billboards)")


@click.command("view")
@click.argument("scene", type=click.Path(dir_okay=False))
@lighting_options
@msaa_option
@relief_option
@flat_shadows_option
@relief_shadow_steps_option
@click.option("--log", is_flag=True, help="Print each frame's status line (frame and pass times) on stdout.")
def view_cmd(scene, log, **kw):
    """Interactive window (needs a display): arrows orbit, +/- zoom, [ ] time of day,
    w weather, l level of detail (billboards, original, auto), s sun mode, q quit."""
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.context import has_display

    if not has_display():
        click.echo("plantbake: error: view needs a display (DISPLAY / WAYLAND_DISPLAY unset); "
                   "use 'plantbake render' headless", err=True)
        sys.exit(2)
    # imported when the command runs: keeps `plantbake --help` fast
    from renderer.viewer import run_viewer

    run_viewer(scene, kw, log)
