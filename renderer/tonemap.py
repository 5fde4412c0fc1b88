"""The renderer's tone mapping and box filter on the CPU, for images that leave the GPU linear.

``tonemap_rgba`` is shaders/tonemap.frag's curve (exposure, the Narkowicz ACES fit or a plain
clamp, sRGB encoding) applied to premultiplied colour over black, alpha = coverage; a supersampled
frame (``RenderSettings.supersample``) is box-filtered in linear light (``box_downsample``) and
then tone-mapped here, as the GPU would have done at the smaller size. The path-traced
comparison (renderer/pathtrace/metrics.py) tone-maps its references with the same functions.
``tests/render/test_supersample.py`` holds this copy to the shader's output within one 8-bit step.

Images: (H, W, 4) float32 linear radiance premultiplied by coverage, row 0 at the top.
"""
from __future__ import annotations

import numpy as np

from pipeline.color import linear_to_srgb

CURVES = ("aces", "clamp")


def box_downsample(img: np.ndarray, f: int) -> np.ndarray:
    """(H // f, W // f, C) mean of f x f blocks (premultiplied images filter correctly)."""
    if f == 1:
        return np.asarray(img, np.float32)
    h, w = (img.shape[0] // f) * f, (img.shape[1] // f) * f
    x = np.asarray(img, np.float64)[:h, :w]
    return x.reshape(h // f, f, w // f, f, -1).mean((1, 3)).astype(np.float32)


def tonemap_srgb(rgba: np.ndarray, exposure: float, curve: str = "aces") -> np.ndarray:
    """(H, W, 3) float32 in [0, 1]: tone-mapped sRGB of premultiplied colour over black."""
    x = np.maximum(np.asarray(rgba, np.float64)[..., :3], 0) * float(exposure)
    if curve == "aces":
        m = np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0, 1)
    elif curve == "clamp":
        m = np.clip(x, 0, 1)
    else:
        raise ValueError(f"tone map {curve!r} is not one of {CURVES}")
    return linear_to_srgb(m).astype(np.float32)


def tonemap_rgba(rgba: np.ndarray, exposure: float, curve: str = "aces") -> np.ndarray:
    """(H, W, 4) uint8: ``tonemap_srgb`` and alpha = coverage, rounded as the GPU writes them."""
    srgb = tonemap_srgb(rgba, exposure, curve)
    a = np.clip(np.asarray(rgba)[..., 3:4], 0, 1)
    return (np.concatenate([srgb, a], -1) * 255 + 0.5).astype(np.uint8)
