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
from renderer.pathtrace.sky import sky_with_sun


def _size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise SettingsError(f"--size {s!r} is not WxH") from None
    if not (8 <= w <= 16384 and 8 <= h <= 16384):
        raise SettingsError(f"--size {s} is outside 8..16384")
    return w, h


def lighting_options(f):
    """Daylight, environment and camera flags shared by render, compare and view."""
    opts = [
        click.option("--date", default=None, help="YYYY-MM-DD (default: the scene's, else 2026-06-21)."),
        click.option("--time", "time_", default=None, help="HH:MM local solar time (default: the scene's, else 12:00)."),
        click.option("--latitude", type=float, default=None, help="Degrees north (default 48)."),
        click.option("--longitude", type=float, default=None, help="Degrees east; with --timezone, --time is clock time."),
        click.option("--timezone", type=float, default=None, help="Hours east of UTC for clock time."),
        click.option("--weather", type=click.Choice(["clear", "hazy", "overcast"]), default=None),
        click.option("--environment", type=click.Path(dir_okay=False), default=None,
                     help="HDR lat-long sky (EXR/HDR, OpenEXR orientation) instead of the analytic sky."),
        click.option("--environment-rotation", type=float, default=0.0, help="Degrees about +Y."),
        click.option("--environment-intensity", type=float, default=1.0, help="Scale on the environment."),
        click.option("--sun", "sun_choice", type=click.Choice(["auto", "split", "daylight", "none"]), default="auto",
                     help="Sun source: scene DistantLight / split off the HDR / daylight model / none."),
        click.option("--sh-window", type=click.Choice(["lanczos", "hanning", "none"]), default="lanczos",
                     help="SH windowing against ringing."),
        click.option("--camera", default=None, help="orbit:AZ,EL[,DIST] or a UsdGeomCamera prim path."),
        click.option("--fov", type=float, default=None, help="Vertical field of view, degrees (default 40)."),
        click.option("--size", default="800x600", show_default=True, help="Image size WxH."),
        click.option("--exposure", type=float, default=None, help="Exposure (1/(kcd/m^2)), default 0.08."),
        click.option("--sun-mode", type=click.Choice(["transfer", "paper"]), default="transfer",
                     help="Sun term: transfer in the sun direction x shadow map, or the paper's "
                          "simpler rule (shadow attenuates the SH term)."),
        click.option("--shadow-size", type=int, default=2048, show_default=True),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _lighting_opts(kw, **over):
    from renderer.lights import LightingOptions

    return LightingOptions(date=kw["date"], time=over.get("time", kw["time_"]), latitude=kw["latitude"],
                           longitude=kw["longitude"], timezone=kw["timezone"], weather=kw["weather"],
                           environment=kw["environment"], environment_rotation=kw["environment_rotation"],
                           environment_intensity=kw["environment_intensity"], sun=kw["sun_choice"],
                           window=kw["sh_window"])


def _settings(kw, lod="billboards", background=True):
    from renderer.render import DEFAULT_EXPOSURE, RenderSettings

    w, h = _size(kw["size"])
    return RenderSettings(w, h, lod=lod, exposure=kw["exposure"] or DEFAULT_EXPOSURE,
                          shadow_size=kw["shadow_size"], sun_mode=kw["sun_mode"],
                          background=background).validate()


def _save_png(img: np.ndarray, path: Path, alpha: bool) -> None:
    """Write the PNG at ``path`` (a staged name from ``_Outputs``)."""
    from PIL import Image

    Image.fromarray(img if alpha else img[..., :3]).save(path, format="PNG")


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
@click.option("--lod", type=click.Choice(["billboards", "original"]), default="billboards", show_default=True)
@lighting_options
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
def render_cmd(scene, output, lod, linear, no_background, times, frames, save_environment, material_specs,
               as_json, quiet, **kw):
    """Render an asset or forest SCENE (.usda) under daylight or an HDR environment."""
    st = _settings(kw, lod, not no_background)
    materials = parse_material_specs(material_specs)
    if times:
        info = _render_timelapse(scene, output, times, frames, materials, st, quiet, kw)
    else:
        with _Outputs() as outputs:
            staged = {"png": outputs.stage(output),
                      "linear": outputs.stage(linear) if linear else None,
                      "environment": outputs.stage(save_environment) if save_environment else None}
            info = _render_still(scene, lod, no_background, staged, materials, st, quiet, kw)
        info.update({"output": str(output), "linear": linear})
    if as_json:
        click.echo(json.dumps(info, default=str, indent=2))
    else:
        click.echo(f"wrote {info.get('animation', info.get('output'))}")


def _load(scene, materials, st, quiet, kw):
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
    from renderer.lights import resolve_lighting
    from renderer.render import Renderer
    from renderer.sky_sh import write_exr

    sc, cam = _load(scene, materials, st, quiet, kw)
    lt = resolve_lighting(sc.lights, _lighting_opts(kw))
    _progress(f"rendering {st.width}x{st.height} {lod}", quiet)
    res = Renderer().render(sc, lt, cam, st)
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
@material_option
@click.option("-q", "--quiet", is_flag=True)
def compare_cmd(asset, views, times, output, as_json, reference, spp, elevations, cache_dir,
                material_specs, quiet, **kw):
    """Billboards against the original mesh of ASSET (or both LoDs against a path-traced
    reference): FLIP per view and overall, over the plant's pixels."""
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
def view_cmd(scene, **kw):
    """Interactive window (needs a display): arrows orbit, +/- zoom, [ ] time of day,
    w weather, l level of detail, s sun mode, q quit."""
    from renderer.context import has_display

    if not has_display():
        click.echo("plantbake: error: view needs a display (DISPLAY / WAYLAND_DISPLAY unset); "
                   "use 'plantbake render' headless", err=True)
        sys.exit(2)
    from renderer.viewer import run_viewer

    run_viewer(scene, kw)
