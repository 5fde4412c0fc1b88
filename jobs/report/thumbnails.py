"""Report thumbnails: each asset's billboards and original mesh side by side, at two distances
and two times of day, rendered with the project's renderer (renderer.render.Renderer, one GL
context for the whole report) and cached beside the asset.

Cache: ``<asset>/.report/<key>/`` where key = sha256(asset content key (collect.content_key:
manifest + job sidecar) + these settings). ``views.json`` is written last, so a folder without
it is an interrupted render and is redone; other keys' folders of the asset are removed. A
re-baked asset is a new folder (atomic publish), so its old thumbnails go with the old folder.

Per view (distance, time) the FLIP of billboards against the original (renderer.compare.flip,
LDR, on the plant's pixels: union of both coverages) and the coverage ratio billboards /
original (mean alpha) are kept: a level-of-detail error every asset has, even without a
path-traced reference.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.errors import PlantbakeError, SettingsError
from renderer.camera import orbit_camera
from renderer.compare import flip
from renderer.lights import LightingOptions, resolve_lighting
from renderer.render import RenderSettings, Renderer
from renderer.scene import load_scene

CACHE_DIRNAME = ".report"
VIEWS_FILE = "views.json"
LODS = ("original", "billboards")
MIN_SIZE, MAX_SIZE = 32, 1024
COVERED = 0.01  # alpha above which a pixel counts as plant


@dataclass(frozen=True)
class ThumbnailSettings:
    """size: square image side in pixels; distances: (label, orbit distance factor: 1 frames
    the plant's bounding sphere); times: local solar times HH:MM; azimuth / elevation: degrees;
    jpeg_quality: 1..95."""

    size: int = 192
    distances: tuple = (("near", 1.05), ("far", 4.0))
    times: tuple = ("09:00", "18:00")
    azimuth: float = 30.0
    elevation: float = 15.0
    shadow_size: int = 1024
    jpeg_quality: int = 85

    def validate(self) -> "ThumbnailSettings":
        if not MIN_SIZE <= self.size <= MAX_SIZE:
            raise SettingsError(f"thumbnail size {self.size} is outside {MIN_SIZE}..{MAX_SIZE}")
        return self

    def key(self, content_key: str) -> str:
        spec = json.dumps({"content": content_key, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(spec.encode()).hexdigest()[:24]

    def views(self) -> list[tuple[str, float, str]]:
        return [(label, dist, t) for label, dist in self.distances for t in self.times]


def view_file(distance: str, time: str, lod: str) -> str:
    return f"{distance}-{time.replace(':', '')}-{lod}.jpg"


def cache_dir(asset_dir: Path, settings: ThumbnailSettings, content_key: str) -> Path:
    return Path(asset_dir) / CACHE_DIRNAME / settings.key(content_key)


def cached_views(asset_dir: Path, settings: ThumbnailSettings, content_key: str) -> dict | None:
    """The views.json of a complete cache entry, or None."""
    d = cache_dir(asset_dir, settings, content_key)
    try:
        data = json.loads((d / VIEWS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not all((d / v[lod]).is_file() for v in data.get("views", []) for lod in LODS):
        return None
    return data


def _save_jpeg(img: np.ndarray, path: Path, quality: int) -> None:
    from PIL import Image

    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(np.ascontiguousarray(img[..., :3])).save(tmp, "JPEG", quality=quality)
    tmp.replace(path)


def _lightings(scene_lights: dict, times, cache: dict | None) -> dict:
    """{time: Lighting} for the asset's own lights (usually none: the daylight model). The sky's
    SH projection is over half of an asset's thumbnail time, and every asset without lights of
    its own shares it, so ``cache`` keeps one per (lights, time)."""
    out = {}
    for t in times:
        key = (json.dumps(scene_lights, sort_keys=True, default=str), t)
        if cache is None or key not in cache:
            lt = resolve_lighting(scene_lights, LightingOptions(time=t))
            if cache is None:
                out[t] = lt
                continue
            cache[key] = lt
        out[t] = cache[key]
    return out


def render_views(renderer: Renderer, usda: Path, out: Path, settings: ThumbnailSettings,
                 lighting_cache: dict | None = None) -> dict:
    """Render every (distance, time, lod) of one asset into ``out``; returns views.json's data:
    {"views": [{distance, time, original, billboards, flip, flip_plant, coverage_ratio}],
    "flip": mean flip_plant, "coverage_ratio": mean ratio}. ``lighting_cache``: see _lightings."""
    sc = load_scene(usda)
    s = settings.size
    lights = _lightings(sc.lights, settings.times, lighting_cache)
    out.mkdir(parents=True, exist_ok=True)
    views = []
    for label, dist, t in settings.views():
        cam = orbit_camera(sc.plant_bounds(), settings.azimuth, settings.elevation, dist, 40.0,
                           1.0, sc.bounds())
        res = {}
        row = {"distance": label, "distance_factor": dist, "time": t}
        for lod in LODS:
            st = RenderSettings(s, s, lod=lod, shadow_size=settings.shadow_size)
            res[lod] = renderer.render(sc, lights[t], cam, st)
            row[lod] = view_file(label, t, lod)
            _save_jpeg(res[lod].image, out / row[lod], settings.jpeg_quality)
        a = res["original"].image[..., :3].astype(np.float32) / 255
        b = res["billboards"].image[..., :3].astype(np.float32) / 255
        err, mean = flip(a, b)
        ca, cb = res["original"].linear[..., 3], res["billboards"].linear[..., 3]
        mask = (ca > COVERED) | (cb > COVERED)
        row["flip"] = round(mean, 5)
        row["flip_plant"] = round(float(err[mask].mean()), 5) if mask.any() else 0.0
        row["coverage_ratio"] = round(float(cb.mean() / ca.mean()), 4) if ca.mean() > 0 else None
        views.append(row)
    ratios = [v["coverage_ratio"] for v in views if v["coverage_ratio"] is not None]
    return {"views": views, "size": s,
            "flip": round(float(np.mean([v["flip_plant"] for v in views])), 5),
            "coverage_ratio": round(float(np.mean(ratios)), 4) if ratios else None}


class Thumbnailer:
    """Renders (or finds cached) thumbnails asset after asset; one GL context, made on the
    first render. ``progress(done, total, name, how)`` is called after each asset, ``how`` one
    of 'rendered', 'cached', 'skipped', 'failed'."""

    def __init__(self, settings: ThumbnailSettings, render: bool = True,
                 progress: Callable[[int, int, str, str], None] | None = None):
        self.settings = settings.validate()
        self.render = render
        self.progress = progress
        self._renderer: Renderer | None = None
        self._lightings: dict = {}
        self.counts = {"rendered": 0, "cached": 0, "skipped": 0, "failed": 0}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None

    def asset(self, rec: dict) -> tuple[dict | None, Path | None, str]:
        """(views data, cache folder, how) for one asset record of collect.asset_record."""
        asset_dir = Path(rec["dir"])
        folder = cache_dir(asset_dir, self.settings, rec["content_key"])
        data = cached_views(asset_dir, self.settings, rec["content_key"])
        if data is not None:
            return data, folder, "cached"
        if not self.render:
            return None, None, "skipped"
        if self._renderer is None:
            self._renderer = Renderer()
        try:
            shutil.rmtree(asset_dir / CACHE_DIRNAME, ignore_errors=True)  # other keys: stale
            data = render_views(self._renderer, asset_dir / rec["root_layer"], folder,
                                self.settings, self._lightings)
            tmp = folder / (VIEWS_FILE + ".tmp")
            tmp.write_text(json.dumps(data, indent=1))
            tmp.replace(folder / VIEWS_FILE)
        except (PlantbakeError, OSError) as exc:
            shutil.rmtree(folder, ignore_errors=True)
            msg = exc.line() if isinstance(exc, PlantbakeError) else f"{exc.strerror}: {exc.filename}"
            rec["warnings"].append(f"thumbnails not rendered: {msg}")
            return None, None, "failed"
        return data, folder, "rendered"

    def run(self, records: list[dict]) -> list[tuple[dict | None, Path | None]]:
        out = []
        for i, rec in enumerate(records):
            data, folder, how = self.asset(rec)
            self.counts[how] += 1
            out.append((data, folder))
            if self.progress:
                self.progress(i + 1, len(records), rec["name"], how)
        return out
