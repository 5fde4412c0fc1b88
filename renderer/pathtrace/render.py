"""``render_reference``: a path-traced image of a plant, linear radiance, alpha = coverage.

The samples are rendered in passes of at most ``LANES`` paths (Mitsuba's llvm variant keeps
every path of a pass in memory) with seeds ``seed * 65536 + pass``, and averaged. Mitsuba's
RGBA film holds colour premultiplied by coverage (OpenEXR's own convention), which is what
plantbake's renderer produces with the background off (its MSAA resolve averages covered
samples with cleared ones); ``metrics.premultiplied`` brings any image to that form.
"""
from __future__ import annotations

import time

import numpy as np

from pipeline.errors import SettingsError
from pipeline.limits import check_int
from pipeline.model import Plant
from renderer.camera import Camera
from renderer.pathtrace.scene import build_scene
from renderer.pathtrace.variant import mi

LANES = 1 << 20


def render_reference(plant: Plant, sky: np.ndarray, cam: Camera, size=(384, 384), spp: int = 64,
                     seed: int = 0, max_depth: int | None = None) -> tuple[np.ndarray, dict]:
    """((H, W, 4) float32 linear radiance premultiplied by coverage + coverage, stats) of ``plant`` under the
    lat-long ``sky`` (H, W, 3) (``sky.sky_with_sun``) from ``cam``; row 0 = top."""
    w, h = (int(v) for v in size)
    if not (8 <= w <= 16384 and 8 <= h <= 16384):
        raise SettingsError(f"image size {w}x{h} is outside 8..16384")
    check_int("spp", spp, "--spp")
    if max_depth is not None:
        check_int("path_depth", max_depth, "--max-depth")
    t0 = time.perf_counter()
    scene, integ = build_scene(plant, sky, cam, w, h, max_depth)
    t1 = time.perf_counter()
    per = max(1, min(int(spp), LANES // (w * h)))
    acc = np.zeros((h, w, 4), np.float64)
    done, k = 0, 0
    while done < spp:
        n = min(per, spp - done)
        img = np.asarray(mi.render(scene, integrator=integ, spp=n, seed=int(seed) * 65536 + k), np.float64)
        acc += img * n
        done += n
        k += 1
    out = (acc / spp).astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise SettingsError("reference render produced non-finite pixels")
    return out, {"spp": int(spp), "seed": int(seed), "passes": k, "size": [w, h],
                 "scene_s": t1 - t0, "render_s": time.perf_counter() - t1,
                 "renderer": f"mitsuba {mi.__version__} {mi.variant()}"}
