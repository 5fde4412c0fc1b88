"""``compare_reference``: both levels of detail of an asset against the path-traced original.

Per (lighting, camera): two reference renders of the original plant (seeds ``seeds``, ``spp``
each; cached when ``cache_dir`` is given), their mean is the reference; both LoDs are drawn by
plantbake's renderer with the background off (premultiplied linear radiance, like the
reference). At every box-filter factor in ``scales`` (1 = full resolution; 2, 4: the plant 2x,
4x farther away) the metrics of ``metrics.image_metrics`` for each LoD, beside the noise floor
(the same metrics between the two seeds) and whether each figure is resolved.
"""
from __future__ import annotations


import numpy as np

from pipeline.model import Plant
from renderer.camera import Camera, orbit_camera
from renderer.pathtrace import cache
from renderer.pathtrace.metrics import (METRICS, box_downsample, image_metrics, tonemap_rgba,
                                        with_floor)
from renderer.pathtrace.render import render_reference
from renderer.pathtrace.sky import sky_with_sun
from renderer.render import RenderSettings, Renderer
from renderer.scene import Scene
from renderer.sky_sh import Lighting

SCALES = (1, 2, 4)
SEEDS = (1, 2)
LODS = ("original", "billboards")


def orbit_views(scene: Scene, views: int, elevations, az0: float = 0.0, dist: float = 1.05,
                fov: float | None = None, aspect: float = 1.0) -> list[Camera]:
    """``views`` azimuths (az0 + 360 i / views) at each elevation, framing the plant's box."""
    return [orbit_camera(scene.plant_bounds(), az0 + 360.0 * i / views, float(el), dist,
                         40.0 if fov is None else fov, aspect, scene.bounds())
            for el in elevations for i in range(views)]


def reference_pair(plant: Plant, sky: np.ndarray, cam: Camera, size, spp: int, seeds=SEEDS,
                   cache_dir=None, plant_sha: str | None = None) -> tuple[list[np.ndarray], float]:
    """([premultiplied reference per seed], seconds spent rendering (0 when all cached))."""
    plant_sha = plant_sha or cache.plant_digest(plant)
    out, secs = [], 0.0
    for s in seeds:
        key = cache.reference_key(plant_sha, sky, cam, size, spp, s, None)
        img = cache.load(cache_dir, key)
        if img is None:
            img, st = render_reference(plant, sky, cam, size, spp, s)
            secs += st["render_s"] + st["scene_s"]
            cache.store(cache_dir, key, img)
        out.append(img)
    return out, secs


def compare_reference(scene: Scene, plant: Plant, lightings: dict[str, Lighting],
                      cams: list[Camera], size=(256, 256), spp: int = 64, seeds=SEEDS,
                      scales=SCALES, renderer: Renderer | None = None,
                      settings: RenderSettings | None = None, cache_dir=None,
                      picture: bool = True) -> dict:
    """{"views": [...], "overall": {...}, "settings": {...}, "picture": (H, W, 3) uint8 | None}."""
    r = renderer or Renderer()
    w, h = size
    base = settings or RenderSettings()
    sha = cache.plant_digest(plant)
    views, rows = [], []
    for label, lt in lightings.items():
        sky = sky_with_sun(lt)
        for vi, cam in enumerate(cams):
            refs, secs = reference_pair(plant, sky, cam, (w, h), spp, seeds, cache_dir, sha)
            ref = np.mean(refs, 0)
            tests = {}
            for lod in LODS:
                st = RenderSettings(**{**base.__dict__, "width": w, "height": h, "lod": lod,
                                       "background": False})
                tests[lod] = r.render(scene, lt, cam, st).linear
            entry = {"time": label, "view": vi, "camera": cam.spec, "reference_seconds": secs,
                     "scales": {}}
            for f in scales:
                floor = image_metrics(box_downsample(refs[0], f), box_downsample(refs[1], f),
                                      base.exposure)
                e = {"floor": floor}
                for lod in LODS:
                    e[lod] = with_floor(image_metrics(box_downsample(ref, f),
                                                      box_downsample(tests[lod], f), base.exposure), floor)
                entry["scales"][str(f)] = e
            views.append(entry)
            if picture:
                rows.append(np.concatenate([tonemap_rgba(x, base.exposure)[..., :3]
                                            for x in (ref, tests["original"], tests["billboards"])], 1))
    overall = {}
    for f in scales:
        o = {}
        for lod in LODS:
            o[lod] = {k: _mean([v["scales"][str(f)][lod][k] for v in views]) for k in METRICS}
            o[lod].update({f"{k}_floor": _mean([v["scales"][str(f)]["floor"][k] for v in views])
                           for k in METRICS})
            o[lod].update({f"{k}_resolved_views": sum(v["scales"][str(f)][lod][f"{k}_resolved"] for v in views)
                           for k in METRICS})
        overall[str(f)] = o
    overall["views"] = len(views)
    return {"reference": "pathtraced", "views": views, "overall": overall,
            "settings": {"size": [w, h], "spp": spp, "seeds": list(seeds), "scales": list(scales),
                         "times": list(lightings), "cameras": [c.spec for c in cams],
                         "metric": "FLIP LDR (67 ppd) on tone-mapped composites over black, over "
                                   "the pixels either image covers; coverage ratio and IoU of "
                                   "alpha; luminance ratio on pixels both cover fully",
                         "reference_renderer": "mitsuba llvm_ad_rgb (renderer/pathtrace)"},
            "picture": np.concatenate(rows, 0) if rows else None}


def _mean(vals) -> float:
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")
