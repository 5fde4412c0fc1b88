"""Options shared by ``plantbake render``, ``compare`` and ``view`` (renderer/cli.py and
renderer/viewer.py both build on them): image size, lighting flags, render settings, PNG output."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from pipeline.errors import SettingsError
from renderer.lights import LightingOptions
from renderer.render import DEFAULT_EXPOSURE, DEFAULT_MSAA_PIXELS, SUN_MODES, SUPERSAMPLES, RenderSettings


def parse_size(s: str) -> tuple[int, int]:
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
        click.option("--sun-mode", type=click.Choice(list(SUN_MODES)), default="direct", show_default=True,
                     help="Sun term: direct (the exact direct sun x a shadow map of every plant, "
                          "plus the transfer's bounce part), transfer (the SH transfer in the sun "
                          "direction x a shadow map without the plant itself), or paper (the shadow "
                          "attenuates the whole SH term)."),
        click.option("--shadow-size", type=int, default=2048, show_default=True),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def msaa_option(f):
    """``--msaa`` and ``--msaa-pixels``: render, compare and view (RenderSettings.msaa,
    RenderSettings.msaa_pixels)."""
    f = click.option("--msaa-pixels", "msaa_pixels", type=click.FloatRange(0, 1e5),
                     default=DEFAULT_MSAA_PIXELS, show_default=True, metavar="PX",
                     help="With MSAA: plants projected smaller than PX pixels across are drawn at one "
                          "sample (their coverage hashed per pixel, the same on average); on llvmpipe "
                          "this is what makes a 100k-plant forest fast (docs/renderer.md). 0: every "
                          "plant at the --msaa rate.")(f)
    return click.option("--msaa", type=click.Choice(["0", "2", "4", "8"]), default="4", show_default=True,
                        help="MSAA samples per pixel of the main pass. Alpha-cut coverage keeps its "
                             "expected value at any count (hashed per sample); 0 is one sample: "
                             "noisier leaf edges and distant leaves, and on llvmpipe far faster for "
                             "forests of tiny far plants (docs/benchmarks.md).")(f)


def supersample_option(f):
    """``--supersample N``: render and compare (RenderSettings.supersample)."""
    return click.option("--supersample", type=click.Choice([str(v) for v in SUPERSAMPLES]), default="1",
                        show_default=True,
                        help="Render N x N times the pixels and box-filter them down (stills): "
                             "N^2 x the MSAA samples a pixel, for N^2 the fill cost. 2 takes the "
                             "aliasing of the leaves' edges off (docs/renderer.md).")(f)


def relief_option(f):
    """``--flat-billboards``: draw billboards on their planes even where the asset has a relief
    (RenderSettings.relief; shaders/relief.glsl), for comparison and for assets' consumers that
    draw them flat."""
    return click.option("--flat-billboards", "flat_billboards", is_flag=True,
                        help="Draw billboards flat on their planes, ignoring the asset's relief "
                             "(each leaf's height above its billboard, docs/renderer.md).")(f)


def flat_shadows_option(f):
    """``--flat-shadows``: relief billboards cast the sun's shadow from their planes
    (RenderSettings.relief_shadows off; shaders/shadow.frag), the cheaper shadow pass."""
    return click.option("--flat-shadows", "flat_shadows", is_flag=True,
                        help="Relief billboards cast the sun's shadow from their planes: cheaper on "
                             "a CPU rasteriser, less exact (docs/renderer.md).")(f)


def relief_shadow_steps_option(f):
    """``--relief-shadow-steps N``: RenderSettings.relief_shadow_steps."""
    return click.option("--relief-shadow-steps", "relief_shadow_steps", type=int, default=1, show_default=True,
                        help="Shadow-pass march steps a relief texel where the map magnifies the atlas "
                             "(1-16; 8 casts the relief exactly, at up to 1.4x a close-up's frame on a "
                             "CPU: docs/renderer.md).")(f)


def lighting_opts(kw, **over) -> LightingOptions:
    """LightingOptions from the lighting flags ``kw`` (``over``: replace e.g. time)."""
    return LightingOptions(date=kw["date"], time=over.get("time", kw["time_"]), latitude=kw["latitude"],
                           longitude=kw["longitude"], timezone=kw["timezone"], weather=kw["weather"],
                           environment=kw["environment"], environment_rotation=kw["environment_rotation"],
                           environment_intensity=kw["environment_intensity"], sun=kw["sun_choice"],
                           window=kw["sh_window"])


def render_settings(kw, lod="billboards", background=True, **extra) -> RenderSettings:
    """RenderSettings from the flags ``kw``; ``extra``: further RenderSettings fields."""
    w, h = parse_size(kw["size"])
    return RenderSettings(w, h, lod=lod, exposure=kw["exposure"] or DEFAULT_EXPOSURE,
                          shadow_size=kw["shadow_size"], sun_mode=kw["sun_mode"],
                          msaa=int(kw.get("msaa", 4)), msaa_pixels=float(kw.get("msaa_pixels", DEFAULT_MSAA_PIXELS)),
                          background=background, relief=not kw.get("flat_billboards", False),
                          relief_shadows=not kw.get("flat_shadows", False),
                          relief_shadow_steps=int(kw.get("relief_shadow_steps", 1)),
                          supersample=int(kw.get("supersample", 1)),
                          **extra).validate()


def save_png(img: np.ndarray, path: Path, alpha: bool) -> None:
    """Write the PNG at ``path`` (a staged name from renderer.cli's ``_Outputs``)."""
    from PIL import Image

    Image.fromarray(img if alpha else img[..., :3]).save(path, format="PNG")
