"""``plantbake bench part-light ASSET... [--sky ENV.exr] [--time 09:30]``: where each LoD's
brightness departs from the path tracer's, split by part and by light.

``bench ground-truth`` gives one luminance ratio per LoD. This splits it: per asset, lighting and
LoD, the luminance ratio (rendered over path-traced, on the pixels both cover fully, summed over
the views, not averaged per view as ``ground-truth`` does) on three sets of pixels:

- ``bark``: pixels that show only opaque meshes (parts without alpha test and without
  translucency: the leaf model's bark), found as the pixels a render with those parts drawn
  black takes to under 2 % of the normal render;
- ``leaf``: pixels that the same black render leaves unchanged (to 1e-4): no bark in them (in
  the billboard LoD the billboards, whatever they hold);
- ``all``: every fully covered pixel (the pixels on a bark edge are in neither part);

each under three lights: the sky alone, the sun alone (the path tracer's sun disk, the
renderer's directional sun with its shadow map) and both, each against its own reference. The
references are cached in ``--cache`` as ``ground-truth``'s are (the "both" ones are the same
files). docs/accuracy/ground-truth.md, "The shadow pass's steps", reads these figures.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click
import numpy as np

from bench.reference_grid import grid_lightings, grid_options, parse_elevations
from pipeline.color import LUMA
from pipeline.errors import SettingsError
from pipeline.export.usd_read import read_asset
from pipeline.limits import check_int
from renderer.cli import _size
from renderer.options import flat_shadows_option, relief_shadow_steps_option
from renderer.render import RenderSettings, Renderer
from renderer.scene import MeshPart, Scene, load_scene
from renderer.sky_sh import Lighting

LODS = ("original", "billboards")
PARTS = ("bark", "leaf", "all")
LIGHTS = ("sky", "sun", "both")
BARK_DARK = 0.02     # a pixel is bark-only where the bark drawn black leaves under this of it
LEAF_SAME = 1e-4     # and leaf-only where it changes by under this (relative)


def _is_bark(m: MeshPart) -> bool:
    return not m.alpha_test and float(np.max(m.ratio)) == 0.0


def _black_bark(scene: Scene) -> Scene:
    """``scene`` with its opaque, non-translucent mesh parts drawn black (both LoDs)."""
    def dark(parts):
        return [dataclasses.replace(m, base_color=np.array([0, 0, 0, 1], np.float32),
                                    texture=None if m.texture is None else m.texture * np.array([0, 0, 0, 1], np.uint8))
                if _is_bark(m) else m for m in parts]
    protos = [dataclasses.replace(p, original_meshes=dark(p.original_meshes), billboard_meshes=dark(p.billboard_meshes))
              for p in scene.prototypes]
    return dataclasses.replace(scene, prototypes=protos)


def split_lights(lt: Lighting) -> dict[str, Lighting]:
    """The sky alone, the sun alone and both, of one lighting."""
    return {"sky": dataclasses.replace(lt, sun_irradiance=np.zeros(3)),
            "sun": dataclasses.replace(lt, sky_sh=np.zeros_like(lt.sky_sh), background=np.zeros_like(lt.background)),
            "both": lt}


def measure(asset, lt: Lighting, cams, size, spp: int, cache_dir, renderer: Renderer,
            relief_shadows: bool = True, relief_shadow_steps: int = 1) -> dict:
    """{lod: {light: {part: ratio}}, "pixels": {lod: {part: n}}} of one asset under ``lt``."""
    # the path tracer is a heavy optional extra: imported only when this benchmark runs
    from renderer.pathtrace import cache
    from renderer.pathtrace.compare import reference_pair
    from renderer.pathtrace.metrics import FULL
    from renderer.pathtrace.sky import sky_with_sun

    sc = load_scene(asset)
    plant = read_asset(asset).plant
    sha = cache.plant_digest(plant)
    black = _black_bark(sc)
    lights = split_lights(lt)
    sums = {(lod, ln, p): [0.0, 0.0] for lod in LODS for ln in LIGHTS for p in PARTS}
    pixels = {lod: dict.fromkeys(PARTS, 0) for lod in LODS}
    for cam in cams:
        refs = {ln: np.mean(reference_pair(plant, sky_with_sun(l), cam, size, spp, cache_dir=cache_dir,
                                           plant_sha=sha)[0], 0) for ln, l in lights.items()}
        for lod in LODS:
            st = RenderSettings(size[0], size[1], lod=lod, background=False, relief_shadows=relief_shadows,
                                relief_shadow_steps=relief_shadow_steps).validate()
            imgs = {ln: renderer.render(sc, l, cam, st).linear for ln, l in lights.items()}
            lum = imgs["both"][..., :3] @ LUMA
            dark = renderer.render(black, lt, cam, st).linear[..., :3] @ LUMA
            full = (refs["both"][..., 3] > FULL) & (imgs["both"][..., 3] > FULL)
            lit = full & (lum > 0)
            masks = {"bark": lit & (dark < BARK_DARK * lum),
                     "leaf": lit & (np.abs(dark - lum) <= LEAF_SAME * lum), "all": full}
            for p, m in masks.items():
                pixels[lod][p] += int(m.sum())
                for ln in LIGHTS:
                    s = sums[lod, ln, p]
                    s[0] += float((imgs[ln][..., :3] @ LUMA)[m].sum())
                    s[1] += float((refs[ln][..., :3] @ LUMA)[m].sum())
    out = {lod: {ln: {p: (sums[lod, ln, p][0] / sums[lod, ln, p][1] if sums[lod, ln, p][1] > 0 else float("nan"))
                      for p in PARTS} for ln in LIGHTS} for lod in LODS}
    out["pixels"] = pixels
    out["sun_share"] = {p: (sums["original", "sun", p][1] / sums["original", "both", p][1]
                            if sums["original", "both", p][1] > 0 else float("nan")) for p in PARTS}
    return out


@click.command("part-light")
@click.argument("assets", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@grid_options("384x384", 64)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write results as JSON.")
@flat_shadows_option
@relief_shadow_steps_option
def cmd(assets, sky, time_, views, elevations, size, spp, cache_dir, json_out, flat_shadows, relief_shadow_steps):
    """Luminance over the path tracer's, by part (bark, leaf) and light (sky, sun), per LoD."""
    from renderer.pathtrace.compare import orbit_views  # the heavy optional extra, as above

    check_int("spp", spp, "--spp")
    els = parse_elevations(elevations)
    if not sky and not time_:
        raise SettingsError("give --sky ENV.exr or --time HH:MM (or both)")
    wh = _size(size)
    r = Renderer()
    rows = []
    try:
        for a in assets:
            sc = load_scene(a)
            cams = orbit_views(sc, views, els, aspect=wh[0] / wh[1])
            for label, lt in grid_lightings(sc.lights, sky, time_).items():
                res = measure(a, lt, cams, wh, spp, cache_dir, r, relief_shadows=not flat_shadows,
                              relief_shadow_steps=relief_shadow_steps)
                rows.append({"asset": str(a), "plant": Path(a).stem, "lighting": label, **res})
    finally:
        r.release()
    click.echo(f"{'asset':>24} {'lighting':>14} {'LoD':>10} | " + " | ".join(f"{ln:>20}" for ln in LIGHTS))
    click.echo(f"{'':>24} {'':>14} {'':>10} | " + " | ".join(f"{'bark  leaf   all':>20}" for _ in LIGHTS))
    for x in rows:
        for lod in LODS:
            click.echo(f"{x['plant']:>24} {x['lighting']:>14} {lod:>10} | " + " | ".join(
                "  ".join(f"{x[lod][ln][p]:.3f}" for p in PARTS).rjust(20) for ln in LIGHTS))
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps({"settings": {"sky": sky, "time": time_, "views": views,
                                                           "elevations": els, "size": list(wh), "spp": spp,
                                                           "relief_shadows": not flat_shadows,
                                                           "relief_shadow_steps": relief_shadow_steps},
                                              "rows": rows}, indent=1))
