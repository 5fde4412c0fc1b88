"""``plantbake bench coverage ASSET... [--sizes 384,1536]``: the billboards' coverage against the
original LoD's, in plantbake's own renderer, no path tracer needed.

The original LoD keeps the path tracer's coverage within a few per cent on every shared plant
(docs/accuracy/ground-truth.md), so the ratio billboards / original (alpha summed over the image:
the fraction of MSAA samples covered, per view) shows where the billboard cloud loses or gains
coverage, per view and per size, in seconds. Views: ``--views`` azimuths x ``--elevations``,
framed as ``bench ground-truth`` frames them; constant white light, no shadows (coverage does not
depend on the light). Prints a table, writes JSON (``--json-out``)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import click

from pipeline.errors import SettingsError
from renderer.options import relief_option
from renderer.pathtrace.compare import orbit_views
from renderer.render import RenderSettings, Renderer
from renderer.scene import load_scene
from renderer.sky_sh import constant_lighting


def measure(assets, sizes, views: int, elevations, relief: bool = True) -> dict:
    """{"assets": [{"asset", "size", "ratio", "per_view", ...}]} for every asset x size."""
    r = Renderer()
    out = {"settings": {"sizes": list(sizes), "views": views, "elevations": list(elevations)}, "assets": []}
    for asset in assets:
        sc = load_scene(asset)
        cams = orbit_views(sc, views, elevations)
        for s in sizes:
            cov = {}
            for lod in ("original", "billboards"):
                st = RenderSettings(s, s, lod=lod, background=False, shadows=False, relief=relief)
                cov[lod] = [float(r.render(sc, constant_lighting(1.0), c, st).linear[..., 3].sum()) for c in cams]
            per = [b / o if o > 0 else float("nan") for b, o in zip(cov["billboards"], cov["original"])]
            out["assets"].append({"asset": str(asset), "plant": Path(asset).stem, "size": s,
                                  "ratio": sum(cov["billboards"]) / max(sum(cov["original"]), 1e-9),
                                  "per_view": per, "covered_px": cov, "load_average": os.getloadavg()[0]})
    r.release()
    return out


def table(res: dict) -> str:
    rows = ["| plant | size | billboards / original | per view (min-max) |", "|---|---|---|---|"]
    rows += [f"| {a['plant']} | {a['size']}² | {a['ratio']:.3f} | {min(a['per_view']):.3f}-{max(a['per_view']):.3f} |"
             for a in res["assets"]]
    return "\n".join(rows)


@click.command("coverage")
@click.argument("assets", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True))
@click.option("--sizes", default="384,1536", show_default=True, help="Square image sizes (px).")
@click.option("--views", type=int, default=4, show_default=True)
@click.option("--elevations", default="10,30", show_default=True)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
@relief_option
def cmd(assets, sizes, views, elevations, json_out, flat_billboards):
    """Billboards' coverage against the original LoD's of baked ASSETS, per view and size."""
    try:
        sz = [int(v) for v in sizes.split(",")]
        els = [float(v) for v in elevations.split(",")]
    except ValueError:
        raise SettingsError("--sizes and --elevations take comma lists of numbers") from None
    if views < 1 or any(not 8 <= s <= 8192 for s in sz):
        raise SettingsError("--views must be >= 1 and --sizes in 8..8192")
    res = measure([Path(a) for a in assets], sz, views, els, relief=not flat_billboards)
    click.echo(table(res))
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
