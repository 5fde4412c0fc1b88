"""``plantbake bench lod-density ASSET``: do the coarser levels' texel density rule
(pipeline.bake.lod_chain.level_texel_density: the main cloud's texels per metre times the level's
switch ratio ** DENSITY_EXPONENT, capped by the earlier budget) lose anything where ``--lod auto`` draws them?

Each coarser level of a baked asset is baked again, from the asset's own plant, transfer and
cloud, at the denser rule it replaced (a quarter of the main cloud's texel budget for the first
coarser level, a sixteenth for the next), and both versions are rendered by the real renderer
(``--lod auto``, default LoD knob) at the projected sizes where the level is drawn alone (its
switch size over the band and the jitter, and 2x, 4x further: ``--below``), over several azimuths, beside the
original mesh (``--lod original``) at the same camera. Reported per size: mean FLIP of each
version against the original, FLIP between the two versions, coverage of each against the
original's, and the texels and bake seconds of each version.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import click
import numpy as np

from pipeline.bake.lod_chain import cloud_error, level_bake_settings, level_texel_density, switch_ratios
from pipeline.bake.stage import BakeSettings, bake_textures, texel_density
from pipeline.export.usd_read import read_asset
from renderer import lod
from renderer.camera import Camera, look_at, perspective
from renderer.compare import flip
from renderer.render import RenderSettings, Renderer
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import daylight_lighting

OLD_BUDGET = (4, 16)  # the replaced rule: level k got target_texels / OLD_BUDGET[k - 1]


def _camera(centre, radius, size_px, h, az):
    d = radius * h / (size_px * np.tan(np.radians(20)))
    a = np.radians(az)
    eye = centre + d * np.array([np.sin(a), 0.15, np.cos(a)])
    return Camera(look_at(eye, centre), perspective(40.0, 1.0, 0.05, 5 * d), eye, 0.05, 5 * d, 40.0, 1.0)


def _texels(baked) -> int:
    return int(sum(a.color[0].shape[0] * a.color[0].shape[1] for a in baked.atlases))


def measure(asset: Path, azimuths: int = 4, below: tuple[float, ...] = (1.0, 2.0, 4.0),
            time_of_day: str = "10:00") -> dict:
    a = read_asset(asset)
    bs = BakeSettings.from_plan(a.plan, **(a.manifest.get("settings", {}).get("bake") or {}))
    tpm = texel_density(a.plant, a.cloud, bs)
    errors = [cloud_error(a.cloud)] + [cloud_error(c) for _, c, _ in a.lod_chain]
    ratios = switch_ratios(errors)
    lt = daylight_lighting(time=time_of_day)
    out = {"asset": str(asset), "levels": []}
    r = Renderer()
    try:
        for k, (name, ccloud, _) in enumerate(a.lod_chain, start=1):
            versions = {}
            for key, settings in (("new", level_bake_settings(bs, level_texel_density(tpm, a.cloud, ccloud, ratios[k]))),
                                  ("old", dataclasses.replace(bs, target_texels=max(1, bs.target_texels // OLD_BUDGET[k - 1]),
                                                              texels_per_meter=None, texels_per_diameter=None))):
                t0 = time.perf_counter()
                baked = bake_textures(a.plant, a.transfer, ccloud, settings)
                versions[key] = (baked, time.perf_counter() - t0)
            # the asset's levels up to this one, this one baked each way
            protos = {key: prototype_from_artifacts(a.plant, a.transfer, a.cloud, a.baked, name=f"{name}-{key}",
                                                    coarse=[(c, b) for _, c, b in a.lod_chain[:k - 1]] + [(ccloud, bk)])
                      for key, (bk, _) in versions.items()}
            top = lod.DEFAULT_PIXELS * ratios[k] / (1 + lod.BAND) / np.exp(lod.JITTER)
            level = {"name": name, "switch_ratio": float(ratios[k]),
                     "texels": {key: _texels(v[0]) for key, v in versions.items()},
                     "bake_s": {key: round(v[1], 3) for key, v in versions.items()}, "sizes": []}
            for b in below:
                size = top / b
                h = max(48, int(round(2.2 * size)))
                rows = {"flip_old": [], "flip_new": [], "flip_new_old": []}
                cov = {"orig": 0.0, "old": 0.0, "new": 0.0}
                for az in np.arange(azimuths) * 360.0 / azimuths:
                    res = {}
                    for key, mode in (("orig", "original"), ("old", "auto"), ("new", "auto")):
                        p = protos["old" if key == "orig" else key]
                        cam = _camera(p.centre, p.radius, size, h, az)
                        # every plant at the MSAA rate: these plants are a few pixels across, where
                        # the one-sample split's per-pixel noise would hide the bakes' difference
                        res[key] = r.render(single_asset_scene(p), lt, cam,
                                            RenderSettings(h, h, lod=mode, background=False, sun_disk=False,
                                                           msaa_pixels=0.0))
                    img = {key: v.image[..., :3].astype(np.float32) / 255 for key, v in res.items()}
                    for key, v in res.items():
                        cov[key] += float(v.linear[..., 3].sum())
                    rows["flip_old"].append(flip(img["orig"], img["old"])[1])
                    rows["flip_new"].append(flip(img["orig"], img["new"])[1])
                    rows["flip_new_old"].append(flip(img["old"], img["new"])[1])
                level["sizes"].append({"size_px": round(float(size), 2), "image_px": h,
                                       **{key: round(float(np.mean(v)), 5) for key, v in rows.items()},
                                       "coverage_old": round(cov["old"] / max(cov["orig"], 1e-9), 4),
                                       "coverage_new": round(cov["new"] / max(cov["orig"], 1e-9), 4)})
            out["levels"].append(level)
    finally:
        r.release()
    return out


@click.command()
@click.argument("asset", type=click.Path(exists=True, dir_okay=False))
@click.option("--azimuths", default=4, show_default=True, help="Views around the plant per size.")
@click.option("--below", default="1,2,4", show_default=True,
              help="Sizes: the largest size where the level is drawn alone divided by these.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write JSON here.")
def cmd(asset, azimuths, below, json_out):
    """The coarser levels at their texel density against the denser rule it replaced, where auto draws them."""
    res = measure(Path(asset), azimuths, tuple(float(x) for x in below.split(",")))
    for lv in res["levels"]:
        click.echo(f"\n{lv['name']}: switch ratio {lv['switch_ratio']:.4f}; atlas texels new {lv['texels']['new']} / "
                   f"old {lv['texels']['old']}; bake s {lv['bake_s']['new']:.2f} / {lv['bake_s']['old']:.2f}")
        click.echo("| size px | FLIP old vs original | FLIP new vs original | FLIP new vs old | coverage old | coverage new |")
        click.echo("|---:|---:|---:|---:|---:|---:|")
        for s in lv["sizes"]:
            click.echo(f"| {s['size_px']:.1f} | {s['flip_old']:.4f} | {s['flip_new']:.4f} | {s['flip_new_old']:.4f} | "
                       f"{s['coverage_old']:.3f} | {s['coverage_new']:.3f} |")
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=2))
