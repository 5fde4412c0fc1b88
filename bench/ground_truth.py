"""``plantbake bench ground-truth ASSET... [--sky ENV.exr] [--time 09:30]``: both LoDs of baked
assets against the path-traced original (``compare --reference pathtraced``), as a table.

Per asset and lighting (the HDR sky ``--sky`` and/or the analytic daylight at ``--time``),
``--views`` azimuths x ``--elevations``, at ``--size`` and ``--spp`` per reference seed: the
mean over views of FLIP (over the pixels either image covers), coverage ratio, IoU and
luminance ratio for each LoD at full resolution and box-filtered 2x and 4x, each beside its
noise floor (two reference seeds) and the number of views where it is resolved (>= 2x the
floor), and the spp at which the FLIP floor would be a third of the FLIP it measures,
assuming the floor falls as spp^-FLOOR_EXPONENT (measured; an estimate, marked so). Also the
reference's seconds per view. Writes JSON (``--json-out``) and a Markdown table (``--doc``).
References are cached in ``--cache`` so a re-run after fidelity fixes renders only the LoDs.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import click

from bench.reference_grid import grid_lightings, grid_options, parse_elevations
from pipeline.errors import SettingsError
from pipeline.export.usd_read import read_asset
from pipeline.limits import check_int
from renderer.cli import _size
from renderer.options import flat_shadows_option, relief_option, relief_shadow_steps_option, supersample_option
from renderer.render import RenderSettings, Renderer
from renderer.scene import load_scene

LODS = ("original", "billboards")


# How the FLIP noise floor falls with samples: floor ~ spp^-FLOOR_EXPONENT, measured on the
# aspen at 256 x 256 (one view, HDR sky): 0.217 / 0.136 / 0.082 at 8 / 32 / 128 spp per seed,
# i.e. a factor 1.6 per 4x spp, not the 2 of 1/sqrt(spp) (FLIP is not linear in the noise).
FLOOR_EXPONENT = 0.35


def spp_for_third(spp: int, floor: float, error: float) -> float | None:
    """spp at which a floor ~ spp^-FLOOR_EXPONENT falls to error / 3 (None when error is 0)."""
    if not error or error <= 0 or floor is None:
        return None
    return float(spp * (floor / (error / 3.0)) ** (1.0 / FLOOR_EXPONENT))


def run(assets, sky, time_, views, elevations, size, spp, cache_dir, relief: bool = True,
        supersample: int = 1, relief_shadows: bool = True, relief_shadow_steps: int = 1) -> dict:
    # the path tracer is a heavy optional extra: imported only when this benchmark runs
    from renderer.pathtrace.compare import compare_reference, orbit_views

    r = Renderer()
    out = {"settings": {"sky": sky, "time": time_, "views": views, "elevations": elevations,
                        "size": list(size), "spp": spp, "relief": relief, "supersample": supersample,
                        "relief_shadows": relief_shadows, "relief_shadow_steps": relief_shadow_steps},
           "assets": []}
    for asset in assets:
        sc = load_scene(asset)
        plant = read_asset(asset).plant
        cams = orbit_views(sc, views, elevations, aspect=size[0] / size[1])
        for label, lt in grid_lightings(sc.lights, sky, time_).items():
            load0, t0 = os.getloadavg()[0], time.perf_counter()
            res = compare_reference(sc, plant, {label: lt}, cams, size, spp, renderer=r,
                                    settings=RenderSettings(size[0], size[1], relief=relief, supersample=supersample,
                                                            relief_shadows=relief_shadows,
                                                            relief_shadow_steps=relief_shadow_steps).validate(),
                                    cache_dir=cache_dir,
                                    picture=False)
            secs = [v["reference_seconds"] for v in res["views"]]
            out["assets"].append({"asset": str(asset), "plant": Path(asset).stem, "lighting": label,
                                  "triangles": plant.n_faces, "overall": res["overall"],
                                  "views": res["views"], "seconds": time.perf_counter() - t0,
                                  "reference_seconds_per_view": sum(secs) / max(len(secs), 1),
                                  "load_average": [load0, os.getloadavg()[0]]})
    r.release()
    return out


def table(res: dict) -> str:
    spp = res["settings"]["spp"]
    rows = ["| plant | lighting | x | LoD | FLIP (floor) | coverage (floor) | IoU (floor) | "
            "luminance (floor) | resolved FLIP / cov / IoU / lum (of views) | spp for floor < FLIP/3 |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for a in res["assets"]:
        n = a["overall"]["views"]
        for f in ("1", "2", "4"):
            for lod in LODS:
                o = a["overall"][f][lod]
                cells = [f"{o[k]:.3f} ({o[k + '_floor']:.3f})" for k in
                         ("flip", "coverage_ratio", "iou", "luminance_ratio")]
                resolved = " / ".join(str(o[f"{k}_resolved_views"]) for k in
                                      ("flip", "coverage_ratio", "iou", "luminance_ratio"))
                need = spp_for_third(spp, o["flip_floor"], o["flip"])
                rows.append(f"| {a['plant']} | {a['lighting']} | {f}x | {lod} | " + " | ".join(cells)
                            + f" | {resolved} of {n} | {'-' if need is None else f'~{need:.0f} (est.)'} |")
    t = "\n".join(rows)
    t += "\n\n| plant | lighting | triangles | reference s / view (2 seeds) | load average |\n|---|---|---|---|---|\n"
    t += "\n".join(f"| {a['plant']} | {a['lighting']} | {a['triangles']:,} | "
                   f"{a['reference_seconds_per_view']:.1f} | {a['load_average'][0]:.1f}-{a['load_average'][1]:.1f} |"
                   for a in res["assets"])
    return t


@click.command("ground-truth")
@click.argument("assets", nargs=-1, type=click.Path(dir_okay=False, exists=True))
@grid_options("256x256", 32)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
@click.option("--doc", type=click.Path(dir_okay=False), default=None, help="Write the Markdown table here.")
@click.option("--from-json", "from_json", multiple=True, type=click.Path(dir_okay=False, exists=True),
              help="Tabulate earlier --json-out files (repeatable; merged) instead of rendering.")
@relief_option
@flat_shadows_option
@relief_shadow_steps_option
@supersample_option
def cmd(assets, sky, time_, views, elevations, size, spp, cache_dir, json_out, doc, from_json, flat_billboards,
        flat_shadows, relief_shadow_steps, supersample):
    """Both LoDs of baked ASSETS against the path-traced original, with noise floors."""
    if from_json:
        runs = [json.loads(Path(f).read_text()) for f in from_json]
        res = {"settings": runs[0]["settings"], "assets": [a for r in runs for a in r["assets"]]}
        _write(res, json_out, doc)
        return
    if not assets:
        raise SettingsError("give ASSET files to measure, or --from-json")
    check_int("spp", spp, "--spp")
    els = parse_elevations(elevations)
    res = run([Path(a) for a in assets], sky, time_ or None, views, els, _size(size), spp, cache_dir,
              relief=not flat_billboards, supersample=int(supersample), relief_shadows=not flat_shadows,
              relief_shadow_steps=relief_shadow_steps)
    _write(res, json_out, doc)


def _write(res: dict, json_out, doc) -> None:
    t = table(res)
    click.echo(t)
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
    if doc:
        Path(doc).write_text(t + "\n")
