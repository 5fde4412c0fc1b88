"""``plantbake bench shadow-split ASSET...``: where the billboards' brightness departs from the
original LoD's, in our own renderer, split by light and by the sun's shadow map.

Per asset, the radiance per covered pixel of the billboards over the original LoD's (256², four
azimuths at 10 degrees elevation, means) under a constant white sky alone, under a sun alone
with the shadow map off, and with it on. Then the sun's visibility (radiance with the shadow map
over radiance without, per level) with the casters of the shadow map swapped: the original LoD
lit through the billboards' shadow map, and the billboards through the original's
(``RenderSettings.shadow_level``). docs/accuracy/ground-truth.md, "Open lead: the billboards'
own sun shadow is the flattened cloud's", reads these figures.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from pipeline.color import LUMA
from renderer.camera import orbit_camera
from renderer.render import Renderer, RenderSettings
from renderer.scene import load_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import sun_lighting

SUN_DIRECTION = (0.5, 0.6, 0.62)
SUN_IRRADIANCE = 10.0  # kcd/m^2-scale units of renderer.synthetic.sun_lighting
AZIMUTHS = (0.0, 90.0, 180.0, 270.0)


def _per_covered(r, sc, lt, lod, size, **kw) -> np.ndarray:
    """(len(AZIMUTHS),) luminance per covered pixel of ``lod`` under ``lt``."""
    out = []
    for az in AZIMUTHS:
        cam = orbit_camera(sc.bounds(), az, 10, 1.0, 40, 1.0)
        x = r.render(sc, lt, cam, RenderSettings(size, size, lod=lod, background=False, **kw)).linear
        out.append(float((x[..., :3] @ LUMA).sum() / max(float(x[..., 3].sum()), 1e-9)))
    return np.array(out)


def split(path, size: int = 256, renderer: Renderer | None = None) -> dict:
    """The figures of one asset (module docstring)."""
    r = renderer or Renderer()
    sc = load_scene(path)
    sky, sun = constant_lighting(1.0), sun_lighting(SUN_DIRECTION, SUN_IRRADIANCE, 0.0)
    L = {lod: {"sky": _per_covered(r, sc, sky, lod, size),
               "sun_unshadowed": _per_covered(r, sc, sun, lod, size, shadows=False),
               "sun": _per_covered(r, sc, sun, lod, size)} for lod in ("original", "billboards")}
    swapped = {"original": _per_covered(r, sc, sun, "original", size, shadow_level=1),
               "billboards": _per_covered(r, sc, sun, "billboards", size, shadow_level=0)}
    o, b = L["original"], L["billboards"]
    ratio = lambda x, y: float(np.mean(x / y))
    vis = {"original": ratio(o["sun"], o["sun_unshadowed"]), "billboards": ratio(b["sun"], b["sun_unshadowed"]),
           "original_lit_through_billboards": ratio(swapped["original"], o["sun_unshadowed"]),
           "billboards_lit_through_original": ratio(swapped["billboards"], b["sun_unshadowed"])}
    return {"asset": str(path), "size": size, "azimuths": list(AZIMUTHS),
            "billboards_over_original": {k: ratio(b[k], o[k]) for k in ("sky", "sun_unshadowed", "sun")},
            "sun_visibility": vis, "shadow_map_part": vis["billboards"] / vis["original"]}


@click.command("shadow-split")
@click.argument("assets", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--size", type=click.IntRange(32, 2048), default=256, show_default=True)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write results as JSON.")
def cmd(assets, size, json_out):
    """Billboards against the original LoD: sky, unshadowed sun, shadowed sun, swapped casters."""
    r = Renderer()
    rows = [split(a, size, r) for a in assets]
    r.release()
    click.echo(f"{'asset':>28} | {'sky':>6} {'sun, no':>7} {'sun':>6} | {'vis orig':>8} {'vis bb':>7} "
               f"{'orig/bb':>7} {'bb/orig':>7} | {'shadow part':>11}")
    click.echo(f"{'':>28} | {'(billboards / original)':>21} | {'(sun visibility; receivers/casters)':>33} |")
    for x in rows:
        q, v = x["billboards_over_original"], x["sun_visibility"]
        click.echo(f"{Path(x['asset']).stem:>28} | {q['sky']:6.3f} {q['sun_unshadowed']:7.3f} {q['sun']:6.3f} | "
                   f"{v['original']:8.3f} {v['billboards']:7.3f} {v['original_lit_through_billboards']:7.3f} "
                   f"{v['billboards_lit_through_original']:7.3f} | {x['shadow_map_part']:11.3f}")
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps({"rows": rows}, indent=2))
