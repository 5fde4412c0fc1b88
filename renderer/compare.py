"""Billboard LoD against the original mesh: same cameras, same lighting, image error per view.

Error metrics on the tone-mapped sRGB images: FLIP (NVIDIA, via flip-evaluator, LDR mode,
default 67 pixels per degree) and PSNR. Both are reported over the whole image and over the
plant's pixels (union of both coverages; the background is identical in both by construction).
The side-by-side picture has one row per (time, view): original | billboards | FLIP error map.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from renderer.camera import make_camera, orbit_camera, parse_orbit
from renderer.render import RenderSettings, Renderer
from renderer.scene import Scene


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR in dB of two images in [0, 1] (H, W, 3), optionally over a (H, W) mask."""
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2
    mse = float(d[mask].mean()) if mask is not None else float(d.mean())
    return float("inf") if mse <= 0 else float(10 * np.log10(1.0 / mse))


def flip(reference: np.ndarray, test: np.ndarray) -> tuple[np.ndarray, float]:
    """(error map (H, W) in [0, 1], mean) of two sRGB images in [0, 1] (H, W, 3)."""
    import flip_evaluator

    err, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(reference, np.float32),
                                           np.ascontiguousarray(test, np.float32), "LDR",
                                           inputsRGB=True, applyMagma=False)
    err = np.asarray(err, np.float32)
    if err.ndim == 3:
        err = err[..., 0]
    return err, float(mean)


def _magma(e: np.ndarray) -> np.ndarray:
    """A small magma-like ramp (black -> purple -> orange -> yellow) for error maps."""
    stops = np.array([[0, 0, 4], [80, 18, 123], [183, 55, 121], [252, 137, 97], [252, 253, 191]], np.float64)
    x = np.clip(e, 0, 1) * (len(stops) - 1)
    i = np.minimum(np.floor(x).astype(int), len(stops) - 2)
    f = (x - i)[..., None]
    return (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


@dataclass
class CompareResult:
    views: list[dict]
    overall: dict
    picture: np.ndarray | None = None
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"views": self.views, "overall": self.overall, "settings": self.settings}


def compare_lods(scene: Scene, lightings: dict, views: int = 8, camera: str | None = None,
                 fov: float | None = None, size=(256, 256), renderer: Renderer | None = None,
                 settings: RenderSettings | None = None, picture: bool = True,
                 stage_path=None) -> CompareResult:
    """Render both LoDs for each lighting (label -> Lighting) and each of ``views`` cameras.

    Cameras: orbit at azimuths 360 * i / views (offset by AZ of ``camera`` = orbit:AZ,EL,DIST;
    default elevation 20, distance 1.05), or the one named camera prim ``camera``.
    """
    r = renderer or Renderer()
    w, h = size
    base = settings or RenderSettings()
    bounds = scene.plant_bounds()
    cams = []
    if camera and camera.startswith("/"):
        cams = [make_camera(camera, bounds, w / h, fov, stage_path)]
    else:
        az0, el, dist = parse_orbit(camera) if camera else (0.0, 20.0, 1.05)
        for i in range(views):
            cams.append(orbit_camera(bounds, az0 + 360.0 * i / views, el, dist,
                                     40.0 if fov is None else fov, w / h, scene.bounds()))
    rows, out = [], []
    for label, lt in lightings.items():
        for vi, cam in enumerate(cams):
            res = {}
            for lod in ("original", "billboards"):
                st = RenderSettings(**{**base.__dict__, "width": w, "height": h, "lod": lod})
                res[lod] = r.render(scene, lt, cam, st)
            a = res["original"].image[..., :3].astype(np.float32) / 255
            b = res["billboards"].image[..., :3].astype(np.float32) / 255
            err, mean = flip(a, b)
            mask = (res["original"].linear[..., 3] > 0.01) | (res["billboards"].linear[..., 3] > 0.01)
            ca, cb = res["original"].linear[..., 3].mean(), res["billboards"].linear[..., 3].mean()
            out.append({
                "time": label, "view": vi, "camera": cam.spec,
                "flip_mean": mean,
                "flip_mean_plant": float(err[mask].mean()) if mask.any() else 0.0,
                "psnr_db": psnr(a, b), "psnr_plant_db": psnr(a, b, mask) if mask.any() else float("inf"),
                "coverage_original": float(ca), "coverage_billboards": float(cb),
                "triangles_original": res["original"].stats["triangles"],
                "triangles_billboards": res["billboards"].stats["triangles"],
            })
            if picture:
                rows.append(np.concatenate([res["original"].image[..., :3], res["billboards"].image[..., :3],
                                            _magma(err)], axis=1))
    keys = ("flip_mean", "flip_mean_plant", "psnr_db", "psnr_plant_db")
    overall = {k: float(np.mean([v[k] for v in out if np.isfinite(v[k])] or [float("inf")])) for k in keys}
    overall["views"] = len(out)
    overall["headline"] = "flip_mean_plant"  # over the pixels either LoD covers, not the whole image
    pic = np.concatenate(rows, axis=0) if rows else None
    return CompareResult(out, overall, pic, {"size": [w, h], "views": views,
                                             "times": list(lightings), "metric": "FLIP LDR (67 ppd) and PSNR on tone-mapped sRGB"})
