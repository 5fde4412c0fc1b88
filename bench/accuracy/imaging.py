"""The renderer, lightings and fixed cameras of one plant; image errors between renders."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.accuracy.settings import LIGHTINGS, VIEW_AZIMUTHS, VIEW_ELEVATION
from renderer.camera import orbit_camera
from renderer.lights import LightingOptions, resolve_lighting
from renderer.render import Renderer, RenderSettings
from renderer.scene import single_asset_scene
from renderer.compare import flip, psnr


class Imaging:
    """The renderer, lightings and fixed cameras of one plant (cameras from the plant's own
    bounds, so every setting is seen by exactly the same cameras)."""

    def __init__(self, plant, size: int, views: int):
        self.renderer = Renderer()
        self.size = size
        self.lightings = {label: resolve_lighting({}, LightingOptions(time=t, weather=w))
                          for label, t, w in LIGHTINGS}
        bounds = plant.bounds()
        pad = 0.05 * (bounds[1] - bounds[0]).max()
        wide = np.stack([bounds[0] - pad, bounds[1] + pad])
        az = [VIEW_AZIMUTHS[i % len(VIEW_AZIMUTHS)] + 45.0 * (i // len(VIEW_AZIMUTHS)) for i in range(views)]
        self.cameras = [orbit_camera(bounds, a, VIEW_ELEVATION, 1.05, 40.0, 1.0, wide) for a in az]

    def render_all(self, proto, lod: str, linear: bool = False) -> dict[tuple[str, int], np.ndarray]:
        """(label, view) -> (H, W, 4) uint8 sRGB image (alpha = coverage), or with ``linear``
        the (H, W, 4) float32 radiance premultiplied by coverage, background off (what the
        path-traced reference is compared with)."""
        sc = single_asset_scene(proto)
        st = RenderSettings(self.size, self.size, lod=lod, background=not linear)
        out = {}
        for label, lt in self.lightings.items():
            for vi, cam in enumerate(self.cameras):
                res = self.renderer.render(sc, lt, cam, st)
                out[(label, vi)] = res.linear if linear else res.image
        self.renderer.release()
        return out


def image_errors(test: dict, reference: dict) -> dict:
    """FLIP and PSNR (renderer.compare) per (lighting, view) and their means, over the plant's
    pixels (union of both coverages) and the whole image."""

    per = []
    for key, ref in reference.items():
        a = ref[..., :3].astype(np.float32) / 255
        b = test[key][..., :3].astype(np.float32) / 255
        err, mean = flip(a, b)
        mask = (ref[..., 3] > 2) | (test[key][..., 3] > 2)
        per.append({"lighting": key[0], "view": key[1], "flip_mean": mean,
                    "flip_plant": float(err[mask].mean()) if mask.any() else 0.0,
                    "psnr_db": psnr(a, b), "psnr_plant_db": psnr(a, b, mask) if mask.any() else float("inf"),
                    "coverage_ref": float((ref[..., 3] > 127).mean()),
                    "coverage_test": float((test[key][..., 3] > 127).mean())})
    keys = ("flip_mean", "flip_plant", "psnr_db", "psnr_plant_db")
    overall = {k: float(np.mean([p[k] for p in per if np.isfinite(p[k])] or [float("inf")])) for k in keys}
    by_light = {}
    for label in dict.fromkeys(p["lighting"] for p in per):
        sel = [p for p in per if p["lighting"] == label]
        by_light[label] = {k: float(np.mean([p[k] for p in sel if np.isfinite(p[k])] or [float("inf")])) for k in keys}
    return {"overall": overall, "by_lighting": by_light, "per_view": per}


def save_picture(test: dict, reference: dict, path: Path) -> Path:
    """One row per (lighting, view): reference original | billboards | FLIP error (grey)."""
    from PIL import Image


    rows = []
    for key, ref in reference.items():
        a = ref[..., :3].astype(np.float32) / 255
        b = test[key][..., :3].astype(np.float32) / 255
        err, _ = flip(a, b)
        e = np.repeat((np.clip(err, 0, 1) * 255).astype(np.uint8)[..., None], 3, axis=2)
        rows.append(np.concatenate([ref[..., :3], test[key][..., :3], e], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)
    return path
