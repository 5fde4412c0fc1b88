"""Image error against a path-traced reference, with its noise floor. No Mitsuba needed.

Images are (H, W, 4) float32 linear radiance **premultiplied** by coverage, alpha = coverage
(``premultiplied`` converts a straight-alpha image), so box filtering (``box_downsample``, the
plant f times farther away) and compositing over black are the same operation on both.

Per pair (reference, test), ``image_metrics``:

* ``flip``: FLIP (flip-evaluator, LDR, 67 ppd) of the two tone-mapped composites over black,
  averaged over the pixels either image covers (alpha > COVER_EPS): the headline, never a
  whole-image mean that the background dilutes (``flip_image`` is that mean, for reference).
* ``coverage_ratio``: sum of test alpha / sum of reference alpha; ``iou``: sum of min(alpha) /
  sum of max(alpha) (soft intersection over union).
* ``luminance_ratio``: mean luminance of test / reference on pixels both cover fully
  (alpha > FULL).

``noise_floor`` is the same metrics between two reference renders of different seeds; a
test is compared against the mean of the seeds. ``resolved`` marks a figure whose distance from
a perfect score is at least RESOLVE_FACTOR x the floor's.
"""
from __future__ import annotations

import numpy as np

from pipeline.color import LUMA
from renderer.compare import flip
from renderer.render import DEFAULT_EXPOSURE
from renderer.tonemap import box_downsample  # noqa: F401  (this module's users filter with it)
from renderer.tonemap import tonemap_rgba as _tonemap_rgba
from renderer.tonemap import tonemap_srgb as _tonemap_srgb

COVER_EPS = 0.01
FULL = 0.99
RESOLVE_FACTOR = 2.0
METRICS = ("flip", "coverage_ratio", "iou", "luminance_ratio")


def premultiplied(rgba: np.ndarray, straight: bool) -> np.ndarray:
    """(H, W, 4) float32 premultiplied copy (colour x alpha when ``straight``)."""
    out = np.array(rgba, np.float32)
    if straight:
        out[..., :3] *= out[..., 3:4]
    return out


def tonemap_rgba(rgba: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """(H, W, 4) uint8: the renderer's tone mapping (renderer/tonemap.py, its ACES curve) of
    premultiplied colour over black, alpha = coverage."""
    return _tonemap_rgba(rgba, exposure or DEFAULT_EXPOSURE)


def tonemap_srgb(rgba: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1]: tone-mapped sRGB of premultiplied colour over black."""
    return _tonemap_srgb(rgba, exposure or DEFAULT_EXPOSURE)


def image_metrics(ref: np.ndarray, test: np.ndarray, exposure: float | None = None) -> dict:
    """Metrics (module doc) of premultiplied ``test`` against premultiplied ``ref``."""
    ar, at = np.asarray(ref[..., 3], np.float64), np.asarray(test[..., 3], np.float64)
    err, mean = flip(tonemap_srgb(ref, exposure), tonemap_srgb(test, exposure))
    cover = (ar > COVER_EPS) | (at > COVER_EPS)
    full = (ar > FULL) & (at > FULL)
    lr = np.asarray(ref[..., :3], np.float64)[full] @ LUMA
    lt = np.asarray(test[..., :3], np.float64)[full] @ LUMA
    return {
        "flip": float(err[cover].mean()) if cover.any() else 0.0,
        "flip_image": float(mean),
        "coverage_ratio": float(at.sum() / ar.sum()) if ar.sum() > 0 else float("nan"),
        "iou": float(np.minimum(ar, at).sum() / np.maximum(ar, at).sum()) if np.maximum(ar, at).sum() > 0 else 1.0,
        "luminance_ratio": float(lt.sum() / lr.sum()) if full.any() and lr.sum() > 0 else float("nan"),
        "covered_pixels": int(cover.sum()), "full_pixels": int(full.sum()),
    }


def distance(name: str, value: float) -> float:
    """How far a metric is from a perfect score (FLIP 0, ratios 1, IoU 1)."""
    if name == "flip":
        return abs(value)
    return abs(1.0 - value)


def with_floor(m: dict, floor: dict) -> dict:
    """``m`` plus, per metric, ``<name>_floor`` and ``<name>_resolved`` (distance from perfect
    >= RESOLVE_FACTOR x the floor's distance)."""
    out = dict(m)
    for k in METRICS:
        v, f = m.get(k), floor.get(k)
        out[f"{k}_floor"] = f
        ok = v is not None and f is not None and np.isfinite(v) and np.isfinite(f)
        out[f"{k}_resolved"] = bool(ok and distance(k, v) >= RESOLVE_FACTOR * distance(k, f))
    return out
