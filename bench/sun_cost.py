"""``plantbake bench sun-cost``: what the direct sun costs a frame against the transfer's sun.

The same forest as ``bench render`` (its synthetic LoD bush or ``--asset``), ``auto`` level of
detail, frames alternating between the sun modes in one run; process CPU seconds of each frame
(the figure to compare on a shared machine) and the main pass's wall seconds, medians.
"""
from __future__ import annotations

import json
import os
import time

import click
import numpy as np

from bench.render import _prototype, edge_camera, forest_instances
from renderer.options import parse_size
from renderer.render import Renderer, RenderSettings
from renderer.scene import Scene, ground_prototype
from renderer.sky_sh import daylight_lighting


def run(asset=None, count: int = 10000, size=(1280, 720), repeats: int = 3, modes=("transfer", "direct")) -> dict:
    proto, label = _prototype(asset)
    r = Renderer()
    lt = daylight_lighting(time="10:00")
    spacing = max(2.2 * proto.radius, 0.5)
    mats = forest_instances(count, spacing, seed=1)
    half = 0.5 * spacing * np.ceil(np.sqrt(count)) + spacing
    g = np.array([[-half, 0, -half], [half, 0, -half], [half, 0, half], [-half, 0, half]])
    sc = Scene([proto], [mats], ground_prototype(g, np.array([[0, 2, 1], [0, 3, 2]]), bands=proto.bands))
    cam = edge_camera(half, float(proto.bounds[1][1]) * 1.2 + 0.5, size[0] / size[1])
    load0 = os.getloadavg()[0]
    per = {m: {"cpu_s": [], "main_s": []} for m in modes}
    for _ in range(repeats):
        for m in modes:
            st = RenderSettings(size[0], size[1], lod="auto", read_linear=False, sun_mode=m)
            r.render(sc, lt, cam, st)  # warm-up: uploads, this mode's light buffers
            c0 = time.process_time()
            res = r.render(sc, lt, cam, st)
            per[m]["cpu_s"].append(time.process_time() - c0)
            per[m]["main_s"].append(res.stats["seconds"]["main"])
    out = {"asset": label, "instances": count, "size": list(size), "repeats": repeats,
           "sun_split": bool(proto.sun_split), "load_avg": [load0, os.getloadavg()[0]],
           "modes": {m: {"cpu_s": float(np.median(v["cpu_s"])), "main_s": float(np.median(v["main_s"])),
                         "cpu_s_frames": v["cpu_s"], "main_s_frames": v["main_s"]} for m, v in per.items()}}
    base = out["modes"][modes[0]]["cpu_s"]
    out["cpu_ratio"] = {m: out["modes"][m]["cpu_s"] / max(base, 1e-12) for m in modes}
    return out


@click.command("sun-cost")
@click.option("--asset", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Asset .usda to instance (default: bench render's synthetic bush).")
@click.option("--count", type=int, default=10000, show_default=True)
@click.option("--size", default="1280x720", show_default=True)
@click.option("--repeats", type=int, default=3, show_default=True)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(asset, count, size, repeats, json_out):
    """Frame CPU of the direct sun against the transfer's sun, alternating in one run."""
    if not 1 <= count <= 200000 or not 1 <= repeats <= 20:
        raise click.BadParameter("count must be 1..200000 and repeats 1..20")
    out = run(asset, count, parse_size(size), repeats, ("transfer", "direct"))
    click.echo(f"{out['asset']}: {count} instances, auto, {size}; load {out['load_avg'][0]:.1f} -> {out['load_avg'][1]:.1f}")
    for m in ("transfer", "direct"):
        v = out["modes"][m]
        click.echo(f"{m:>9}: CPU {v['cpu_s']:.2f} s a frame, main pass {v['main_s']:.2f} s (median of {repeats}); "
                   f"{out['cpu_ratio'][m]:.2f}x")
    if not out["sun_split"]:
        click.echo("note: the asset has no sun data, so 'direct' fell back to 'transfer'")
    if json_out:
        with open(json_out, "w") as f:
            json.dump(out, f, indent=2)



