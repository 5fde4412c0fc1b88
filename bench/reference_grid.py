"""The path-traced reference grid's options and lightings, shared by ``bench ground-truth`` and
``bench part-light``: an HDR sky and/or the analytic daylight at a time, ``--views`` azimuths at
each of ``--elevations``, ``--size`` and ``--spp`` a reference seed, references cached in
``--cache``."""
from __future__ import annotations

import click

from pipeline.errors import SettingsError
from renderer.lights import LightingOptions, resolve_lighting
from renderer.sky_sh import Lighting


def grid_options(size: str, spp: int):
    """The grid's click options (defaults ``size``, ``spp``) as one decorator."""
    opts = [click.option("--sky", type=click.Path(dir_okay=False, exists=True), default=None, help="HDR lat-long sky."),
            click.option("--time", "time_", default="09:30", show_default=True,
                         help="Analytic daylight time ('' for none)."),
            click.option("--views", type=int, default=4, show_default=True),
            click.option("--elevations", default="10,30", show_default=True),
            click.option("--size", default=size, show_default=True),
            click.option("--spp", type=int, default=spp, show_default=True, help="Per reference seed."),
            click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default="ground_truth_cache",
                         show_default=True)]

    def deco(f):
        for o in reversed(opts):
            f = o(f)
        return f
    return deco


def parse_elevations(elevations: str) -> list[float]:
    try:
        return [float(v) for v in elevations.split(",")]
    except ValueError:
        raise SettingsError(f"--elevations {elevations!r} is not a comma list of degrees") from None


def grid_lightings(scene_lights: dict, sky, time_) -> dict[str, Lighting]:
    """{"hdr": the sky, "daylight HH:MM": the analytic daylight}, those given."""
    out = {}
    if sky:
        out["hdr"] = resolve_lighting(scene_lights, LightingOptions(environment=sky))
    if time_:
        out[f"daylight {time_}"] = resolve_lighting(scene_lights, LightingOptions(time=time_))
    return out
